"""Fault injection (issue 8): every run-time guard stops the run at the right step and disk and keeps the records
before it; damaged, foreign and unfinished files given to ``--init`` / ``--resume`` are refused with one line,
and nothing is written or overwritten."""

from __future__ import annotations

import math
import os

import netCDF4
import numpy as np
import pytest
import xarray as xr
from cli_helpers import invoke

from sphere_md.forces import outside_band, wall_terms
from sphere_md.params import Params, theta_bounds
from sphere_md.simulation import simulate
from sphere_md.space import to_embedded
from sphere_md.state import make_state

SMALL = ["--radius", "5", "--n", "4", "--steps", "40", "--record-every", "10", "--x64", "--no-progress"]


def _assert_one_line_failure(code, err):
    assert code not in (0, None), err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got: {err!r}"
    assert "Traceback" not in err


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("faults")
    path = folder / "good.nc"
    code, err = invoke(["run", *SMALL, "--out", str(path)])
    assert code == 0, err
    return path


# --------------------------------------------------------------------------------------------- guards
def _two_disks(params, theta, phi, v_theta=(0.0, 0.0), v_phi=(0.0, 0.0)):
    return make_state(np.array(theta, float), np.array(phi, float), np.array(v_theta, float),
                      np.array(v_phi, float), dtype=np.float64)


def test_guard_overlap_deeper_than_half_a_diameter():
    """Two disks driven head-on far faster than the spring can stop them: the overlap guard fires during the
    collision, at the step where delta / d first exceeds 1/2, naming one of the two disks."""
    params = Params(radius=5.0, gravity=0.0, k_n=2000.0, gamma_n=0.0, gamma_s=0.0, mu=0.0)
    gap = 1.2 / params.radius  # centres 1.2 d apart on the equator
    state = _two_disks(params, [math.pi / 2, math.pi / 2], [0.0, gap], v_phi=[200.0, -200.0])
    result = simulate(params, state, steps=200, dt=1e-4, record_every=10)
    assert result.status.startswith("failed: overlap deeper than half a diameter at step ")
    fault = result.fault
    assert fault["disk"] in (0, 1)
    # Approach at 400 d/time from 0.2 d apart: delta / d > 1/2 needs s < 0.5 d, i.e. t > 0.7 / 400 (1.75e-3,
    # step ~18) at the earliest (the spring only slows them).
    assert 17 <= fault["step"] <= 40
    recorded_steps = np.round(result.series["time"] / 1e-4).astype(int)
    assert len(recorded_steps) >= 1 and recorded_steps.max() < fault["step"]
    assert np.all(np.isfinite(result.series["kinetic_energy"]))



@pytest.mark.parametrize("flat", [False, True], ids=["sphere", "strip"])
def test_outside_band_is_the_sign_of_the_wall_gap(flat):
    """The guard's test by the height (no polar angle) agrees with wall_terms' gaps < 0, the bottom parallel
    driven, for disks spread across and beyond both parallels (away from the last-ulp band at each parallel)."""
    params = Params(radius=6.0, flat=flat, drive_amplitude=0.3, drive_frequency=2.0)
    theta_top, theta_bot = (float(x) for x in theta_bounds(params))
    rng = np.random.default_rng(3)
    theta = rng.uniform(theta_top - 0.3, theta_bot + 0.3, 400)
    state = make_state(theta, rng.uniform(0, 2 * math.pi, 400), np.zeros(400), np.zeros(400))
    pos, vel = to_embedded(state.theta, state.phi, state.v_theta, state.v_phi, params.radius, params.flat)
    for t in (0.0, 0.1, 0.37):
        gaps = np.asarray(wall_terms(pos, vel, state.active, state.diameter, state.mass, params, t)[4])
        far = np.abs(gaps) > 1e-9
        out = np.asarray(outside_band(pos, state.active, params, t))
        assert 50 < np.sum(out) < 350
        np.testing.assert_array_equal(out[far], (gaps < 0)[far])

def test_guard_disk_outside_the_band():
    """A disk thrown at the top parallel with no wall stiffness worth the name leaves the band: the guard names
    that disk (index 1) and keeps the records before it."""
    params = Params(radius=5.0, gravity=0.0, k_n=1.0, gamma_n=0.0, gamma_s=0.0, mu=0.0, wall_restitution=1.0)
    theta_top, _ = theta_bounds(params)
    state = _two_disks(params, [math.pi / 2, float(theta_top) + 1.0 / params.radius], [0.0, math.pi],
                       v_theta=[0.0, -50.0])
    result = simulate(params, state, steps=400, dt=1e-3, record_every=20)
    assert result.status.startswith("failed: a disk centre left the band at step ")
    assert result.fault["disk"] == 1
    # 1 d to the parallel at 50 d/time (the weak wall barely slows it): about 20 steps.
    assert 15 <= result.fault["step"] <= 30
    assert result.series["time"].max() < result.fault["step"] * 1e-3



