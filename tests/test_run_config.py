"""RunConfig (issue 20, item 4): the run options as one frozen object, validated once, shared by simulate, sweep
and sensitivity, and the one chunked driver (sphere_md.driver) behind simulate and the sweeps."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import sphere_md as sm
from sphere_md.driver import run_chunks
from sphere_md.run_config import RUN_OPTIONS, run_config_of

SMALL = dict(steps=120, dt=1e-3, record_every=20, chunk_steps=40)


@pytest.mark.parametrize("bad,word", [(dict(steps=-1), "steps"), (dict(steps=1.5), "steps"),
                                      (dict(dt=0.0), "dt"), (dict(dt=float("inf")), "dt"),
                                      (dict(record_every=0), "record_every"), (dict(chunk_steps=0), "chunk_steps"),
                                      (dict(skin=-0.1), "skin"), (dict(t0=float("nan")), "t0"),
                                      (dict(integrator="leapfrog"), "integrator"), (dict(pairs="some"), "pairs")])
def test_every_bad_option_is_refused_once_with_its_name(bad, word):
    with pytest.raises(sm.InputError, match=word) as info:
        sm.RunConfig(**bad)
    assert len(str(info.value).splitlines()) == 1


def test_the_config_is_frozen_hashable_and_derives_the_record_and_chunk_counts():
    config = sm.RunConfig(steps=np.int64(130), dt=np.float32(0.5), record_every=20, chunk_steps=45)
    assert type(config.steps) is int and type(config.dt) is float      # plain values: files and static arguments
    assert hash(config) == hash(dataclasses.replace(config))
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.steps = 10
    assert config.n_records == 7                                        # 6 full intervals and the short last one
    assert config.n_records % config.chunk_records == 0 and config.chunk_records * 20 <= 45
    np.testing.assert_array_equal(config.record_steps, [20, 40, 60, 80, 100, 120, 130])


def test_keywords_and_config_do_not_mix():
    config = sm.RunConfig(**SMALL)
    assert run_config_of(config) is config and run_config_of(config, steps=10000) is config   # defaults: no conflict
    with pytest.raises(TypeError, match="not both"):
        run_config_of(config, steps=50)
    with pytest.raises(TypeError, match="unknown options step; RunConfig has"):
        run_config_of(None, step=50)
    assert set(RUN_OPTIONS) == {f.name for f in dataclasses.fields(sm.RunConfig)}


def test_simulate_and_sweep_take_the_config_and_give_the_keyword_runs_bit_for_bit():
    params = sm.Params(radius=4.0)
    state = sm.random_state(params, 8, seed=1, dtype=np.float64)
    config = sm.RunConfig(**SMALL)
    by_keywords, by_config = (sm.simulate(params, state, **SMALL), sm.simulate(params, state, config=config))
    for name, values in by_keywords.series.items():
        np.testing.assert_array_equal(values, by_config.series[name], err_msg=name)
    assert by_config.options == by_keywords.options
    with pytest.raises(TypeError, match="not both"):
        sm.simulate(params, state, config=config, dt=2e-3)
    grid = dict(radii=[4.0], ns=[8], replicas=1, seed=1, dtype=np.float64)
    a = sm.sweep(params, **grid, **SMALL)
    b = sm.sweep(params, **grid, config=config)
    np.testing.assert_array_equal(a.kinetic_energy.values, b.kinetic_energy.values)
    assert {k: v for k, v in a.attrs.items() if k != "wall_time_s"} == {k: v for k, v in b.attrs.items()
                                                                        if k != "wall_time_s"}
    # the sweep's member is the single run (same driver, same chunks)
    np.testing.assert_allclose(b.kinetic_energy.values[0, 0, 0], by_config.series["kinetic_energy"], rtol=1e-12)


def test_the_driver_redoes_an_overflowed_chunk_keeps_every_chunk_and_stops_on_request():
    """run_chunks with stand-in chunks: chunk 2 overflows once (redone from its start with the regrown start), the
    caller is handed every chunk's first record index, checkpoints come after every chunk but the last, and a
    chunk the caller refuses ends the run there."""

    @dataclasses.dataclass
    class Carry:
        done: int
        neighbors: object = None

    @dataclasses.dataclass
    class List:
        overflow: bool

    config = sm.RunConfig(steps=100, record_every=10, chunk_steps=20)      # 10 records in chunks of 2
    overflow_once = {4}
    calls, kept, checkpoints = [], [], []

    def advance_chunk(start):
        calls.append(start.done)
        overflow = start.done in overflow_once and start.neighbors is None
        return Carry(start.done + 2, List(overflow) if overflow else None), start.done

    def regrow(start, _):
        overflow_once.discard(start.done)
        return Carry(start.done, "regrown")

    def keep(before, carry, recorded, first):
        kept.append((first, recorded))
        return first < 6

    final, redone = run_chunks(config, Carry(0), 0, advance_chunk, regrow, keep,
                               lambda carry, done: checkpoints.append(done))
    assert redone == 1 and calls == [0, 2, 4, 4, 6]
    assert kept == [(0, 0), (2, 2), (4, 4), (6, 6)] and checkpoints == [2, 4, 6] and final.done == 8


@pytest.mark.parametrize("params", [sm.Params(radius=7.0, latitude=0.3, k_n=1500.0, ablation="coordinate-normal"),
                                    sm.Params(radius=4.0, flat=True, gamma_s=3.0, spin=True, k_t=200.0),
                                    sm.Params(radius=6.0, surface_name="sphere-full", gravity=0.0)])
def test_params_from_attrs_inverts_params_attrs(params):
    """io.params_from_attrs, the one reading of a file's model, gives back the Params params_attrs wrote (the
    latitude through degrees, to round-off; "none" on the whole sphere keeps the default)."""
    from sphere_md.io import params_attrs, params_from_attrs

    back = params_from_attrs(params_attrs(params))
    assert back.surface_name == params.surface_name and back.ablation == params.ablation
    assert back.spin == params.spin and back.contact_law == params.contact_law
    for name in sm.params.LEAF_NAMES:
        if name == "latitude" and not params.surface.walls:
            assert back.latitude == sm.Params().latitude
            continue
        assert float(getattr(back, name)) == pytest.approx(float(getattr(params, name)), rel=1e-12), name


def test_an_integrator_object_of_ones_own_runs_through_simulate_and_sweep():
    """The drivers take an Integrator object as well as a name (resolved once, at RunConfig; the compiled code gets
    the object): Verlet's own functions under another name give Verlet's numbers, and the files name it."""
    from sphere_md.integrators import Integrator, get_integrator

    verlet = get_integrator("verlet")
    mine = Integrator("my-verlet", verlet.init, verlet.step, verlet.to_state, verlet.positions)
    assert sm.RunConfig(integrator=mine).integrator_name == "my-verlet"
    assert sm.RunConfig().stepper == verlet
    params = sm.Params(radius=4.0)
    state = sm.random_state(params, 8, seed=1, dtype=np.float64)
    reference = sm.simulate(params, state, **SMALL)
    ours = sm.simulate(params, state, integrator=mine, **SMALL)
    np.testing.assert_array_equal(ours.series["kinetic_energy"], reference.series["kinetic_energy"])
    assert sm.to_xarray(ours).attrs["integrator"] == "my-verlet"
    ds = sm.sweep(params, [4.0], [8], 1, seed=1, dtype=np.float64, integrator=mine, **SMALL)
    assert ds.attrs["integrator"] == "my-verlet"
    np.testing.assert_allclose(ds.kinetic_energy.values[0, 0, 0], reference.series["kinetic_energy"], rtol=1e-12)


def test_capacities_round_trip_and_fix_or_bound_an_allocation():
    """neighbors.Capacities (issue 20 item 3): the checkpoint's array form round-trips, an ensemble's rows give their
    largest, ``capacities=`` fixes an allocation's slots exactly and ``minimum=`` bounds them from below."""
    from sphere_md import neighbors as nl
    from sphere_md.simulation import _embedded

    caps = nl.Capacities(cell=7, row=30, pairs=640, contacts=128, walls=64)
    assert nl.Capacities.from_array(caps.as_array()) == caps
    assert nl.Capacities.from_array(np.stack([caps.as_array(), 2 * caps.as_array()])) == nl.Capacities(
        14, 60, 1280, 256, 128)
    params = sm.Params(radius=6.0)
    state = sm.random_state(params, 80, seed=2, dtype=np.float64)
    pos, _ = _embedded(state, params)
    fixed = nl.allocate(pos, state.active, state.diameter, params, capacities=caps)
    assert fixed.capacities == caps and not bool(fixed.overflow)
    measured = nl.allocate(pos, state.active, state.diameter, params)
    bounded = nl.allocate(pos, state.active, state.diameter, params, minimum=measured.capacities.at_least(caps))
    assert bounded.capacities == measured.capacities.at_least(caps)


def test_the_adjoint_is_one_validated_object_and_gives_the_keywords_result():
    """sm.Adjoint (mode, remat, window, pair_backward): bad values refused with their names; sensitivity with it
    equals sensitivity with the same keywords; the two forms do not mix."""
    for bad, word in ((dict(mode="sideways"), "mode"), (dict(window=-1.0), "window"),
                      (dict(pair_backward="fast"), "pair_backward")):
        with pytest.raises(sm.InputError, match=word):
            sm.Adjoint(**bad)
    params = sm.Params(radius=4.0)
    state = sm.random_state(params, 8, seed=1, dtype=np.float64)
    run = dict(steps=100, dt=1e-3, record_every=20)
    by_keywords = sm.sensitivity(params, state, ("gamma_n",), mode="forward", window=0.04, **run)
    by_object = sm.sensitivity(params, state, ("gamma_n",), adjoint=sm.Adjoint(mode="forward", window=0.04),
                               config=sm.RunConfig(**run))
    assert by_object.gradient == by_keywords.gradient and by_object.options == by_keywords.options
    with pytest.raises(TypeError, match="not both"):
        sm.sensitivity(params, state, ("gamma_n",), mode="forward", adjoint=sm.Adjoint(), **run)
