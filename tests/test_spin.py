"""Disk spin and the Cundall-Strack tangential spring (issue 9; sphere_md.rotation), float64.

References that can fail: the exact conservation of L_z = orbital + spin with frictionless walls (the lever
arm R tan(s / 2R) and the drift about J make it exact to round-off); the energy audit with springs;
the analytic tangential restitution of the linear spring in a sticking collision, cos(pi sqrt(3 k_t / k_n))
for equal disks (omega_t^2 = k_t (2/m + 2 l^2 / I) = 6 k_t / m, omega_n^2 = 2 k_n / m, t_c = pi / omega_n);
a spinning disk on a frictional parallel ends up rolling without slipping.
"""

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import pytest

from sphere_md.initial import random_state
from sphere_md.params import Params, theta_bounds
from sphere_md.simulation import resolve_pairs, simulate
from sphere_md.state import make_state


@pytest.fixture(scope="module")
def spinning_gas():
    params = Params(radius=5.0, spin=True, k_t=500.0, mu=0.45, gamma_s=25.0, wall_friction=0.0)
    state = random_state(params, 60, seed=1, speed=2.0)
    state = dataclasses.replace(state, omega=jnp.asarray(np.random.default_rng(0).normal(0.0, 2.0, state.n)))
    result = simulate(params, state, dt=2e-4, steps=3000, record_every=150, pairs="auto")
    return params, result


def test_total_angular_momentum_is_conserved_with_spin_and_all_friction(spinning_gas):
    """Issue item 2: L_z (orbital + spin) to 1e-9 with frictionless walls and every contact force on."""
    _, result = spinning_gas
    s = result.series
    assert result.status == "complete" and result.options["pairs"] == "neighbor"
    assert np.max(s["n_contacts"]) > 0 and s["dissipated_energy"][-1] > 1.0
    spin_part = s["kinetic_energy_spin"]
    assert spin_part[0] > 1.0 and abs(spin_part[-1] - spin_part[0]) > 0.05 * spin_part[0]   # spins exchanged
    lz = s["angular_momentum_z"]
    drift = np.max(np.abs(lz - lz[0])) / np.max(np.abs(lz))
    print(f"L_z drift {drift:.3g}")
    assert drift < 1e-9


def test_energy_audit_with_springs_and_spin(spinning_gas):
    """KE + KE_spin + PE (springs included) + dissipated work stays constant to the integration error."""
    _, result = spinning_gas
    s = result.series
    total = s["total_energy"] + s["dissipated_energy"]
    assert np.allclose(s["total_energy"], s["kinetic_energy"] + s["kinetic_energy_spin"] + s["potential_energy"])
    residual = np.max(np.abs(total - total[0])) / (s["total_energy"][0] + s["dissipated_energy"][-1])
    print(f"audit residual {residual:.3g}")
    assert residual < 2e-3
    assert np.all(np.diff(s["dissipated_energy"]) >= -1e-12)


def _separation_normal(rel_pos, rel_vel, d):
    """Unit line of centres when a pair flying apart at rel_vel was last at distance d (flat)."""
    a = rel_vel @ rel_vel
    b = 2 * rel_pos @ rel_vel
    c = rel_pos @ rel_pos - d * d
    tau = (b + math.sqrt(b * b - 4 * a * c)) / (2 * a)            # time since the separation
    r = rel_pos - tau * rel_vel
    return r / np.linalg.norm(r)


