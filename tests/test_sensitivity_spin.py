"""Derivatives with spin (issue 22, item 1): d J / d k_t and d J / d mu_w (the walls' friction) by reverse mode
against central differences of the same simulation, at a step h and at h / 2 (a stick-slip switch inside h
would show as a disagreement between the two).  N = 20, R = 5, 2 time units, float64 (conftest).

Measured (this file's setting): dJ/dk_t = 7.9037e-6, central differences agree to < 1e-6 relative from
h = 1 down to h = 0.01; dJ/dmu_w = -0.44473, central differences agree to 1e-7 at h <= 1e-5 but give -0.55 at
h = 1e-3 and -0.37 at 1e-2 (a wall contact switching between slip and stick inside h), so mu_w is checked at
h = 1e-5 and 5e-6.
"""

from __future__ import annotations

import jax.numpy as jnp
import pytest
from cli_helpers import invoke

from sphere_md.params import Params
from sphere_md.sensitivity import ensemble_states, objective_replicas, sensitivity

N, RADIUS = 20, 5.0
RUN = dict(steps=2000, dt=1e-3, record_every=100, average_from=1.0)
PARAMS = Params(radius=RADIUS, spin=True, k_t=1000.0, wall_friction=0.3)
STEPS_H = {"k_t": 1.0, "wall_friction": 1e-5}


@pytest.fixture(scope="module")
def spin_gradient():
    states = ensemble_states(PARAMS, N, 1, seed=0, dtype=jnp.float64)
    return states, sensitivity(PARAMS, states, ("k_t", "wall_friction"), mode="reverse", **RUN)


def _central(states, name, h):
    value = float(getattr(PARAMS, name))
    up, status_up = objective_replicas(PARAMS.replace(**{name: value + h}), states, **RUN)
    down, status_down = objective_replicas(PARAMS.replace(**{name: value - h}), states, **RUN)
    assert status_up == status_down == "complete"
    return float((up[0] - down[0]) / (2 * h))


@pytest.mark.parametrize("name", ["k_t", "wall_friction"])
def test_reverse_mode_matches_central_differences_at_h_and_h_over_2(spin_gradient, name):
    states, result = spin_gradient
    assert result.status == "complete" and result.options["pairs"] == "neighbor"
    gradient = result.gradient[name]
    assert gradient != 0.0
    h = STEPS_H[name]
    at_h, at_half = _central(states, name, h), _central(states, name, h / 2)
    assert at_h == pytest.approx(at_half, rel=1e-4)      # no switch inside h
    assert gradient == pytest.approx(at_h, rel=1e-4)
    assert gradient == pytest.approx(at_half, rel=1e-4)


def test_cli_sensitivity_takes_spin_and_bidisperse(tmp_path):
    out = tmp_path / "sens.nc"
    code, err = invoke(["sensitivity", "--x64", "--radius", "4", "--n", "8", "--steps", "120", "--record-every", "40",
                        "--spin", "--k-t", "800", "--bidisperse", "1:1.3:0.5", "--wrt", "k_t,gamma_n",
                        "--mode", "forward", "--out", str(out)])
    assert code == 0, err
    import xarray as xr

    with xr.open_dataset(out) as ds:
        assert ds.attrs["bidisperse"] == "1:1.3:0.5" and int(ds.attrs["spin"]) == 1
        assert "k_t" in str(ds.attrs.get("wrt", "")) or any("k_t" in name for name in ds.variables)
