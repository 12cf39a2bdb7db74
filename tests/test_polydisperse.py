"""Polydisperse disks (issue 9, "Polydispersity"): placement with per-disk diameters, runs with the neighbor
list and with all pairs, the contact peaks of g(s), and ``sphere-md run --bidisperse D1:D2:FRAC``.

The packing of the issue: diameters 1.0 and 1.4 in equal numbers at area fraction 0.8 (sum pi d_i^2 / 4 over
the band's area), on the sphere and on the flat strip.  Distances are checked with a brute-force numpy double
loop (not the placement's k-d tree); the contact distances are d_ij = (d_i + d_j) / 2 = 1.0, 1.2 and 1.4.
"""

from __future__ import annotations

import contextlib
import io
import math
import os

import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr
from cli_helpers import invoke

import sphere_md as sm
from sphere_md.analysis import pair_correlation
from sphere_md.cli import main
from sphere_md.cli.options import bidisperse_diameters_for
from sphere_md.initial import MAX_AREA_FRACTION, PlacementError, area_fraction, bidisperse_diameters, place_disks
from sphere_md.simulation import simulate

LAT = math.radians(45.0)
D1, D2, FRAC = 1.0, 1.4, 0.5
CONTACTS = (1.0, 1.2, 1.4)


def _band_radius(diameters, fraction, flat):
    """Radius at which disks of these diameters fill ``fraction`` of the band at latitude 45 deg."""
    per_r2 = 2 * math.pi * 2 * LAT if flat else 4 * math.pi * math.sin(LAT)
    return math.sqrt(math.pi * np.sum(diameters**2) / 4 / fraction / per_r2)


def _packing(n, flat, seed):
    diameters = bidisperse_diameters(n, D1, D2, FRAC, np.random.default_rng(100 + seed))
    params = sm.Params(radius=_band_radius(diameters, 0.8, flat), latitude=LAT, flat=flat)
    return params, sm.random_state(params, n, seed=seed, diameter=diameters, dtype=jnp.float64)


def _distances(params, theta, phi):
    """All geodesic distances (strip: periodic Euclidean), numpy double loop; inf on the diagonal."""
    radius = float(params.radius)
    if params.flat:
        x, y = radius * phi, radius * (np.pi / 2 - theta)
        dx = x[:, None] - x[None, :]
        dx -= 2 * np.pi * radius * np.round(dx / (2 * np.pi * radius))
        s = np.hypot(dx, y[:, None] - y[None, :])
    else:
        n = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
        s = radius * np.arctan2(np.linalg.norm(np.cross(n[:, None, :], n[None, :, :]), axis=-1), n @ n.T)
    np.fill_diagonal(s, np.inf)
    return s


@pytest.fixture(scope="module", params=[False, True], ids=["sphere", "strip"])
def packing(request):
    return _packing(600, request.param, seed=1)


# --- (a) placement -------------------------------------------------------------------------------------------

def test_bidisperse_diameters_counts_and_shuffle():
    rng = np.random.default_rng(0)
    for n, fraction, expected in ((400, 0.5, 200), (7, 0.5, 4), (10, 0.26, 3), (10, 0.0, 0), (10, 1.0, 10)):
        d = bidisperse_diameters(n, 0.8, 1.3, fraction, rng)
        assert d.shape == (n,) and np.sum(d == 0.8) == expected and np.sum(d == 1.3) == n - expected
    d = bidisperse_diameters(400, 1.0, 1.4, 0.5, np.random.default_rng(3))
    assert 0.3 < np.mean(d[:200] == 1.0) < 0.7  # shuffled, not sorted
    for bad in ((0.0, 1.4, 0.5), (1.0, -1.4, 0.5), (1.0, 1.4, 1.2), (1.0, 1.4, -0.1)):
        with pytest.raises(ValueError, match="must be in"):
            bidisperse_diameters(10, *bad, rng)


@pytest.mark.parametrize("flat", [False, True], ids=["sphere", "strip"])
def test_equal_diameters_take_the_monodisperse_path_bitwise(flat):
    params = sm.Params(radius=8.0, flat=flat)
    a = sm.random_state(params, 300, seed=2, dtype=jnp.float64)
    b = sm.random_state(params, 300, seed=2, diameter=np.full(300, 1.0), dtype=jnp.float64)
    for name in ("theta", "phi", "v_theta", "v_phi", "diameter", "mass"):
        assert np.asarray(getattr(a, name)).tobytes() == np.asarray(getattr(b, name)).tobytes(), name
    assert np.all(np.asarray(a.mass) == 1.0)


