"""Topological defects of a packing of disk centres on a whole sphere, from their Delaunay neighbours.

The Delaunay triangulation of points on a sphere is the convex hull of the points: a plane through three of
them cuts the sphere in the circumcircle of the spherical triangle, and that triangle is Delaunay (no other point
inside its circumcircle) exactly when every other point lies on one side of the plane, i.e. when it is a hull
facet.  The coordination z_i of centre i is its number of Delaunay neighbours and its topological charge is
q_i = 6 - z_i: five-fold centres carry +1, seven-fold centres -1, six-fold ones none.

Identity relied on (Euler's formula): a triangulation of the sphere with N vertices, E edges and F triangles has
N - E + F = 2 and 3F = 2E, hence E = 3N - 6 and

    sum_i q_i = sum_i (6 - z_i) = 6N - 2E = 12,

whatever the positions: a packing on a whole sphere carries a net disclination charge of exactly 12 (for
instance twelve isolated five-folds, as on an icosahedron).  Defects beyond that are neutral: a five-fold next
to a seven-fold (a dislocation) carries no net charge.  ``excess_dislocations`` counts those pairs.

Pure numpy/scipy (scipy.spatial.ConvexHull, SphericalVoronoi); no other sphere_md module is imported, so this runs
on any (N, 3) array of centres, e.g. ``state.x`` of a simulation or the unit normals of sphere_md.initial.
Positions may be in any length unit (they are normalised to the unit sphere); all outputs are counts.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError, SphericalVoronoi

__all__ = ["delaunay_neighbours", "coordination", "defect_lists", "total_charge", "voronoi_coordination",
           "excess_dislocations"]


def _unit(points) -> np.ndarray:
    """Points (N, 3) [any length unit, centred at the origin] scaled onto the unit sphere; checks the shape."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be an (N, 3) array of positions on a sphere; got shape {p.shape}.")
    if p.shape[0] < 4:
        raise ValueError(f"a triangulation of the sphere needs at least 4 points; got {p.shape[0]}.")
    norm = np.linalg.norm(p, axis=1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm == 0):
        raise ValueError("every point must be finite and away from the origin (the sphere's centre).")
    return p / norm


def _hull(points) -> tuple[np.ndarray, np.ndarray]:
    """(unit points (N, 3), triangles (F, 3) of their convex hull); ValueError if the hull is degenerate."""
    p = _unit(points)
    try:
        hull = ConvexHull(p)
    except QhullError as err:
        raise ValueError("the points do not span three dimensions (e.g. all on one great circle), so their "
                         "convex hull, the Delaunay triangulation on the sphere, is degenerate.") from err
    if hull.vertices.size != p.shape[0]:
        raise ValueError(f"only {hull.vertices.size} of the {p.shape[0]} points are vertices of the convex hull: "
                         "some points coincide (after scaling onto the unit sphere).")
    return p, hull.simplices


def delaunay_neighbours(points) -> np.ndarray:
    """Unique undirected Delaunay edges (E, 2) [int] of points on a sphere, i < j, sorted lexicographically.

    ``points``: (N, 3) positions on a sphere centred at the origin (any radius and unit; normalised here).
    The Delaunay triangles are the facets of the convex hull; each triangle (a, b, c) gives the edges ab, bc, ca.
    For N points in general position E = 3N - 6.  Four or more cocircular points (a degenerate position, e.g. the
    vertices of a cube) have no unique triangulation: Qhull's triangulated output picks one.
    """
    _, tri = _hull(points)
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    edges = np.sort(edges, axis=1)
    return np.unique(edges, axis=0).astype(np.int64)  # np.unique on rows sorts them lexicographically


def coordination(points) -> np.ndarray:
    """Coordination z_i (N,) [int]: the number of Delaunay neighbours of each point, z_i = #{j : (i, j) in E}."""
    n = np.asarray(points).shape[0]
    edges = delaunay_neighbours(points)
    return np.bincount(edges.ravel(), minlength=n).astype(np.int64)


