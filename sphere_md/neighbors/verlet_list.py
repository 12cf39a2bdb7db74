"""The Verlet list: its state (NeighborList), builds, the skin tests and updates (allocation and re-allocation,
host side: :mod:`sphere_md.neighbors.allocation`)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md._pytree import dataclass, static_field
from sphere_md.neighbors.cells import (
    _chord_threshold,
    _close_candidates,
    _grid_ok,
    _squared_chord,
    member_grid,
)
from sphere_md.neighbors.compaction import _compact_rows, _exclusive_cumsum, _ranks_in_row
from sphere_md.neighbors.constants import (
    CONTACT_BUILD_FRACTION,
    CONTACT_FRACTION,
    REBUILD_FRACTION,
    SLOT_ALIGNMENT,
)
from sphere_md.neighbors.tables import PairTable, contact_table, pair_table, spin_table, wall_table
from sphere_md.params import Params


@dataclasses.dataclass(frozen=True)
class Capacities:
    """The Verlet list's static slot counts, the shapes the compiled run loop is built for.

    cell      slots per chart cell                       row       neighbours per disk (the dense rows' width)
    pairs     slots of the half list (unordered pairs)   contacts  slots of the contact list (0: none, the pair
                                                                   loop runs over the half list)
    walls     slots of the wall list (0: none, the wall law runs over every disk)

    ``as_array`` / ``from_array`` are the checkpoint's form (SimCarry.neighbor_capacity, this field order);
    :func:`sphere_md.neighbors.allocate` takes one as ``capacities`` (exactly these) or ``minimum`` (at least these,
    e.g. the packing bounds of :func:`sphere_md.capacities.run_capacities`).
    """

    cell: int
    row: int
    pairs: int
    contacts: int
    walls: int

    FIELDS = ("cell", "row", "pairs", "contacts", "walls")

    def as_array(self):
        return jnp.array([self.cell, self.row, self.pairs, self.contacts, self.walls], jnp.int32)

    @staticmethod
    def from_array(values) -> Capacities:
        """From a checkpoint's (5,) array, or the largest of an ensemble's (M, 5) rows."""
        row = np.asarray(values).reshape(-1, len(Capacities.FIELDS)).max(axis=0)
        return Capacities(*(int(v) for v in row))

    def at_least(self, other: Capacities) -> Capacities:
        return Capacities(*(max(a, b) for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(other),
                                                       strict=True)))


@dataclass
class NeighborList:
    """A dense, symmetric neighbor list (per system; under vmap every leaf gets a leading member axis).

    idx            (N, K) int32: the neighbours j of disk i (geodesic distance < cutoff at the last build),
                   padded with N, each row in candidate order (cell by cell)
    pair_i, pair_j (P,) int32: the half list, each pair of ``idx`` once with i < j, in row order, padded with
                   N (P = max_pairs, static)
    reference      (N, 3): positions at the last build
    active         (N,) bool: the active mask at the last build
    cutoff         d_max + skin [d], the list's radius
    skin           [d]; a rebuild happens when an active disk has moved more than REBUILD_FRACTION skin
    overflow       bool, sticky: some build exceeded a capacity (or the grid was too fine), or check_step found a
                   disk further than skin / 2 from its reference position: re-allocate and redo
    n_builds       number of builds since allocation (int32)
    max_occupancy  the largest cell occupancy seen at any build (exact, also when over capacity)
    max_count      the largest number of neighbours of a disk seen at any build (exact unless a cell overflowed)
    max_pair_count the largest number of pairs seen at any build (exact unless a cell or a row overflowed)
    max_step       the largest displacement of a disk within one step seen by :func:`check_step` [d] (R times the
                   chord of the unit normals on the sphere, <= the geodesic; the distance on the strip)
    max_contact_count  the largest number of contact-list pairs seen at any build of one (exact unless the half
                   list overflowed)
    n_contact_builds   number of contact-list builds since allocation (int32; each build of the list makes one)
    max_wall_count     the largest number of wall-list disks seen at any build of one
    table          the :class:`PairTable` the pair loop runs over, or None (inside the run loop only:
                   :func:`sphere_md.simulation.scan_records` makes it at each rebuild and drops it at the end):
                   the contact list when ``contact_capacity`` > 0 and the model has no spin, else the half list
    cell_capacity  static: slots per cell
    grid           static: (nx, ny), cells across the band (theta) and along it (phi): the shapes, the largest
                   grid of the members; each member's own (:func:`sphere_md.neighbors.cells.member_grid`) is at
                   most this, computed from its params at every build
    contact_capacity   static: slots of the contact list (0: the run loop's pair loop runs over the half list)
    wall_capacity      static: slots of the wall list that comes with the contact list (0: none, the wall law
                       runs over every disk)
    """

    idx: jnp.ndarray
    pair_i: jnp.ndarray
    pair_j: jnp.ndarray
    reference: jnp.ndarray
    active: jnp.ndarray
    cutoff: jnp.ndarray
    skin: jnp.ndarray
    overflow: jnp.ndarray
    n_builds: jnp.ndarray
    max_occupancy: jnp.ndarray
    max_count: jnp.ndarray
    max_pair_count: jnp.ndarray
    max_step: jnp.ndarray
    max_contact_count: jnp.ndarray
    n_contact_builds: jnp.ndarray
    max_wall_count: jnp.ndarray
    table: PairTable | None = None
    cell_capacity: int = static_field(default=1)
    grid: tuple = static_field(default=(1, 1))
    contact_capacity: int = static_field(default=0)
    wall_capacity: int = static_field(default=0)

    @property
    def max_neighbors(self) -> int:
        """K, the static number of neighbour slots per disk."""
        return self.idx.shape[-1]

    @property
    def max_pairs(self) -> int:
        """P, the static number of slots of the half list."""
        return self.pair_i.shape[-1]

    @property
    def contact_skin(self):
        """The contact list's skin, CONTACT_FRACTION of the list's [d]."""
        return CONTACT_FRACTION * self.skin

    @property
    def in_contact_mode(self) -> bool:
        """Whether the list carries a contact list (its table has a reference): what the run loop's rules follow."""
        return self.table is not None and self.table.reference is not None

    @property
    def capacities(self) -> Capacities:
        """The list's static slot counts."""
        return Capacities(self.cell_capacity, self.max_neighbors, self.max_pairs, self.contact_capacity,
                          self.wall_capacity)


def _aligned(slots: int) -> int:
    """``slots`` rounded up to a multiple of SLOT_ALIGNMENT."""
    return -(-slots // SLOT_ALIGNMENT) * SLOT_ALIGNMENT


def half_list(idx, max_pairs: int | None = None):
    """The half list of a dense symmetric (N, K) list: (pair_i, pair_j, count), each pair once with i < j.

    Pairs in row order (i ascending, then the row's order), padded with N to ``max_pairs`` slots (default
    N K, which always suffices); ``count`` is the number of pairs (more than ``max_pairs``: the excess is
    dropped and the caller flags an overflow).
    """
    n, k = idx.shape
    max_pairs = n * k if max_pairs is None else max_pairs
    rows = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], idx.shape)
    owned = (idx < n) & (idx > rows)
    per_row = jnp.sum(owned, axis=1, dtype=jnp.int32)
    slot = jnp.where(owned, _exclusive_cumsum(per_row)[:, None] + _ranks_in_row(owned), max_pairs)
    fill = jnp.full((max_pairs,), n, jnp.int32)
    pair_i = fill.at[slot.reshape(-1)].set(rows.reshape(-1), mode="drop")
    pair_j = fill.at[slot.reshape(-1)].set(idx.reshape(-1).astype(jnp.int32), mode="drop")
    return pair_i, pair_j, jnp.sum(per_row)


def _build(pos, active, params: Params, cutoff, grid, cell_capacity, max_neighbors, max_pairs):
    """One build: (idx, pair_i, pair_j, overflow, max_occupancy, max_count, pair count) at these positions."""
    n = pos.shape[0]
    cand, close, max_occupancy = _close_candidates(pos, active, params, grid, cell_capacity, cutoff)
    # Each row's neighbours in candidate order (cell by cell) in its first slots; a sort of the rows cost 6x more.
    # The mask materialised first (a barrier: sphere_md.simulation.advance keeps them on the CPU): fused into the
    # bit words' reduction, its distance computation ran 6x slower.
    close = jax.lax.optimization_barrier(close)
    count = jnp.sum(close, axis=1, dtype=jnp.int32)
    idx = _compact_rows(cand, close, max_neighbors, n)
    max_count = jnp.max(count, initial=0)
    pair_i, pair_j, pair_count = half_list(idx, max_pairs)
    overflow = ((max_occupancy > cell_capacity) | (max_count > max_neighbors) | (pair_count > max_pairs)
                | ~_grid_ok(params, cutoff, member_grid(params, cutoff, grid)))
    return (idx, pair_i, pair_j, overflow, max_occupancy.astype(jnp.int32), max_count.astype(jnp.int32),
            pair_count.astype(jnp.int32))


def rebuild(nbrs: NeighborList, pos, active, params: Params, statics=None) -> NeighborList:
    """Rebuild the list at ``pos`` now (jit/scan-safe); ``overflow`` is or-ed with this build's.

    ``statics`` = (diameter, mass) of the disks: the rebuilt list then carries their :class:`PairTable` (its contact
    list, :func:`rebuild_contacts`, when :func:`uses_contacts`).
    """
    idx, pair_i, pair_j, overflow, occupancy, count, pair_count = _build(
        pos, active, params, nbrs.cutoff, nbrs.grid, nbrs.cell_capacity, nbrs.max_neighbors, nbrs.max_pairs)
    nbrs = NeighborList(idx, pair_i, pair_j, pos, active, nbrs.cutoff, nbrs.skin, nbrs.overflow | overflow,
                        nbrs.n_builds + 1, jnp.maximum(nbrs.max_occupancy, occupancy),
                        jnp.maximum(nbrs.max_count, count), jnp.maximum(nbrs.max_pair_count, pair_count),
                        nbrs.max_step, nbrs.max_contact_count, nbrs.n_contact_builds, nbrs.max_wall_count, None,
                        nbrs.cell_capacity, nbrs.grid, nbrs.contact_capacity, nbrs.wall_capacity)
    if statics is None:
        return nbrs
    if uses_contacts(nbrs, params):
        return rebuild_contacts(nbrs, pos, active, params, statics)
    if params.spin:
        return dataclasses.replace(nbrs, table=spin_table(pair_i, pair_j, active, *statics))
    return dataclasses.replace(nbrs, table=pair_table(pair_i, pair_j, active, *statics))


def uses_contacts(nbrs: NeighborList, params: Params) -> bool:
    """Whether the run loop's pair loop runs over a contact list (static): a contact capacity and no spin (the
    model with spin keeps its tangential springs per half-list slot)."""
    return nbrs.contact_capacity > 0 and not params.spin


def rebuild_contacts(nbrs: NeighborList, pos, active, params: Params, statics) -> NeighborList:
    """The list with its contact list rebuilt at ``pos`` from its half list (``statics`` = (diameter, mass)).

    The half list must hold every pair closer than d_max + contact skin at ``pos``: true while every disk is within
    (skin - contact skin) / 2 = 3/8 skin of the list's build (module docstring).
    """
    table, count = contact_table(nbrs.pair_i, nbrs.pair_j, pos, active, *statics, params, nbrs.contact_skin,
                                 nbrs.contact_capacity)
    overflow = count > nbrs.contact_capacity
    wall_count = nbrs.max_wall_count
    if nbrs.wall_capacity > 0:
        wall_disks, wall_mask, wall_count = wall_table(pos, active, statics[0], params, nbrs.contact_skin,
                                                       nbrs.wall_capacity)
        table = dataclasses.replace(table, wall_disks=wall_disks, wall_mask=wall_mask)
        overflow = overflow | (wall_count > nbrs.wall_capacity)
    return dataclasses.replace(nbrs, table=table, overflow=nbrs.overflow | overflow,
                               max_contact_count=jnp.maximum(nbrs.max_contact_count, count),
                               max_wall_count=jnp.maximum(nbrs.max_wall_count, wall_count),
                               n_contact_builds=nbrs.n_contact_builds + 1)


def needs_rebuild(nbrs: NeighborList, pos, active, params: Params, fraction: float = REBUILD_FRACTION):
    """True when an active disk has moved more than ``fraction`` skin (geodesic) since the last build, or the mask
    changed."""
    # chord > threshold <=> geodesic > fraction skin (monotone); the threshold errs on the early side.
    moved2 = _squared_chord(nbrs.reference, pos, params)
    limit2 = _chord_threshold(params, fraction * nbrs.skin, pos.dtype, widen=False)
    return jnp.any(active & (moved2 > limit2)) | jnp.any(active != nbrs.active)


def update(nbrs: NeighborList, pos, active, params: Params, axis_name=None, statics=None) -> NeighborList:
    """The list for a force evaluation at ``pos``: itself if no disk moved more than REBUILD_FRACTION skin (with a
    contact list: its contact list remade when a disk moved REBUILD_FRACTION contact skin, module docstring), else
    a rebuild (``lax.cond``).  Call it at the positions of the evaluation: the list it returns is valid there.

    jit-, scan- and vmap-safe.  Under ``jax.vmap(..., axis_name=name)`` pass ``axis_name=name``: the members
    then rebuild together and the cond stays a real branch (see the module docstring).  ``statics`` =
    (diameter, mass): a rebuild remakes the :class:`PairTable` (give it when ``nbrs`` has one).
    """
    def agreed(need):
        return need if axis_name is None else jax.lax.psum(need.astype(jnp.int32), axis_name) > 0

    if not nbrs.in_contact_mode:
        return jax.lax.cond(agreed(needs_rebuild(nbrs, pos, active, params)),
                            lambda: rebuild(nbrs, pos, active, params, statics), lambda: nbrs)

    def refresh():
        # The whole list only when it needs it; else the contact list alone, from the list's pairs.
        return jax.lax.cond(agreed(needs_rebuild(nbrs, pos, active, params, CONTACT_BUILD_FRACTION)),
                            lambda: rebuild(nbrs, pos, active, params, statics),
                            lambda: rebuild_contacts(nbrs, pos, active, params, statics))

    return jax.lax.cond(agreed(needs_contact_rebuild(nbrs, pos, active, params)), refresh, lambda: nbrs)


def needs_contact_rebuild(nbrs: NeighborList, pos, active, params: Params):
    """True when an active disk has moved more than REBUILD_FRACTION contact skin since the contact list's build, or
    the mask changed (the list must have a contact list)."""
    moved2 = _squared_chord(nbrs.table.reference, pos, params)
    limit2 = _chord_threshold(params, REBUILD_FRACTION * nbrs.contact_skin, pos.dtype, widen=False)
    return jnp.any(active & (moved2 > limit2)) | jnp.any(active != nbrs.active)


def check_step(nbrs: NeighborList, before, after, active, params: Params) -> NeighborList:
    """Flag ``overflow`` if an active disk is further than REBUILD_FRACTION skin (just inside skin / 2) from its
    reference position at ``after`` (with a contact list: REBUILD_FRACTION contact skin from the contact list's
    build, module docstring), and keep the largest displacement from ``before`` to ``after`` in ``max_step``.

    The invariant the list needs for a force evaluation at ``after``.  :func:`update` keeps it at the positions it
    is given, so the run loop (which updates at every force evaluation) does not call this; it is the independent
    check for a caller that evaluates forces where it did not update the list.
    """
    reference, skin = nbrs.reference, nbrs.skin
    if nbrs.in_contact_mode:
        # The contact list's invariant (module docstring); the list's own follows from it.
        reference, skin = nbrs.table.reference, nbrs.contact_skin
    moved2 = jnp.where(active, _squared_chord(reference, after, params), 0.0)
    limit2 = _chord_threshold(params, REBUILD_FRACTION * skin, after.dtype, widen=False)
    step2 = jnp.where(active, _squared_chord(before, after, params), 0.0)
    step = params.surface.chord_scale * jnp.sqrt(jnp.max(step2, initial=0.0))
    return dataclasses.replace(nbrs, overflow=nbrs.overflow | jnp.any(moved2 > limit2),
                               max_step=jnp.maximum(nbrs.max_step, step.astype(nbrs.max_step.dtype)))