def test_bidisperse_packing_at_area_fraction_0p8_has_no_overlap(packing):
    params, state = packing
    d = np.asarray(state.diameter)
    assert area_fraction(params, state.n, d) == pytest.approx(0.8, rel=1e-12)
    assert np.sum(d == D1) == 300 and np.sum(d == D2) == 300
    np.testing.assert_array_equal(np.asarray(state.mass), d**2)  # m = d^2: same areal density, m = 1 at d = 1
    theta, phi = np.asarray(state.theta), np.asarray(state.phi)
    s = _distances(params, theta, phi)
    contact = 0.5 * (d[:, None] + d[None, :])
    assert np.min(s - contact) >= -1e-6
    # every disk at least d_i / 2 inside the band, its own margin (the large disks' margin is 0.2 d wider)
    gap = float(params.radius) * (LAT - np.abs(theta - np.pi / 2))
    assert np.all(gap >= 0.5 * d - 1e-9)
    assert np.min(gap[d == D2]) < 0.5 * D2 + 0.05  # the wall rows are packed against their own margin
    # a dense packing: many pairs at contact (< 1e-2 beyond d_ij) for each of the three kinds of pair
    near = (s - contact < 1e-2)
    for d_a, d_b in ((D1, D1), (D1, D2), (D2, D2)):
        kind = (d[:, None] == d_a) & (d[None, :] == d_b)
        assert np.sum(near & kind) > 100, (d_a, d_b)


def test_placement_limit_and_band_width_use_the_diameters():
    params = sm.Params(radius=10.0)
    d = bidisperse_diameters(600, D1, D2, FRAC, np.random.default_rng(0))
    # 600 unit disks fill 0.53 of the band; with half of them 1.4 wide they fill 0.79 ...
    assert area_fraction(params, 600) < 0.6 and area_fraction(params, 600, d) == pytest.approx(
        600 * math.pi * (1 + 1.96) / 2 / 4 / (4 * math.pi * 100 * math.sin(math.radians(45))))
    d_big = np.full(600, 1.4)
    d_big[0] = 1.5
    with pytest.raises(PlacementError, match="above the placement limit"):
        place_disks(params, 600, np.random.default_rng(0), diameter=d_big)  # 1.04 of the band
    # a band 1.2 d wide holds unit disks but not a 1.4 one
    narrow = sm.Params(radius=10.0, latitude=0.06)
    place_disks(narrow, 3, np.random.default_rng(0), diameter=np.array([1.0, 1.0, 1.0]))
    with pytest.raises(PlacementError, match=r"narrower than one disk diameter \(1.4\)"):
        place_disks(narrow, 3, np.random.default_rng(0), diameter=np.array([1.0, 1.4, 1.0]))


# --- (c) pair correlation of the placed packing --------------------------------------------------------------

def test_pair_correlation_shows_the_three_contact_peaks(packing):
    params, state = packing
    g = pair_correlation(state, params.astype(jnp.float64), s_max=2.0, bin_width=0.02)
    s, gv = g.s.values, g.g.values
    assert np.all(gv[s < 1.0] == 0)  # no pair closer than the smallest contact distance
    for c in CONTACTS:
        window = np.flatnonzero(np.abs(s - c) < 0.1)
        peak = window[np.argmax(gv[window])]
        assert s[peak] == pytest.approx(c + 0.01, abs=1e-9), (c, s[peak])  # the bin just beyond contact
        assert gv[peak] > 5, (c, gv[peak])
    # the peaks are separated: g stays low between them
    for lo, hi in ((1.05, 1.17), (1.25, 1.37)):
        assert np.max(gv[(s > lo) & (s < hi)]) < 1.6
    # the mixed pairs (1.0 with 1.4) are twice as many as either like pair: the 1.2 peak is the tallest
    heights = [gv[np.argmin(np.abs(s - c - 0.01))] for c in CONTACTS]
    assert heights[1] > 1.4 * max(heights[0], heights[2]), heights


# --- (b) runs: neighbor list against all pairs -----------------------------------------------------------------

