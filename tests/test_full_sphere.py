"""The whole sphere (--surface sphere-full, issue 20): disks across both poles, no walls, all of L conserved.

Float64.  The full-size checks of the issue (N = 200, 20 000 steps and its dt / 2) are
experiments/validation/whole_sphere.py (docs/results/whole_sphere.json); here the same checks run on a shorter
horizon.
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
import xarray as xr

import sphere_md as sm
from sphere_md import defects
from sphere_md.cli import main
from sphere_md.surfaces import SURFACES, FullSphere

jax.config.update("jax_enable_x64", True)

RADIUS = 6.0
CONSERVATIVE = dict(surface_name="sphere-full", radius=RADIUS, gravity=0.0, gamma_n=0.0, gamma_s=0.0, mu=0.0)


def _embedded(theta, phi):
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def test_the_whole_sphere_is_registered_and_has_no_walls():
    params = sm.Params(surface_name="sphere-full")
    assert SURFACES["sphere-full"] is FullSphere and isinstance(params.surface, FullSphere)
    assert not params.surface.walls and not params.surface.gear_coordinates and not params.flat
    with pytest.raises(ValueError, match="contradicts"):
        sm.Params(surface_name="sphere-full", flat=True)
    # distinct pytree structures: jax 0.10.1 compares custom nodes without their classes, so without the static
    # name a jitted function of surfaces could run one surface's program on another's (sphere_md.surfaces.sphere)
    structures = [jax.tree_util.tree_structure(cls(5.0)) for cls in SURFACES.values()]
    assert all(a != b for k, a in enumerate(structures) for b in structures[k + 1:])


def test_a_disk_on_a_meridian_returns_to_its_start_through_both_poles():
    """Gravity off: one disk launched along a meridian at speed v is back after 2 pi R / v, to 1e-9 R, having
    passed the north and the south pole (dt such that 2 pi R / (v dt) is an integer)."""
    speed, steps = 2.0, 12000
    dt = 2 * math.pi * RADIUS / (speed * steps)
    params = sm.Params(surface_name="sphere-full", radius=RADIUS, gravity=0.0)
    state = sm.make_state([1.1], [0.4], [-speed], [0.0], dtype=np.float64)     # moving north
    result = sm.simulate(params, state, steps=steps, dt=dt, record_every=steps // 24, pairs="all",
                         trajectory=True)
    assert result.status == "complete"
    start = _embedded(1.1, 0.4)
    final = result.final_state
    end = _embedded(float(final.theta[0]), float(final.phi[0]))
    assert np.linalg.norm(end - start) < 1e-9
    theta = np.asarray(result.series["trajectory_theta"])[:, 0]
    assert theta.min() < 0.3 and theta.max() > math.pi - 0.3      # near both poles on the way
    assert abs(float(np.hypot(final.v_theta[0], final.v_phi[0])) - speed) < 1e-9


def _conservative(dt, steps, n=200, seed=1):
    params = sm.Params(**CONSERVATIVE)
    state = sm.random_state(params, n=n, seed=seed, speed=2.0)
    return params, sm.simulate(params, state, steps=steps, dt=dt, record_every=steps // 150, pairs="neighbor",
                               trajectory=True)


@pytest.fixture(scope="module")
def conservative_runs():
    return _conservative(1e-3, 1500), _conservative(5e-4, 3000)


def test_a_conservative_run_keeps_energy_and_all_three_components_of_l(conservative_runs):
    (params, coarse), (_, fine) = conservative_runs
    residuals = []
    for result in (coarse, fine):
        assert result.status == "complete"
        s = result.series
        deviation = np.abs(s["kinetic_energy"] + s["potential_energy"] - s["kinetic_energy"][0]
                           - s["potential_energy"][0]) / np.max(s["kinetic_energy"])
        assert np.max(deviation) < 1e-3
        # the RMS over 150 records: the largest deviation is one collision's, whose phase against the steps is
        # random (its ratio at dt / 2 scatters from 2 to 6 over seeds), the RMS averages ~ 100 of them
        residuals.append(float(np.sqrt(np.mean(deviation ** 2))))
        state = result.final_state
        speeds = np.hypot(np.asarray(state.v_theta), np.asarray(state.v_phi))
        scale = float(np.sum(np.asarray(state.mass) * RADIUS * speeds))
        momentum = np.asarray(s["angular_momentum"])
        assert momentum.shape == (len(s["time"]), 3)
        assert np.max(np.abs(momentum - momentum[0])) < 1e-10 * scale
        assert np.allclose(s["angular_momentum_z"], momentum[:, 2], rtol=0, atol=1e-10 * scale)
        assert np.max(s["n_contacts"]) > 5                 # the run has collisions to get wrong
    assert 2.8 < residuals[0] / residuals[1] < 7.0          # second order: a missing term would not shrink
    # disks really cross the polar caps (where a (theta, phi) code breaks down)
    theta = np.asarray(coarse.series["trajectory_theta"])
    polar = np.any(np.minimum(theta, math.pi - theta) < 0.2, axis=0)
    assert np.sum(polar) >= 5


def test_the_listed_contacts_are_all_contacts_at_every_record(conservative_runs):
    """A pair the cells missed (at a pole, say) conserves energy and L: only the contact set catches it.  The
    run's n_contacts (the neighbor list's) equals a brute-force count at every recorded position."""
    (params, result), _ = conservative_runs
    theta = np.asarray(result.series["trajectory_theta"])
    phi = np.asarray(result.series["trajectory_phi"])
    for k in range(theta.shape[0]):
        n = _embedded(theta[k], phi[k])
        s = RADIUS * np.arccos(np.clip(n @ n.T, -1.0, 1.0))
        brute = int(np.sum(np.triu(s < 1.0, 1)))
        assert int(result.series["n_contacts"][k]) == brute, k


def test_gear_is_refused_on_the_whole_sphere(tmp_path, capsys):
    params = sm.Params(surface_name="sphere-full", radius=RADIUS)
    state = sm.random_state(params, n=10, seed=0)
    with pytest.raises(ValueError, match="poles"):
        sm.simulate(params, state, steps=10, dt=1e-3, integrator="gear")
    code = main(["run", "--surface", "sphere-full", "--integrator", "gear", "--n", "10", "--steps", "10",
                 "--out", str(tmp_path / "g.nc"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "verlet" in err[0]
    assert not (tmp_path / "g.nc").exists()


def test_zero_momentum_removes_all_of_l_and_the_rotation_energy_of_a_rigid_rotation():
    params = sm.Params(**CONSERVATIVE)
    state = sm.random_state(params, n=80, seed=2, speed=1.5, zero_momentum=True)
    n, _ = params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)
    momentum = np.asarray(params.surface.extra_observables(state)["angular_momentum"])
    assert np.linalg.norm(momentum) < 1e-10 * 80 * RADIUS * 1.5
    assert float(sm.kinetic_energy_rotation(state, params)) < 1e-20
    rms = np.sqrt(np.mean(np.asarray(state.v_theta) ** 2 + np.asarray(state.v_phi) ** 2))
    assert abs(rms - 1.5) < 1e-12
    # a rigid rotation omega x R n: all of its KE is rotation energy
    omega = np.array([0.3, -0.2, 0.5])
    n = np.asarray(n)
    velocity = RADIUS * np.cross(omega, n)
    e_theta, e_phi = (np.asarray(x) for x in params.surface.frame(jax.numpy.asarray(n)))
    rigid = sm.make_state(state.theta, state.phi, np.sum(velocity * e_theta, -1), np.sum(velocity * e_phi, -1),
                          dtype=np.float64)
    assert math.isclose(float(sm.kinetic_energy_rotation(rigid, params)), float(sm.kinetic_energy(rigid)),
                        rel_tol=1e-12)


def test_the_defect_analysis_on_a_whole_sphere_packing():
    """A relaxed packing at area fraction 0.8 on the whole sphere: analysis.defects' 5- and 7-fold lists equal
    sphere_md.defects' (Delaunay: the convex hull), and the charge sum is 12."""
    radius = 5.0
    n = int(0.8 * 16 * radius**2)       # N pi d^2 / 4 = 0.8 * 4 pi R^2
    params = sm.Params(surface_name="sphere-full", radius=radius)
    state = sm.random_state(params, n=n, seed=0, dtype=np.float64)
    points = _embedded(np.asarray(state.theta), np.asarray(state.phi))
    lists = defects.defect_lists(points)
    assert defects.total_charge(points) == 12
    ds = sm.analysis.defects(state, params)
    z = ds["voronoi_neighbors"].values
    assert np.array_equal(np.flatnonzero(z == 5), lists["fivefold"])
    assert np.array_equal(np.flatnonzero(z == 7), lists["sevenfold"])
    assert int(ds["n_interior"]) == n and int(ds["charge"]) == 12      # no wall layer on a closed surface
    assert 0 < len(lists["fivefold"]) < n / 2


def test_the_cli_writes_the_angular_momentum_and_no_latitude(tmp_path):
    out = tmp_path / "full.nc"
    assert main(["run", "--surface", "sphere-full", "--radius", "5", "--n", "30", "--steps", "300",
                 "--record-every", "100", "--gravity", "0", "--out", str(out), "--no-progress"]) == 0
    with xr.open_dataset(out) as ds:
        assert ds.attrs["surface"] == "sphere-full" and ds.attrs["latitude"] == "none"
        assert ds["angular_momentum"].dims == ("time", "component") and ds.sizes["component"] == 3
    sweep = tmp_path / "sweep.nc"
    assert main(["sweep", "--surface", "sphere-full", "--radii", "4,5", "--n", "20", "--replicas", "2",
                 "--steps", "200", "--record-every", "100", "--out", str(sweep), "--no-progress"]) == 0
    with xr.open_dataset(sweep) as ds:
        assert ds["angular_momentum"].dims[-2:] == ("time", "component")
