"""Calibration of gamma_n to a target two-disk restitution with optax (issue 6, item 2), float64.

References that can fail: the restitution re-measured through the public ``simulate`` (not the calibration's
own function), the analytic inversion of e = exp(-beta t_c) (physics.md sections 2 and 4), and central
differences of the derivative the optimiser follows.
"""

from __future__ import annotations

import jax.numpy as jnp
import pytest

from sphere_md.calibration import (
    _restitution_value_and_grad,
    analytic_gamma_n,
    calibrate_restitution,
    collision_params,
    collision_steps,
    head_on_state,
)
from sphere_md.params import pair_restitution
from sphere_md.simulation import simulate

TARGET, DT = 0.5, 1e-4


@pytest.fixture(scope="module")
def calibrated():
    return calibrate_restitution(TARGET, dt=DT, gamma_n0=25.0)


def test_analytic_inversion_is_the_inverse_of_the_restitution_law():
    for e in (0.26, 0.5, 0.9):
        gamma = analytic_gamma_n(e, 2000.0)
        assert float(pair_restitution(collision_params(gamma_n=gamma))) == pytest.approx(e, rel=1e-12)


def test_calibration_converges_to_the_target_restitution(calibrated):
    result = calibrated
    assert result.converged, result.summary()
    assert result.iterations < 50
    assert abs(result.achieved - TARGET) <= 1e-4
    # It moved: the start (the paper's gamma_n = 25) has e = 0.26, far from the target.
    assert abs(result.history[0]["restitution"] - TARGET) > 0.2


def test_calibrated_gamma_n_resimulated_through_simulate(calibrated):
    gamma = calibrated.values["gamma_n"]
    params = collision_params(gamma_n=gamma)
    state = head_on_state(params, dtype=jnp.float64)
    steps = collision_steps(collision_params(gamma_n=max(25.0, analytic_gamma_n(TARGET))), DT)
    final = simulate(params.astype(jnp.float64), state, steps=steps, dt=DT, record_every=steps).final_state
    e = float((final.v_phi[1] - final.v_phi[0]) / (state.v_phi[0] - state.v_phi[1]))
    assert e == pytest.approx(TARGET, abs=1e-4)
    # Within 1 % of the analytic gamma_n for the same e (finite dt and the force jump at contact differ a little).
    assert gamma == pytest.approx(analytic_gamma_n(TARGET), rel=1e-2)


def test_the_optimisers_derivative_matches_central_differences(calibrated):
    import math

    gamma = calibrated.values["gamma_n"]
    params = collision_params(gamma_n=max(25.0, analytic_gamma_n(TARGET)))
    state = head_on_state(params, dtype=jnp.float64)
    steps = collision_steps(params, DT)
    u = math.log(gamma)
    def e_and_slope(v):
        return _restitution_value_and_grad(jnp.asarray(v, jnp.float64), params, state, DT, steps=steps,
                                           integrator="verlet")

    _, de_du = e_and_slope(u)
    h = 1e-6
    plus, minus = e_and_slope(u + h)[0], e_and_slope(u - h)[0]
    fd = float(plus - minus) / (2 * h)
    assert fd < 0  # more damping, less rebound
    assert float(de_du) == pytest.approx(fd, rel=1e-5)