def defect_lists(points) -> dict:
    """Defect indices: 'fivefold' (z_i = 5), 'sevenfold' (z_i = 7), 'other' (z_i not in {5, 6, 7}), sorted [int],
    and 'charge', the (N,) topological charges q_i = 6 - z_i [int, units of the pi/3 disclination]."""
    z = coordination(points)
    return {"fivefold": np.flatnonzero(z == 5), "sevenfold": np.flatnonzero(z == 7),
            "other": np.flatnonzero((z < 5) | (z > 7)), "charge": 6 - z}


def total_charge(points) -> int:
    """Net topological charge sum_i (6 - z_i) [int]; exactly 12 for any triangulation of the sphere (E = 3N - 6).

    Raises ValueError for fewer than 4 points or a degenerate hull (points not spanning 3D, coincident points).
    """
    return int(np.sum(6 - coordination(points)))


def voronoi_coordination(points) -> np.ndarray:
    """Number of vertices of each point's spherical Voronoi cell (N,) [int], from scipy's SphericalVoronoi.

    The Voronoi vertices of a cell are the circumcentres of the Delaunay triangles that meet at the point, so for
    points in general position their number equals the number of Delaunay neighbours (the triangles round a vertex
    of a closed triangulated surface form one cycle: as many triangles as edges).  SphericalVoronoi builds on the
    same Qhull hull, so this count is independent of ``coordination``'s edge bookkeeping (it counts triangles,
    not edges), not of Qhull.  Points are normalised onto the unit sphere (radius 1, centre the origin).
    """
    p = _unit(points)
    _hull(p)  # the same ValueError as the Delaunay functions for degenerate input
    vor = SphericalVoronoi(p, radius=1.0, center=np.zeros(3))
    vor.sort_vertices_of_regions()
    return np.array([len(region) for region in vor.regions], dtype=np.int64)


def excess_dislocations(points) -> dict:
    """Dislocations: five-fold / seven-fold centres that are Delaunay neighbours, paired by a greedy matching.

    Definition: go through the Delaunay edges (i, j), i < j, in lexicographic order (``delaunay_neighbours``) and
    take the edge as a dislocation when one end has z = 5, the other z = 7, and neither end is in a pair already.
    The result is a maximal (not necessarily maximum) matching, and deterministic.  Each pair is charge-neutral;
    the unpaired five- and seven-folds are the isolated disclinations, and the centres with z not in {5, 6, 7}
    are left out of the matching.  With only 5-, 6- and 7-folds, isolated_5 - isolated_7 = 12 (the sphere's net
    charge), so a defect-free-but-for-topology packing has dislocations = 0, isolated_5 = 12, isolated_7 = 0;
    dislocations and isolated_7 count the excess defects beyond the twelve disclinations the sphere requires.

    Returns a dict of ints n5, n7 (counts of z = 5 and z = 7), dislocations (matched pairs), isolated_5 = n5 -
    dislocations, isolated_7 = n7 - dislocations, and 'pairs', the (dislocations, 2) int array of (five-fold index,
    seven-fold index) of the matched pairs, in matching order.
    """
    edges = delaunay_neighbours(points)
    z = np.bincount(edges.ravel(), minlength=np.asarray(points).shape[0])
    za, zb = z[edges[:, 0]], z[edges[:, 1]]
    candidates = edges[((za == 5) & (zb == 7)) | ((za == 7) & (zb == 5))]
    used = np.zeros(z.size, dtype=bool)
    pairs = []
    for i, j in candidates:
        if not (used[i] or used[j]):
            used[i] = used[j] = True
            pairs.append((i, j) if z[i] == 5 else (j, i))
    n5, n7, d = int(np.sum(z == 5)), int(np.sum(z == 7)), len(pairs)
    return {"n5": n5, "n7": n7, "dislocations": d, "isolated_5": n5 - d, "isolated_7": n7 - d,
            "pairs": np.array(pairs, dtype=np.int64).reshape(d, 2)}
