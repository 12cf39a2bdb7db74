"""Ensembles (issue 4): a sweep is one vmapped program whose members are exactly single runs.

One 3 radii x 3 n x 4 replicas sweep (N padded to 30, 1000 steps) serves most tests: members against
single ``simulate`` runs (unpadded and padded), the trace count, resuming its checkpoint, the sharded
run (two forced CPU devices in a subprocess) and the ``--resume`` bad inputs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import sphere_md as sm
from sphere_md import checkpoint as ckpt
from sphere_md import ensembles, sweeps
from sphere_md.cli import main
from sphere_md.io import FileFormatError, compressed_encoding, open_sphere_md, write_netcdf
from sphere_md.simulation import SERIES

RADII, NS, REPLICAS = (6.0, 8.0, 10.0), (10, 16, 30), 4
STEPS, RECORD, CHUNK, SEED = 1000, 50, 500, 7
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """The 3 x 3 x 4 sweep, its partial (checkpoint) Dataset after the first chunk, and the trace count."""
    partials = []
    before = ensembles.advance_members._cache_size()      # JAX's count of the programs it compiled
    ds = sm.sweep(sm.Params(), RADII, NS, REPLICAS, seed=SEED, steps=STEPS, dt=1e-3, record_every=RECORD,
                  chunk_steps=CHUNK, callback=partials.append)
    traces = ensembles.advance_members._cache_size() - before
    folder = tmp_path_factory.mktemp("sweep")
    partial_path = str(folder / "partial.nc")
    write_netcdf(partials[0], partial_path, encoding=compressed_encoding(partials[0]))
    complete_path = str(folder / "complete.nc")
    write_netcdf(ds, complete_path, encoding=compressed_encoding(ds))
    return dict(ds=ds, partials=partials, traces=traces, partial_path=partial_path, complete_path=complete_path)


def _single_run(radius, n, replica):
    params = sm.Params(radius=radius)
    state = sm.random_state(params, n, seed=SEED + replica, dtype=jnp.float64)
    return sm.simulate(params, state, steps=STEPS, dt=1e-3, record_every=RECORD, chunk_steps=CHUNK)


def _assert_member_equals_run(ds, radius, n, replica):
    member = ds.sel(radius=radius, n=n, replica=replica)
    result = _single_run(radius, n, replica)
    np.testing.assert_array_equal(member.time.values, result.series["time"])
    for name in SERIES:
        a, b = member[name].values, np.asarray(result.series[name])
        scale = max(1.0, float(np.max(np.abs(b))))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale, err_msg=name)
    for name in ("theta", "phi", "v_theta", "v_phi"):
        np.testing.assert_allclose(member[name].values[:n], np.asarray(getattr(result.final_state, name)),
                                   rtol=0, atol=1e-9, err_msg=name)
    assert str(member.member_status.values) == "complete" == result.status


def test_initial_states_are_bitwise_those_of_single_runs():
    params, states = ensembles.initial_states(sm.Params(), RADII, NS, REPLICAS, seed=SEED, dtype=jnp.float64)
    assert states.theta.shape == (len(RADII) * len(NS) * REPLICAS, max(NS))
    for ir, radius in enumerate(RADII):
        for i_n, n in enumerate(NS):
            for replica in range(REPLICAS):
                m = (ir * len(NS) + i_n) * REPLICAS + replica
                single = sm.random_state(sm.Params(radius=radius), n, seed=SEED + replica, dtype=jnp.float64)
                for field in ("theta", "phi", "v_theta", "v_phi", "diameter", "mass"):
                    row = getattr(states, field)[m]
                    assert np.array_equal(row[:n], np.asarray(getattr(single, field)))  # bitwise
                assert states.active[m, :n].all() and not states.active[m, n:].any()
                assert params.radius[m] == radius


def test_unpadded_member_equals_single_run(grid):
    _assert_member_equals_run(grid["ds"], 10.0, 30, 3)


def test_padded_member_equals_unpadded_run(grid):
    # n = 10 inside a sweep padded to 30 disks
    _assert_member_equals_run(grid["ds"], 6.0, 10, 1)


def test_one_compilation_for_the_grid(grid):
    assert grid["ds"].sizes == {"radius": 3, "n": 3, "replica": 4, "time": STEPS // RECORD + 1, "particle": 30}
    assert grid["traces"] == 1
    # other radii and parameter values, same shapes: the compiled program is reused, nothing is retraced
    before = (ensembles.advance_members._cache_size(), ensembles._start_members._cache_size())
    other = sm.sweep(sm.Params(k_n=1500.0, gamma_s=10.0), (7.0, 9.0, 11.0), NS, REPLICAS, seed=1, steps=CHUNK,
                     record_every=RECORD, chunk_steps=CHUNK)
    assert (ensembles.advance_members._cache_size(), ensembles._start_members._cache_size()) == before
    assert before[1] >= 1
    assert np.all(np.isfinite(other.kinetic_energy.values))


def test_layout_and_file(grid, tmp_path):
    ds = grid["ds"]
    assert ds.kinetic_energy.dims == ("radius", "n", "replica", "time")
    assert ds.theta.dims == ("radius", "n", "replica", "particle")
    assert ds.active.dims == ("n", "particle")
    np.testing.assert_array_equal(ds.active.sum("particle").values, NS)
    np.testing.assert_array_equal(ds.member_seed.values, SEED + np.arange(REPLICAS))
    assert ds.attrs["status"] == "complete" and ds.attrs["kind"] == "sweep"
    np.testing.assert_allclose(ds.band_width.values, 2 * np.asarray(RADII) * np.radians(45.0))
    # padded slots count in no observable: KE equals the sum over the active disks of the final state
    ke = 0.5 * (ds.v_theta**2 + ds.v_phi**2).where(ds.active == 1).sum("particle")
    np.testing.assert_allclose(ke.values, ds.kinetic_energy.isel(time=-1).values, rtol=1e-12)
    with xr.open_dataset(grid["complete_path"]) as back:
        enc = back.kinetic_energy.encoding
        assert enc.get("zlib") and enc.get("chunksizes")
        assert not any(name.startswith("checkpoint_") for name in back.variables)
        assert np.array_equal(back.kinetic_energy.values, ds.kinetic_energy.values)


def test_band_width_gives_latitude_per_radius():
    # same shapes as the grid sweep: no new compilation
    ds = sm.sweep(sm.Params(), RADII, NS, REPLICAS, band_width=6.0, steps=CHUNK, record_every=RECORD, chunk_steps=CHUNK)
    assert ds.latitude.dims == ("radius",) and "latitude" not in ds.attrs and ds.attrs["band_width"] == 6.0
    np.testing.assert_allclose(np.radians(ds.latitude.values), 6.0 / (2 * np.array(RADII)), rtol=1e-14)
    # the member's latitude is exactly the one `sphere-md run --band-width 6 --radius 8` computes
    latitude = np.radians(np.degrees(6.0 / (2 * 8.0)))
    single = sm.random_state(sm.Params(radius=8.0, latitude=latitude), 16, seed=2, dtype=jnp.float64)
    params, states = ensembles.initial_states(sm.Params(), RADII, NS, REPLICAS, band_width=6.0, dtype=jnp.float64)
    m = (1 * len(NS) + 1) * REPLICAS + 2
    assert params.latitude[m] == latitude and np.array_equal(states.theta[m, :16], np.asarray(single.theta))


def test_resumed_sweep_is_bitwise_the_uninterrupted_one(grid):
    partial = open_sphere_md(grid["partial_path"])
    assert partial.attrs["status"] == "running" and partial.sizes["time"] == CHUNK // RECORD + 1
    resumed = sweeps.resume_sweep(partial)
    ds = grid["ds"]
    assert set(resumed.data_vars) == set(ds.data_vars)
    for name in ds.variables:
        assert np.array_equal(resumed[name].values, ds[name].values), name
    assert {k: v for k, v in resumed.attrs.items()} == dict(ds.attrs)
    # a checkpoint a sweep before session 20 wrote "failed" while members ran on resumes the same (`sphere-md
    # sweep --resume` as the reproduction's runner); one whose members all ended is refused in one sentence
    legacy = partial.copy()
    legacy.attrs["status"] = "failed: 1 of 36 members stopped by a guard (first: ...)"
    member_status = np.full(legacy.member_status.shape, "running", dtype=object)
    member_status.flat[0] = "failed: overlap deeper than half a diameter at step 7 (disk 3)"
    legacy["member_status"] = (legacy.member_status.dims, member_status)
    assert ckpt.members_ran_on(legacy)
    again = sweeps.resume_sweep(legacy)
    assert np.array_equal(again.kinetic_energy.values, ds.kinetic_energy.values)
    legacy["member_status"] = (legacy.member_status.dims, np.where(member_status == "running", "complete",
                                                                   member_status))
    assert not ckpt.members_ran_on(legacy)
    with pytest.raises(FileFormatError, match="a guard stopped it"):
        sweeps.resume_sweep(legacy)


def test_guard_faults_are_per_member(grid):
    # Members 5 and 17 get a gravity of 1e4 (m g / K_n = 5 d): their disks are driven through the bottom parallel
    # and the guard stops them; the others run on, bitwise as in the grid sweep (same compiled program).
    params, states = ensembles.initial_states(sm.Params(), RADII, NS, REPLICAS, seed=SEED, dtype=jnp.float64)
    bad = [5, 17]
    params = params.replace(gravity=np.where(np.isin(np.arange(36), bad), 1e4, 1.0))
    before = ensembles.advance_members._cache_size()
    result = ensembles.simulate_members(params, states, steps=CHUNK, dt=1e-3, record_every=RECORD, chunk_steps=CHUNK)
    assert ensembles.advance_members._cache_size() == before
    assert sorted(np.flatnonzero(result.fault[:, 0])) == bad
    ds = sweeps.members_dataset(result, params=params, radii=RADII, ns=NS, replicas=REPLICAS, steps=CHUNK,
                                   attrs={"seed": SEED})
    assert ds.attrs["status"].startswith("failed: 2 of 36 members stopped by a guard")
    # the same records as a checkpoint of a longer run: "running" while the other members run on (a "failed"
    # checkpoint was taken by an interrupted reproduction for a finished part)
    partial = sweeps.members_dataset(result, params=params, radii=RADII, ns=NS, replicas=REPLICAS, steps=2 * CHUNK,
                                     attrs={"seed": SEED})
    assert partial.attrs["status"] == "running"
    partial_status = partial.member_status.values.ravel().astype(str)
    assert all(partial_status[i].startswith("failed: ") for i in bad)
    assert all(partial_status[i] == "running" for i in range(36) if i not in bad)
    status = ds.member_status.values.ravel().astype(str)
    assert all(status[i].startswith("failed: a disk centre left the band at step") for i in bad)
    ke = ds.kinetic_energy.values.reshape(36, -1)
    reference = grid["ds"].kinetic_energy.values.reshape(36, -1)[:, : CHUNK // RECORD + 1]
    recorded = np.arange(ke.shape[1]) * RECORD
    for m in range(36):
        if m in bad:
            step = int(ds.fault_step.values.ravel()[m])
            assert 0 < step <= CHUNK
            assert np.all(np.isnan(ke[m, recorded >= step])) and np.all(np.isfinite(ke[m, recorded < step]))
        else:
            assert status[m] == "complete" and np.array_equal(ke[m], reference[m])


SHARDED = textwrap.dedent("""
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import sphere_md as sm
    from sphere_md import ensembles
    assert len(jax.devices()) == 2, jax.devices()
    ds = sm.sweep(sm.Params(), {radii}, {ns}, 3, seed={seed}, steps={steps}, dt=1e-3, record_every={record},
                  chunk_steps={chunk})
    ds.to_netcdf(sys.argv[1])
    print(json.dumps(dict(devices=int(ds.attrs["n_devices"]))))
