"""The privileged expert on evaluation episodes where it once looped until the episode ran out.

Each case is a fixed episode (split, eval seed, index) of the real simulator:

* PointNav ``val`` 0 #57: a passage one grid cell wide, entered at a heading 8° off its axis;
  every step the grid called free led away from the goal, so the planner turned about and
  stepped back and forth between two cells (it now takes the step the agent fits through).
* ObjectNav ``shift`` 3 #29: the agent stood in a view-region cell 1.501 m from the object,
  whose centre was within 1.45 m; facing it, it never saw it.

It now tests the view at the agent's own point (``ViewGoal.in_region``), which also holds where
a cell's centre sees an object past a wall's corner that the agent's own point does not.
"""

import pytest

from entl.envs import make_env
from entl.envs.tasks import episode_seed
from entl.expert.planner import expert_action


@pytest.mark.parametrize("task,split,seed,index", [("pointnav", "val", 0, 57), ("objectnav", "shift", 3, 29)])
def test_expert_succeeds_where_it_looped(task, split, seed, index):
    env = make_env(task, split=split, seed=None)
    try:
        env.reset(seed=episode_seed(split, seed, index))
        u = env.unwrapped
        for _ in range(100):
            _, _, terminated, truncated, info = env.step(expert_action(u.world, u.expert_goal))
            if terminated or truncated:
                break
        assert terminated and info["success"], f"{task} {split} {seed} #{index}: no success within 100 steps"
        # both are short: the expert's path stays within 1.1x the shortest, a turn's worth added
        assert info["path_length"] <= 1.1 * info["shortest_path_length"] + 0.25
    finally:
        env.close()