def test_oblique_collision_tangential_restitution_matches_the_linear_spring():
    """Issue item 1b: sticking contact (mu large, no damping): v_t'/v_t = cos(pi sqrt(3 k_t / k_n)) within 2 %."""
    k_n, k_t = 2000.0, 500.0
    params = Params(radius=50.0, flat=True, spin=True, k_t=k_t, k_n=k_n, mu=1e6, gamma_n=0.0, gamma_s=0.0,
                    gravity=0.0)
    # Two disks just touching across the strip's middle: line of centres along x, normal speed 0.2, slip 0.4.
    v_n, v_t = 0.2, 0.4
    x = np.array([10.0, 11.0])
    y = np.array([0.0, 0.0])
    theta = np.pi / 2 - y / params.radius
    phi = x / params.radius
    vx = np.array([v_n / 2, -v_n / 2])
    vy = np.array([v_t / 2, -v_t / 2])
    state = make_state(theta, phi, -vy, vx, omega=np.zeros(2))
    result = simulate(params, state, dt=2e-5, steps=3000, record_every=3000, pairs="neighbor")
    final = result.final_state
    radius = float(params.radius)
    pos = np.stack([radius * np.asarray(final.phi), radius * (np.pi / 2 - np.asarray(final.theta))], 1)
    vel = np.stack([np.asarray(final.v_phi), -np.asarray(final.v_theta)], 1)
    rel_pos, rel_vel = pos[0] - pos[1], vel[0] - vel[1]
    normal = _separation_normal(rel_pos, rel_vel, 1.0)              # from j = 1 to i = 0
    t_ij = -normal                                                  # at i, towards j
    b = np.array([-t_ij[1], t_ij[0]])
    omega = np.asarray(final.omega)
    slip_after = rel_vel @ b + 0.5 * (omega[0] + omega[1])
    b0 = np.array([0.0, 1.0])                                       # t_ij = +x at the start
    slip_before = np.array([vx[0] - vx[1], vy[0] - vy[1]]) @ b0
    ratio = slip_after / slip_before
    expected = math.cos(math.pi * math.sqrt(3 * k_t / k_n))
    print(f"tangential restitution {ratio:.5f}, analytic {expected:.5f}")
    assert result.series["n_contacts"][-1] == 0
    assert abs(ratio - expected) < 0.02 * abs(expected)


def test_spinning_disk_on_a_frictional_parallel_ends_up_rolling():
    """Issue item 1a: slip v_phi + omega d/2 at the bottom wall decays to zero; the disk then rolls."""
    params = Params(radius=8.0, spin=True, wall_friction=0.5, k_t=0.0)
    _, theta_bot = theta_bounds(params)
    theta = float(theta_bot) - 0.5 / float(params.radius)
    state = make_state(np.array([theta]), np.array([0.0]), np.array([0.0]), np.array([0.0]), omega=np.array([4.0]))
    result = simulate(params, state, dt=5e-4, steps=8000, record_every=8000, pairs="neighbor")
    final = result.final_state
    v_phi, omega = float(final.v_phi[0]), float(final.omega[0])
    slip = v_phi + 0.5 * omega
    print(f"v_phi {v_phi:.5f}, omega d/2 {0.5 * omega:.5f}, slip {slip:.3g}")
    assert abs(v_phi) > 0.3                       # it rolls (I/(I + m r^2) = 1/3 of the spin's rim speed)
    assert abs(slip) < 1e-4 * 2.0


def test_spin_needs_the_neighbor_list():
    assert resolve_pairs("auto", 2, spin=True) == "neighbor"
    with pytest.raises(ValueError, match="neighbor list"):
        resolve_pairs("all", 100, spin=True)


def test_cli_spin_run_writes_the_spins_and_refuses_what_it_cannot_do(tmp_path):
    import xarray as xr
    from cli_helpers import invoke

    out = tmp_path / "spin.nc"
    code, stderr = invoke(["run", "--out", str(out), "--no-progress", "--n", "20", "--radius", "4", "--spin",
                           "--k-t", "500", "--wall-friction", "0.3", "--steps", "200", "--record-every", "50"])
    assert code == 0, stderr
    with xr.open_dataset(out) as ds:
        assert int(ds.attrs["spin"]) == 1 and float(ds.attrs["k_t"]) == 500.0 and ds.attrs["pairs"] == "neighbor"
        assert ds["omega"].shape == (20,) and "kinetic_energy_spin" in ds
        np.testing.assert_allclose(ds.total_energy, ds.kinetic_energy + ds.kinetic_energy_spin + ds.potential_energy,
                                   rtol=1e-5)
    for extra, words in ((["--integrator", "gear"], "verlet only"), (["--pairs", "all"], "neighbor list"),
                         (["--k-t", "-1"], "--k-t")):
        bad = tmp_path / "bad.nc"
        code, stderr = invoke(["run", "--out", str(bad), "--no-progress", "--spin", "--steps", "10", *extra])
        assert code == 2 and words in stderr and not bad.exists(), stderr
    code, stderr = invoke(["run", "--out", str(tmp_path / "x.nc"), "--no-progress", "--k-t", "5"])
    assert code == 2 and "only with --spin" in stderr
