"""Verdicts of the claims report: confidence intervals (scipy.stats, t distribution) turned into three words.

Every verdict is one of :data:`VERDICTS`: "supported" (the interval lies wholly on the paper's side),
"contradicted" (wholly on the other side) or "inconclusive" (it straddles the boundary, or it cannot be built;
then ``reason`` says why). Results are plain dicts of float / int / str / bool / list / None, so that
``json.dumps(d, allow_nan=False)`` accepts them: an undefined number is None, never NaN.

Pure numpy / scipy; no JAX.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import optimize, stats

VERDICTS = ("supported", "contradicted", "inconclusive")


def _num(v):
    """A finite float, or None for None / NaN / +-inf (JSON has no NaN)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _check_confidence(confidence):
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")


def _sign(expected_sign):
    s = int(np.sign(expected_sign))
    if s == 0:
        raise ValueError("expected_sign must be +1 or -1")
    return s


def _t_p_value(estimate, stderr, df):
    """Two-sided p of estimate = 0: 2 * t.sf(|estimate| / stderr, df); stderr = 0 gives 0 (or 1 if estimate = 0)."""
    if stderr == 0.0:
        return 0.0 if estimate != 0.0 else 1.0
    return float(2.0 * stats.t.sf(abs(estimate) / stderr, df))


def verdict_from_interval(low, high, expected_sign):
    """"supported" if low > 0 (expected_sign > 0) or high < 0 (expected_sign < 0), "contradicted" if the interval
    lies strictly on the other side of zero, else "inconclusive" (also for None / non-finite bounds)."""
    s = _sign(expected_sign)
    low, high = _num(low), _num(high)
    if low is None or high is None:
        return "inconclusive"
    if (s > 0 and low > 0.0) or (s < 0 and high < 0.0):
        return "supported"
    if (s > 0 and high < 0.0) or (s < 0 and low > 0.0):
        return "contradicted"
    return "inconclusive"


def _mean_ci(v, confidence):
    """(mean, stderr, low, high, df) of a one-sample t interval: mean +- t_{(1+conf)/2, n-1} * s / sqrt(n).

    n = 0 gives all None; n = 1 the mean and None for the rest."""
    n = v.size
    if n == 0:
        return None, None, None, None, None
    mean = float(np.mean(v))
    if n < 2:
        return mean, None, None, None, None
    se = float(np.std(v, ddof=1) / math.sqrt(n))
    half = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1)) * se
    return mean, se, mean - half, mean + half, n - 1


def _per_value(x, y, keep, values, confidence):
    out = []
    for value in values:
        at = x == value
        mean, _, low, high, _ = _mean_ci(y[at & keep], confidence)
        out.append({"value": float(value), "n": int(np.sum(at & keep)), "n_censored": int(np.sum(at & ~keep)),
                    "mean": _num(mean), "ci_low": _num(low), "ci_high": _num(high)})
    return out


def _bootstrap_slopes(lx, ly, groups, n_boot, seed):
    """OLS slopes of n_boot resamples with replacement of the replicas within each x value (x itself is kept).

    Every resample has the same log x as the data, so slope_b = sum((lx - mean lx) * ly_b) / sum((lx - mean lx)^2)."""
    rng = np.random.default_rng(seed)
    idx = np.empty((n_boot, lx.size), dtype=np.int64)
    for members in groups:
        idx[:, members] = members[rng.integers(0, members.size, size=(n_boot, members.size))]
    dx = lx - lx.mean()
    return (ly[idx] @ dx) / float(dx @ dx)


