"""Dead reckoning, blind and with a compass: hand-checked poses."""

import numpy as np
import pytest

from entl.eval.localization import dead_reckoning

AHEAD, BACK, LEFT, RIGHT, STOP = 0, 1, 2, 3, 6


def test_dead_reckoning_integrates_the_commanded_motion():
    # ahead, turn left 30°, ahead, turn right back to 0°, back; the last action is never applied
    poses = dead_reckoning(np.array([AHEAD, LEFT, AHEAD, RIGHT, BACK, STOP]))
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    expected = [(0, 0, 0), (0.25, 0, 0), (0.25, 0, 30), (0.25 + 0.25 * c, 0.25 * s, 30),
                (0.25 + 0.25 * c, 0.25 * s, 0), (0.25 * c, 0.25 * s, 0)]
    np.testing.assert_allclose(poses, expected, atol=1e-12)


def test_the_compass_takes_the_true_heading_and_skips_blocked_moves():
    actions = np.array([AHEAD, LEFT, AHEAD, AHEAD, STOP])
    # the true motion: 0.27 m ahead, a 28° turn, 0.24 m along it, then a move blocked by a wall
    c, s = np.cos(np.radians(28)), np.sin(np.radians(28))
    truth = np.array([(0, 0, 0), (0.27, 0, 0), (0.27, 0, 28), (0.27 + 0.24 * c, 0.24 * s, 28),
                      (0.27 + 0.24 * c, 0.24 * s, 28)])
    poses = dead_reckoning(actions, truth)
    # commanded lengths (0.25 m) along the true headings; the blocked move goes nowhere
    np.testing.assert_allclose(poses[:, :2], [(0, 0), (0.25, 0), (0.25, 0), (0.25 + 0.25 * c, 0.25 * s),
                                              (0.25 + 0.25 * c, 0.25 * s)], atol=1e-12)
    np.testing.assert_allclose(poses[:, 2], truth[:, 2])
    # blind dead reckoning turns the nominal 30° and counts the blocked move
    blind = dead_reckoning(actions)
    assert blind[-1, 2] == pytest.approx(30.0)
    assert blind[-1, 0] == pytest.approx(0.25 + 0.5 * np.cos(np.radians(30)))


class _DeadReckoner:
    """An agent whose own pose estimate is blind dead reckoning."""

    name = "dead-reckoner"

    def reset(self, env, start_pose=None):
        self.actions = []

    def act(self, rgb, pose=None, action=None):
        self.actions.append(action)

    def pose(self):
        return dead_reckoning(np.array(self.actions))[-1]


def test_an_agent_that_dead_reckons_scores_as_dead_reckoning():
    from entl.eval.localization import evaluate_localization

    r = evaluate_localization(_DeadReckoner(), episodes=2, steps=12, seed=5, progress=False)
    assert r["episodes"] == 2 and r["steps"] == 12 and r["noise"] == "stochastic"
    for e in r["per_episode"]:
        assert e["error"] == pytest.approx(e["dead_reckoning_error"])
        assert e["error"] > 0  # stochastic motion: the commanded steps are not the true ones
    assert r["compass_error_mean"] >= 0 and np.isfinite(r["compass_error_std"])


class _Oracle(_DeadReckoner):
    """An agent that reports the true pose it was last given, in the start frame."""

    def reset(self, env, start_pose=None):
        self.start = self.last = np.asarray(start_pose)

    def act(self, rgb, pose=None, action=None):
        self.last = np.asarray(pose)

    def pose(self):
        from entl.model.tokens import relative_pose

        return relative_pose(np.stack([self.start, self.last]))[-1]


def test_the_estimate_is_scored_against_the_pose_of_the_last_frame():
    """The truth is the frame the agent last saw: an agent that knows it exactly scores 0, while the
    blind and compass baselines, scored on the same truth, do not."""
    from entl.eval.localization import evaluate_localization

    r = evaluate_localization(_Oracle(), episodes=2, steps=12, seed=5, progress=False)
    for e in r["per_episode"]:
        assert e["error"] == pytest.approx(0.0, abs=1e-9) and e["dead_reckoning_error"] > 0
    assert r["error_mean"] == pytest.approx(0.0, abs=1e-9)


def test_the_spread_is_the_sample_one_and_the_tours_render_at_the_agents_resolution(monkeypatch):
    from entl.eval import trajectories
    from entl.eval.localization import evaluate_localization

    seen = []
    real = trajectories.expert_trajectories
    monkeypatch.setattr(trajectories, "expert_trajectories", lambda *a, **k: seen.append(k["resolution"]) or real(*a, **k))
    r = evaluate_localization(_DeadReckoner(), episodes=2, steps=6, seed=5, progress=False)
    errors = [e["error"] for e in r["per_episode"]]
    assert r["error_std"] == pytest.approx(np.std(errors, ddof=1))
    agent = _DeadReckoner()
    agent.tokenizer = type("Tok", (), {"resolution": 32})()
    evaluate_localization(agent, episodes=1, steps=3, seed=5, progress=False)
    assert seen == [64, 32]
