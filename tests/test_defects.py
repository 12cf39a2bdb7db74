"""sphere_md.defects: Delaunay coordination and topological charge of points on a whole sphere (numpy/scipy only)."""

import numpy as np
import pytest
from scipy.spatial import Delaunay, SphericalVoronoi

from sphere_md import defects
from sphere_md.initial import _relax
from sphere_md.surfaces import Sphere


def _gas(n, seed):
    """n points uniform on the unit sphere (normalised isotropic Gaussians)."""
    p = np.random.default_rng(seed).normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def _defect_fraction(points):
    return float(np.mean(defects.coordination(points) != 6))


# R = 5 d, N = 325 unit disks: N pi d^2 / 4 / (4 pi R^2) = N / (16 R^2) = 0.8125.  Measured over seeds 0..19:
# defect fraction (z != 6) of the relaxed packing 0.20 to 0.30, of a same-N gas 0.66 to 0.74, ratio at most 0.43.
# The ratio check can fail: at N = 260 (area fraction 0.65) the relaxed packing is barely ordered, ratio 0.55 to 0.82.
RADIUS, N_PACK, SEED = 5.0, 325, 0


@pytest.fixture(scope="module")
def packing():
    rng = np.random.default_rng(SEED)
    band = Sphere(RADIUS).placement_region(np.pi / 2)  # the whole sphere, z from -1 to 1
    theta, phi = np.arccos(rng.uniform(-1.0, 1.0, N_PACK)), rng.uniform(0.0, 2 * np.pi, N_PACK)
    x = _relax(band, band.points(theta, phi), 1.0)
    assert x is not None, "the placement relaxation did not converge"
    return RADIUS * x


@pytest.mark.parametrize("n", [200, 1000])
def test_gas_delaunay_matches_voronoi(n):
    p = _gas(n, seed=n)
    z = defects.coordination(p)
    assert z.shape == (n,) and z.dtype.kind == "i"
    np.testing.assert_array_equal(z, defects.voronoi_coordination(p))

    vor = SphericalVoronoi(p, radius=1.0, center=np.zeros(3))
    vor.sort_vertices_of_regions()
    zv = np.array([len(r) for r in vor.regions])
    lists = defects.defect_lists(p)
    np.testing.assert_array_equal(lists["fivefold"], np.flatnonzero(zv == 5))
    np.testing.assert_array_equal(lists["sevenfold"], np.flatnonzero(zv == 7))
    np.testing.assert_array_equal(lists["other"], np.flatnonzero((zv != 5) & (zv != 6) & (zv != 7)))
    np.testing.assert_array_equal(lists["charge"], 6 - zv)

    edges = defects.delaunay_neighbours(p)
    assert edges.shape == (3 * n - 6, 2)  # Euler: E = 3N - 6
    assert np.all(edges[:, 0] < edges[:, 1])
    assert np.array_equal(edges, np.unique(edges, axis=0))  # unique and lexicographically sorted
    assert defects.total_charge(p) == 12
    assert defects.total_charge(3.7 * p) == 12  # any radius


def test_gas_matches_planar_delaunay_of_stereographic_projection():
    """An independent triangulation: stereographic projection from the north pole maps circles to circles, so the
    southern points' spherical Delaunay neighbours are their neighbours in the planar Delaunay triangulation."""
    p = _gas(1000, seed=7)
    q = p[:, :2] / (1 - p[:, 2:3])
    tri = Delaunay(q).simplices
    planar = np.unique(np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1), axis=0)
    south = p[:, 2] < 0
    np.testing.assert_array_equal(defects.coordination(p)[south], np.bincount(planar.ravel(), minlength=1000)[south])
    sphere_edges = {tuple(e) for e in defects.delaunay_neighbours(p) if south[e[0]] or south[e[1]]}
    assert sphere_edges == {tuple(e) for e in planar if south[e[0]] or south[e[1]]}


def test_relaxed_packing_is_ordered(packing):
    x = packing
    assert N_PACK * np.pi / 4 / (4 * np.pi * RADIUS**2) >= 0.80
    u = x / np.linalg.norm(x, axis=1, keepdims=True)
    i, j = np.triu_indices(N_PACK, 1)
    s = RADIUS * np.arccos(np.clip(np.sum(u[i] * u[j], axis=1), -1.0, 1.0))
    assert s.min() >= 1 - 1e-9
    assert defects.total_charge(x) == 12
    np.testing.assert_array_equal(defects.coordination(x), defects.voronoi_coordination(x))
    assert _defect_fraction(x) < 0.5 * _defect_fraction(_gas(N_PACK, SEED))


def test_dislocation_matching(packing):
    z = defects.coordination(packing)
    out = defects.excess_dislocations(packing)
    assert out["n5"] == np.sum(z == 5) and out["n7"] == np.sum(z == 7)
    pairs = out["pairs"]
    assert pairs.shape == (out["dislocations"], 2)
    assert np.all(z[pairs[:, 0]] == 5) and np.all(z[pairs[:, 1]] == 7)
    assert np.unique(pairs).size == pairs.size  # a matching: no centre in two pairs
    edges = {tuple(e) for e in defects.delaunay_neighbours(packing)}
    assert all(tuple(sorted(pair)) in edges for pair in pairs.tolist())
    assert out["isolated_5"] == out["n5"] - out["dislocations"] and out["isolated_7"] == out["n7"] - out["dislocations"]
    # maximal: no Delaunay edge joins an unpaired 5 to an unpaired 7
    free = np.ones(z.size, bool)
    free[pairs.ravel()] = False
    assert not any(free[a] and free[b] and {z[a], z[b]} == {5, 7} for a, b in edges)
    if np.all((z >= 5) & (z <= 7)):
        assert out["isolated_5"] - out["isolated_7"] == 12


@pytest.mark.parametrize("points", [
    np.eye(3),  # 3 points
    np.c_[np.cos(np.linspace(0, 6, 20)), np.sin(np.linspace(0, 6, 20)), np.zeros(20)],  # one great circle
], ids=["three_points", "great_circle"])
def test_degenerate_input_raises(points):
    for f in (defects.total_charge, defects.coordination, defects.delaunay_neighbours, defects.voronoi_coordination):
        with pytest.raises(ValueError):
            f(points)


def test_icosahedron():
    g = (1 + np.sqrt(5)) / 2
    v = np.array([(0, a, b * g) for a in (-1, 1) for b in (-1, 1)], float)
    ico = np.concatenate([v, np.roll(v, 1, axis=1), np.roll(v, 2, axis=1)])
    assert len(defects.delaunay_neighbours(ico)) == 30
    np.testing.assert_array_equal(defects.coordination(ico), np.full(12, 5))
    np.testing.assert_array_equal(defects.voronoi_coordination(ico), np.full(12, 5))
    assert defects.total_charge(ico) == 12
    lists = defects.defect_lists(ico)
    np.testing.assert_array_equal(lists["fivefold"], np.arange(12))
    assert lists["sevenfold"].size == 0 and lists["other"].size == 0
    out = defects.excess_dislocations(ico)
    assert (out["n5"], out["n7"], out["dislocations"], out["isolated_5"], out["isolated_7"]) == (12, 0, 0, 12, 0)
