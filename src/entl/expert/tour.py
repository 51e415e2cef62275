"""Tours, as in the paper's ProcTHOR data: from a random start, see every object in turn.

The target order is random; reaching a target means seeing it (in view, unoccluded, within
1.5 m). A house whose objects are all seen in fewer than ``min_steps`` steps is toured again
in a new order, so every trajectory is at least ``min_steps`` long. The last frame's action is
Stop.

With ``perturb`` > 0 the expert is perturbed (as in DART, Laskey et al. 2017): at each step,
with that probability, a random motion (MoveAhead, RotateLeft or RotateRight) is taken instead
of the planner's action, and the planner recovers from wherever that leads. A MoveAhead
perturbation keeps moving ahead until a wall blocks it (at most ``RUN_STEPS`` moves): single
random steps almost never bump into anything (0.2% of frames), and a policy that has never
seen a blocked move, and the expert's turn after it, walks into a wall for good. ``action``
records what was taken (the model's input), ``expert_action`` what the planner chose (the
label). Pure expert tours never leave the shortest path, so a policy trained on them has
never seen how to get back to it — or a move blocked by a wall.
"""

from __future__ import annotations

import math

import numpy as np

from entl.envs.house import CATEGORIES
from entl.envs.visibility import visible_categories
from entl.envs.world import MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, STOP
from entl.expert.planner import ViewGoal, expert_action, reachable

MIN_STEPS = 100
MAX_STEPS = 1500
MAX_STEPS_PER_TARGET = 300  # a target the planner cannot see within this many steps is skipped
RUN_STEPS = 8  # longest run of a MoveAhead perturbation (it ends earlier at a wall)


PERTURBATIONS = (MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT)


class Perturbation:
    """DART perturbations of an expert's actions (see the module docstring).

    :param rng: draws the perturbations; None (with ``p`` = 0) never perturbs and draws nothing.
    """

    def __init__(self, rng: np.random.Generator | None, p: float):
        self.rng, self.p = rng, p
        self.run = 0  # MoveAhead perturbation moves still to go

    def __call__(self, expert: int) -> int:
        """The action to take when the expert chose ``expert``."""
        if self.run > 0:
            self.run -= 1
            return MOVE_AHEAD
        if self.rng is not None and self.rng.random() < self.p:
            action = PERTURBATIONS[int(self.rng.integers(len(PERTURBATIONS)))]
            self.run = RUN_STEPS - 1 if action == MOVE_AHEAD else 0
            return action
        return expert

    def blocked(self) -> None:
        """The last move was blocked: a run ends here, and the expert takes over."""
        self.run = 0


def run_tour(world, rng: np.random.Generator, noise: str = "none", min_steps: int = MIN_STEPS,
             max_steps: int = MAX_STEPS, perturb: float = 0.0) -> dict | None:
    """Drive the expert through the loaded house; ``None`` when the house has nothing to tour.

    Returns per-frame arrays ``rgb, action, expert_action, pose, visible, target,
    target_instance`` and the ``target_order`` (instance indices, in visiting order).
    """
    occ = world.occupancy
    free = occ.free_points()
    start = free[int(rng.integers(len(free)))]
    world.set_agent(start[0], start[1], float(rng.uniform(-math.pi, math.pi)))
    noise_rng = np.random.default_rng(int(rng.integers(2**63)))
    # drawn only when perturbing, so unperturbed tours stay what they were
    perturbation = Perturbation(np.random.default_rng(int(rng.integers(2**63))) if perturb > 0 else None, perturb)
    n = len(world.object_xz)
    goals: dict[int, ViewGoal] = {}
    frames = {k: [] for k in ("rgb", "action", "expert_action", "pose", "visible", "target", "target_instance")}
    order: list[int] = []
    queue = [int(i) for i in rng.permutation(n)]
    target_steps = 0
    steps_at_refill = -1
    in_view = False  # whether the agent now stands where the last target was just seen
    while len(frames["action"]) < max_steps:
        if not queue:
            if len(frames["action"]) >= min_steps or not order:
                break
            if len(frames["action"]) == steps_at_refill:
                # a whole pass took no step: the reachable targets are all in view already
                # (the rest lie beyond a blocked doorway), so the tour would never grow
                return None
            steps_at_refill = len(frames["action"])
            queue = [int(i) for i in rng.permutation(n)]
        target = queue[0]
        if target not in goals:
            goals[target] = ViewGoal(world, [target])
            target_steps = 0
            if not reachable(world, goals[target]):
                queue.pop(0)
                goals.pop(target)
                continue
        goal = goals[target]
        seen = world.visible_instances()  # once per step: goal test and recorded mask share it
        if seen[target] or target_steps >= MAX_STEPS_PER_TARGET:
            if seen[target]:
                order.append(target)
            in_view = bool(seen[target])
            queue.pop(0)
            goals.pop(target)
            continue
        expert = expert_action(world, goal, reached=False)
        action = perturbation(expert)
        frames["rgb"].append(world.render_rgb())
        frames["action"].append(action)
        frames["expert_action"].append(expert)
        frames["pose"].append(world.pose())
        frames["visible"].append(visible_categories(seen, world.object_category, len(CATEGORIES)))
        frames["target"].append(int(world.object_category[target]))
        frames["target_instance"].append(target)
        if not world.apply(action, noise, noise_rng):
            perturbation.blocked()
        target_steps += 1
        in_view = False
    if not order:
        return None
    if not in_view:  # out of steps on the way to a target, or the last one given up: no goal here, no Stop
        return episode_arrays(frames) | {"target_order": order}
    # the final state, where the last target is in view: Stop
    frames["rgb"].append(world.render_rgb())
    frames["action"].append(STOP)
    frames["expert_action"].append(STOP)
    frames["pose"].append(world.pose())
    frames["visible"].append(world.visible())
    frames["target"].append(int(world.object_category[order[-1]]))
    frames["target_instance"].append(order[-1])
    return episode_arrays(frames) | {"target_order": order}


def episode_arrays(frames: dict) -> dict:
    """Per-frame lists ``rgb, action, expert_action, pose, visible, target`` (and optionally
    ``target_instance``) → the store's arrays."""
    optional = {k: np.asarray(frames[k], np.int16) for k in ("target_instance",) if k in frames}
    return optional | {
        "rgb": np.stack(frames["rgb"]).astype(np.uint8),
        "action": np.asarray(frames["action"], np.int8),
        "expert_action": np.asarray(frames["expert_action"], np.int8),
        "pose": np.stack(frames["pose"]).astype(np.float32),
        "visible": np.stack(frames["visible"]).astype(bool),
        "target": np.asarray(frames["target"], np.int16),
    }
