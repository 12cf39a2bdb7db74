"""``steps`` any non-negative integer (issue 22, item 2): records every ``record_every`` steps and always at the
last step, with the same compiled program; ``steps = 0`` writes the initial state; time averages weight each
record by the interval it closes.  Float64 (conftest)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr
from cli_helpers import invoke

import sphere_md as sm
from sphere_md import records
from sphere_md.cli import main
from sphere_md.params import Params
from sphere_md.sensitivity import ensemble_states, sensitivity
from sphere_md.simulation import _advance_for, simulate

N, RADIUS, DT = 14, 5.0, 1e-3


def test_record_steps_and_weights():
    assert records.n_records(250, 100) == 3 and records.n_records(0, 100) == 0 and records.n_records(300, 100) == 3
    np.testing.assert_array_equal(records.record_steps(250, 100), [100, 200, 250])
    np.testing.assert_array_equal(records.record_steps(300, 100), [100, 200, 300])
    assert records.record_steps(0, 100).size == 0
    assert [records.records_done(s, 100) for s in (0, 100, 200, 250)] == [0, 1, 2, 3]
    np.testing.assert_allclose(records.record_weights([0.0, 0.1, 0.2, 0.25]), [0.1, 0.1, 0.1, 0.05])
    values = np.array([1.0, 2.0, 3.0, 7.0])
    # equal intervals: the plain mean; a short last interval weighs its share of the time
    assert records.time_average(values, [0.0, 1.0, 2.0, 3.0]) == pytest.approx(values.mean(), rel=1e-15)
    assert records.time_average(values, [0.0, 1.0, 2.0, 2.5]) == pytest.approx((1 + 2 + 3 + 0.5 * 7) / 3.5)
    # a NaN outside the window stays out of the average
    assert records.time_average([np.nan, 2.0, 3.0], [0.0, 1.0, 2.0], select=[False, True, True]) == 2.5


@pytest.fixture(scope="module")
def start():
    params = Params(radius=RADIUS).astype(jnp.float64)
    return params, sm.random_state(params, N, seed=2, dtype=jnp.float64)


@pytest.mark.parametrize("pairs", ["all", "neighbor"])
def test_a_short_last_interval_records_the_last_step_exactly(start, pairs):
    params, state = start
    short = simulate(params, state, steps=250, dt=DT, record_every=100, pairs=pairs)
    fine = simulate(params, state, steps=250, dt=DT, record_every=50, pairs=pairs)
    assert short.status == "complete"
    np.testing.assert_allclose(short.series["time"], [0.0, 0.1, 0.2, 0.25], rtol=0, atol=1e-15)
    for name in ("kinetic_energy", "potential_energy", "dissipated_energy", "angular_momentum_z"):
        # the records at steps 0, 100, 200, 250 are those of the finer run at the same steps, bit for bit
        np.testing.assert_array_equal(short.series[name], fine.series[name][[0, 2, 4, 5]], err_msg=name)
    assert int(short.carry.step) == 250
    np.testing.assert_array_equal(short.final_state.theta, fine.final_state.theta)
    np.testing.assert_array_equal(short.final_state.v_phi, fine.final_state.v_phi)


def test_the_last_partial_interval_adds_no_program(start):
    params, state = start
    compiled = _advance_for(jax.default_backend())
    simulate(params, state, steps=300, dt=DT, record_every=100, pairs="all")
    before = compiled._cache_size()
    simulate(params, state, steps=250, dt=DT, record_every=100, pairs="all")   # same chunk shape, traced end
    assert compiled._cache_size() == before


def test_zero_steps_records_the_initial_state_alone(start):
    params, state = start
    result = simulate(params, state, steps=0, dt=DT, record_every=100)
    assert result.status == "complete"
    np.testing.assert_array_equal(result.series["time"], [0.0])
    assert result.series["kinetic_energy"][0] == pytest.approx(float(sm.kinetic_energy(state)), rel=1e-14)
    np.testing.assert_array_equal(result.final_state.theta, state.theta)


def test_a_sweep_with_a_short_last_interval_equals_its_single_runs(start):
    params, state = start
    ds = sm.sweep(params, [RADIUS], [N], 2, seed=2, steps=250, dt=DT, record_every=100, pairs="all")
    np.testing.assert_allclose(ds.time.values, [0.0, 0.1, 0.2, 0.25], rtol=0, atol=1e-15)
    single = simulate(params, state, steps=250, dt=DT, record_every=100, pairs="all")
    np.testing.assert_allclose(ds.kinetic_energy.values[0, 0, 0], single.series["kinetic_energy"], rtol=1e-12)


def test_sensitivity_objective_weights_the_short_last_record(start):
    params, _ = start
    states = ensemble_states(params, N, 1, seed=2, dtype=jnp.float64)
    result = sensitivity(params, states, ("gamma_n",), steps=250, dt=DT, record_every=100, average_from=0.0)
    series = simulate(params, jax.tree_util.tree_map(lambda x: x[0], states), steps=250, dt=DT,
                      record_every=100).series
    expected = records.time_average(series["kinetic_energy"], series["time"])
    assert result.objective == pytest.approx(expected, rel=1e-12)
    assert result.objective != pytest.approx(series["kinetic_energy"].mean(), rel=1e-9)
    np.testing.assert_allclose(result.time, series["time"], rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="steps"):
        sensitivity(params, states, ("gamma_n",), steps=0, dt=DT, record_every=100)


def test_cli_steps_zero_and_a_short_last_interval(tmp_path):
    zero = tmp_path / "zero.nc"
    assert main(["run", "--x64", "--n", str(N), "--radius", "5", "--steps", "0", "--out", str(zero),
                 "--no-progress"]) == 0
    with xr.open_dataset(zero) as ds:
        assert ds.sizes["time"] == 1 and float(ds.time[0]) == 0.0
        assert np.isfinite(ds.kinetic_energy.values).all() and "theta" in ds
    out = tmp_path / "short.nc"
    assert main(["run", "--x64", "--n", str(N), "--radius", "5", "--steps", "250", "--record-every", "100",
                 "--dt", "1e-3", "--out", str(out), "--no-progress"]) == 0
    with xr.open_dataset(out) as ds:
        np.testing.assert_allclose(ds.time.values, [0.0, 0.1, 0.2, 0.25], rtol=0, atol=1e-12)
        assert ds.attrs["status"] == "complete" and int(ds.attrs["steps"]) == 250
    code, err = invoke(["sensitivity", "--steps", "0", "--out", str(tmp_path / "s.nc")])
    assert code == 2 and "--steps 0" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "s.nc").exists()


def test_the_report_windows_weight_a_short_last_record():
    from sphere_md.studies import plan
    from sphere_md.studies.judge import member_metrics

    t = np.append(np.arange(0.0, 100.0, 1.0), 99.25)   # records 1 apart, then a last interval of 0.25
    ke = np.where(t < 99.1, 2.0, 10.0)
    zeros = np.zeros(t.size)
    metrics = member_metrics(t, dict(kinetic_energy=ke, potential_energy=zeros, dissipated_energy=zeros,
                                     injected_energy=zeros))
    late = t >= t[-1] - plan.LATE_FRACTION * (t[-1] - t[0])
    assert metrics["ke_late"] == pytest.approx(records.time_average(ke, t, late), rel=1e-15)
    assert metrics["ke_late"] < ke[late].mean()     # the short last interval weighs a quarter of the others
