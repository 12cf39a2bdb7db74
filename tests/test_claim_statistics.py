"""sphere_md.studies.statistics: the verdicts of the claims report (CIs from scipy.stats, three words)."""

import json
import math

import numpy as np
import pytest

from sphere_md.studies import statistics as st


def _json(d):
    return json.loads(json.dumps(d, allow_nan=False))


def _power_law(seed=0, sigma=0.1, replicas=6):
    rng = np.random.default_rng(seed)
    x = np.repeat([1.0, 2.0, 4.0, 8.0, 16.0], replicas)
    return x, 5.0 / x * rng.lognormal(0.0, sigma, x.size)


def test_verdict_from_interval():
    assert st.verdict_from_interval(0.1, 0.2, +1) == "supported"
    assert st.verdict_from_interval(0.1, 0.2, -1) == "contradicted"
    assert st.verdict_from_interval(-0.2, -0.1, -1) == "supported"
    assert st.verdict_from_interval(-0.2, -0.1, +1) == "contradicted"
    assert st.verdict_from_interval(-0.1, 0.2, +1) == "inconclusive"
    assert st.verdict_from_interval(0.0, 0.2, +1) == "inconclusive"  # strictly
    assert st.verdict_from_interval(float("nan"), 0.2, +1) == "inconclusive"
    assert st.verdict_from_interval(0.1, math.inf, +1) == "inconclusive"
    assert st.verdict_from_interval(None, 0.2, +1) == "inconclusive"
    with pytest.raises(ValueError):
        st.verdict_from_interval(0.1, 0.2, 0)


def test_trend_supported_and_contradicted():
    x, y = _power_law()
    sup = _json(st.trend_test(x, y, -1))
    assert sup["verdict"] == "supported" and sup["reason"] == ""
    assert sup["ci_low"] < -1.0 < sup["ci_high"] < 0.0
    assert sup["n"] == 30 and sup["df"] == 28 and sup["n_censored"] == 0
    assert sup["p_value"] < 1e-10
    assert 0.0 < sup["detectable_slope"] < 0.2
    assert sup["bootstrap_verdict"] == "supported" and sup["bootstrap_agrees"] is True
    assert sup["bootstrap_low"] < sup["slope"] < sup["bootstrap_high"] < 0.0
    assert sup["monotonic"] is True
    con = _json(st.trend_test(x, y, +1))
    assert con["verdict"] == "contradicted" and con["bootstrap_verdict"] == "contradicted"
    assert con["monotonic"] is False
    assert con["slope"] == sup["slope"] and con["expected_sign"] == 1


def test_trend_interval_matches_t_formula():
    from scipy import stats

    x, y = _power_law(seed=3)
    r = st.trend_test(x, y, -1, confidence=0.9)
    fit = stats.linregress(np.log(x), np.log(y))
    half = stats.t.ppf(0.95, x.size - 2) * fit.stderr
    assert r["ci_low"] == pytest.approx(fit.slope - half, rel=1e-12)
    assert r["ci_high"] == pytest.approx(fit.slope + half, rel=1e-12)
    assert r["p_value"] == pytest.approx(fit.pvalue, rel=1e-8)
    assert r["detectable_slope"] == pytest.approx((stats.t.ppf(0.95, 28) + stats.t.ppf(0.8, 28)) * fit.stderr)


def test_trend_inconclusive_without_trend():
    rng = np.random.default_rng(1)
    x = np.repeat([1.0, 2.0, 4.0], 4)
    y = rng.lognormal(0.0, 1.5, x.size)
    r = _json(st.trend_test(x, y, -1))
    assert r["verdict"] == "inconclusive" and r["reason"] == ""
    assert r["ci_low"] < 0.0 < r["ci_high"]
    assert r["detectable_slope"] > abs(r["slope"])


def test_trend_per_value_and_monotonic():
    x, y = _power_law(seed=2, sigma=0.3, replicas=3)
    r = _json(st.trend_test(x, y, -1))
    assert [p["value"] for p in r["per_value"]] == [1.0, 2.0, 4.0, 8.0, 16.0]
    for p in r["per_value"]:
        sel = y[x == p["value"]]
        assert p["n"] == 3 and p["n_censored"] == 0
        assert p["mean"] == pytest.approx(np.mean(sel), rel=1e-12)
        assert p["ci_low"] < p["mean"] < p["ci_high"]
    # a non-monotone series: the middle value's mean jumps up
    y2 = np.where(x == 4.0, y * 10.0, y)
    assert st.trend_test(x, y2, -1)["monotonic"] is False
    # strictly: two values with the same mean are not monotone
    y3 = y.copy()
    y3[x == 2.0] = y[x == 1.0]
    assert st.trend_test(x, y3, -1)["monotonic"] is False


