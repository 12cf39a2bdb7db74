"""Trajectory snapshots and their GSD export, read back with the reader library (gsd.hoomd).

The snapshots must be those of one uninterrupted run (segmenting a run at its checkpoints changes nothing),
and the file must hold the disks on the sphere of radius R (3D embedding) with their diameters, types,
velocities tangent to the sphere, orientations turning z onto the normal, one frame per snapshot.
"""

import math
import os

import numpy as np
import pytest

import sphere_md as sm
from sphere_md.trajectory import Frames, frames_from_dataset, frames_from_result, simulate_trajectory, write_gsd

gsd_hoomd = pytest.importorskip("gsd.hoomd")

# The same sizes as tests/test_analysis.py::test_analyze_a_run_file: one compiled program serves both files.
PARAMS = sm.Params(radius=6.0)
N, EVERY = 60, 100


@pytest.fixture(scope="module")
def run():
    state = sm.random_state(PARAMS, N, seed=2)
    return state, simulate_trajectory(PARAMS, state, steps=300, every=EVERY, dt=1e-3)


def _rotate_z(q):
    """The image of z under the unit quaternions q = (w, x, y, z)."""
    w, x, y, z = q.T
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)


def test_snapshots_are_those_of_one_uninterrupted_run(run):
    state, (frames, result) = run
    assert len(frames) == 4 and frames.status == "complete"
    np.testing.assert_array_equal(frames.step, [0, 100, 200, 300])
    np.testing.assert_allclose(frames.time, [0.0, 0.1, 0.2, 0.3])
    whole = sm.simulate(PARAMS, state, steps=300, dt=1e-3, record_every=EVERY, trajectory=True, chunk_steps=EVERY)
    for name in ("time", "kinetic_energy", "total_energy", "dissipated_energy", "trajectory_theta"):
        np.testing.assert_array_equal(result.series[name], whole.series[name], err_msg=name)
    np.testing.assert_array_equal(frames.theta, whole.series["trajectory_theta"])
    np.testing.assert_array_equal(frames.phi, whole.series["trajectory_phi"])
    np.testing.assert_array_equal(frames.v_phi[-1], np.asarray(whole.final_state.v_phi))
    np.testing.assert_array_equal(frames.v_theta[0], np.asarray(state.v_theta))
    np.testing.assert_allclose(frames.theta[0], np.asarray(state.theta), rtol=1e-14)
    np.testing.assert_array_equal(frames.theta[-1], np.asarray(whole.final_state.theta))
    assert not np.array_equal(frames.theta[0], frames.theta[-1])  # the disks did move