""")


def test_sharded_over_two_devices_gives_the_same_numbers(grid, tmp_path):
    out = tmp_path / "sharded.nc"
    # the device count added to the tests' own flags (tests/conftest.py), so both runs use one XLA pipeline
    env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=os.path.join(REPO, ".jax_cache"))
    script = SHARDED.format(radii=RADII, ns=NS, seed=SEED, steps=CHUNK, record=RECORD, chunk=CHUNK)
    proc = subprocess.run([sys.executable, "-c", script, str(out)], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == {"devices": 2}
    with xr.open_dataset(out) as sharded:
        # 27 members (odd: padded to 28 over the two devices); replicas 0-2 of the 4-replica sweep
        reference = grid["ds"].isel(replica=slice(0, 3), time=slice(0, CHUNK // RECORD + 1))
        for name in SERIES:
            a, b = sharded[name].values, reference[name].values
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, float(np.abs(b).max())), err_msg=name)


# ------------------------------------------------------------------------------------------------ bad input
def _cli(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    return code, err


def _assert_one_line_error(code, err):
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("sphere-md: error:"), err
    assert "Traceback" not in err


BAD_GRIDS = [
    (["--radii", "", "--n", "10"], "--radii"),
    (["--radii", "5,a", "--n", "10"], "not a number"),
    (["--radii", "5,,6", "--n", "10"], "empty entry"),
    (["--radii", "5,-1", "--n", "10"], "--radii entry"),
    (["--radii", "5,nan", "--n", "10"], "finite"),
    (["--radii", "5,5", "--n", "10"], "repeats"),
    (["--radii", "5,10", "--n", ""], "--n"),
    (["--radii", "5,10", "--n", "10,x"], "not a number"),
    (["--radii", "5,10", "--n", "10.5"], "integer"),
    (["--radii", "5,10", "--n", "10,0"], "--n entry"),
    (["--n", "10"], "--radii"),
    (["--radii", "5,20", "--n", "20,400"], "do not fit radius 5"),
    (["--radii", "5,20", "--n", "20", "--replicas", "0"], "--replicas"),
    (["--radii", "5,20", "--n", "20", "--latitude", "30", "--band-width", "4"], "either"),
]


@pytest.mark.parametrize("argv, message", BAD_GRIDS)
def test_bad_grid_is_a_one_line_error_and_touches_nothing(argv, message, tmp_path, capsys):
    out = tmp_path / "existing.nc"
    out.write_bytes(b"keep me")
    code, err = _cli(["sweep", "--out", str(out), "--steps", "20", "--record-every", "10", *argv], capsys)
    _assert_one_line_error(code, err)
    assert message in err
    assert out.read_bytes() == b"keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing.nc"]


def test_bad_resume_files_are_refused(grid, tmp_path, capsys):
    partial = grid["partial_path"]
    original = open(partial, "rb").read()
    foreign = tmp_path / "foreign.nc"
    xr.Dataset({"x": ("t", np.arange(3.0))}).to_netcdf(foreign)
    truncated = tmp_path / "truncated.nc"
    truncated.write_bytes(original[: len(original) // 2])
    cases = [
        (["sweep", "--resume", partial, "--radii", "5,6,7"], "contradicts"),
        (["sweep", "--resume", partial, "--n", "10,16"], "contradicts"),
        (["sweep", "--resume", partial, "--k-n", "1000"], "contradicts"),
        (["sweep", "--resume", partial, "--replicas", "2"], "contradicts"),
        (["sweep", "--resume", partial, "--band-width", "5"], "contradicts"),
        (["run", "--resume", partial], "sweep file"),
        (["sweep", "--resume", grid["complete_path"]], "complete"),
        (["sweep", "--resume", str(foreign)], "not written by sphere_md"),
        (["sweep", "--resume", str(truncated)], "not a readable netCDF"),
        (["sweep", "--resume", str(tmp_path / "missing.nc")], "does not exist"),
    ]
    for argv, message in cases:
        code, err = _cli(argv, capsys)
        _assert_one_line_error(code, err)
        assert message in err, (argv, err)
    assert open(partial, "rb").read() == original


def test_info_summarises_a_sweep(grid, capsys):
    assert main(["info", grid["complete_path"]]) == 0
    assert main(["info", grid["partial_path"]]) == 0
    text = capsys.readouterr().out
    assert "sweep file, status: complete" in text and "36 members" in text and "36 complete" in text
    assert "final kinetic_energy" in text and "checkpoint_" not in text
    assert "sweep file, status: running" in text and "sphere-md sweep --resume" in text
