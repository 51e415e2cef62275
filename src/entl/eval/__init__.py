"""Evaluation: fixed, seeded episode sets per split, navigation metrics, JSON results."""

from entl.lazy import lazy_exports

__getattr__ = lazy_exports(__name__, dict.fromkeys(("mean_ci", "spl", "success_rate"), "metrics"))  # SciPy

__all__ = ["mean_ci", "spl", "success_rate"]