def test_guard_a_disk_faster_than_half_a_diameter_per_step():
    """Along a parallel a disk can speed up without bound and stay in the band (an unstable ablation member did;
    its float32 KE then overflows in the figures): the speed guard stops it at the first step with
    |v| dt > d / 2, naming it, while a disk at 0.4 d a step runs on."""
    params = Params(radius=5.0, gravity=0.0, k_n=2000.0, gamma_n=0.0, gamma_s=0.0, mu=0.0)
    slow = simulate(params, _two_disks(params, [math.pi / 2, math.pi / 2], [0.0, math.pi], v_phi=[400.0, 0.0]),
                    steps=20, dt=1e-3, record_every=10)   # 8 d along the equator: half way to the other disk
    assert slow.status == "complete"
    fast = simulate(params, _two_disks(params, [math.pi / 2, math.pi / 2], [0.0, math.pi], v_phi=[0.0, 600.0]),
                    steps=40, dt=1e-3, record_every=10)
    assert fast.status == "failed: a disk moved more than half its diameter in one step at step 1 (disk 1)"
    assert fast.fault == dict(code=4, step=1, disk=1, reason="a disk moved more than half its diameter in one step")
    np.testing.assert_array_equal(fast.series["time"], [0.0])

def test_guard_non_finite_state_via_cli(tmp_path):
    """A forced run with an absurd dt (--dt 0.5, t_c ~ 0.07) blows up; the file keeps the records before the
    fault, says 'failed: ...' with the step, and the exit status is 3."""
    path = tmp_path / "blowup.nc"
    code, err = invoke(["run", "--radius", "5", "--n", "60", "--latitude", "30", "--steps", "400",
                         "--record-every", "2", "--dt", "0.05", "--force", "--x64", "--no-progress", "--speed", "5",
                         "--out", str(path)])
    assert code == 3, err
    assert "step" in err and "failed" in err
    with xr.open_dataset(path) as ds:
        status = ds.attrs["status"]
        assert status.startswith("failed: ")
        step = int(status.split(" at step ")[1].split()[0])
        assert ds.time.size >= 1
        assert float(ds.time.max()) < step * 0.05 + 1e-12
        assert np.all(np.isfinite(ds.kinetic_energy.values))


# ---------------------------------------------------------------------------------------------- files
def _truncated_copy(src, dst, fraction=0.5):
    data = open(src, "rb").read()
    with open(dst, "wb") as f:
        f.write(data[: int(len(data) * fraction)])
    return dst


def _foreign_file(path):
    xr.Dataset({"temperature": ("x", np.arange(3.0))}, attrs={"title": "not ours"}).to_netcdf(path)
    return path


@pytest.mark.parametrize("kind", ["truncated", "foreign", "text", "missing"])
def test_bad_init_file_is_refused_and_nothing_is_written(kind, good_run, tmp_path):
    bad = tmp_path / f"{kind}.nc"
    if kind == "truncated":
        _truncated_copy(good_run, bad)
    elif kind == "foreign":
        _foreign_file(bad)
    elif kind == "text":
        bad.write_text("this is not netCDF\n")
    out = tmp_path / "out.nc"
    code, err = invoke(["run", "--init", str(bad), "--steps", "20", "--record-every", "10", "--x64",
                         "--no-progress", "--out", str(out)])
    _assert_one_line_failure(code, err)
    assert str(bad.name) in err or kind == "missing" and "does not exist" in err
    assert not out.exists()
    assert sorted(os.listdir(tmp_path)) == ([] if kind == "missing" else [bad.name])


@pytest.mark.parametrize("kind", ["truncated", "foreign", "complete"])
def test_bad_resume_file_is_refused_and_left_untouched(kind, good_run, tmp_path):
    bad = tmp_path / f"{kind}.nc"
    if kind == "truncated":
        _truncated_copy(good_run, bad)
    elif kind == "foreign":
        _foreign_file(bad)
    else:
        bad.write_bytes(good_run.read_bytes())  # a finished run: nothing to resume
    before = bad.read_bytes()
    code, err = invoke(["run", "--resume", str(bad), "--no-progress"])
    _assert_one_line_failure(code, err)
    if kind == "complete":
        assert "complete" in err
    assert bad.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == [bad.name]


def test_files_carry_seed_versions_and_status(good_run):
    with netCDF4.Dataset(good_run) as nc:
        attrs = {k: nc.getncattr(k) for k in nc.ncattrs()}
    assert attrs["status"] == "complete"
    assert int(attrs["seed"]) == 0
    for key in ("sphere_md_version", "jax_version", "jaxlib_version"):
        assert attrs[key], key


def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch):
    """The atomic writer: an exception during the write leaves neither the target nor a temporary file."""
    from sphere_md import io as sphere_io

    ds = xr.Dataset({"a": ("x", np.arange(4.0))}, attrs={"format": sphere_io.FORMAT_NAME})
    target = tmp_path / "target.nc"

    def broken(self, *args, **kwargs):
        path = args[0] if args else kwargs["path"]
        with open(path, "wb") as f:
            f.write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", broken)
    with pytest.raises(OSError):
        sphere_io.write_netcdf(ds, target)
    assert os.listdir(tmp_path) == []
