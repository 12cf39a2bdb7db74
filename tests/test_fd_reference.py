"""sphere_md.fd_reference on synthetic data: the central-difference estimate, its interval and verdict, the step
choice, the time averages (experiments/steady_sensitivity_reference.py's statistics)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from sphere_md.fd_reference import central_difference, choose_step, time_averages


def synthetic(slope, noise, h, k=400, seed=0, curvature=0.0):
    """Per-replica J(p +- h) = J0_r +- slope h + curvature (+-h)^3 + independent noise (decorrelated runs)."""
    rng = np.random.default_rng(seed)
    base = rng.normal(3.0, 0.5, k)
    plus = base + slope * h + curvature * h**3 + rng.normal(0, noise, k)
    minus = base - slope * h - curvature * h**3 + rng.normal(0, noise, k)
    return plus, minus


def test_the_estimate_its_stderr_and_interval_are_those_of_the_paired_differences():
    plus, minus = synthetic(slope=2.0, noise=0.01, h=0.1)
    est = central_difference(plus, minus, 0.1)
    each = (plus - minus) / 0.2
    assert est["value"] == pytest.approx(each.mean(), rel=1e-14)
    assert est["stderr"] == pytest.approx(each.std(ddof=1) / math.sqrt(each.size), rel=1e-14)
    half = stats.t.ppf(0.975, each.size - 1) * est["stderr"]
    assert (est["ci_low"], est["ci_high"]) == pytest.approx((est["value"] - half, est["value"] + half))
    assert est["ci_low"] < 2.0 < est["ci_high"] and est["verdict"] == "resolved"


def test_coverage_of_the_interval_is_near_its_level():
    hits = 0
    for seed in range(200):
        plus, minus = synthetic(slope=1.0, noise=0.05, h=0.05, k=30, seed=seed)
        est = central_difference(plus, minus, 0.05)
        hits += est["ci_low"] <= 1.0 <= est["ci_high"]
    assert 0.90 <= hits / 200 <= 0.99


def test_verdicts_zero_and_unresolved_with_the_replicas_needed():
    plus, minus = synthetic(slope=0.0, noise=0.5, h=0.05, k=64)
    assert central_difference(plus, minus, 0.05)["verdict"] == "zero"
    plus, minus = synthetic(slope=1.0, noise=0.02, h=0.05, k=64, seed=3)   # SE ~ 0.28 / 8 ~ 0.035: 3.5 %
    assert central_difference(plus, minus, 0.05)["verdict"] == "resolved"
    plus, minus = synthetic(slope=1.0, noise=0.12, h=0.05, k=64, seed=3)   # SE ~ 1.7 / 8 ~ 0.21: 21 %
    est = central_difference(plus, minus, 0.05)
    assert est["verdict"] == "unresolved" and est["ci_low"] > 0
    assert est["replicas_needed"] == math.ceil(64 * (est["relative_se"] / 0.1) ** 2) > 64
    with pytest.raises(ValueError, match="at least 2"):
        central_difference(plus[:1], minus[:1], 0.05)


def test_the_step_choice_stops_where_the_truncation_bias_shows():
    steps = (0.01, 0.05, 0.2, 0.5)
    # no curvature: every step agrees, the largest (least noisy) is taken
    plus, minus = zip(*(synthetic(1.0, 1e-5, h, seed=1) for h in steps), strict=True)
    assert choose_step(dict(zip(steps, plus, strict=True)), dict(zip(steps, minus, strict=True))) == 0.5
    # a cubic term: the bias curvature * h^2 is 1e-5 at 0.05 (a third of the paired SE, 2.8e-5), 1.6e-4 at 0.2
    # (five SE) and 1e-3 at 0.5
    plus, minus = zip(*(synthetic(1.0, 1e-5, h, seed=1, curvature=0.004) for h in steps), strict=True)
    assert choose_step(dict(zip(steps, plus, strict=True)), dict(zip(steps, minus, strict=True))) == 0.05


def test_time_averages_take_the_records_between_average_from_and_each_horizon():
    times = np.arange(0, 11, 1.0)
    series = np.stack([times, 2 * times])
    avg = time_averages(series, times, (5, 10), average_from=2.0)
    np.testing.assert_allclose(avg, [[3.5, 6.0], [7.0, 12.0]])
    with pytest.raises(ValueError, match="below the horizon"):
        time_averages(series, times, (5,), average_from=6.0)


def test_the_step_change_bounds_the_bias_the_scan_accepted():
    """step_difference: with J = slope h + curvature h^3 the central difference at h is slope + curvature h^2, so
    the paired change from h_prev to h is curvature (h^2 - h_prev^2), and its interval holds that (noise-free
    replicas: exactly); None at the smallest step."""
    from sphere_md.fd_reference import step_difference

    plus, minus = {}, {}
    for h in (0.05, 0.1, 0.2):
        plus[h], minus[h] = synthetic(slope=2.0, noise=0.0, h=h, curvature=30.0)
    moved = step_difference(plus, minus, 0.2)
    assert moved["h_prev"] == 0.1
    assert moved["mean"] == pytest.approx(30.0 * (0.2**2 - 0.1**2), rel=1e-9)
    assert moved["ci_low"] <= moved["mean"] <= moved["ci_high"]
    assert step_difference(plus, minus, 0.05) is None
    noisy = {h: synthetic(slope=2.0, noise=0.05, h=h, seed=7) for h in (0.1, 0.2)}
    moved = step_difference({h: v[0] for h, v in noisy.items()}, {h: v[1] for h, v in noisy.items()}, 0.2)
    assert moved["ci_low"] < 0.0 < moved["ci_high"]        # no curvature: the change is noise about 0


def test_the_step_choice_checks_every_smaller_step_not_only_the_noisiest():
    """A bias that shows against the next smaller step but hides in the smallest step's noise stops the scan:
    D(0.2) - D(0.1) is many paired SE while D(0.2) - D(0.05) is within 2 SE of the noisier D(0.05)."""
    rng = np.random.default_rng(3)
    k = 256
    base = rng.normal(3.0, 0.5, k)
    plus, minus = {}, {}
    for h, noise in ((0.05, 0.2), (0.1, 0.002), (0.2, 0.002)):
        bias = 0.02 if h == 0.2 else 0.0        # in J, so 0.1 in D at h = 0.2
        plus[h] = base + h + bias + rng.normal(0, noise, k)
        minus[h] = base - h - bias + rng.normal(0, noise, k)
    d = {h: (plus[h] - minus[h]) / (2 * h) for h in plus}
    against_smallest = d[0.2] - d[0.05]
    assert abs(against_smallest.mean()) < 2 * against_smallest.std(ddof=1) / math.sqrt(k)   # hidden there
    assert choose_step(plus, minus) == 0.1
