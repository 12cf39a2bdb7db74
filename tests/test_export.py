"""``sphere-md export``: a --trajectory run becomes a GSD file OVITO/freud can read and an observables file."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from sphere_md.cli import main

gsd_hoomd = pytest.importorskip("gsd.hoomd")


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "run.nc"
    assert main(["run", "--radius", "6", "--n", "30", "--steps", "200", "--record-every", "50", "--x64",
                 "--trajectory", "--no-progress", "--out", str(path)]) == 0
    return path


def test_export_gsd_and_observables(run_file, tmp_path):
    gsd_path, obs_path = tmp_path / "t.gsd", tmp_path / "obs.nc"
    assert main(["export", str(run_file), "--gsd", str(gsd_path), "--observables", str(obs_path)]) == 0
    with xr.open_dataset(run_file) as run:
        theta, phi = run.trajectory_theta.values, run.trajectory_phi.values
    with gsd_hoomd.open(str(gsd_path)) as frames:
        assert len(frames) == theta.shape[0] == 5
        last = frames[len(frames) - 1]
        radius = 6.0
        expected = radius * np.stack([np.sin(theta[-1]) * np.cos(phi[-1]), np.sin(theta[-1]) * np.sin(phi[-1]),
                                      np.cos(theta[-1])], -1)
        np.testing.assert_allclose(last.particles.position, expected, atol=1e-4)
    with xr.open_dataset(obs_path) as obs:
        assert obs.sizes["particle"] == 30 and obs.mean_coordination_series.sizes["time"] == 5
        assert np.isfinite(float(obs.granular_temperature))


def test_export_without_trajectory_is_a_one_line_error(tmp_path, capsys):
    path = tmp_path / "plain.nc"
    assert main(["run", "--radius", "6", "--n", "4", "--steps", "20", "--record-every", "10", "--no-progress",
                 "--out", str(path)]) == 0
    capsys.readouterr()
    assert main(["export", str(path), "--gsd", str(tmp_path / "t.gsd")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--trajectory" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "t.gsd").exists()
