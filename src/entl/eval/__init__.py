"""Evaluation: fixed, seeded episode sets per split, navigation metrics, JSON results."""

from entl.eval.metrics import mean_ci, spl, success_rate

__all__ = ["mean_ci", "spl", "success_rate"]
