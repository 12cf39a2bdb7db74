"""The unequal-speed head-on collision on the equator (sphere_md.studies.collision): the paper's Fig. 4, quantified."""

import json
import math

import numpy as np
import pytest
import xarray as xr

from sphere_md.params import Params, pair_contact_time, pair_restitution
from sphere_md.studies.collision import collision_table, head_on_unequal

DTS = (1e-4, 5e-5)
RADIUS = 3.0
SPEEDS = (1.5, 0.5)


@pytest.fixture(scope="module")
def runs():
    """{(dt, flat): result} for the paper's law, R = 3, speeds 1.5 and 0.5."""
    return {(dt, flat): head_on_unequal(radius=RADIUS, speeds=SPEEDS, dt=dt, flat=flat)
            for dt in DTS for flat in (False, True)}


def test_ratio_converges_to_e_squared(runs):
    e2 = float(pair_restitution(Params())) ** 2
    coarse, fine = runs[(DTS[0], False)], runs[(DTS[1], False)]
    print(f"\ne^2 = {e2:.10f}")
    for r in (coarse, fine):
        print(f"dt = {r['dt']:g}: relative_ratio = {r['relative_ratio']:.10f}, ratio_error = {r['ratio_error']:.3e}, "
              f"N = {r['contact_steps']}, corrected = {r['ratio_error_corrected']:.3e}")
        assert r["restitution"] ** 2 == pytest.approx(e2, rel=1e-12)
        assert r["ratio_error"] == pytest.approx(r["relative_ratio"] - e2, abs=1e-15)
    assert abs(coarse["ratio_error"]) < 5e-3
    assert abs(fine["ratio_error"]) < abs(coarse["ratio_error"])
    # The first-order error is that of a contact lasting N dt instead of t_c (N whole steps, the contact
    # starting mid-step); less that prediction, what is left falls at second order.
    t_c = float(pair_contact_time(Params()))
    for r in (coarse, fine):
        assert r["contact_steps"] == math.floor(0.5 + t_c / r["dt"])
        assert abs(r["ratio_error_corrected"]) < 0.05 * abs(r["ratio_error"])
    assert abs(fine["ratio_error_corrected"]) < 0.4 * abs(coarse["ratio_error_corrected"])


def test_stays_on_equator_and_conserves_angular_momentum(runs):
    for dt in DTS:
        r = runs[(dt, False)]
        assert r["max_theta_deviation"] < 1e-12
        l_before, l_after = np.array(r["angular_momentum_before"]), np.array(r["angular_momentum_after"])
        assert l_before[2] == pytest.approx(RADIUS * (SPEEDS[0] - SPEEDS[1]), rel=1e-14)
        assert np.all(np.abs(l_before[:2]) < 1e-12) and np.all(np.abs(l_after[:2]) < 1e-12)
        assert r["angular_momentum_change"] < 1e-10


def test_momentum_along_equator_and_energy(runs):
    for r in runs.values():
        total_mass = 2.0
        assert r["kinetic_energy_cm"] == pytest.approx(0.25, rel=1e-14)   # V = (1.5 - 0.5) / 2
        assert r["kinetic_energy_rel"] == pytest.approx(1.0, rel=1e-14)   # mu = 1/2, u0 - u1 = 2
        assert r["kinetic_energy_before"] == pytest.approx(1.25, rel=1e-12)
        # the momentum along the equator after the contact, L_z / R, carries the same KE_cm
        p_after = r["angular_momentum_after"][2] / RADIUS
        assert p_after**2 / (2 * total_mass) == pytest.approx(r["kinetic_energy_cm"], rel=1e-10)
        assert r["kinetic_energy_cm"] < r["kinetic_energy_after"] < r["kinetic_energy_before"]
        assert r["gained_energy"] < 0
        assert r["gained_vs_correct"] == pytest.approx(r["ratio_error"] * r["kinetic_energy_rel"], abs=1e-14)
        json.dumps(r)


def test_strip_gives_the_same_collision(runs):
    for dt in DTS:
        sphere, strip = runs[(dt, False)], runs[(dt, True)]
        assert strip["flat"] and not sphere["flat"]
        difference = abs(sphere["kinetic_energy_after"] - strip["kinetic_energy_after"]) / strip["kinetic_energy_after"]
        print(f"\ndt = {dt:g}: sphere vs strip KE_after relative difference {difference:.2e}")
        assert difference < 1e-9
        assert strip["contact_steps"] == sphere["contact_steps"]
        assert strip["max_theta_deviation"] == 0.0
        assert strip["angular_momentum_before"] == [0.0, 0.0, pytest.approx(RADIUS * (SPEEDS[0] - SPEEDS[1]))]
        assert strip["angular_momentum_change"] < 1e-10


def test_restitution_follows_gamma_n(runs):
    params = Params(gamma_n=10.0)
    r = head_on_unequal(radius=RADIUS, speeds=SPEEDS, dt=DTS[0], params=params)
    e2 = float(pair_restitution(params)) ** 2
    print(f"\ngamma_n = 10: e^2 = {e2:.6f}, relative_ratio = {r['relative_ratio']:.6f}")
    assert e2 > 0.3
    assert abs(r["relative_ratio"] - e2) < 5e-3
    assert abs(r["relative_ratio"] - runs[(DTS[0], False)]["relative_ratio"]) > 0.2


def test_collision_table_round_trips_netcdf(runs, tmp_path):
    ds = collision_table(dts=DTS, radius=RADIUS, speeds=SPEEDS)
    assert ds.attrs["converging"] == 1 and ds.attrs["converging_corrected"] == 1
    assert ds.attrs["e_squared"] == pytest.approx(ds.attrs["restitution"] ** 2)
    for name in ("relative_ratio", "ratio_error", "kinetic_energy_after", "max_theta_deviation",
                 "angular_momentum_change", "strip_relative_ratio", "sphere_minus_strip"):
        assert ds[name].dims == ("dt",)
        assert ds[name].attrs["units"] and ds[name].attrs["long_name"]
    np.testing.assert_allclose(ds["relative_ratio"].values, [runs[(dt, False)]["relative_ratio"] for dt in DTS],
                               rtol=1e-12)
    assert np.all(np.abs(ds["sphere_minus_strip"].values) < 1e-9)
    path = tmp_path / "collision.nc"
    ds.to_netcdf(path)
    with xr.open_dataset(path) as back:
        xr.testing.assert_identical(back.load(), ds)
