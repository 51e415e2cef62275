"""Expert demonstrations: a closed-loop shortest-path planner and the tours it drives."""

from entl.expert.planner import PointGoal, ViewGoal, expert_action

__all__ = ["PointGoal", "ViewGoal", "expert_action"]
