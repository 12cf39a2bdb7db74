"""The cell list on the surface's cell chart (``params.surface.cell_extents`` / ``cell_fractions`` /
``cell_periodic``): grids, cell ids, the candidates of the neighbouring cells and the cheap chord test."""

from __future__ import annotations

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md.neighbors.constants import _CELL_SAFETY
from sphere_md.params import Params


def _chart_extents(params: Params, cutoff):
    """Chart lengths of the cells' axes [d] (the surface's cell chart; the band's: across 2 R L, around
    2 pi R sin(theta_min'), strip 2 pi R)."""
    return params.surface.cell_extents(params.latitude, cutoff)


def grid_for(params: Params, cutoff: float) -> tuple[int, ...]:
    """Static cell counts per chart axis: the shapes a list is built with, the largest grid of any member (host;
    leaves may be arrays over ensemble members).

    Each member then uses its own grid (:func:`member_grid`, traced), at most this one: the widest cells at least
    ``cutoff`` (times a round-off safety factor) wide along every chart axis.  (Until session 20 every member took
    the smallest band's grid, so the larger radii of a radius sweep had cells many times wider than the cutoff: at
    R = 5 .. 40 each cell held up to the whole member, 900 candidates a disk instead of ~130.)
    """
    # on the host, in numpy: no eager jax operations compiled at a run's start
    return tuple(int(np.max(count)) for count in _host_counts(jax.device_get(params), float(cutoff)))


def _host_counts(params: Params, cutoff: float) -> tuple:
    """Per chart axis, each member's cell count (numpy, broadcast over the members' leaves)."""
    width = cutoff * _CELL_SAFETY
    return tuple(np.maximum(1, np.floor(np.asarray(extent, np.float64) / width)).astype(np.int64)
                 for extent in _chart_extents(params, cutoff))


def member_grid_for(params: Params, cutoff: float) -> tuple:
    """Host: per chart axis, each member's own cell count (what :func:`member_grid` computes traced), as numpy
    arrays broadcast over the members' leaves: what the capacities' cell bound is sized for."""
    return _host_counts(jax.device_get(params), float(cutoff))


def member_grid(params: Params, cutoff, grid):
    """Traced: this system's own cell counts, one int32 per chart axis, floor(extent / (cutoff safety)) clipped to
    [1, the static ``grid``]: cells at least the cutoff wide, as few as the band allows (a count clipped to the
    static grid only widens them).  In float32 a count can come out one above the float64 floor only where
    extent / width lies within ~1e-7 of an integer, and the safety factor (1 + 1e-3) still leaves those cells
    wider than the cutoff."""
    width = cutoff * _CELL_SAFETY
    return tuple(jnp.clip(jnp.floor(extent / width), 1, count).astype(jnp.int32)
                 for extent, count in zip(_chart_extents(params, cutoff), grid, strict=True))


def _grid_ok(params: Params, cutoff, counts):
    """Traced check that this band's cells (``counts`` per axis) are at least the cutoff wide (always true for 1 or 2
    cells)."""
    ok = jnp.asarray(True)
    for count, extent in zip(counts, _chart_extents(params, cutoff), strict=True):
        ok = ok & ((count <= 2) | (extent / jnp.maximum(count, 1) >= cutoff))
    return ok


def _cell_coordinates(pos, params: Params, counts):
    """Integer cell coordinates of each disk along each chart axis (band: ix across, iy around), each (N,) int32;
    ``counts``: the system's cells per axis (static ints or traced int32 scalars)."""
    fractions = params.surface.cell_fractions(pos, params.latitude)
    return tuple(jnp.clip(jnp.floor(f * jnp.asarray(count, f.dtype)), 0, count - 1).astype(jnp.int32)
                 for f, count in zip(fractions, counts, strict=True))


def _stencil(grid, periodic):
    """Static offsets of the neighbouring cells, one per axis (3 x 3 on the band), without duplicates along a
    periodic axis of fewer than 3 cells (there, the offsets 0 .. count - 1 from the disk's own cell)."""
    offsets = [(tuple(range(count)) if count < 3 else (-1, 0, 1)) if wraps else (-1, 0, 1)
               for count, wraps in zip(grid, periodic, strict=True)]
    return list(itertools.product(*offsets))


def _flat_cell(coordinates, counts):
    """Row-major cell id of integer cell coordinates (``counts`` per axis: the system's own grid)."""
    cell = coordinates[0]
    for c, count in zip(coordinates[1:], counts[1:], strict=True):
        cell = cell * count + c
    return cell


