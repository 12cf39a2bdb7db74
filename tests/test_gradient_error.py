"""sphere_md.gradient_error on synthetic data: an estimator's bias, variance, MSE and replicas needed against a
reference, and the window of least MSE (experiments/window_bias_variance.py's statistics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sphere_md.gradient_error import agreement, best_window, estimator_error


def test_bias_variance_and_mse_are_those_of_the_samples():
    rng = np.random.default_rng(0)
    g = rng.normal(1.2, 0.5, 400)
    err = estimator_error(g, reference=1.0, reference_stderr=0.01)
    assert err["bias"] == pytest.approx(g.mean() - 1.0, rel=1e-13)
    assert err["variance"] == pytest.approx(g.var(ddof=1), rel=1e-13)
    assert err["mse"] == pytest.approx(err["bias"] ** 2 + g.var(ddof=1) / 400, rel=1e-13)
    assert err["bias_stderr"] == pytest.approx(math.sqrt(g.var(ddof=1) / 400 + 0.01**2), rel=1e-13)
    assert err["bias_ci_low"] > 0.1                      # a bias of 0.2 with SE ~0.027: clearly seen
    assert err["replicas_needed"] is None                # the bias alone (20 %) is above 10 %


def test_an_unbiased_noisy_estimator_needs_replicas_in_proportion_to_its_variance():
    rng = np.random.default_rng(1)
    g = rng.normal(1.0, 1.0, 4000)
    err = estimator_error(g, reference=1.0, reference_stderr=0.0)
    assert err["bias_ci_low"] < 0 < err["bias_ci_high"]
    # K_10% = var / ((0.1 G)^2 - b^2) ~ 1 / 0.01 = 100 (the sample bias, ~0.016, barely moves it)
    assert err["replicas_needed"] == math.ceil(err["variance"] / (0.01 - err["bias"] ** 2))
    assert 90 < err["replicas_needed"] < 130
    with pytest.raises(ValueError, match="at least 2"):
        estimator_error(g[:1], 1.0, 0.0)


def test_coverage_of_the_bias_interval_with_a_noisy_reference():
    rng = np.random.default_rng(2)
    hits = 0
    for _ in range(300):
        g = rng.normal(1.0, 0.3, 20)
        reference = 1.0 + rng.normal(0, 0.05)                # the reference's own error, SE 0.05
        err = estimator_error(g, reference, 0.05)
        hits += err["bias_ci_low"] <= 0.0 <= err["bias_ci_high"]
    assert 0.91 <= hits / 300 <= 0.99


def test_the_best_window_trades_bias_against_variance():
    # short windows: small variance, large bias; long: no bias, exploding variance (the chaos horizon)
    rng = np.random.default_rng(3)
    errors = {}
    for tau, bias, sd in ((0.5, 0.5, 0.1), (2.0, 0.05, 0.5), (10.0, 0.0, 20.0)):
        errors[tau] = estimator_error(rng.normal(1.0 + bias, sd, 200), 1.0, 0.0)
    assert best_window(errors) == 2.0


def test_the_verdict_against_a_reference_has_three_values():
    rng = np.random.default_rng(3)
    noise = rng.standard_normal(64)
    noise = (noise - noise.mean()) / noise.std(ddof=1)          # mean 0, sample SD 1 exactly
    close = estimator_error(1.02 + 0.05 * noise, reference=1.0, reference_stderr=0.01)
    assert agreement(close, 1.0) == "agrees"                   # bias 0.02 inside its interval and under 10 %
    biased = estimator_error(1.5 + 0.05 * noise, reference=1.0, reference_stderr=0.01)
    assert agreement(biased, 1.0) == "disagrees"               # a bias of 0.5 with SE ~0.014
    wide = estimator_error(1.3 + 2.0 * noise, reference=1.0, reference_stderr=0.01)
    assert agreement(wide, 1.0) == "inconclusive"              # bias 0.3 with SE 0.25: not seen, not small
    assert agreement(close, 1.0, fraction=0.01) == "inconclusive"