def trend_test(x, y, expected_sign, *, floor=None, confidence=0.95, n_boot=2000, seed=0) -> dict:
    """Power law y ~ x^slope: OLS of log y on log x (scipy.stats.linregress), slope CI from the t distribution.

    ci = slope +- t_{(1+conf)/2, n-2} * stderr; verdict = verdict_from_interval(ci, expected_sign);
    detectable_slope = (t_{(1+conf)/2, n-2} + t_{0.8, n-2}) * stderr, the smallest |slope| detected with 80 % power.
    Observations with non-finite or non-positive y, or y <= floor (scalar or array like y), are censored: left out
    of the fit and counted. x must be positive and finite (one entry per observation, e.g. R or N per replica).
    The bootstrap resamples the uncensored replicas within each x value (percentile CI, default_rng(seed)); an x
    value with a single replica contributes no resampling variance, and with no x value holding two replicas the
    bootstrap is undefined (None, "inconclusive"). per_value: the raw y per distinct x (ascending), mean and its
    t CI (n - 1 df); monotonic: those means strictly increase (expected_sign > 0) or decrease (< 0).
    """
    _check_confidence(confidence)
    s = _sign(expected_sign)
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.shape != y.shape:
        raise ValueError(f"x and y differ in length: {x.size} != {y.size}")
    if not np.all(np.isfinite(x) & (x > 0)):
        raise ValueError("x must be positive and finite (it is logged)")
    keep = np.isfinite(y) & (y > 0)
    if floor is not None:
        fl = np.asarray(floor, dtype=float)
        keep &= ~(y <= (fl.ravel() if fl.ndim else fl))
    values = np.unique(x)
    per_value = _per_value(x, y, keep, values, confidence)
    means = [p["mean"] for p in per_value if p["mean"] is not None]
    diffs = s * np.diff(np.asarray(means))
    n = int(keep.sum())
    out = {"slope": None, "intercept": None, "stderr": None, "ci_low": None, "ci_high": None, "df": None, "n": n,
           "n_censored": int(x.size - n), "p_value": None, "expected_sign": s, "verdict": "inconclusive",
           "detectable_slope": None, "bootstrap_low": None, "bootstrap_high": None,
           "bootstrap_verdict": "inconclusive", "bootstrap_agrees": True, "per_value": per_value,
           "monotonic": bool(len(means) >= 2 and np.all(diffs > 0)), "reason": ""}
    if n < 3:
        out["reason"] = "fewer than 3 uncensored observations"
        return out
    xk, yk = x[keep], y[keep]
    if np.unique(xk).size < 2:
        out["reason"] = "fewer than 2 distinct x values after censoring"
        return out
    lx, ly = np.log(xk), np.log(yk)
    fit = stats.linregress(lx, ly)
    slope, stderr, df = float(fit.slope), float(fit.stderr), n - 2
    tq = float(stats.t.ppf(0.5 + confidence / 2.0, df))
    low, high = slope - tq * stderr, slope + tq * stderr
    verdict = verdict_from_interval(low, high, s)
    groups = [np.flatnonzero(xk == v) for v in np.unique(xk)]
    b_low = b_high = None
    if any(g.size >= 2 for g in groups) and n_boot > 0:
        slopes = _bootstrap_slopes(lx, ly, groups, int(n_boot), seed)
        b_low, b_high = (float(q) for q in np.quantile(slopes, [0.5 - confidence / 2.0, 0.5 + confidence / 2.0]))
    b_verdict = verdict_from_interval(b_low, b_high, s)
    out.update(slope=slope, intercept=_num(fit.intercept), stderr=stderr, ci_low=_num(low), ci_high=_num(high),
               df=df, p_value=_t_p_value(slope, stderr, df), verdict=verdict,
               detectable_slope=_num((tq + float(stats.t.ppf(0.8, df))) * stderr), bootstrap_low=_num(b_low),
               bootstrap_high=_num(b_high), bootstrap_verdict=b_verdict, bootstrap_agrees=bool(b_verdict == verdict))
    return out


def _side_verdict(low, high, threshold, expected):
    """expected "above": supported if low > threshold, contradicted if high < threshold; "below" mirrors it."""
    if expected not in ("above", "below"):
        raise ValueError(f"expected must be 'above' or 'below', got {expected!r}")
    if low is None or high is None:
        return "inconclusive"
    above, below = low > threshold, high < threshold
    if expected == "above":
        return "supported" if above else "contradicted" if below else "inconclusive"
    return "supported" if below else "contradicted" if above else "inconclusive"