def test_trend_censoring():
    x, y = _power_law()
    y = y.copy()
    y[[0, 7]] = np.nan
    floor = 0.5
    below = y <= floor
    r = _json(st.trend_test(x, y, -1, floor=floor))
    assert r["n_censored"] == 2 + int(np.sum(below))
    assert r["n"] == 30 - r["n_censored"]
    assert r["per_value"][-1]["n_censored"] == int(np.sum(below & (x == 16.0)))
    ok = np.isfinite(y) & ~below
    from scipy import stats
    assert r["slope"] == pytest.approx(stats.linregress(np.log(x[ok]), np.log(y[ok])).slope, rel=1e-12)
    # an array floor like y
    floors = np.where(x == 16.0, 1e9, 0.0)
    ra = st.trend_test(x, y, -1, floor=floors)
    assert ra["n_censored"] == 2 + 6 and ra["per_value"][-1]["n"] == 0 and ra["per_value"][-1]["mean"] is None
    _json(ra)


def test_trend_all_censored_and_one_value_left():
    x, y = _power_law()
    r = _json(st.trend_test(x, y, -1, floor=1e9))
    assert r["verdict"] == "inconclusive" and r["slope"] is None and r["n_censored"] == 30
    assert "fewer than 3" in r["reason"]
    r2 = _json(st.trend_test(x, y, -1, floor=np.where(x == 1.0, 0.0, 1e9)))
    assert r2["verdict"] == "inconclusive" and r2["slope"] is None and "distinct x" in r2["reason"]


def test_trend_perfect_fit_decides_and_bootstrap_needs_replicas():
    x = np.array([1.0, 2.0, 4.0, 8.0])
    r = _json(st.trend_test(x, 3.0 / x**2, -1))  # one replica per x: no resampling variance
    assert r["stderr"] == pytest.approx(0.0, abs=1e-12) and r["slope"] == pytest.approx(-2.0)
    assert r["verdict"] == "supported"
    assert r["bootstrap_low"] is None and r["bootstrap_verdict"] == "inconclusive"
    assert r["bootstrap_agrees"] is False


def test_mean_test():
    rng = np.random.default_rng(0)
    v = rng.normal(2.0, 0.5, 20)
    assert _json(st.mean_test(v, threshold=1.0))["verdict"] == "supported"
    assert _json(st.mean_test(v, threshold=3.0))["verdict"] == "contradicted"
    assert _json(st.mean_test(v, threshold=3.0, expected="below"))["verdict"] == "supported"
    assert _json(st.mean_test(v, threshold=1.0, expected="below"))["verdict"] == "contradicted"
    r = _json(st.mean_test(v, threshold=float(np.mean(v)) + 0.01))
    assert r["verdict"] == "inconclusive" and r["reason"] == "" and r["p_value"] > 0.5
    assert r["n"] == 20 and r["df"] == 19
    d = _json(st.mean_test(np.append(v, [np.nan, np.inf]), threshold=1.0))
    assert d["n_dropped"] == 2 and d["n"] == 20
    one = _json(st.mean_test([2.0], threshold=1.0))
    assert one["verdict"] == "inconclusive" and one["reason"] == "one observation: no confidence interval"
    assert one["ci_low"] is None and one["mean"] == 2.0


def test_mean_test_log_scale():
    rng = np.random.default_rng(4)
    v = rng.lognormal(math.log(10.0), 0.2, 12)
    r = _json(st.mean_test(v, threshold=5.0, log=True))
    lv = np.log(v)
    assert r["verdict"] == "supported" and r["threshold"] == 5.0
    assert r["mean"] == pytest.approx(math.exp(lv.mean()))
    assert r["ci_low"] == pytest.approx(math.exp(r["log_ci_low"])) and r["ci_low"] < r["mean"] < r["ci_high"]
    assert st.mean_test(v, threshold=20.0, log=True)["verdict"] == "contradicted"
    assert st.mean_test(np.append(v, [-1.0, 0.0]), threshold=5.0, log=True)["n_dropped"] == 2


