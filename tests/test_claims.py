"""The claims report's machinery on synthetic data: the KE split, every row type's three verdicts, the checks.

Each synthetic table is built so that the verdict is known in advance (a trend with a chosen slope, a plateau
with a chosen constant, an energy that does or does not rise); the tests assert that the computed verdict
follows the data, so a verdict typed into the report, or one computed from the wrong quantity, fails here.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr

from sphere_md.studies import claims, evaluate, judge, plan, report

T = np.linspace(0.0, 60.0, 241)


def synthetic_table(study, value_dim, values, *, replicas=8, peak=lambda v: 100.0, plateau=lambda v: 0.0,
                    late_noise=0.0, peak_noise=0.05, mech_rise=0.0, seed=0, column="none", n_disks=None,
                    ke0=None):
    """A table whose members rise to ``peak(value)`` at t = 5, then decay as exp(-t / 2) onto ``plateau(value)``.

    The interacting KE is the whole KE; PE falls by what the KE gained so that E_mech = E(0) + mech_rise x peak t / T.
    """
    rng = np.random.default_rng(seed)
    columns = {name: [] for name in claims.TABLE_SERIES}
    ident = {k: [] for k in ("value", "radius", "n_disks", "replica", "seed", "status")}
    for value in values:
        for rep in range(replicas):
            p = peak(value) * np.exp(peak_noise * rng.standard_normal())
            c = plateau(value) * np.exp(late_noise * rng.standard_normal()) if plateau(value) else 0.0
            k0 = 0.1 * p if ke0 is None else ke0
            rise = k0 + (p - k0) * np.clip(T / 5.0, 0, 1)
            decay = c + (p - c) * np.exp(-(T - 5.0) / 2.0)
            ke = np.where(T <= 5.0, rise, decay)
            pe = 1000.0 - (ke - k0) + mech_rise * p * T / T[-1]
            series = dict(kinetic_energy=ke, potential_energy=pe, dissipated_energy=np.zeros_like(T),
                          injected_energy=np.zeros_like(T), rotation=np.zeros_like(T), free=np.zeros_like(T),
                          interacting=ke, n_free=np.zeros_like(T))
            for name in claims.TABLE_SERIES:
                columns[name].append(series[name])
            n = n_disks(value) if n_disks else (int(value) if value_dim == "n" else 100)
            for k, v in dict(value=float(value), radius=float(value) if value_dim == "radius" else 10.0, n_disks=n,
                             replica=rep, seed=rep, status="complete").items():
                ident[k].append(v)
    data = {name: (("member", "time"), np.asarray(v)) for name, v in columns.items()}
    data.update({k: ("member", np.asarray(v, dtype=object if k == "status" else None)) for k, v in ident.items()})
    grid = dict(plan.TINY.signature(), ablations=[], readings=[])
    sig = json.dumps({"grid": grid, "study": study})
    return xr.Dataset(data, coords={"time": T}, attrs=dict(study=study, value_dim=value_dim, column=column,
                                                              reading="", reproduce_signature=sig, dt=1e-3))


def _rows(tables, checks=None):
    return evaluate.evaluate(tables, checks or {})["rows"]["none"]


# ------------------------------------------------------------------------------------------------ the split
def test_split_is_exact_and_classifies_disks():
    radius, latitude = 10.0, np.radians(45.0)
    n_records = 21
    time = np.linspace(0.0, 4.0, n_records)
    # disk 0 and 1 touch (0.9 d apart on the equator); disk 2 is alone and moves freely along the equator at
    # constant energy; disk 3 is alone but its speed jumps between two records (a collision the records missed)
    theta = np.full((n_records, 4), np.pi / 2)
    phi = np.zeros((n_records, 4))
    phi[:, 1] = 0.9 / radius
    phi[:, 2] = 1.5 + 0.1 * time / radius
    phi[:, 3] = 3.0
    v_theta = np.zeros((n_records, 4))
    v_phi = np.zeros((n_records, 4))
    v_phi[:, 0], v_phi[:, 1], v_phi[:, 2] = 0.3, -0.2, 0.1
    v_phi[:, 3] = np.where(time < 2.0, 0.5, 0.2)
    split = claims.split_kinetic_energy(theta, phi, v_theta, v_phi, active=np.ones(4, bool), diameter=1.0,
                                        mass=1.0, radius=radius, latitude=latitude, gravity=1.0, time=time)
    ke = 0.5 * np.sum(v_theta**2 + v_phi**2, -1)
    np.testing.assert_allclose(split["rotation"] + split["free"] + split["interacting"], ke, rtol=1e-12)
    # only disk 2 is free, at every record; disk 3's jump makes it interacting within FREE_WINDOW / 2 of t = 2
    assert split["n_free"].max() == 2 and split["n_free"].min() == 1
    # the jump lies between the records at t = 1.8 and 2.0: a window of +-1 holds both for t in [1.0, 2.8]
    half = plan.FREE_WINDOW / 2
    near_jump = (time - half <= 1.8 + 1e-9) & (time + half >= 2.0 - 1e-9)
    assert np.all(split["n_free"][near_jump] == 1) and np.all(split["n_free"][~near_jump] == 2)


def test_wall_contact_is_not_free():
    radius, latitude = 10.0, np.radians(45.0)
    time = np.linspace(0.0, 2.0, 9)
    theta = np.full((9, 1), np.pi / 2 + latitude - 0.4 / radius)  # 0.4 d from the bottom parallel: touching
    contacts = claims.contacts_per_record(theta, np.zeros((9, 1)), np.ones(1), radius, latitude)
    assert contacts.all()
    split = claims.split_kinetic_energy(theta, np.zeros((9, 1)), np.zeros((9, 1)), np.full((9, 1), 0.5),
                                        active=np.ones(1, bool), diameter=1.0, mass=1.0, radius=radius,
                                        latitude=latitude, gravity=1.0, time=time)
    assert np.all(split["n_free"] == 0)


def test_a_member_stopped_by_a_guard_is_split_and_counted():
    # records from the fault on are NaN (ensembles); the split must not fail, and the member is left out
    radius, latitude = 10.0, np.radians(45.0)
    time = np.linspace(0.0, 2.0, 9)
    theta = np.full((9, 2), np.pi / 2)
    phi = np.array([0.0, 1.0]) * np.ones((9, 1))
    v = np.full((9, 2), 0.1)
    theta[5:], phi[5:], v[5:] = np.nan, np.nan, np.nan
    split = claims.split_kinetic_energy(theta, phi, v, v, active=np.ones(2, bool), diameter=1.0, mass=1.0,
                                        radius=radius, latitude=latitude, gravity=1.0, time=time)
    assert np.all(np.isfinite(split["interacting"][:5])) and np.all(np.isnan(split["interacting"][5:]))
    table = synthetic_table("radius_latitude", "radius", (5.0, 10.0, 20.0), peak=lambda r: 100 / r)
    ke = table.kinetic_energy.values.copy()
    ke[0] = np.nan
    table["kinetic_energy"] = (("member", "time"), ke)
    status = table.status.values.copy()
    status[0] = "failed: non-finite position or velocity at step 10 (disk 0)"
    table["status"] = ("member", status)
    row = _rows({"radius_latitude": table})["peak_vs_radius_latitude"]
    assert row["n"] == 23 and row["n_failed_members"] == 1 and row["verdict"] == "supported"


def test_sweep_trajectory_velocities_give_the_kinetic_energy():
    import sphere_md as sm
    from sphere_md.sweeps import sweep

    ds = sweep(sm.Params(), [6.0], [10], replicas=2, steps=200, dt=1e-3, record_every=50, trajectory=True,
               zero_momentum=True)
    v2 = ds.trajectory_v_theta**2 + ds.trajectory_v_phi**2
    ke = 0.5 * (ds["mass"] * v2).sum("particle")
    np.testing.assert_allclose(ke.values, ds.kinetic_energy.values, rtol=1e-12)
    table = claims.member_table([ds], value_dim="radius", study="t")
    total = table.rotation + table.free + table.interacting
    np.testing.assert_allclose(total.values, table.kinetic_energy.values, rtol=1e-10)


# ----------------------------------------------------------------------------------------------- trend rows
@pytest.mark.parametrize("exponent, expected", [(-1.0, "supported"), (1.0, "contradicted"), (0.0, "inconclusive")])
def test_peak_vs_radius_follows_the_data(exponent, expected):
    values = (5.0, 10.0, 20.0, 40.0)
    noise = 0.05 if exponent else 0.8
    table = synthetic_table("radius_latitude", "radius", values, peak=lambda r: 100 * (r / 5) ** exponent,
                            peak_noise=noise)
    row = _rows({"radius_latitude": table})["peak_vs_radius_latitude"]
    assert row["verdict"] == expected, row
    if expected != "inconclusive":
        assert abs(row["slope"] - exponent) < 0.1


@pytest.mark.parametrize("exponent, expected", [(1.5, "supported"), (0.5, "contradicted")])
def test_peak_per_disk_is_not_the_total(exponent, expected):
    # total peak ~ N^exponent: the total always grows, per disk only if exponent > 1
    table = synthetic_table("number", "n", (50, 100, 200, 400), peak=lambda n: n ** exponent)
    rows = _rows({"number": table})
    assert rows["peak_vs_n_total"]["verdict"] == "supported"
    assert rows["peak_vs_n_per_disk"]["verdict"] == expected
    assert abs(rows["peak_vs_n_per_disk"]["slope"] - (exponent - 1)) < 0.1


def test_late_values_below_the_noise_floor_are_censored():
    # the plateau is zero at every R: late KE is pure decay, far below the float32 floor at R = 5, 10
    # the plateau is zero at R = 5, 10 (late KE: a decay far below the float32 floor) and grows with R beyond
    table = synthetic_table("radius_latitude", "radius", (5.0, 10.0, 20.0, 40.0),
                            plateau=lambda r: r / 10 if r >= 20 else 0.0, late_noise=0.1)
    row = _rows({"radius_latitude": table})["late_vs_radius_latitude"]
    assert row["n_censored"] == 16 and row["n"] == 16
    assert row["verdict"] == "contradicted" and abs(row["slope"] - 1.0) < 0.2


# ------------------------------------------------------------------------------------------------ mean rows
@pytest.mark.parametrize("rise, expected", [(0.05, "supported"), (-0.01, "contradicted")])
def test_mechanical_energy_rise_follows_the_data(rise, expected):
    tables = {name: synthetic_table(name, "radius", (5.0, 10.0), mech_rise=rise, seed=k)
              for k, name in enumerate(("radius_latitude", "radius_band_width", "radius_area_fraction"))}
    tables["number"] = synthetic_table("number", "n", (50, 100), mech_rise=rise)
    assert _rows(tables)["mech_grows"]["verdict"] == expected


def test_mechanical_energy_rise_inconclusive_when_straddling():
    tables = {}
    for k, name in enumerate(("radius_latitude", "radius_band_width", "radius_area_fraction", "number")):
        t = synthetic_table(name, "radius" if k < 3 else "n", (5.0, 10.0) if k < 3 else (50, 100), replicas=1)
        rises = np.array([0.0, 0.002]) if k % 2 == 0 else np.array([0.0005, 0.0015])
        pe = t.potential_energy.values.copy()
        for m in range(t.sizes["member"]):
            pe[m] += rises[m] * t.kinetic_energy.values[m].max() * T / T[-1]
        t["potential_energy"] = (("member", "time"), pe)
        tables[name] = t
    assert _rows(tables)["mech_grows"]["verdict"] == "inconclusive"


# --------------------------------------------------------------------------------------------- plateau rows
@pytest.mark.parametrize("level, noise, expected", [(5.0, 0.05, "supported"), (0.0, 0.0, "contradicted"),
                                                    (0.012, 3.0, "inconclusive")])
def test_plateau_follows_the_data(level, noise, expected):
    tables = {}
    for name, dim, values in (("radius_latitude", "radius", (5.0, 20.0)), ("radius_band_width", "radius", (5.0,)),
                              ("radius_area_fraction", "radius", (5.0,)), ("number", "n", (50, 100))):
        tables[name] = synthetic_table(name, dim, values, plateau=(lambda v, x=level: x), late_noise=noise)
    if expected == "inconclusive":  # a plateau around the margin (1e-4 x peak 100 = 0.01), widely spread
        rng = np.random.default_rng(3)
        for t in tables.values():
            t["interacting"] = t.interacting + np.abs(rng.normal(0.0, 0.02, t.sizes["member"]))[:, None]
    row = _rows(tables)["plateau"]
    assert row["verdict"] == expected, row["counts"]


# ----------------------------------------------------------------------------------------------- ratio rows
@pytest.mark.parametrize("sphere_level, expected", [(4.0, "supported"), (0.25, "contradicted"), (1.0, "inconclusive")])
def test_sphere_against_strip_follows_the_data(sphere_level, expected):
    noise = 0.3 if expected == "inconclusive" else 0.05
    tables = {"gravity_off_sphere": synthetic_table("gravity_off_sphere", "radius", (5.0, 10.0),
                                                    plateau=lambda r, x=sphere_level: x, late_noise=noise, seed=1),
              "gravity_off_strip": synthetic_table("gravity_off_strip", "radius", (4.5, 9.0), plateau=lambda r: 1.0,
                                                   late_noise=noise, seed=2)}
    row = _rows(tables)["grows_sphere_vs_strip"]
    assert row["verdict"] == expected


def test_ke_growth_gravity_off_is_measured_on_the_ke():
    flat = synthetic_table("gravity_off_sphere", "radius", (5.0,), peak=lambda r: 10.0, ke0=10.0, peak_noise=0.0)
    grown = synthetic_table("gravity_off_sphere", "radius", (5.0,), peak=lambda r: 20.0, ke0=10.0)
    assert _rows({"gravity_off_sphere": flat})["grows_gravity_off"]["verdict"] == "contradicted"
    assert _rows({"gravity_off_sphere": grown})["grows_gravity_off"]["verdict"] == "supported"


# ------------------------------------------------------------------------------------------------- checks
def _check_datasets(fall_ke=1e-9, ratio_error=0.0, flat_end=1e-5, gained=-0.5):
    e = 0.2587
    fall = xr.Dataset(attrs=dict(final_kinetic_energy=fall_ke, max_theta_offset_d=1e-5))
    head_on = xr.Dataset(attrs=dict(analytic_restitution=e, kinetic_energy_initial=1.0, max_theta_deviation=0.0,
                                    kinetic_energy_after_meetings=[e**2 * (1 + ratio_error), e**4]))
    ke = np.array([[1.0, 0.5, flat_end], [1.0, 0.6, 0.4]])
    flat = xr.Dataset({"kinetic_energy": (("zero_momentum", "time"), ke),
                       "kinetic_energy_rotation": (("zero_momentum", "time"), 0.9 * ke)},
                      coords={"zero_momentum": [1, 0]})
    collision = xr.Dataset({"relative_ratio": ("dt", [e**2 + 1e-4, e**2 + 5e-5]),
                            "ratio_error": ("dt", [1e-4, 5e-5]), "kinetic_energy_after": ("dt", [1 + gained] * 2),
                            "sphere_minus_strip": ("dt", [1e-13, 1e-13]), "angular_momentum_change": ("dt", [0, 0]),
                            "max_theta_deviation": ("dt", [0, 0])}, coords={"dt": [1e-4, 5e-5]},
                           attrs=dict(kinetic_energy_before=1.0, e_squared=e**2, converging=1, converging_corrected=1))
    return {"check_fall.nc": fall, "check_head_on.nc": head_on, "check_flat.nc": flat, "fig4_collision.nc": collision}


def test_checks_pass_on_good_data_and_fail_on_doctored_data():
    good = evaluate.evaluate_checks(_check_datasets())
    assert {k: v["verdict"] for k, v in good.items()} == {"fall": "supported", "head_on": "supported",
                                                          "flat": "supported", "collision": "contradicted"}
    assert evaluate.evaluate_checks(_check_datasets(fall_ke=1e-3))["fall"]["verdict"] != "supported"
    assert evaluate.evaluate_checks(_check_datasets(ratio_error=0.1))["head_on"]["verdict"] == "contradicted"
    assert evaluate.evaluate_checks(_check_datasets(flat_end=0.1))["flat"]["verdict"] != "supported"
    assert evaluate.evaluate_checks(_check_datasets(gained=0.2))["collision"]["verdict"] == "supported"


# ------------------------------------------------------------------------------------------------- report
def test_report_prints_the_computed_verdicts_and_thresholds():
    tables = {"radius_latitude": synthetic_table("radius_latitude", "radius", (5.0, 10.0, 20.0),
                                                 peak=lambda r: 100 / r)}
    metrics = evaluate.evaluate(tables, _check_datasets())
    text = report.render(metrics)
    line = next(x for x in text.splitlines() if x.startswith("| maximum KE lower for larger R [latitude]"))
    assert "**supported**" in line and f"{metrics['rows']['none']['peak_vs_radius_latitude']['slope']:+.3f}" in line
    assert "not run" in next(x for x in text.splitlines() if x.startswith("| maximum KE larger for more disks (total)"))
    assert f"< {plan.CHECK_FLAT_RATIO:g}" in text and "each within 3% of e^2" in text
    json.loads(evaluate.to_json(metrics))
    doctored = {"radius_latitude": synthetic_table("radius_latitude", "radius", (5.0, 10.0, 20.0),
                                                   peak=lambda r: 100 * r)}
    assert "**contradicted**" in next(x for x in report.render(evaluate.evaluate(doctored, {})).splitlines()
                                      if x.startswith("| maximum KE lower for larger R [latitude]"))


def test_member_metrics_windows():
    table = synthetic_table("radius_latitude", "radius", (5.0,), replicas=1, peak=lambda r: 100.0,
                            plateau=lambda r: 2.0, peak_noise=0.0)
    m = judge.table_metrics(table)
    assert m["t_peak"][0] == pytest.approx(5.0)
    assert m["ke_peak"][0] == pytest.approx(100.0)
    # t_s: the excess over the late level falls below 1 % of (peak - late)
    assert abs(m["t_settle"][0] - (5.0 + 2.0 * np.log(100.0))) <= T[1] - T[0]
    assert m["c_haff"][0] == pytest.approx(2.0, rel=1e-2)
    low = synthetic_table("radius_latitude", "radius", (5.0,), replicas=1, plateau=lambda r: 0.5, peak_noise=0.0)
    m = judge.table_metrics(low)
    expected_ts = 5.0 + 2.0 * np.log(100.0)
    assert abs(m["t_settle"][0] - expected_ts) <= T[1] - T[0]
    assert m["c_exponential"][0] == pytest.approx(0.5, rel=1e-3)
    assert m["ke_late"][0] == pytest.approx(0.5, rel=1e-3)


def test_a_sweep_stopped_early_by_its_guards_pads_the_table():
    """A part whose members all hit a guard ends early (a prefix of the time axis): its members are padded with
    NaN and keep their status; a part on another time axis is refused."""
    from sphere_md.params import Params
    from sphere_md.studies.claims import member_table
    from sphere_md.sweeps import sweep

    long = sweep(Params(), [5.0], [6], replicas=1, steps=200, dt=2e-3, record_every=50)
    short = sweep(Params(), [5.0], [8], replicas=1, steps=100, dt=2e-3, record_every=50)
    table = member_table([long, short], value_dim="n", study="padded", split=False)
    assert table.sizes["time"] == long.sizes["time"]
    assert np.all(np.isnan(table.kinetic_energy.values[1, short.sizes["time"]:]))
    np.testing.assert_allclose(table.kinetic_energy.values[1, :short.sizes["time"]],
                               short.kinetic_energy.values[0, 0, 0], rtol=1e-6)
    other = sweep(Params(), [5.0], [8], replicas=1, steps=100, dt=1e-3, record_every=50)
    with pytest.raises(ValueError, match="different time axes"):
        member_table([long, other], value_dim="n", study="refused", split=False)


def test_a_part_stopped_by_guards_is_a_finished_result():
    """The runner keeps a raw part whose members a guard stopped (running it again would stop them again) and
    reruns only a part that did not reach its end."""
    from sphere_md.studies.runner import _finished

    assert _finished(xr.Dataset(attrs={"status": "complete"}))
    assert _finished(xr.Dataset(attrs={"status": "failed: 1 of 6 members stopped by a guard"}))
    assert not _finished(xr.Dataset(attrs={"status": "running"}))
    assert not _finished(xr.Dataset(attrs={"status": "interrupted"}))
