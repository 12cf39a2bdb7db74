"""The Verlet list's host side: allocation at given positions (capacities measured there, with margins) and
re-allocation after an overflow; the jitted pieces are module-level so that allocating again for the same shapes
compiles nothing.  The list itself, its builds and updates are :mod:`sphere_md.neighbors.verlet_list`.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md.ablations import reach_margin
from sphere_md.boundaries import near_walls
from sphere_md.compile_options import RUN_ONCE
from sphere_md.neighbors.cells import _cells, _close_candidates, _stencil, grid_for
from sphere_md.neighbors.constants import CONTACT_MARGIN, CONTACT_MULTIPLIER, DEFAULT_SKIN
from sphere_md.neighbors.tables import _near_pairs
from sphere_md.neighbors.verlet_list import Capacities, NeighborList, _aligned, rebuild
from sphere_md.params import LEAF_NAMES, Params
from sphere_md.program_store import stored_jit


def _ensemble_params(params: Params, members: int) -> Params:
    """params with every leaf broadcast to (members,), for vmapping over members."""

    changes = {k: jnp.broadcast_to(jnp.asarray(getattr(params, k)), (members,)) for k in LEAF_NAMES}
    return dataclasses.replace(params, **changes)


def _maybe_vmap(fn, batched):
    return jax.vmap(fn) if batched else fn


# Module-level jitted pieces of allocate (static: grid, capacities, batching), so that allocating again for the
# same shapes (a resumed run, a redone chunk, an ensemble) compiles nothing.
@functools.partial(jax.jit, static_argnames=("grid", "batched"), compiler_options=RUN_ONCE)
def _max_occupancy(pos, active, params, cutoff, grid, batched):
    def one(p, a, q):
        return _cells(p, a, q, grid, cutoff.astype(p.dtype))[3][:-1].max(initial=0)

    return _maybe_vmap(one, batched)(pos, active, params)


@functools.partial(jax.jit, static_argnames=("grid", "cell_capacity", "batched"), compiler_options=RUN_ONCE)
def _max_count(pos, active, params, cutoff, grid, cell_capacity, batched):
    """(largest row count, number of unordered pairs) at pos."""
    def one(p, a, q):
        per_row = jnp.sum(_close_candidates(p, a, q, grid, cell_capacity, cutoff.astype(p.dtype))[1], 1)
        return jnp.max(per_row, initial=0), jnp.sum(per_row) // 2

    return _maybe_vmap(one, batched)(pos, active, params)


@stored_jit(static_argnames=("grid", "cell_capacity", "max_neighbors", "max_pairs", "batched"),
            compiler_options=RUN_ONCE)
def _fresh(pos, active, params, cutoff, skin, grid, cell_capacity, max_neighbors, max_pairs, batched):
    def one(p, a, q):
        n = p.shape[0]
        zero = jnp.zeros((), jnp.int32)
        nbrs = NeighborList(
            idx=jnp.full((n, max_neighbors), n, jnp.int32), pair_i=jnp.full((max_pairs,), n, jnp.int32),
            pair_j=jnp.full((max_pairs,), n, jnp.int32), reference=p, active=a, cutoff=cutoff.astype(p.dtype),
            skin=skin.astype(p.dtype), overflow=jnp.asarray(False), n_builds=zero, max_occupancy=zero,
            max_count=zero, max_pair_count=zero, max_step=jnp.zeros((), p.dtype), max_contact_count=zero,
            n_contact_builds=zero, max_wall_count=zero, table=None, cell_capacity=cell_capacity, grid=grid)
        return rebuild(nbrs, p, a, q)

    return _maybe_vmap(one, batched)(pos, active, params)


@functools.partial(jax.jit, static_argnames=("batched",), compiler_options=RUN_ONCE)
def _wall_count(nbrs, pos, active, diameter, params, batched):
    """The number of wall-list disks at pos (for the contact skin of ``nbrs``)."""
    def one(nb, p, a, d, q):
        return jnp.sum(near_walls(p, a, d, q, nb.contact_skin), dtype=jnp.int32)

    return _maybe_vmap(one, batched)(nbrs, pos, active, diameter, params)


@functools.partial(jax.jit, static_argnames=("batched",), compiler_options=RUN_ONCE)
def _contact_count(nbrs, pos, active, diameter, params, batched):
    """The number of contact-list pairs at pos (the pairs of the list ``nbrs`` built there)."""
    def one(nb, p, a, d, q):
        return jnp.sum(_near_pairs(nb.pair_i, nb.pair_j, p, a, d, q, nb.contact_skin), dtype=jnp.int32)

    return _maybe_vmap(one, batched)(nbrs, pos, active, diameter, params)


def allocate(pos, active, diameter, params: Params, skin: float = DEFAULT_SKIN, capacity_multiplier: float = 1.25,
             cell_capacity: int | None = None, max_neighbors: int | None = None, max_pairs: int | None = None,
             max_contacts: int | None = None, min_cell_capacity: int = 1, min_neighbors: int = 1, min_pairs: int = 1,
             min_contacts: int = 1, max_walls: int | None = None, min_walls: int = 1,
             capacities: Capacities | None = None, minimum: Capacities | None = None,
             count: bool = True) -> NeighborList:
    """A neighbor list for ``pos`` (host side, not jittable: it picks the static capacities).

    pos (N, 3), active (N,), diameter (N,) for one system, or with a leading member axis (M, N, ...) for an
    ensemble (then params leaves may be scalars or (M,) arrays; capacities and grid are shared, the result
    has a leading member axis on every leaf, ready for ``jax.vmap(update)``).
    cutoff = max active diameter + ``skin`` [d].  Capacities are the largest ones found at ``pos`` times
    ``capacity_multiplier`` (rounded up, at least one more than found, at least ``min_*``), unless given
    explicitly (``cell_capacity``, ``max_neighbors``, ``max_pairs``: e.g. tiny ones to test the overflow
    flag, or those of a checkpoint).  The half list's P is the pair count found times the multiplier (plus N / 16
    at least, so that a resumed run with the stored cell and row capacities rarely redoes its first chunk);
    its size does not change the results (pairs are in row order, padding adds nothing).  The contact list's
    capacity: the pairs closer than d_ij + CONTACT_FRACTION skin found, times CONTACT_MULTIPLIER (1.1), plus
    CONTACT_MARGIN N (N / 32): a small margin, as every slot costs the law's price (``max_contacts=0``: no contact
    list, the run loop's pair loop runs over the half list).  The wall list that
    comes with the contact list: the disks found within d_i / 2 + contact skin of a parallel times the multiplier,
    plus N / 32 (disks settle onto the bottom wall), at most N rounded up (``max_walls=0``: none, the wall law
    runs over every disk; always none without a contact list).
    ``capacities``: a :class:`Capacities` to take exactly (the keywords ``cell_capacity`` .. ``max_walls`` one by
    one); ``minimum``: one to take at least (the keywords ``min_*``).  ``count=False``: nothing is counted at
    ``pos`` (every count taken as zero, so the capacities are the minimum's with the same rounding): for a caller
    that knows the minimum holds there (:func:`sphere_md.capacities.allocate`); four programs fewer.
    """
    if capacities is not None:
        cell_capacity, max_neighbors, max_pairs, max_contacts, max_walls = dataclasses.astuple(capacities)
    if minimum is not None:
        min_cell_capacity, min_neighbors, min_pairs, min_contacts, min_walls = dataclasses.astuple(minimum)
    pos = jnp.asarray(pos)
    batched = pos.ndim == 3
    active = jnp.asarray(active, bool)
    diameter = np.asarray(diameter)
    d_max = float(np.max(np.where(np.asarray(active), diameter, 0.0), initial=0.0))
    d_max = d_max if d_max > 0 else float(np.max(diameter, initial=1.0))
    # an ablation whose overlap is not the geodesic one sees pairs up to reach_margin closer (sphere_md.ablations)
    cutoff = d_max + float(skin) + float(np.max(np.asarray(reach_margin(params, d_max))))
    grid = grid_for(params, cutoff)
    stencil_size = len(_stencil(grid, params.surface.cell_periodic))
    if batched:
        params = _ensemble_params(params, pos.shape[0])
    cutoff_arr, skin_arr = jnp.asarray(cutoff, pos.dtype), jnp.asarray(skin, pos.dtype)

    def grow(found):
        return max(int(math.ceil(found * capacity_multiplier)), found + 1)

    if cell_capacity is None:
        occupancy = _max_occupancy(pos, active, params, cutoff_arr, grid, batched) if count else 0
        cell_capacity = max(grow(int(np.max(occupancy))), min_cell_capacity)
    if max_neighbors is None or max_pairs is None:
        counts, pairs = (_max_count(pos, active, params, cutoff_arr, grid, int(cell_capacity), batched) if count
                         else (0, 0))
        if max_neighbors is None:
            max_neighbors = min(max(grow(int(np.max(counts))), min_neighbors), stencil_size * cell_capacity)
        if max_pairs is None:
            n = pos.shape[-2]
            max_pairs = _aligned(min(max(grow(int(np.max(pairs))) + n // 16, min_pairs),
                                     (n * int(max_neighbors)) // 2 + 1))
    nbrs = _fresh(pos, active, params, cutoff_arr, skin_arr, grid, int(cell_capacity), int(max_neighbors),
                  int(max_pairs), batched)
    if max_contacts is None:
        found = int(np.max(np.asarray(_contact_count(nbrs, pos, jnp.asarray(active), jnp.asarray(diameter, pos.dtype),
                                                     params, batched)), initial=0)) if count else 0
        margin = int(CONTACT_MARGIN * pos.shape[-2])
        max_contacts = min(_aligned(max(int(math.ceil(found * CONTACT_MULTIPLIER)) + margin, found + 1, min_contacts)),
                           int(max_pairs))
    if max_contacts == 0:
        max_walls = 0
    elif max_walls is None:
        found = int(np.max(np.asarray(_wall_count(nbrs, pos, jnp.asarray(active), jnp.asarray(diameter, pos.dtype),
                                                  params, batched)), initial=0)) if count else 0
        n = pos.shape[-2]
        max_walls = min(_aligned(max(grow(found) + n // 32, min_walls)), _aligned(n))
    return dataclasses.replace(nbrs, contact_capacity=int(max_contacts), wall_capacity=int(max_walls))


def reallocate(nbrs: NeighborList, pos, active, diameter, params: Params, capacity_multiplier: float = 1.25,
               skin: float | None = None) -> NeighborList:
    """A larger list after an overflow: capacities from ``pos`` and at least what ``nbrs`` saw, grown.

    Use it to redo a chunk whose list overflowed: the new capacities cover the largest occupancy, neighbour,
    pair and contact counts ``nbrs`` met during the chunk (times ``capacity_multiplier``; the contact count, which
    grows fastest as a system settles, times its square), and at least the capacities ``nbrs`` had, so the redo
    cannot overflow the same way.  The skin is
    kept unless ``skin`` is given.  A list without a contact list (``contact_capacity`` 0) gets none again.
    """
    def grow(found):
        found = int(np.max(np.asarray(found)))
        return max(int(math.ceil(found * capacity_multiplier)), found + 1)

    if skin is None:
        skin = float(np.max(np.asarray(nbrs.skin)))
    # never smaller than the list was (a list sized from packing bounds keeps them where it did not overflow)
    return allocate(pos, active, diameter, params, skin=skin, capacity_multiplier=capacity_multiplier,
                    max_contacts=None if nbrs.contact_capacity > 0 else 0,
                    min_cell_capacity=max(grow(nbrs.max_occupancy), nbrs.cell_capacity),
                    min_neighbors=max(grow(nbrs.max_count), nbrs.max_neighbors),
                    min_pairs=max(grow(nbrs.max_pair_count), nbrs.max_pairs),
                    min_contacts=max(grow(grow(nbrs.max_contact_count)), nbrs.contact_capacity),
                    max_walls=None if nbrs.wall_capacity > 0 else 0,
                    min_walls=max(grow(grow(nbrs.max_wall_count)), nbrs.wall_capacity))


def capacity_of(nbrs: NeighborList | None):
    """(cell_capacity, max_neighbors, skin) of a list, (0, 0, 0.0) for None: what a checkpoint keeps."""
    if nbrs is None:
        return 0, 0, 0.0
    return nbrs.cell_capacity, nbrs.max_neighbors, float(np.max(np.asarray(nbrs.skin)))
