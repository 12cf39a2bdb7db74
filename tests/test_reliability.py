"""Reliability of the command line: random mixes of valid and invalid options never give a traceback or a
half-written file (property-based, hypothesis), and the same seed gives identical data."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import xarray as xr
from cli_helpers import invoke
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

VALID = {"--radius": "6", "--latitude": "45", "--n": "2", "--dt": "1e-3", "--steps": "10", "--record-every": "5"}
INVALID = {
    "--radius": ["-1", "0", "nan", "inf", "abc", "", "0.1"],
    "--latitude": ["0", "90", "100", "-5", "nan", "x"],
    "--n": ["0", "-3", "100000000", "2.5", "x", "inf"],
    "--dt": ["0", "-1", "1", "nan", "1e308"],
    "--steps": ["0", "-5", "7", "1.5", "many"],
    "--record-every": ["0", "-1", "3", "two"],
    "--k-n": ["0", "-1", "inf", "nan"],
    "--gamma-n": ["-1", "nan"],
    "--mu": ["-0.5", "inf"],
    "--wall-restitution": ["0", "1.5", "-0.2", "nan"],
    "--speed": ["-1", "nan", "inf"],
    "--band-width": ["0", "-2", "1000"],
    "--integrator": ["leapfrog", ""],
    "--contact-law": ["cubic"],
    "--ablation": ["everything"],
}
FLAGS = ["--flat", "--clamp-normal", "--zero-momentum", "--force", "--x64"]


@st.composite
def command_lines(draw):
    options = dict(VALID)
    bad = draw(st.lists(st.sampled_from(sorted(INVALID)), max_size=3, unique=True))
    for name in bad:
        options[name] = draw(st.sampled_from(INVALID[name]))
    argv = [x for pair in options.items() for x in pair]
    argv += draw(st.lists(st.sampled_from(FLAGS), max_size=2, unique=True))
    return argv


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(argv=command_lines())
def test_cli_either_succeeds_or_fails_cleanly(tmp_path, argv):
    out = tmp_path / f"run-{abs(hash(tuple(argv)))}.nc"
    if out.exists():
        out.unlink()
    code, stderr = invoke(["run", "--out", str(out), "--no-progress", *argv])
    assert "Traceback" not in stderr
    leftovers = [p for p in os.listdir(tmp_path) if p.startswith(".tmp-")]
    assert not leftovers, f"temporary files left behind: {leftovers}"
    if code == 0:
        with xr.open_dataset(out) as ds:
            assert ds.attrs["status"] == "complete"
            assert np.all(np.isfinite(ds.kinetic_energy.values))
    elif code == 3:  # stopped by a run-time guard: the data so far are kept and flagged
        with xr.open_dataset(out) as ds:
            assert ds.attrs["status"].startswith("failed")
    else:
        assert code != 0
        lines = [line for line in stderr.splitlines() if line.strip()]
        assert len(lines) == 1, f"expected one line on stderr, got {lines!r}"
        assert lines[0].startswith("sphere-md: error:")
        assert not out.exists()


def test_error_message_names_value_and_range(tmp_path):
    code, stderr = invoke(["run", "--out", str(tmp_path / "x.nc"), "--radius", "-2"])
    assert code == 2
    assert "-2" in stderr and "radius" in stderr and "(0, inf)" in stderr
    code, stderr = invoke(["run", "--out", str(tmp_path / "x.nc"), "--dt", "0.05"])
    assert code == 2 and "t_c / 10" in stderr and "--force" in stderr


def test_forced_warning_is_one_line(tmp_path):
    out = tmp_path / "forced.nc"
    code, stderr = invoke(["run", "--out", str(out), "--n", "2", "--steps", "10", "--record-every", "5",
                            "--dt", "0.006", "--force", "--no-progress"])
    assert code == 0
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("sphere-md: warning:") and "forced" in lines[0]


@pytest.mark.parametrize("x64", [False, True])
def test_same_seed_gives_identical_variables(tmp_path, x64):
    paths = [tmp_path / f"a{k}.nc" for k in range(2)]
    for path in paths:
        argv = ["run", "--out", str(path), "--n", "12", "--steps", "200", "--record-every", "50", "--seed", "3",
                "--no-progress"] + (["--x64"] if x64 else [])
        assert invoke(argv)[0] == 0
    with xr.open_dataset(paths[0]) as a, xr.open_dataset(paths[1]) as b:
        assert set(a.data_vars) == set(b.data_vars)
        for name in a.data_vars:
            assert a[name].values.tobytes() == b[name].values.tobytes(), name
        assert a.attrs["seed"] == 3 and a.attrs["jax_version"] and a.attrs["sphere_md_version"]
        assert math.isclose(a.attrs["dt"], 1e-3)