def test_gsd_holds_the_disks_on_the_sphere(run, tmp_path):
    _, (frames, _) = run
    path = tmp_path / "traj.gsd"
    write_gsd(path, frames, PARAMS)
    assert sorted(os.listdir(tmp_path)) == ["traj.gsd"]  # no temporary file left behind
    with gsd_hoomd.open(str(path), mode="r") as traj:
        assert len(traj) == len(frames)
        for k, frame in enumerate(traj):
            pos = np.asarray(frame.particles.position, np.float64)
            vel = np.asarray(frame.particles.velocity, np.float64)
            assert frame.particles.N == N and frame.configuration.step == frames.step[k]
            np.testing.assert_allclose(np.linalg.norm(pos, axis=1), 6.0, rtol=1e-6)
            theta, phi = frames.theta[k], frames.phi[k]
            expected = 6.0 * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
            np.testing.assert_allclose(pos, expected, atol=1e-5)
            np.testing.assert_allclose(np.sum(pos * vel, axis=1) / 6.0, 0.0, atol=1e-5)  # tangent
            np.testing.assert_allclose(np.linalg.norm(vel, axis=1), np.hypot(frames.v_theta[k], frames.v_phi[k]),
                                       rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(_rotate_z(np.asarray(frame.particles.orientation, np.float64)), pos / 6.0,
                                       atol=1e-5)
            np.testing.assert_allclose(frame.particles.diameter, 1.0)
            assert list(frame.particles.types) == ["A"] and np.all(frame.particles.typeid == 0)
            box = frame.configuration.box
            assert frame.configuration.dimensions == 3 and min(box[:3]) >= 2 * 6.0 + 1.0
            assert float(frame.log["sphere_md/time"][0]) == pytest.approx(frames.time[k])


def test_strip_bidisperse_and_inactive(tmp_path):
    params = sm.Params(radius=8.0, flat=True)
    rng = np.random.default_rng(0)
    n = 12
    theta = np.pi / 2 + rng.uniform(-0.5, 0.5, n) * float(params.latitude)
    phi = rng.uniform(0, 2 * np.pi, (2, n))
    diameter = np.where(np.arange(n) % 3 == 0, 1.4, 1.0)
    active = np.arange(n) != 5
    frames = Frames(time=np.array([0.0, 1.0]), step=np.array([0, 1000]), theta=np.stack([theta, theta]), phi=phi,
                    v_theta=np.ones((2, n)), v_phi=np.zeros((2, n)), active=active, diameter=diameter,
                    mass=diameter**2)
    path = tmp_path / "strip.gsd"
    write_gsd(path, frames, params)
    with gsd_hoomd.open(str(path), mode="r") as traj:
        frame = traj[1]
        keep = active
        assert frame.particles.N == n - 1 and frame.configuration.dimensions == 2
        assert list(frame.particles.types) == ["A", "B"]
        np.testing.assert_array_equal(frame.particles.typeid, (diameter[keep] > 1.2).astype(int))
        np.testing.assert_allclose(frame.particles.diameter, diameter[keep])
        pos = np.asarray(frame.particles.position, np.float64)
        period = 2 * math.pi * 8.0
        assert frame.configuration.box[0] == pytest.approx(period, rel=1e-6)
        assert np.all(np.abs(pos[:, 0]) <= period / 2) and np.all(pos[:, 2] == 0)
        x = np.mod(8.0 * phi[1][keep] + period / 2, period) - period / 2
        np.testing.assert_allclose(pos[:, 0], x, atol=1e-5)
        np.testing.assert_allclose(pos[:, 1], 8.0 * (np.pi / 2 - theta[keep]), atol=1e-5)
        np.testing.assert_allclose(frame.particles.velocity, np.tile([0.0, -1.0, 0.0], (n - 1, 1)))


def test_atomic_write_keeps_the_old_file_on_failure(run, tmp_path):
    _, (frames, _) = run
    path = tmp_path / "traj.gsd"
    write_gsd(path, frames, PARAMS)
    before = path.read_bytes()
    broken = Frames(**{**frames.__dict__, "phi": frames.phi[:2]})  # fewer rows than frames: fails mid-write
    with pytest.raises(IndexError):
        write_gsd(path, broken, PARAMS)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["traj.gsd"]


def test_from_a_run_file_with_trajectory(run, tmp_path):
    _, (frames, result) = run
    nc = tmp_path / "run.nc"
    sm.write_netcdf(sm.to_xarray(result), nc)
    from_file = frames_from_dataset(nc)
    from_result = frames_from_result(result)
    for got in (from_file, from_result):
        np.testing.assert_array_equal(got.step, frames.step)
        np.testing.assert_allclose(got.theta, frames.theta)
        # the recorded velocities are the run's own at each record (simulate_trajectory's checkpoints)
        np.testing.assert_allclose(got.v_theta, frames.v_theta, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got.v_phi, frames.v_phi, rtol=1e-12, atol=1e-12)
    write_gsd(tmp_path / "f.gsd", from_file, PARAMS)
    with gsd_hoomd.open(str(tmp_path / "f.gsd"), mode="r") as traj:
        assert len(traj) == 4
        np.testing.assert_allclose(np.linalg.norm(traj[3].particles.position, axis=1), 6.0, rtol=1e-6)
