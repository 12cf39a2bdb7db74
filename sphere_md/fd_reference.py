"""Central-difference references of ensemble-mean objectives with common random numbers (issue 23, item 1).

For replicas r = 1..K run from the same initial states at p + h and p - h, with J_r(p) the time average of the
kinetic energy over the recorded t in [t_a, T] [m g d], the per-replica central difference is

    D_r(h) = (J_r(p + h) - J_r(p - h)) / (2 h)                       [m g d / unit of p]

and the reference is their mean, with the standard error std(D) / sqrt(K) and a Student-t interval
(scipy.stats.t).  Past the chaos horizon the two runs of a replica decorrelate, so the variance of D_r grows like
1 / h^2 while the truncation bias grows like h^2: :func:`choose_step` takes the largest h up to which the estimates
agree with those of every smaller h (paired over the same replicas, within ``agree_z`` standard errors of the
difference), and :func:`step_difference` gives the change from the next smaller step to the one chosen.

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


def replica_differences(plus, minus, h: float) -> np.ndarray:
    """D_r = (J_r(p + h) - J_r(p - h)) / (2 h), one per replica (K,)."""
    return (np.asarray(plus, np.float64) - np.asarray(minus, np.float64)) / (2.0 * h)


def mean_interval(samples, level: float = 0.95) -> tuple[float, float, float]:
    """(mean, standard error std / sqrt(K), half-width of the ``level`` Student-t interval) of ``samples`` (K,)."""
    samples = np.asarray(samples, np.float64)
    mean, stderr = float(samples.mean()), float(samples.std(ddof=1) / math.sqrt(samples.size))
    return mean, stderr, float(stats.t.ppf(0.5 + level / 2, samples.size - 1)) * stderr


def central_difference(plus: np.ndarray, minus: np.ndarray, h: float, level: float = 0.95) -> dict:
    """The ensemble-mean central difference of per-replica objectives ``plus``, ``minus`` (K,) at step ``h``.

    Returns value, stderr, the ``level`` Student-t interval (ci_low, ci_high), relative_se (stderr / |value|),
    replicas and the verdict: "resolved" (stderr <= 10 % of |value|), "zero" (the interval holds 0: the
    derivative is indistinguishable from zero at these replicas) or "unresolved" (nonzero, but the stderr is above
    10 %), with replicas_needed, the replicas that would bring the stderr to 10 % at the same per-replica spread.
    """
    each = replica_differences(plus, minus, h)
    k = each.size
    if k < 2:
        raise ValueError(f"{k} replicas: a standard error needs at least 2")
    value, stderr, half = mean_interval(each, level)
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


def step_difference(plus_by_h: dict, minus_by_h: dict, h: float, level: float = 0.95) -> dict | None:
    """How much the estimate at step ``h`` moves from the next smaller step's, paired over the same replicas:
    the mean of D_r(h) - D_r(h_prev) with its ``level`` Student-t interval (dict: h_prev, mean, ci_low, ci_high),
    a bound on the O(h^2) bias that :func:`choose_step` accepted; None when ``h`` is the smallest step."""
    steps = sorted(plus_by_h)
    k = steps.index(h)
    if k == 0:
        return None
    previous = steps[k - 1]
    mean, _, half = mean_interval(replica_differences(plus_by_h[h], minus_by_h[h], h)
                                  - replica_differences(plus_by_h[previous], minus_by_h[previous], previous), level)
    return dict(h_prev=previous, mean=mean, ci_low=mean - half, ci_high=mean + half)


def choose_step(plus_by_h: dict, minus_by_h: dict, agree_z: float = 2.0) -> float:
    """The largest step h whose per-replica central differences agree with those of every smaller h: for each
    smaller step s, the mean of the paired differences D_r(h) - D_r(s) within ``agree_z`` of its standard error
    (no visible O(h^2) bias).  Against every smaller step, not only the smallest: the smallest step's estimate
    is the noisiest (its variance ~ 1 / h^2 past the chaos horizon), so a bias that shows against the next step
    can hide against it."""
    steps = sorted(plus_by_h)
    estimates = {h: replica_differences(plus_by_h[h], minus_by_h[h], h) for h in steps}
    chosen = steps[0]
    for h in steps[1:]:
        for smaller in steps[:steps.index(h)]:
            diff = estimates[h] - estimates[smaller]
            se = diff.std(ddof=1) / math.sqrt(diff.size)
            scale = 1e-12 * max(1.0, abs(float(estimates[smaller].mean())))
            if abs(diff.mean()) > max(agree_z * se, scale):
                return chosen            # a visible bias: every larger step has more of it
        chosen = h
    return chosen