def test_bidisperse_run_neighbor_list_equals_all_pairs():
    """On the sphere (the strip's list against all pairs, with diameters up to 15 % apart, is in
    tests/test_neighbors.py: what bidispersity changes, the per-pair cutoff d_ij + skin, is geometry-free)."""
    params, state = _packing(300, False, seed=0)
    params = params.astype(jnp.float64)
    run = dict(steps=200, dt=1e-3, record_every=20)
    a = simulate(params, state, pairs="all", **run)
    b = simulate(params, state, pairs="neighbor", skin=0.3, **run)   # a skin that this run's motion rebuilds
    assert (a.options["pairs"], b.options["pairs"]) == ("all", "neighbor")
    assert a.status == b.status == "complete" and a.fault is None and b.fault is None
    assert b.neighbor_stats["builds"] >= 2
    # a lively, colliding packing: hundreds of contacts, most of the initial KE (N v^2 / 2 m_i) dissipated
    ke0 = 0.5 * float(np.sum(np.asarray(state.mass)))
    assert a.series["kinetic_energy"][0] == pytest.approx(ke0, rel=1e-12)
    assert a.series["n_contacts"][-1] > 200 and a.series["dissipated_energy"][-1] > 0.5 * ke0
    for name in ("kinetic_energy", "potential_energy", "dissipated_energy", "angular_momentum_z"):
        np.testing.assert_allclose(b.series[name], a.series[name], rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(b.series["n_contacts"], a.series["n_contacts"])
    for name in ("theta", "phi", "v_theta", "v_phi"):
        np.testing.assert_allclose(np.asarray(getattr(b.final_state, name)), np.asarray(getattr(a.final_state, name)),
                                   rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(np.asarray(a.final_state.diameter), np.asarray(state.diameter))
    # after the run the three contact peaks are still there (bins of 0.045 hold each d_ij inside, not on an edge)
    gv = pair_correlation(a.final_state, params, s_max=2.0, bin_width=0.045).g.values
    for c in CONTACTS:
        k = int(np.floor(c / 0.045))
        assert gv[k] > gv[k - 1] and gv[k] > gv[k + 1] and gv[k] > 2.0, (c, gv[k - 1:k + 2])


# --- (d) the command line --------------------------------------------------------------------------------------

SMALL = ["--steps", "20", "--record-every", "10", "--checkpoint-every", "10", "--no-progress"]


def test_cli_bidisperse_writes_the_per_disk_diameters(tmp_path):
    out = tmp_path / "run.nc"
    code, stderr = invoke(["run", "--out", str(out), "--n", "40", "--bidisperse", "1.0:1.4:0.25", "--seed", "3",
                           *SMALL])
    assert code == 0, stderr
    with xr.open_dataset(out) as ds:
        d, m = ds["diameter"].values, ds["mass"].values
        assert ds.attrs["bidisperse"] == "1:1.4:0.25" and ds["diameter"].dims == ("particle",)
        theta, phi = ds["theta"].values, ds["phi"].values
    assert np.sum(d == np.float32(1.0)) == 10 and np.sum(d == np.float32(1.4)) == 30
    np.testing.assert_allclose(m, d.astype(np.float64) ** 2, rtol=1e-6)
    # reproducible from the seed: the documented stream
    np.testing.assert_allclose(d, bidisperse_diameters_for((1.0, 1.4, 0.25), 40, 3), rtol=1e-7)
    # the final state (20 steps at speed 1 in a dilute band) has no deep overlap of the big disks
    s = _distances(sm.Params(radius=10.0), theta.astype(np.float64), phi.astype(np.float64))
    assert np.min(s - 0.5 * (d[:, None] + d[None, :])) > -0.05


def test_cli_run_help_documents_bidisperse():
    text = io.StringIO()
    with contextlib.redirect_stdout(text), pytest.raises(SystemExit):
        main(["run", "--help"])
    help_text = " ".join(text.getvalue().split())
    assert "--bidisperse D1:D2:FRAC" in help_text and "number fraction" in help_text and "squared" in help_text


def _assert_clean_failure(code, stderr, folder, out, *words):
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert code == 2, (code, stderr)
    assert len(lines) == 1 and lines[0].startswith("sphere-md: error:"), lines
    for word in words:
        assert word in lines[0], (word, lines[0])
    assert not os.path.exists(out) and not any(p.startswith(".tmp-") for p in os.listdir(folder))


@pytest.mark.parametrize("value, words", [
    ("1.0:1.4", ("'1.0:1.4'", "D1:D2:FRAC")),
    ("1:1.4:0.5:2", ("'1:1.4:0.5:2'", "D1:D2:FRAC")),
    ("x:1.4:0.5", ("'x:1.4:0.5'", "D1 = 'x' is not a number", "D1:D2:FRAC")),
    ("0:1.4:0.5", ("'0:1.4:0.5'", "diameter D1", "(0, inf)", "got 0")),
    ("1:-1.4:0.5", ("'1:-1.4:0.5'", "diameter D2", "(0, inf)", "got -1.4")),
    ("1:1.4:1.5", ("'1:1.4:1.5'", "number fraction FRAC", "[0, 1]", "got 1.5")),
    ("1:1.4:-0.2", ("'1:1.4:-0.2'", "number fraction FRAC", "[0, 1]", "got -0.2")),
    ("1:1.4:nan", ("'1:1.4:nan'", "FRAC", "[0, 1]", "nan")),
    ("1:inf:0.5", ("'1:inf:0.5'", "D2", "(0, inf)", "inf")),
])
def test_cli_bidisperse_rejects_bad_values(tmp_path, value, words):
    out = tmp_path / "run.nc"
    code, stderr = invoke(["run", "--out", str(out), "--n", "20", f"--bidisperse={value}", *SMALL])
    _assert_clean_failure(code, stderr, tmp_path, out, "--bidisperse", *words)


def test_cli_bidisperse_time_step_uses_the_lightest_pair(tmp_path):
    """Disks of diameter 0.5 weigh 0.25: their contact time is about half the unit disks' (t_c ~ sqrt(m_e))."""
    k_n, gamma_n = 2000.0, 25.0
    t_c_unit = math.pi / math.sqrt(2 * k_n / 1.0 - gamma_n**2)      # pair of m = 1 disks: 0.054
    t_c_light = math.pi / math.sqrt(2 * k_n / 0.25 - gamma_n**2)    # smallest pair effective mass 0.25: 0.025
    dt = 0.7 * t_c_unit / 10
    assert dt > t_c_light / 10
    out = tmp_path / "run.nc"
    code, stderr = invoke(["run", "--out", str(out), "--n", "20", "--bidisperse", "0.5:1:0.5", "--dt", f"{dt:.6g}",
                           *SMALL])
    _assert_clean_failure(code, stderr, tmp_path, out, "t_c / 10", f"{t_c_light / 10:.3g}", "m_e = 0.25", "--force")
    code, stderr = invoke(["run", "--out", str(out), "--n", "20", "--dt", f"{dt:.6g}", *SMALL])  # unit disks: fine
    assert code == 0, stderr
    os.remove(out)
    # just below the light pairs' limit it runs
    code, stderr = invoke(["run", "--out", str(out), "--n", "20", "--bidisperse", "0.5:1:0.5", "--dt",
                           f"{0.95 * t_c_light / 10:.6g}", *SMALL])
    assert code == 0, stderr


def test_cli_bidisperse_placement_limit_counts_the_big_disks(tmp_path):
    params = sm.Params()
    n = int(0.7 / area_fraction(params, 1))  # 0.7 of the band with unit disks, 1.04 with half of them 1.4 wide
    out = tmp_path / "run.nc"
    code, stderr = invoke(["run", "--out", str(out), "--n", str(n), "--bidisperse", "1:1.4:0.5", *SMALL])
    _assert_clean_failure(code, stderr, tmp_path, out, f"n = {n}", str(MAX_AREA_FRACTION))


def test_cli_bidisperse_with_init_is_refused(tmp_path):
    init = tmp_path / "init.nc"
    code, stderr = invoke(["run", "--out", str(init), "--n", "10", "--bidisperse", "1:1.2:0.5", *SMALL])
    assert code == 0, stderr
    out = tmp_path / "run.nc"
    code, stderr = invoke(["run", "--out", str(out), "--init", str(init), "--bidisperse", "1:1.2:0.5", *SMALL])
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and "--bidisperse cannot be combined with --init" in lines[0], stderr
    assert not out.exists()
    # without the option, --init takes the file's per-disk diameters and masses
    code, stderr = invoke(["run", "--out", str(out), "--init", str(init), *SMALL])
    assert code == 0, stderr
    with xr.open_dataset(init) as a, xr.open_dataset(out) as b:
        np.testing.assert_array_equal(b["diameter"].values, a["diameter"].values)
        np.testing.assert_array_equal(b["mass"].values, a["mass"].values)
        assert sorted(set(np.round(b["diameter"].values, 5))) == [1.0, 1.2]