def _cells(pos, active, params: Params, grid, cutoff):
    """Cell coordinates of each disk on the system's own grid (:func:`member_grid`), the sort order, starts and counts
    over the static ``grid``'s prod(grid) ids (inactive disks in the sentinel cell prod(grid)), and the own grid."""
    n_cells = math.prod(grid)
    own = member_grid(params, cutoff, grid)
    coordinates = _cell_coordinates(pos, params, own)
    cell = jnp.where(active, _flat_cell(coordinates, own), n_cells).astype(jnp.int32)
    n = cell.shape[0]
    if (n_cells + 1) * n < 2**31:
        # One int32 key, cell * N + index, sorted alone: the same order as a stable argsort of the cells, and 4.5x
        # faster on XLA's CPU backend (1.0 against 4.5 ms for N = 16 000), whose two-operand sort calls a
        # comparator per comparison.
        key = jax.lax.sort(cell * n + jnp.arange(n, dtype=jnp.int32), is_stable=False)
        order, sorted_cell = key % n, key // n
    else:
        order = jnp.argsort(cell, stable=True).astype(jnp.int32)
        sorted_cell = cell[order]
    # Cell starts by binary search in the sorted ids (a cumsum of the counts is quadratic on XLA's CPU backend).
    bounds = jnp.searchsorted(sorted_cell, jnp.arange(n_cells + 2, dtype=jnp.int32)).astype(jnp.int32)
    starts = bounds[:-1]
    counts = bounds[1:] - bounds[:-1]
    return coordinates, order, starts, counts, own


def _candidates(pos, active, params: Params, grid, cell_capacity, cutoff):
    """Per disk, the disks of its neighbouring cells: (cand (N, S * C) int32, valid (N, S * C), max occupancy)."""
    n = pos.shape[0]
    periodic = params.surface.cell_periodic
    # Materialised (a barrier, kept in sphere_md.simulation.advance): fused into the gathers below, the cell
    # coordinates (two arctan2 polynomials) and the counts were recomputed for each of the 9 cells of each disk.
    coordinates, order, starts, counts, own = jax.lax.optimization_barrier(_cells(pos, active, params, grid, cutoff))
    stencil = _stencil(grid, periodic)
    inside = jnp.ones((n, len(stencil)), bool)
    shifted = []
    for axis, (c, count, static_count, wraps) in enumerate(zip(coordinates, own, grid, periodic, strict=True)):
        offset = jnp.array([o[axis] for o in stencil], jnp.int32)
        moved = c[:, None] + offset[None, :]
        if wraps:
            moved = jnp.mod(moved, count)
            # a member with fewer cells than the static grid along a periodic axis: one stencil cell per cell
            if static_count < 3:      # offsets 0 .. static_count - 1 from the disk's cell
                distinct = offset < count
            else:                     # offsets -1, 0, 1: with 2 cells +1 is -1's cell, with 1 only 0 is new
                distinct = (count >= 3) | (offset == 0) | ((offset == -1) & (count == 2))
            inside = inside & distinct[None, :]
        else:
            inside = inside & (moved >= 0) & (moved < count)
        shifted.append(moved)
    cell = jnp.where(inside, _flat_cell(shifted, own), 0)
    count = jnp.where(inside, counts[cell], 0)                                      # (N, S)
    slot = jnp.arange(cell_capacity, dtype=jnp.int32)
    valid = (slot[None, None, :] < count[:, :, None]) & active[:, None, None]      # (N, S, C)
    where = jnp.clip(starts[cell][:, :, None] + slot[None, None, :], 0, n - 1)
    cand = order[where]
    max_occupancy = jnp.max(counts[:-1], initial=0)
    return cand.reshape(n, -1), valid.reshape(n, -1), max_occupancy


def _chord_threshold(params: Params, distance, dtype, widen: bool = True):
    """Squared chord |n_i - n_j|^2 (sphere, unit normals) or squared distance (strip) equivalent to ``distance``.

    The geodesic distance s = 2 R asin(chord / 2) grows monotonically with the chord of the unit normals, so
    s < distance  <=>  chord^2 < (2 sin(distance / 2R))^2 (every pair when distance >= pi R): the same test as
    pair_geometry's atan2 without its cost.  The threshold is moved by a few round-off units (the relative
    error of a squared chord of nearby points is ~ eps R / distance): outward when ``widen`` (a neighbour is
    never lost to rounding), inward otherwise (a rebuild is never missed).
    """
    return params.surface.chord_threshold(distance, dtype, widen)


def _squared_chord(pos_i, pos_j, params: Params):
    """|n_i - n_j|^2 on the sphere; on the strip the squared minimum-image distance (x periodic) [d^2 there]."""
    return params.surface.squared_chord(pos_i, pos_j)


def _close_candidates(pos, active, params: Params, grid, cell_capacity, cutoff):
    """Candidates and the mask of those that are true neighbours (j != i, geodesic distance < cutoff)."""
    n = pos.shape[0]
    cand, valid, max_occupancy = _candidates(pos, active, params, grid, cell_capacity, cutoff)
    close2 = _squared_chord(pos[:, None, :], pos[cand], params) < _chord_threshold(params, cutoff, pos.dtype)
    close = valid & close2 & (cand != jnp.arange(n, dtype=jnp.int32)[:, None])
    return cand, close, max_occupancy
