"""Central-difference references of ensemble-mean objectives with common random numbers (issue 23, item 1).

For replicas r = 1..K run from the same initial states at p + h and p - h, with J_r(p) the time average of the
kinetic energy over the recorded t in [t_a, T] [m g d], the per-replica central difference is

    D_r(h) = (J_r(p + h) - J_r(p - h)) / (2 h)                       [m g d / unit of p]

and the reference is their mean, with the standard error std(D) / sqrt(K) and a Student-t interval
(scipy.stats.t).  Past the chaos horizon the two runs of a replica decorrelate, so the variance of D_r grows like
1 / h^2 while the truncation bias grows like h^2: :func:`choose_step` takes the largest h up to which the estimates
agree with the smallest h's (paired over the same replicas, within ``agree_z`` standard errors of the difference).

Pure numpy and scipy, fed synthetic data by tests/test_fd_reference.py; experiments/steady_sensitivity_reference.py
runs the simulations and writes the table.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

#: a reference is resolved when its standard error is at most this fraction of its magnitude
RESOLVED_SE_FRACTION = 0.10


def time_averages(series: np.ndarray, times: np.ndarray, horizons, average_from: float) -> np.ndarray:
    """(..., len(horizons)): the mean of ``series`` (..., n_times) over the records average_from <= t <= T."""
    out = []
    for horizon in horizons:
        keep = (times >= average_from - 1e-9) & (times <= horizon + 1e-9)
        if not keep.any():
            raise ValueError(f"no record in [{average_from:g}, {horizon:g}]: average_from must lie below the horizon")
        out.append(series[..., keep].mean(axis=-1))
    return np.stack(out, axis=-1)


def central_difference(plus: np.ndarray, minus: np.ndarray, h: float, level: float = 0.95) -> dict:
    """The ensemble-mean central difference of per-replica objectives ``plus``, ``minus`` (K,) at step ``h``.

    Returns value, stderr, the ``level`` Student-t interval (ci_low, ci_high), relative_se (stderr / |value|),
    replicas and the verdict: "resolved" (stderr <= 10 % of |value|), "zero" (the interval holds 0: the
    derivative is indistinguishable from zero at these replicas) or "unresolved" (nonzero, but the stderr is above
    10 %), with replicas_needed, the replicas that would bring the stderr to 10 % at the same per-replica spread.
    """
    each = (np.asarray(plus, np.float64) - np.asarray(minus, np.float64)) / (2.0 * h)
    k = each.size
    if k < 2:
        raise ValueError(f"{k} replicas: a standard error needs at least 2")
    value = float(each.mean())
    stderr = float(each.std(ddof=1) / math.sqrt(k))
    half = float(stats.t.ppf(0.5 + level / 2, k - 1)) * stderr
    relative = stderr / abs(value) if value != 0 else math.inf
    if relative <= RESOLVED_SE_FRACTION:
        verdict = "resolved"
    elif value - half <= 0.0 <= value + half:
        verdict = "zero"
    else:
        verdict = "unresolved"
    needed = math.ceil(k * (relative / RESOLVED_SE_FRACTION) ** 2) if math.isfinite(relative) else None
    return dict(value=value, stderr=stderr, ci_low=value - half, ci_high=value + half, level=level,
                relative_se=relative, replicas=k, verdict=verdict, replicas_needed=needed)


def choose_step(plus_by_h: dict, minus_by_h: dict, agree_z: float = 2.0) -> float:
    """The largest step h whose per-replica central differences agree with the smallest h's: the mean of the
    paired differences D_r(h) - D_r(h_min) within ``agree_z`` of its standard error (no visible O(h^2) bias)."""
    steps = sorted(plus_by_h)
    smallest = steps[0]
    d_small = (plus_by_h[smallest] - minus_by_h[smallest]) / (2.0 * smallest)
    chosen = smallest
    for h in steps[1:]:
        diff = (plus_by_h[h] - minus_by_h[h]) / (2.0 * h) - d_small
        se = diff.std(ddof=1) / math.sqrt(diff.size)
        scale = 1e-12 * max(1.0, abs(float(d_small.mean())))
        if abs(diff.mean()) > max(agree_z * se, scale):
            break                       # a visible bias: every larger step has more of it
        chosen = h
    return chosen
