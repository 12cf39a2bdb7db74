"""Bias, variance and mean squared error of a gradient estimator against a reference (issue 23, item 2).

For an estimator g_r (one value per replica r = 1..K, e.g. the windowed derivative dJ_T/dp at window tau) and a
reference G with standard error s_G (sphere_md.fd_reference), the ensemble-mean estimate of K replicas has

    bias  b = mean(g) - G,        its standard error  sqrt(var(g) / K + s_G^2)
    MSE(K) = b^2 + var(g) / K,    replicas for an RMS error of a fraction f of |G|:  K_f = var(g) / ((f G)^2 - b^2)

(no K reaches it when |b| >= f |G|).  :func:`best_window` takes the window of least MSE at the study's K.
Pure numpy and scipy, fed synthetic data by tests/test_gradient_error.py.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats


def estimator_error(per_replica, reference: float, reference_stderr: float, fraction: float = 0.10,
                    level: float = 0.95) -> dict:
    """The error budget of one estimator (per-replica values, (K,)) against ``reference`` +- ``reference_stderr``.

    Returns mean, stderr, variance (over replicas, ddof 1), bias, bias_stderr, a Student-t interval of the bias
    (bias_ci_low, bias_ci_high; Welch-Satterthwaite degrees of freedom when the reference has an error),
    mse (at the K given), relative_rmse (sqrt(mse) / |reference|) and replicas_needed (K_f above; None when the
    bias alone exceeds ``fraction`` of the reference, or the reference is 0).
    """
    g = np.asarray(per_replica, np.float64)
    k = g.size
    if k < 2:
        raise ValueError(f"{k} replicas: a variance needs at least 2")
    mean, variance = float(g.mean()), float(g.var(ddof=1))
    se2 = variance / k
    bias = mean - float(reference)
    bias_se = math.sqrt(se2 + reference_stderr**2)
    # Welch-Satterthwaite with the reference's own (large) degrees of freedom taken as infinite
    dof = (k - 1) * (bias_se**4 / se2**2) if se2 > 0 else math.inf
    half = float(stats.t.ppf(0.5 + level / 2, dof)) * bias_se if math.isfinite(dof) else float(
        stats.norm.ppf(0.5 + level / 2)) * bias_se
    mse = bias**2 + se2
    target = (fraction * float(reference)) ** 2
    needed = math.ceil(variance / (target - bias**2)) if target > bias**2 else None
    return dict(mean=mean, stderr=math.sqrt(se2), variance=variance, bias=bias, bias_stderr=bias_se,
                bias_ci_low=bias - half, bias_ci_high=bias + half, mse=mse,
                relative_rmse=math.sqrt(mse) / abs(reference) if reference != 0 else math.inf,
                replicas=k, replicas_needed=needed)


def best_window(errors: dict) -> float:
    """The key (window tau) of ``errors`` ({tau: estimator_error(...)}) with the least MSE."""
    return min(errors, key=lambda tau: errors[tau]["mse"])


def agreement(error: dict, reference: float, fraction: float = 0.10) -> str:
    """The verdict on one estimator against its reference (issue 23: within 2 combined SE and within 10 %):
    "disagrees" when the interval of the bias excludes 0, "agrees" when it holds 0 and |bias| <= ``fraction`` of
    |reference|, else "inconclusive" (no bias seen, but not shown to be small)."""
    if error["bias_ci_low"] > 0 or error["bias_ci_high"] < 0:
        return "disagrees"
    return "agrees" if abs(error["bias"]) <= fraction * abs(float(reference)) else "inconclusive"