def mean_test(values, *, threshold, expected="above", confidence=0.95, log=False) -> dict:
    """One-sample t CI of the mean, mean +- t_{(1+conf)/2, n-1} * s / sqrt(n), compared with a threshold.

    log=True: the interval is built for mean(log values) and compared with log(threshold); mean, ci_low and
    ci_high are then back-transformed (geometric mean and its bounds) and log_mean, log_ci_low, log_ci_high, stderr
    stay on the log scale. Non-finite values (and, with log=True, non-positive ones) are dropped and counted.
    p_value: two-sided t test of mean = threshold (on the scale of the test).
    """
    _check_confidence(confidence)
    v = np.asarray(values, dtype=float).ravel()
    good = np.isfinite(v) & (v > 0) if log else np.isfinite(v)
    if log and not threshold > 0:
        raise ValueError("log=True needs a positive threshold")
    w = np.log(v[good]) if log else v[good]
    t_thr = math.log(threshold) if log else float(threshold)
    mean, se, low, high, df = _mean_ci(w, confidence)
    out = {"mean": None, "stderr": _num(se), "ci_low": None, "ci_high": None, "n": int(w.size), "df": df,
           "n_dropped": int(v.size - w.size), "threshold": float(threshold), "expected": expected,
           "verdict": _side_verdict(low, high, t_thr, expected), "reason": "", "p_value": None, "log": bool(log)}
    back = math.exp if log else float
    if mean is not None:
        out["mean"] = _num(back(mean))
    if w.size < 2:
        out["reason"] = "no observations" if w.size == 0 else "one observation: no confidence interval"
        return out
    out.update(ci_low=_num(back(low)), ci_high=_num(back(high)), p_value=_t_p_value(mean - t_thr, se, df))
    if log:
        out.update(log_mean=_num(mean), log_ci_low=_num(low), log_ci_high=_num(high))
    return out


def ratio_test(a, b, *, expected_sign, confidence=0.95) -> dict:
    """Welch CI of d = mean(log a) - mean(log b) (scipy.stats.ttest_ind(equal_var=False).confidence_interval).

    se^2 = s_a^2/n_a + s_b^2/n_b, df (Welch-Satterthwaite) = se^4 / ((s_a^2/n_a)^2/(n_a-1) + (s_b^2/n_b)^2/(n_b-1)),
    ci = d +- t_{(1+conf)/2, df} * se; ratio = exp(d) with bounds exp(ci). Non-positive / non-finite values are
    censored (counted). Both groups without spread (se = 0) give the degenerate interval [d, d], which decides.
    verdict = verdict_from_interval(ci_low, ci_high, expected_sign): the sign of log(a / b) the paper expects.
    """
    _check_confidence(confidence)
    s = _sign(expected_sign)
    a = np.asarray(a, dtype=float).ravel()
    b = np.asarray(b, dtype=float).ravel()
    la, lb = np.log(a[np.isfinite(a) & (a > 0)]), np.log(b[np.isfinite(b) & (b > 0)])
    out = {"log_diff": None, "ci_low": None, "ci_high": None, "ratio": None, "ratio_low": None, "ratio_high": None,
           "df": None, "n_a": int(la.size), "n_b": int(lb.size), "n_censored_a": int(a.size - la.size),
           "n_censored_b": int(b.size - lb.size), "p_value": None, "expected_sign": s, "verdict": "inconclusive",
           "reason": ""}
    if la.size < 2 or lb.size < 2:
        out["reason"] = "fewer than 2 uncensored values in a group"
        return out
    d = float(la.mean() - lb.mean())
    se = math.sqrt(la.var(ddof=1) / la.size + lb.var(ddof=1) / lb.size)
    if se == 0.0:
        low = high = d
        df, p = None, (0.0 if d != 0.0 else 1.0)
    else:
        res = stats.ttest_ind(la, lb, equal_var=False)
        ci = res.confidence_interval(confidence)
        low, high, df, p = float(ci.low), float(ci.high), _num(res.df), _num(res.pvalue)
    out.update(log_diff=d, ci_low=_num(low), ci_high=_num(high), ratio=_num(math.exp(d)),
               ratio_low=_num(math.exp(low)), ratio_high=_num(math.exp(high)), df=df, p_value=p,
               verdict=verdict_from_interval(low, high, s))
    return out


def plateau_test(c_values, *, floor, margin, confidence=0.95) -> dict:
    """t CI of the mean plateau constant c (one fitted c per replica): mean +- t_{(1+conf)/2, n-1} * s / sqrt(n).

    "supported" (a nonzero plateau) if ci_low > max(floor, margin), floor being what the measurement resolves;
    "contradicted" if ci_high < margin; else "inconclusive". Non-finite values are dropped (n_dropped).
    """
    _check_confidence(confidence)
    v = np.asarray(c_values, dtype=float).ravel()
    w = v[np.isfinite(v)]
    mean, _, low, high, df = _mean_ci(w, confidence)
    out = {"mean": _num(mean), "ci_low": _num(low), "ci_high": _num(high), "n": int(w.size), "df": df,
           "n_dropped": int(v.size - w.size), "floor": float(floor), "margin": float(margin),
           "verdict": "inconclusive", "reason": ""}
    if w.size < 2:
        out["reason"] = "no observations" if w.size == 0 else "one observation: no confidence interval"
    elif low > max(floor, margin):
        out["verdict"] = "supported"
    elif high < margin:
        out["verdict"] = "contradicted"
    return out


