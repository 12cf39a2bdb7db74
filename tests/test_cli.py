"""Bad input to ``sphere-md run`` (issue 2, item 6): each case exits non-zero with one clear line on stderr,
no traceback, and no output file (not even a temporary one); a forced run that blows up (huge dt) stops with
the step number, keeps its records up to the fault, and its file says "failed".

The cases call the CLI's ``main`` in this process, the function the ``sphere-md`` console script runs as
``sys.exit(main())`` (fast: the runs share one compiled program).
"""

from __future__ import annotations

import os
import re

import numpy as np
import pytest
import xarray as xr
from cli_helpers import invoke

from sphere_md.initial import MAX_AREA_FRACTION, area_fraction
from sphere_md.params import Params, contact_time

SMALL = ["--n", "4", "--steps", "20", "--record-every", "10", "--checkpoint-every", "10", "--no-progress"]


def _assert_clean_failure(code, stderr, folder, out, *words):
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert code == 2, (code, stderr)
    assert len(lines) == 1, lines
    assert lines[0].startswith("sphere-md: error:"), lines
    assert "Traceback" not in stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert not os.path.exists(out)
    assert os.listdir(folder) == [] or all(not p.startswith(".tmp-") for p in os.listdir(folder))


@pytest.mark.parametrize("radius", ["0", "-3"])
def test_zero_or_negative_radius(tmp_path, radius):
    out = tmp_path / "run.nc"
    code, stderr = invoke(["run", "--out", str(out), "--radius", radius, *SMALL])
    _assert_clean_failure(code, stderr, tmp_path, out, "radius", radius, "(0, inf)")


@pytest.mark.parametrize("latitude", ["0", "90", "-10", "120"])
def test_latitude_outside_the_open_interval(tmp_path, latitude):
    out = tmp_path / "run.nc"
    code, stderr = invoke(["run", "--out", str(out), "--latitude", latitude, *SMALL])
    _assert_clean_failure(code, stderr, tmp_path, out, "latitude", "(0, 90)")


def test_too_many_disks_for_the_band(tmp_path):
    params = Params()
    # the smallest N above the placement's documented limit, at the default geometry
    n = int(MAX_AREA_FRACTION / area_fraction(params, 1)) + 1
    assert area_fraction(params, n) > MAX_AREA_FRACTION >= area_fraction(params, n - 1)
    out = tmp_path / "run.nc"
    code, stderr = invoke(["run", "--out", str(out), "--n", str(n), "--steps", "10", "--record-every", "10"])
    _assert_clean_failure(code, stderr, tmp_path, out, str(n), str(MAX_AREA_FRACTION), f"n <= {n - 1}")


def test_time_step_above_a_tenth_of_the_contact_time(tmp_path):
    t_c = float(contact_time(Params()))
    dt = 1.05 * t_c / 10
    out = tmp_path / "run.nc"
    code, stderr = invoke(["run", "--out", str(out), "--dt", f"{dt:.6g}", *SMALL])
    _assert_clean_failure(code, stderr, tmp_path, out, "t_c / 10", "--force")
    # just below the limit it runs (the rule is dt <= t_c / 10, not something stricter)
    code, stderr = invoke(["run", "--out", str(out), "--dt", f"{0.95 * t_c / 10:.6g}", *SMALL])
    assert code == 0, stderr
    assert out.exists()


def test_missing_init_file(tmp_path):
    out = tmp_path / "run.nc"
    missing = tmp_path / "nowhere" / "state.nc"
    code, stderr = invoke(["run", "--out", str(out), "--init", str(missing), "--steps", "10", "--record-every", "10"])
    _assert_clean_failure(code, stderr, tmp_path, out, "does not exist")


def test_foreign_init_files(tmp_path):
    out = tmp_path / "run.nc"
    folder = tmp_path / "inputs"
    folder.mkdir()
    foreign = folder / "foreign.nc"  # a valid netCDF file, but not one of ours
    xr.Dataset({"theta": ("particle", np.full(3, 1.5))}).to_netcdf(foreign)
    text = folder / "notes.nc"  # not netCDF at all
    text.write_text("this is not a netCDF file\n")
    for path, word in ((foreign, "not written by sphere_md"), (text, "not a readable netCDF file")):
        code, stderr = invoke(["run", "--out", str(out), "--init", str(path), "--steps", "10", "--record-every", "10"])
        _assert_clean_failure(code, stderr, tmp_path, out, word)


