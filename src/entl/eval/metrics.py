"""Navigation metrics with exact semantics, as pure functions.

SPL (Anderson et al. 2018): the mean over episodes of ``S_i · l_i / max(p_i, l_i)``, where
``S_i`` is success, ``l_i`` the geodesic shortest-path length from start to goal and ``p_i``
the length of the path the agent actually travelled. Intervals are 95% Student-t intervals of
the mean over episodes (or over seeds, when a study aggregates runs). A success rate over
episodes also gets its Wilson interval: the t-interval of 0/1 outcomes is ± 0 at 0 or n
successes out of n, which claims a certainty that 20 episodes do not give.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats


def spl_terms(success, shortest, path) -> np.ndarray:
    """Per-episode ``S · l / max(p, l)``; an episode with ``l == p == 0`` (started on its goal and
    stayed) counts its success, one with ``l == 0 < p`` scores 0."""
    s = np.asarray(success, float)
    l = np.asarray(shortest, float)
    p = np.asarray(path, float)
    denom = np.maximum(p, l)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(denom > 0, l / np.where(denom > 0, denom, 1.0), 1.0)
    return s * ratio


def spl(success, shortest, path) -> float:
    """Success weighted by (normalised inverse) path length, averaged over episodes."""
    terms = spl_terms(success, shortest, path)
    return float(terms.mean()) if len(terms) else float("nan")


def success_rate(success) -> float:
    s = np.asarray(success, float)
    return float(s.mean()) if len(s) else float("nan")


def mean_ci(values, confidence: float = 0.95) -> tuple[float, float]:
    """(mean, half-width of the ``confidence`` t-interval); half-width is nan for n < 2."""
    v = np.asarray(values, float)
    n = len(v)
    if n == 0:
        return float("nan"), float("nan")
    m = float(v.mean())
    if n < 2:
        return m, float("nan")
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1) * v.std(ddof=1) / math.sqrt(n))
    return m, half


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """(low, high) of the Wilson score interval of a success rate; (nan, nan) for n = 0."""
    if n == 0:
        return float("nan"), float("nan")
    ci = stats.binomtest(int(successes), int(n)).proportion_ci(confidence, method="wilson")
    return float(ci.low), float(ci.high)
