"""The neighbor list's capacities from packing bounds (sphere_md.capacities, issue 21 item 1): the bounds hold
for packings built to break them, and a falling pile's run loop is compiled once (JAX's own log)."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from sphere_md import capacities
from sphere_md.initial import random_state
from sphere_md.params import Params

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COMPILED = "Finished XLA compilation of jit(scan_records)"


def test_hexagonal_lattice_shells():
    # 6 at 1, 6 more at sqrt 3, 6 more at 2, 12 more at sqrt 7
    assert capacities.hexagonal_neighbors(0.99) == 0
    assert capacities.hexagonal_neighbors(1.0) == 6
    assert capacities.hexagonal_neighbors(1.7) == 6
    assert capacities.hexagonal_neighbors(math.sqrt(3)) == 12
    assert capacities.hexagonal_neighbors(2.0) == 18
    assert capacities.hexagonal_neighbors(math.sqrt(7)) == 30


def _dense_packing(rng, min_distance, box, tries=20000):
    """Random sequential addition in a periodic-free box, then points only where at least m from all others."""
    points = np.empty((0, 2))
    for _ in range(tries // 2000):
        cand = rng.uniform(0, box, size=(2000, 2))
        for c in cand:
            if points.shape[0] == 0 or np.min(np.sum((points - c) ** 2, axis=1)) >= min_distance**2:
                points = np.vstack([points, c])
    return points


def _hexagonal(spacing, rows, cols):
    a, b = np.meshgrid(np.arange(cols), np.arange(rows))
    x = spacing * (a + 0.5 * (b % 2))
    y = spacing * b * math.sqrt(3) / 2
    return np.stack([x.ravel(), y.ravel()], 1)


def _segments_cross(p, q, r, s):
    def orient(a, b, c):
        return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
    return orient(p, q, r) * orient(p, q, s) < 0 and orient(r, s, p) * orient(r, s, q) < 0


def test_row_and_cell_bounds_hold_for_dense_random_and_hexagonal_packings():
    rng = np.random.default_rng(1)
    m, cutoff = 0.8, 1.3
    for points in (_dense_packing(rng, m, 12.0), _hexagonal(m, 14, 14), _hexagonal(m, 14, 14) * [1, 1.0001]):
        dist = np.sqrt(np.sum((points[:, None] - points[None]) ** 2, -1))
        assert np.min(dist + np.eye(len(points)) * 9) >= m * (1 - 1e-9)
        rows = np.sum((dist < cutoff) & (dist > 0), 1)
        assert rows.max() <= capacities.row_bound(cutoff, m)
        # half list: the hexagonal count plus the disorder margin per disk, met by the densest packings
        assert np.sum(rows) / 2 <= len(points) * (capacities.hexagonal_neighbors(cutoff / m)
                                                  + capacities.DISORDER_MARGIN) / 2
        cells = np.floor(points / 1.3).astype(int)
        _, occupancy = np.unique(cells, axis=0, return_counts=True)
        assert occupancy.max() <= capacities.cell_bound(1.3, 1.3, m)
    # the hexagonal packing meets the lattice count exactly in its interior
    hexa = _hexagonal(1.0, 9, 9)
    dist = np.sqrt(np.sum((hexa[:, None] - hexa[None]) ** 2, -1))
    assert np.max(np.sum((dist < 1.3) & (dist > 0), 1)) == capacities.hexagonal_neighbors(1.3)


def test_the_row_bound_is_sharp_enough_to_fail():
    # 6 disks around one at spacing m all lie within c = m: a bound below 6 would be broken
    assert capacities.row_bound(1.0, 1.0) >= 6
    assert capacities.row_bound(1.0, 1.0) < 12


def test_contact_pairs_below_sqrt2_m_form_a_planar_graph():
    rng = np.random.default_rng(2)
    m = 0.8
    reach = 1.025
    assert capacities.planar(reach, m, None)
    points = _dense_packing(rng, m, 9.0)
    dist = np.sqrt(np.sum((points[:, None] - points[None]) ** 2, -1))
    i, j = np.nonzero(np.triu((dist < reach) & (dist > 0)))
    edges = list(zip(i, j, strict=True))
    assert len(edges) <= 3 * len(points) - 6
    for a in range(len(edges)):
        for b in range(a + 1, len(edges)):
            p, q = edges[a]
            r, s = edges[b]
            if len({p, q, r, s}) == 4:
                assert not _segments_cross(points[p], points[q], points[r], points[s])
    # the unit square's diagonals (length sqrt 2, sides m = 1) cross: the threshold is sharp
    assert not capacities.planar(math.sqrt(2) + 1e-9, 1.0, None)
    assert capacities.planar(math.sqrt(2) - 1e-9, 1.0, None)
    # on a sphere the condition is slightly weaker (positive curvature), and tends to the flat one
    assert not capacities.planar(math.sqrt(2) - 1e-3, 1.0, 2.0)
    assert capacities.planar(math.sqrt(2) - 1e-3, 1.0, 1e4)


@pytest.mark.parametrize("bidisperse", [False, True])
def test_run_capacities_cover_the_start_and_scale_with_n(bidisperse):
    small, large = [], []
    for n, radius, out in ((100, 10.0, small), (400, 20.0, large)):
        params = Params(radius=radius)
        diameter = np.where(np.arange(n) % 2, 1.0, 1.4) if bidisperse else 1.0
        state = random_state(params, n, seed=0, diameter=diameter)
        out.append(capacities.run_capacities(params, state, 0.3))
    assert large[0].pairs > small[0].pairs and large[0].contacts > small[0].contacts
    assert small[0].contacts <= small[0].pairs <= 100 * small[0].row // 2 + 1
    assert small[0].walls <= 100


def test_a_start_within_the_packing_is_not_counted_and_gets_the_same_list():
    """A placed gas is within the packing the bounds assume, so capacities.allocate skips the start's counts: the
    list is the one the counted allocation gives (same capacities, same pairs).  Two disks pushed 0.5 d apart (closer
    than m = 0.8 d) are not, and the start is counted again: the bounds are not trusted past their assumption."""
    from sphere_md import neighbors as nl

    params = Params(radius=6.0)
    state = random_state(params, 80, seed=4)
    pos, _ = params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)
    assert capacities.within_packing(params, pos, state)
    bounds = capacities.run_capacities(params, state, 0.3)
    counted = nl.allocate(pos, state.active, state.diameter, params, skin=0.3, minimum=bounds)
    listed = capacities.allocate(pos, state, params, 0.3)
    assert listed.capacities == counted.capacities
    np.testing.assert_array_equal(listed.pair_i, counted.pair_i)
    np.testing.assert_array_equal(listed.pair_j, counted.pair_j)
    theta, phi = np.asarray(state.theta).copy(), np.asarray(state.phi).copy()
    theta[1], phi[1] = theta[0] + 0.5 / 6.0, phi[0]
    squeezed = dataclasses.replace(state, theta=theta, phi=phi)
    pos, _ = params.surface.embed(squeezed.theta, squeezed.phi, squeezed.v_theta, squeezed.v_phi)
    assert not capacities.within_packing(params, pos, squeezed)
    # an ensemble (a member axis, per-member radii): within the packing when every member is
    gas, _ = params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)
    members = dataclasses.replace(state, **{f: np.stack([np.asarray(getattr(state, f)), np.asarray(getattr(squeezed, f))])
                                            for f in ("theta", "phi", "v_theta", "v_phi", "active", "diameter", "mass")})
    both = dataclasses.replace(params, radius=np.array([6.0, 6.0]))
    assert capacities.within_packing(both, np.stack([gas, gas]), dataclasses.replace(
        members, active=np.stack([np.asarray(state.active)] * 2)))
    assert not capacities.within_packing(both, np.stack([gas, pos]), members)
    assert not capacities.within_packing(params, np.stack([pos, pos]), squeezed)      # shapes that do not fit


def _run_log(tmp_path, *options):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT"))}
    env.update(JAX_PLATFORMS="cpu", JAX_LOG_COMPILES="1", SPHERE_MD_CACHE_DIR="off")
    done = subprocess.run([sys.executable, "-m", "sphere_md", *options, "--no-progress"],
                          env=env, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stderr


def test_a_falling_pile_compiles_its_run_loop_once(tmp_path):
    # 60 disks fall 5 d into a pile on the bottom parallel (with the capacities of the start, d1e1c3e, the list
    # overflowed and the loop was compiled twice); the final partial record interval adds no program
    log = _run_log(tmp_path, "run", "--n", "60", "--radius", "4", "--latitude", "40", "--steps", "3050",
                   "--pairs", "neighbor", "--out", str(tmp_path / "pile.nc"))
    assert log.count(COMPILED) == 1
    import xarray as xr

    with xr.open_dataset(tmp_path / "pile.nc") as ds:
        assert ds.attrs["status"] == "complete"
        assert float(ds["n_contacts"][-1]) > float(ds["n_contacts"][0])
        assert float(ds["time"][-1]) == pytest.approx(3.05)


def test_a_falling_sweep_compiles_its_run_loop_once(tmp_path):
    # 2 radii x 2 disk counts (padded to 60 slots), the members piling up at different rates: one program (d1e1c3e
    # compiled it twice)
    log = _run_log(tmp_path, "sweep", "--radii", "3.5,4", "--n", "30,60", "--latitude", "40", "--steps", "3000",
                   "--pairs", "neighbor", "--out", str(tmp_path / "sweep.nc"))
    assert log.count("Finished XLA compilation of jit(_members_scan)") == 1