def test_init_restarts_from_a_written_file(tmp_path):
    """The positive control of the --init cases: a file this tool wrote is accepted, and the geometry is kept."""
    first, second = tmp_path / "a.nc", tmp_path / "b.nc"
    assert invoke(["run", "--out", str(first), "--radius", "6", *SMALL])[0] == 0
    code, stderr = invoke(["run", "--out", str(second), "--init", str(first), "--steps", "10", "--record-every", "10",
                            "--no-progress"])
    assert code == 0, stderr
    with xr.open_dataset(first) as a, xr.open_dataset(second) as b:
        assert b.attrs["radius"] == 6.0 and b.attrs["n"] == 4
        np.testing.assert_allclose(b.kinetic_energy.values[0], a.kinetic_energy.values[-1], rtol=1e-5)
    # a geometry option that contradicts the file is refused
    third = tmp_path / "c.nc"
    code, stderr = invoke(["run", "--out", str(third), "--init", str(first), "--radius", "7", "--steps", "10",
                            "--record-every", "10"])
    _assert_clean_failure(code, stderr, tmp_path, third, "radius")


def test_forced_huge_dt_stops_with_the_step_and_keeps_its_records(tmp_path):
    """dt = 0.2 (four times the contact time) with --force: a guard stops the run; exit status 3.

    Same N, steps per record and checkpoint interval as the other runs here (one compiled program)."""
    out = tmp_path / "run.nc"
    code, stderr = invoke(["run", "--out", str(out), "--n", "4", "--dt", "0.2", "--force", "--steps", "400",
                            "--record-every", "10", "--checkpoint-every", "10", "--no-progress"])
    assert "Traceback" not in stderr
    assert code == 3, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert lines[0].startswith("sphere-md: warning:") and "forced" in lines[0]  # the dt warning, one line
    assert len(lines) == 2, lines
    match = re.search(r"at step (\d+)", lines[1])
    assert match, stderr
    step = int(match.group(1))
    assert 1 <= step < 400
    with xr.open_dataset(out) as ds:
        status = ds.attrs["status"]
        assert status.startswith("failed:") and f"at step {step}" in status
        times = ds.time.values
        # every record before the faulty step is kept, none after it
        np.testing.assert_allclose(times, 0.2 * np.arange(0, step, 10), rtol=1e-6, atol=1e-9)
        for name in ("kinetic_energy", "total_energy", "dissipated_energy"):
            assert np.all(np.isfinite(ds[name].values)), name
        assert np.all(np.isfinite(ds.theta.values)) and np.all(np.isfinite(ds.v_phi.values))
    assert [p for p in os.listdir(tmp_path) if p.startswith(".tmp-")] == []


def test_default_checkpoints_are_throttled_and_an_explicit_interval_is_kept(tmp_path, monkeypatch):
    """Without --checkpoint-every a short run writes its file once, at the end (CHECKPOINT_MIN_INTERVAL_S); with it,
    at every interval (status "running"), then "complete"."""
    from sphere_md.cli import main
    from sphere_md.cli import run as run_cli

    statuses = []
    write = run_cli.write_netcdf
    monkeypatch.setattr(run_cli, "write_netcdf", lambda ds, path, **k: statuses.append(ds.attrs["status"]) or
                        write(ds, path, **k))
    argv = ["run", "--n", "8", "--radius", "4", "--steps", "200", "--record-every", "10", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "a.nc")]) == 0
    assert statuses == ["complete"]                  # 20 chunks of the default interval, within 10 s: no checkpoint
    statuses.clear()
    assert main([*argv, "--checkpoint-every", "40", "--out", str(tmp_path / "b.nc")]) == 0
    # a checkpoint after every chunk but the last, which the complete file replaces
    assert statuses[-1] == "complete" and statuses[:-1] == ["running"] * 4
    statuses.clear()
    monkeypatch.setattr(run_cli, "CHECKPOINT_MIN_INTERVAL_S", 0.0)
    assert main([*argv, "--out", str(tmp_path / "c.nc")]) == 0
    assert statuses[-1] == "complete" and statuses[:-1] == ["running"] * 19
