"""Spin and bidisperse disks in sweeps (issue 22, item 1): a member of a vmapped sweep is the single run of its
seed, spins, springs and sizes included.  Float64 (conftest), 500 steps."""

from __future__ import annotations

import numpy as np
import xarray as xr
from cli_helpers import invoke

import sphere_md as sm
from sphere_md.cli import main
from sphere_md.initial import bidisperse_diameters_for, random_state
from sphere_md.params import Params

RADIUS, N, STEPS, DT, EVERY, SEED = 5.0, 14, 500, 1e-3, 100, 3
SPIN = Params(radius=RADIUS, spin=True, k_t=1000.0, wall_friction=0.3)
SIZES = (1.0, 1.4, 0.5)


def _single(params, seed, diameter=1.0):
    p = params.astype(np.float64)
    state = random_state(p, N, seed=seed, dtype=np.float64, diameter=diameter)
    return sm.simulate(p, state, steps=STEPS, dt=DT, record_every=EVERY)


def test_a_spin_sweep_member_is_its_single_run():
    """Spin with bidisperse sizes (one compiled program for both; the plain bidisperse sweep is tested below)."""
    bidisperse = SIZES
    ds = sm.sweep(SPIN, [RADIUS], [N], 2, seed=SEED, steps=STEPS, dt=DT, record_every=EVERY, dtype=np.float64,
                  bidisperse=bidisperse)
    assert ds.attrs["status"] == "complete" and ds.attrs["pairs"] == "neighbor" and int(ds.attrs["spin"]) == 1
    for replica in range(2):
        diameter = bidisperse_diameters_for(bidisperse, N, SEED + replica)
        single = _single(SPIN, SEED + replica, diameter)
        member = ds.isel(radius=0, n=0, replica=replica)
        for name in ("kinetic_energy", "kinetic_energy_spin", "total_energy", "dissipated_energy",
                     "angular_momentum_z"):
            np.testing.assert_allclose(member[name].values, single.series[name], rtol=1e-12, atol=1e-12,
                                       err_msg=name)
        np.testing.assert_allclose(member.omega.values, single.final_state.omega, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(member.diameter.values, single.final_state.diameter)
    # the spins and springs did something: not a test of zeros
    assert np.max(np.abs(ds.omega.values)) > 1e-3 and np.max(ds.kinetic_energy_spin.values) > 0


def test_a_bidisperse_sweep_member_is_its_single_run():
    params = Params(radius=6.0)
    ds = sm.sweep(params, [6.0], [N], 2, seed=SEED, steps=STEPS, dt=DT, record_every=EVERY, dtype=np.float64,
                  bidisperse=SIZES, pairs="all")
    assert ds.attrs["bidisperse"] == "1:1.4:0.5"
    sizes = []
    for replica in range(2):
        diameter = bidisperse_diameters_for(SIZES, N, SEED + replica)
        single = _single(params.replace(radius=6.0), SEED + replica, diameter)
        member = ds.isel(radius=0, n=0, replica=replica)
        np.testing.assert_allclose(member.kinetic_energy.values, single.series["kinetic_energy"], rtol=1e-12)
        np.testing.assert_array_equal(member.diameter.values, diameter)
        np.testing.assert_array_equal(member.mass.values, diameter**2)
        sizes.append(diameter)
    assert not np.array_equal(*sizes)      # each replica draws its own sizes, as single runs do


def test_cli_sweep_takes_spin_and_bidisperse(tmp_path):
    out = tmp_path / "sweep.nc"
    assert main(["sweep", "--x64", "--radii", "5", "--n", "10", "--replicas", "1", "--steps", "250",
                 "--record-every", "100", "--spin", "--k-t", "500", "--bidisperse", "1:1.2:0.5", "--out", str(out),
                 "--no-progress"]) == 0
    with xr.open_dataset(out) as ds:
        assert ds.kinetic_energy_spin.dims == ("radius", "n", "replica", "time")
        assert ds.omega.dims == ("radius", "n", "replica", "particle")
        assert ds.attrs["bidisperse"] == "1:1.2:0.5" and float(ds.attrs["k_t"]) == 500.0
        np.testing.assert_allclose(ds.time.values, [0.0, 0.1, 0.2, 0.25], atol=1e-12)
    code, err = invoke(["sweep", "--radii", "5", "--n", "10", "--k-t", "5", "--out", str(tmp_path / "x.nc")])
    assert code == 2 and "--k-t" in err
    code, err = invoke(["sweep", "--radii", "5", "--n", "10", "--bidisperse", "1:0:0.5",
                        "--out", str(tmp_path / "y.nc")])
    assert code == 2 and "--bidisperse" in err and not (tmp_path / "y.nc").exists()