def combined_verdict(verdicts) -> str:
    """One verdict for several parts (values, studies): decided only when every part agrees, else inconclusive."""
    verdicts = list(verdicts)
    for word in ("supported", "contradicted"):
        if verdicts and all(v == word for v in verdicts):
            return word
    return "inconclusive"


def holm(p_values) -> list:
    """Holm-Bonferroni step-down adjusted p-values, in the input order.

    With the m valid p sorted ascending, p_(1) <= ... <= p_(m): adj_(i) = max_{j <= i} min(1, (m - j + 1) p_(j)).
    None / NaN entries come back as None and do not count in m.
    """
    p = [_num(v) for v in p_values]
    valid = [i for i, v in enumerate(p) if v is not None]
    m = len(valid)
    out = [None] * len(p)
    running = 0.0
    for rank, i in enumerate(sorted(valid, key=lambda k: p[k])):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def expected_false_verdicts(n_rows, confidence=0.95) -> float:
    """At most this many verdicts of the table are expected to differ by chance from what an infinite ensemble
    would give: n_rows * (1 - confidence).

    A two-sided CI at level `confidence` misses the truth with probability 1 - confidence, half of it on each side
    (so a false "supported" / "contradicted" of a null effect has probability (1 - confidence) / 2); the bound
    counts both sides and is conservative.
    """
    _check_confidence(confidence)
    return float(n_rows) * (1.0 - confidence)


def _tail_model(model):
    if model == "exponential":
        return lambda s, amp, tau, c: amp * np.exp(-s / tau) + c
    if model == "haff":
        return lambda s, amp, tau, c: amp * (1.0 + s / tau) ** -2 + c
    raise ValueError(f"model must be 'exponential' or 'haff', got {model!r}")


def tail_fit(t, y, model) -> dict:
    """Least-squares fit of a decay to a plateau c (scipy.optimize.curve_fit, bounded trust region).

    "exponential": y = A exp(-(t - t0) / tau) + c;  "haff": y = A (1 + (t - t0) / tau)^-2 + c;  t0 = t[0].
    Bounds: A >= 0, 1e-3 span < tau < span (span = t[-1] - t[0]): a decay slower than the window cannot be told
    from a plateau, and an unbounded tau trades a slow decay against any negative c; c free (a negative c is kept:
    clipping it would bias the CI of the plateau). Relative weights (sigma = max(|y|, 1e-3 max |y|)), so every
    decade of the tail counts, not only its first points. Start: c0 = min of the last quarter, A0 = y[0] - c0,
    tau0 = span / 5.
    Fewer than 4 finite points or a failed fit give ok=False and None numbers; it never raises on data.
    """
    f = _tail_model(model)
    out = {"c": None, "amplitude": None, "tau": None, "ok": False, "rms_residual": None, "model": model}
    t = np.asarray(t, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if t.shape != y.shape:
        return out
    good = np.isfinite(t) & np.isfinite(y)
    t, y = t[good], y[good]
    if t.size < 4:
        return out
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    span = float(t[-1] - t[0])
    if not span > 0:
        return out
    s = t - t[0]
    c0 = float(np.min(y[-max(1, y.size // 4):]))
    amp0 = max(float(y[0] - c0), 1e-12 * max(abs(float(y[0])), 1.0))
    try:
        sigma = np.maximum(np.abs(y), 1e-3 * max(float(np.max(np.abs(y))), 1e-300))
        popt, _ = optimize.curve_fit(f, s, y, p0=[amp0, span / 5.0, c0], sigma=sigma,
                                     bounds=([0.0, 1e-3 * span, -np.inf], [np.inf, span, np.inf]), x_scale="jac",
                                     ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=20000)
    except (RuntimeError, ValueError, FloatingPointError, optimize.OptimizeWarning):
        return out
    if not np.all(np.isfinite(popt)):
        return out
    amp, tau, c = (float(v) for v in popt)
    rms = float(np.sqrt(np.mean((f(s, amp, tau, c) - y) ** 2)))
    out.update(c=c, amplitude=amp, tau=tau, ok=True, rms_residual=_num(rms))
    return out
