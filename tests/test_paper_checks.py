"""The paper's checks (physics.md section 5; issue 2, item 3), through sphere_md.studies.checks, in float64.

(a) non-interacting disks fall to the bottom parallel and rest against it (and, launched along the parallel,
    lose their meridional motion while L_z is conserved, resting where the wall balances gravity and the
    connection term);
(b) a head-on pair on the equator (gravity off) rebounds with the analytic e = exp(-beta t_c) within 1 %,
    stays on the equator and conserves L_z (the later meetings, KE falling by e^2 at each: the script);
(c) the flat limit: one disk bouncing in bands of width 10 d on spheres of R = 20, 80, 320 follows the flat
    strip ever more closely, the error falling at least like 1/R.
The full-size versions (longer runs, smaller dt) are in experiments/validation/paper_checks.py.
"""

import math

import numpy as np
import pytest

import sphere_md as sm
from sphere_md.params import pair_restitution, theta_bounds
from sphere_md.studies import checks


# ------------------------------------------------------------------------------------------- (a) the fall
@pytest.fixture(scope="module")
def fall_at_rest():
    return checks.check_fall(duration=120.0, dt=1e-3)


def test_fall_comes_to_rest_on_the_bottom_parallel(fall_at_rest):
    ds = fall_at_rest
    print(f"fall: KE_end = {ds.attrs['final_kinetic_energy']:.3g}, offset = {ds.attrs['max_theta_offset_d']:.3g} d")
    assert ds.kinetic_energy.values.max() > 1.0  # they really fell (PE -> KE), then the wall dashpot took it
    assert ds.attrs["final_kinetic_energy"] < 1e-8
    assert ds.attrs["max_theta_offset_d"] < 1e-3  # |theta - theta_rest| < 1e-3 d / R (the issue)
    assert ds.attrs["max_theta_offset_d"] < 1e-5  # and tight enough to see the compression g sin / K_n = 3.5e-4 d
    assert np.all(ds.n_contacts.values == 0)  # the disks never met
    # the resting angle is below the contact angle by the spring's compression g sin(theta) / K_n
    _, theta_bot = theta_bounds(sm.Params())
    touch = float(theta_bot) - 0.5 / 10.0
    assert ds.attrs["resting_theta"] - touch == pytest.approx(math.sin(touch) / 2000.0 / 10.0, rel=1e-3)
    # mechanical energy only goes down (up to the integration error), and all it lost is in the audit
    e, w = ds.total_energy.values, ds.dissipated_energy.values
    assert np.all(np.diff(e) <= 1e-5 * w[-1])
    assert np.all(np.diff(w) >= 0)
    assert np.abs(e + w - e[0]).max() <= 1e-3 * w[-1]


def test_fall_with_a_longitudinal_speed_keeps_L_z():
    """Released with v_phi = 1 (below the ~2.7 that lifts a disk off the bottom parallel at R = 10)."""
    ds = checks.check_fall(duration=120.0, dt=1e-3, speed_phi=1.0)
    print(f"fall with v_phi = 1: meridional KE_end = {ds.attrs['final_meridional_kinetic_energy']:.3g}, "
          f"L_z change {ds.attrs['max_angular_momentum_z_change']:.3g}, offset {ds.attrs['max_theta_offset_d']:.3g} d")
    assert abs(ds.attrs["angular_momentum_z_initial"]) > 10
    assert np.all(ds.n_contacts.values == 0)  # the disks never met (shear would change L_z)
    assert ds.attrs["max_angular_momentum_z_change"] < 1e-9
    assert ds.attrs["final_meridional_kinetic_energy"] < 1e-8
    # the motion along the parallel is kept (frictionless walls): KE ends at the rigid-rotation part
    assert ds.kinetic_energy.values[-1] > 1.0
    # each disk rests where K_n delta = g sin(theta) + w^2 cot(theta) / R (the connection term, w from L_z):
    # the tolerance is 1e-3 d; at KE < 1e-8 the disks are within sqrt(2 KE / K_n) ~ 3e-6 d of rest,
    # so 1e-5 d resolves the connection term's shift (w^2 / (R K_n) ~ 7e-5 d)
    assert ds.attrs["max_theta_offset_d"] < 1e-5
    # negative control: the resting angle without the connection term is measurably elsewhere
    without = checks.resting_theta(sm.Params())
    assert np.max(np.abs(ds.theta.values - without)) * 10.0 > 3e-5


# --------------------------------------------------------------------------------------- (b) the head-on pair
@pytest.fixture(scope="module")
def head_on():
    return checks.check_head_on(dt=1e-4, meetings=1)


def test_head_on_restitution_matches_the_analytic_value(head_on):
    ds = head_on
    e = float(pair_restitution(sm.Params()))
    ratio = float(ds.attrs["speed_ratio_first"])
    print(f"head-on: rebound/impact speed = {ratio:.5f}, analytic e = {e:.5f}, "
          f"relative difference {ratio / e - 1:+.3%}")
    assert e == pytest.approx(0.26, abs=0.01)  # the paper's numbers: beta = 25, omega0 = 63.2
    assert abs(ratio / e - 1) < 0.01


def test_head_on_pair_stays_on_the_equator(head_on):
    ds = head_on
    assert ds.attrs["meetings"] == 1
    assert ds.attrs["max_theta_deviation"] < 1e-9
    assert ds.attrs["max_angular_momentum_z_change"] < 1e-12
    # the KE lost is the dashpot's work, and the pair rebounds with e^2 of its KE
    ke = ds.kinetic_energy.values
    w = ds.dissipated_energy.values
    assert w[-1] == pytest.approx(ke[0] - ke[-1], rel=1e-4)
    assert ke[-1] / ke[0] == pytest.approx(ds.attrs["analytic_restitution"] ** 2, rel=0.02)


# --------------------------------------------------------------------------------------- (c) the flat limit
def test_flat_limit_error_falls_at_least_like_one_over_r():
    ds = checks.check_flat_limit(radii=(20.0, 80.0, 320.0), duration=20.0, dt=1e-3)
    errors = ds.error.values
    print(f"flat limit: errors {errors} at R = {ds.radius.values}, slope {ds.attrs['slope']:.3f}")
    assert np.all(ds.strip_dissipated_energy.values > 0)  # the disk bounced on the walls
    assert np.all(np.diff(errors) < 0)
    assert ds.attrs["slope"] <= -1.0
    # each quadrupling of R at least quarters the error (1/R), pair by pair
    assert np.all(errors[1:] / errors[:-1] <= 0.25)