def test_ratio_test():
    rng = np.random.default_rng(5)
    a = rng.lognormal(math.log(2.0), 0.1, 10)
    b = rng.lognormal(0.0, 0.3, 8)
    r = _json(st.ratio_test(a, b, expected_sign=+1))
    assert r["verdict"] == "supported" and 1.5 < r["ratio_low"] < r["ratio"] < r["ratio_high"]
    assert r["ratio"] == pytest.approx(math.exp(np.log(a).mean() - np.log(b).mean()))
    assert _json(st.ratio_test(a, b, expected_sign=-1))["verdict"] == "contradicted"
    c = rng.lognormal(0.0, 0.5, 5)
    d = rng.lognormal(0.0, 0.5, 5)
    ri = _json(st.ratio_test(c, d, expected_sign=+1))
    assert ri["verdict"] == "inconclusive" and ri["ci_low"] < 0.0 < ri["ci_high"]
    rc = _json(st.ratio_test(np.append(a, [0.0, np.nan]), b, expected_sign=+1))
    assert rc["n_censored_a"] == 2 and rc["n_a"] == 10 and rc["log_diff"] == pytest.approx(r["log_diff"])
    few = _json(st.ratio_test([1.0], b, expected_sign=+1))
    assert few["verdict"] == "inconclusive" and few["reason"] and few["ratio"] is None


def test_plateau_test():
    rng = np.random.default_rng(6)
    c = rng.normal(0.3, 0.02, 8)
    assert _json(st.plateau_test(c, floor=0.01, margin=0.1))["verdict"] == "supported"
    assert _json(st.plateau_test(c, floor=0.01, margin=0.5))["verdict"] == "contradicted"
    r = _json(st.plateau_test(c, floor=0.5, margin=0.1))  # CI above the margin, not above the floor
    assert r["ci_low"] > 0.1 and r["verdict"] == "inconclusive"
    near = _json(st.plateau_test(c, floor=0.0, margin=float(np.mean(c))))
    assert near["verdict"] == "inconclusive"
    one = _json(st.plateau_test([0.3, np.nan], floor=0.0, margin=0.1))
    assert one["verdict"] == "inconclusive" and one["reason"] and one["n_dropped"] == 1


def test_holm():
    adj = st.holm([0.01, 0.04, 0.03])
    assert adj == pytest.approx([0.03, 0.06, 0.06])
    out = st.holm([0.5, None, float("nan"), 0.2])
    assert out[1] is None and out[2] is None and out[0] == pytest.approx(0.5) and out[3] == pytest.approx(0.4)
    assert st.holm([0.9, 0.8]) == pytest.approx([1.0, 1.0])  # capped at 1 (monotone: 1.6 -> 1, max(1, 0.9))
    _json(out)


def test_expected_false_verdicts():
    assert st.expected_false_verdicts(40) == pytest.approx(2.0)
    assert st.expected_false_verdicts(10, confidence=0.9) == pytest.approx(1.0)


@pytest.mark.parametrize("model", ["exponential", "haff"])
@pytest.mark.parametrize("c_true", [0.3, 0.0, -0.05])
def test_tail_fit_recovers_plateau(model, c_true):
    t = np.linspace(2.0, 12.0, 60)
    s = t - t[0]
    decay = np.exp(-s / 1.5) if model == "exponential" else (1.0 + s / 1.5) ** -2
    r = _json(st.tail_fit(t, 4.0 * decay + c_true, model))
    assert r["ok"] is True and r["model"] == model
    if c_true:
        assert r["c"] == pytest.approx(c_true, rel=1e-6)
    else:
        assert abs(r["c"]) < 1e-8
    assert r["amplitude"] == pytest.approx(4.0, rel=1e-5) and r["tau"] == pytest.approx(1.5, rel=1e-5)
    assert r["rms_residual"] < 1e-8


def test_tail_fit_failure_is_reported_not_raised():
    r = _json(st.tail_fit([0.0, 1.0, np.nan, 3.0], [1.0, 0.5, 0.2, 0.1], "exponential"))
    assert r["ok"] is False and r["c"] is None and r["tau"] is None
    assert st.tail_fit([1.0] * 5, [1.0, 0.5, 0.2, 0.1, 0.0], "haff")["ok"] is False  # zero span
    with pytest.raises(ValueError):
        st.tail_fit([0.0, 1.0, 2.0, 3.0], [1.0, 0.5, 0.2, 0.1], "power")
