"""O(N) neighbor lists for the band (sphere or strip), and the pair loop over them.

The list is a cell list of our own (jax-md's ``partition.neighbor_list`` wants a concrete box, while our
radius is a traced leaf that differs between the members of a vmapped ensemble).  Cells live on a flat chart
of the band whose distances never exceed the geodesic ones, so that a pair closer than the cutoff always sits
in neighbouring cells:

* sphere: X = R (theta - theta_top) (meridional arc) and Y = R sin(theta_min') phi, periodic with period
  2 pi R sin(theta_min'), where theta_min' = theta_top - cutoff / R is the top parallel moved poleward by a
  margin.  On the sphere ds^2 = R^2 dtheta^2 + R^2 sin^2(theta) dphi^2, which is >= dX^2 + dY^2 wherever
  sin(theta) >= sin(theta_min'), i.e. for theta in [theta_min', pi - theta_min'] (the band is symmetric).  A
  geodesic shorter than the cutoff between two centres of the band stays within cutoff / 2 of one of its ends,
  hence inside that zone even if it bulges out of the band (or one centre is up to cutoff / 2 outside it);
  its chart length, and so the chart distance of its ends, is at most its geodesic length.
* strip: the chart is (x, y) itself (X = R L - y across, Y = x along the band, periodic with length 2 pi R).

Cells are at least the cutoff wide in both chart directions, so the 3 x 3 block of cells around a disk's cell
holds every disk closer than the cutoff (across the periodic phi = 0 / 2 pi seam as well; across X the grid
is not periodic and disks outside the band are clipped into the edge row, which keeps neighbouring rows
neighbouring).  The grid dimensions (nx, ny) are static: :func:`allocate` picks them on the host from the
smallest band of all members, so every member's cells are at least the cutoff wide; :func:`update` checks it
again for the values it is given (and flags ``overflow`` if not).

Build: positions -> cell ids -> argsort (cell starts and counts) -> per disk, the candidates of the 3 x 3
cells (``cell_capacity`` slots each) -> exact geodesic-distance filter (:func:`sphere_md.space.pair_geometry`)
with cutoff = d_max + skin -> a dense (N, K) index array, fill value N (jax-md's Dense convention), in cell
order; each pair appears in both rows (a full, symmetric list).  From it, the half list: every unordered pair
once, (pair_i, pair_j) with i < j, in row order, padded with N to the static ``max_pairs``; the pair loop runs
over it (one law evaluation per pair, both disks' forces scattered into one (N, 3) buffer: measured 2.4x
faster than the dense rows at N = 16 000, whose K is the largest row count, about twice the mean).  The
``overflow`` flag is set (and stays set) when a cell holds more than ``cell_capacity`` disks, a disk has more
than K neighbours, there are more than ``max_pairs`` pairs, or the grid is too fine for the band: the caller
MUST check it after a chunk of steps and, if set, re-allocate (:func:`reallocate`) and redo the chunk.  Pairs
are never dropped silently.

Verlet skin: the list keeps the positions of its last build.  The list is complete for a force evaluation at which
every disk is within skin / 2 of its reference position: by the triangle inequality a pair closer than d_max then
was closer than d_max + skin = cutoff at the build.  The run loop (:func:`sphere_md.simulation.scan_records`) hands
the integrator a refresh function, which the integrator calls at the positions of its force evaluation (after
Verlet's drift, at Gear's predicted positions; see :mod:`sphere_md.integrators.base`): :func:`update` there
rebuilds (``lax.cond``) only when some active disk has moved more than REBUILD_FRACTION skin = skin / 2 (1 - 1e-2)
along the sphere since the last build (or the active mask changed).  So the invariant holds at every force
evaluation by construction, whatever the length of the step (the textbook rule; an update at the start of the step
would have to keep an allowance for the step in hand, 1.5x more rebuilds in ballistic motion).  The 1 % kept in hand
(1.25e-4 d for the default contact skin, 0.025 d) covers the positions after the step where they differ from those
of the evaluation: Gear's corrector moves them by dt^2 / 2 times its correction of the acceleration (~1e-7 d), and
the records and the guard evaluate there.  :func:`check_step` is the independent check of that invariant at given
positions (it flags ``overflow``), for tests and for a caller that evaluates forces where it did not update the
list.
Inactive disks are put in a sentinel cell: they are no one's candidate and their rows are empty.

The contact list (the run loop's pair loop).  Most half-list pairs are not touching (at N = 16 000 in the
benchmark's state: 31 000 pairs closer than 1.3 d, 2 300 touching, 20 000 closer than 1.075 d), and a vectorised
law costs the same for every slot.  So the run loop evaluates the law over a second, shorter list: the half-list
pairs closer than d_ij + s at its own build, s = CONTACT_FRACTION skin (1/12), compacted into ``contact_capacity``
slots and interleaved so that neighbouring slots hold different disks (:func:`contact_table`, kept as the list's
:class:`PairTable` with its build positions as ``reference``).  It holds every touching pair at a force evaluation
if (1) every disk is within s / 2 of the contact list's build (a pair touching now was closer than d_ij + s then)
and (2) at that build every disk was within (skin - s) / 2 of the list's own build (so such a pair was closer than
d_ij + s + (skin - s) <= d_max + skin at the list's build: it is in the half list).  :func:`update` keeps both at
the positions it is given: it remakes the contact list alone from the half list (~0.6 ms at N = 16 000, against
~6.5 ms for the whole list) when a disk has moved REBUILD_FRACTION s = s / 2 (1 - 1e-2) since its build, and the
whole list as well when some disk is then beyond CONTACT_BUILD_FRACTION skin = (skin - s) / 2 = 11/24 skin of the
list's build.  (1) implies the list's own skin / 2 invariant; :func:`check_step` checks (1) for a list with a
contact list.  The model with spin keeps its tangential springs per half-list slot (row order, where they are
remapped by pair after a rebuild) and runs the law over the half list interleaved (:func:`spin_table`: the same
permutation as a contact list's, the springs gathered into it and back each step).

The wall list (the run loop's wall law).  The contact list's build also lists the disks within d_i / 2 + s of a
parallel (the driven bottom one widened by the drive amplitude |A|), ascending, in ``wall_capacity`` slots
(:func:`wall_table`), and :func:`sphere_md.forces.interactions` runs the wall law over them alone
(:func:`sphere_md.boundaries.listed_wall_terms`).  A wall gap R (theta - theta_top) or R (theta_bot + A sin(2 pi f t) /
R - theta) moves by at most the distance the disk moves along the sphere (on the strip, y) plus |A| for the
drive, so under invariant (1) every disk that touches a wall at a force evaluation is listed; the margin s is
twice the bound.  Too few slots are flagged like the other capacities.

Under ``jax.vmap`` a ``lax.cond`` with a batched predicate runs both branches (a rebuild every step).  Pass
``axis_name`` (the one given to ``jax.vmap``) to :func:`update`: the members then agree (any member moved too
far -> all rebuild) and the predicate is unbatched, so a step costs only the displacement check.  Capacities
(cell_capacity, K) are static and shared by all members.

Units: lengths in disk diameters d, positions as in :mod:`sphere_md.space` (unit normals on the sphere,
(x, y, 0) on the strip).

The pair loop over a list is :func:`neighbor_pairs`; :func:`sphere_md.forces.interactions` calls it when
given ``neighbors=`` (and :func:`sphere_md.pair_loops.all_pairs` otherwise), so every integrator and the
recording share one force evaluation.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md._pytree import dataclass, static_field
from sphere_md.ablations import ablated_pair_end, reach_margin
from sphere_md.boundaries import near_walls
from sphere_md.laws import contact_pair_forces, normal_and_shear, pair_constants
from sphere_md.pair_loops import deepest, no_ablation
from sphere_md.params import LEAF_NAMES, Params

# Cells are made this much wider than the cutoff, so that round-off in the cell index (float32 theta, phi)
# can never separate a pair closer than the cutoff by two cells.
_CELL_SAFETY = 1.0 + 1e-3
# The list is complete while every disk is within this fraction of the skin of its reference position ...
VALID_FRACTION = 0.5
# ... and update() rebuilds it at a force evaluation where some disk has moved more than this fraction: 1 % of
# it kept in hand for the positions after the step (Gear's corrector; module docstring).
REBUILD_FRACTION = VALID_FRACTION * (1.0 - 1e-2)
# The contact list's skin, as a fraction of the list's skin, and the distance from the list's build beyond which
# a contact build rebuilds the whole list first, (1 - CONTACT_FRACTION) / 2 = 11/24 of the skin: then every pair
# the contact list looks for is in the list (module docstring).  At N = 16 000 in the benchmark (in-process A/B of
# its chunks): 1/4 -> 1/8 -> 1/12 of the skin took 22 656 -> 18 176 -> 15 808 law slots, 145 -> 283 -> ~400
# contact builds (~0.7 ms each) per 2480 steps, and each step 3-5 % and then 1-4 % less; 1/16 was slower.
CONTACT_FRACTION = 1 / 12
CONTACT_BUILD_FRACTION = 0.5 * (1.0 - CONTACT_FRACTION)
# Measured capacities (pair and contact slots) are rounded up to a multiple of this: XLA's CPU loops over an odd
# number of slots ran 1.5x slower (2.21 against 1.43 ms a step at N = 16 000 with 25 623 against 25 624 slots).
SLOT_ALIGNMENT = 64
# The contact list's capacity: the count found times this plus this fraction of N (module docstring of allocate).
# Every slot costs the law's full price, so the margin is kept small: 26 176 -> 22 400 slots (count 20 175) made
# the run loop 0.15 ms a step faster at N = 16 000; a count that grows past it is an overflow, redone with 1.25^2
# times the count seen (reallocate).
CONTACT_MULTIPLIER = 1.1
CONTACT_MARGIN = 1 / 32


@dataclass
class PairTable:
    """What the pair loop needs of each half-list slot besides positions and velocities (per system).

    i, j               (P,) int32: pair_i, pair_j with the padding N replaced by the self pair (N-1, N-1)
                       (s = 0, masked, finite gradients); i ascending in the half list, interleaved in a contact list
    mask               (P,) bool: a real pair of two active disks
    contact_diameter   (P,) d_ij = (d_i + d_j) / 2 [d]
    effective_mass     (P,) m_e = 2 m_i m_j / (m_i + m_j) [m]
    reference          None for the whole half list; for a contact list (:func:`contact_table`: the slots are
                       then the half-list pairs closer than d_ij + contact skin at the build, compacted), the
                       positions (N, 3) of that build
    wall_disks         None, or with a contact list its wall list (:func:`wall_table`): (W,) int32, the disks
                       within d_i / 2 + contact skin (+ |A| at the bottom) of a parallel at the build, ascending,
                       padded with N - 1
    wall_mask          (W,) bool: a real slot of an active disk (None without a wall list)
    order              None, or for the model with spin (:func:`spin_table`) the half-list slot (row order, where
                       the springs live) of each table slot: the table is the half list interleaved

    It changes only when the list is rebuilt, so the run loop makes it in the rebuild (:func:`update` with
    ``statics=``) instead of every step: at N = 16 000 these gathers, selects and the division are ~0.3 ms of a
    ~2.8 ms step when they are per-step work.  Made from the state the run loop advances (whose active mask
    the list follows, and whose diameters and masses a run does not change); :func:`neighbor_pairs` makes it
    from its own arguments when the list has none.
    """

    i: jnp.ndarray
    j: jnp.ndarray
    mask: jnp.ndarray
    contact_diameter: jnp.ndarray
    effective_mass: jnp.ndarray
    reference: jnp.ndarray | None = None
    wall_disks: jnp.ndarray | None = None
    wall_mask: jnp.ndarray | None = None
    order: jnp.ndarray | None = None


def pair_table(pair_i, pair_j, active, diameter, mass, reference=None) -> PairTable:
    """The :class:`PairTable` of a half list (padded with N) for these disks."""
    n = active.shape[0]
    valid = pair_i < n
    i = jnp.where(valid, pair_i, n - 1)
    j = jnp.where(valid, pair_j, n - 1)
    return PairTable(i, j, valid & active[i] & active[j], *pair_constants(diameter[i], diameter[j], mass[i], mass[j]),
                     reference)


def interleaved_rank(slot, capacity: int):
    """The inverse of :func:`interleaved_slot`: the row-order rank held by ``slot`` of an interleaved table
    (slot y A + x holds rank x B + y, A lanes of B slots)."""
    lanes = interleave_lanes(capacity)
    lanes_arr = jnp.asarray(lanes, slot.dtype)
    return jax.lax.rem(slot, lanes_arr) * jnp.asarray(capacity // lanes, slot.dtype) + jax.lax.div(slot, lanes_arr)


def spin_table(pair_i, pair_j, active, diameter, mass, reference=None) -> PairTable:
    """The :class:`PairTable` of the whole half list, interleaved (:func:`interleaved_slot`), for the model with
    spin: its springs stay per half-list slot in row order (where :mod:`sphere_md.rotation` remaps them by pair),
    the law runs over the interleaved slots (``order``: the half-list slot of each), so the scatter of the forces
    and torques onto the first disks no longer updates one row several times in a row."""
    order = interleaved_rank(jnp.arange(pair_i.shape[0], dtype=jnp.int32), pair_i.shape[0])
    table = pair_table(pair_i[order], pair_j[order], active, diameter, mass, reference)
    return dataclasses.replace(table, order=order)


def _near_pairs(pair_i, pair_j, pos, active, diameter, params: Params, skin):
    """Per half-list slot: a real pair of two active disks closer than d_ij + ``skin`` at ``pos`` (the chord
    test, widened by round-off)."""
    n = pos.shape[0]
    valid = pair_i < n
    i = jnp.where(valid, pair_i, n - 1)
    j = jnp.where(valid, pair_j, n - 1)
    contact = 0.5 * (diameter[i] + diameter[j])
    reach = contact + skin + reach_margin(params, contact)
    return (valid & active[i] & active[j]
            & (_squared_chord(pos[i], pos[j], params) < _chord_threshold(params, reach, pos.dtype)))


def contact_table(pair_i, pair_j, pos, active, diameter, mass, params: Params, skin, capacity: int):
    """(table, count): the contact list, the half-list pairs closer than d_ij + ``skin`` at ``pos`` [d].

    The pairs of (pair_i, pair_j) whose geodesic distance (by the monotone chord test, widened by round-off) is
    below d_ij + skin, both disks active, compacted in row order into ``capacity`` slots padded with N and then
    interleaved (:func:`interleaved_slot`: the scatter of the forces onto the first disks runs 3.5x faster); the
    deepest pair's disk is still the half list's (:func:`sphere_md.pair_loops.deepest` takes the smallest first disk
    among the deepest pairs); ``count`` is the number of such pairs (more than ``capacity``: the excess is dropped
    and the caller flags an overflow).  The table keeps ``pos`` as its reference: it holds every contact while each
    disk stays within skin / 2 of it, provided the half list held every pair closer than d_max + skin at ``pos``
    (module docstring).
    """
    n = pos.shape[0]
    # materialised once (a barrier, kept in sphere_md.simulation.advance) for its three consumers
    near = jax.lax.optimization_barrier(_near_pairs(pair_i, pair_j, pos, active, diameter, params, skin))
    count = jnp.sum(near, dtype=jnp.int32)
    rank = _exclusive_cumsum(near.astype(jnp.int32))
    # ranks beyond the capacity are dropped (the interleaving would map them onto real slots)
    slot = jnp.where(near & (rank < capacity), interleaved_slot(rank, capacity), capacity)
    # one scatter (of the half-list slot) and two gathers instead of two scatters: XLA's CPU scatter is a serial loop
    source = jnp.full((capacity,), pair_i.shape[0], jnp.int32).at[slot].set(
        jnp.arange(pair_i.shape[0], dtype=jnp.int32), mode="drop")
    near_i = jnp.take(pair_i, source, mode="fill", fill_value=n)
    near_j = jnp.take(pair_j, source, mode="fill", fill_value=n)
    return pair_table(near_i, near_j, active, diameter, mass, reference=pos), count


def interleave_lanes(capacity: int) -> int:
    """The number of lanes of :func:`interleaved_slot` for ``capacity`` slots: its largest divisor <= 64."""
    return max(a for a in range(1, min(64, max(capacity, 1)) + 1) if capacity % a == 0)


def interleaved_slot(rank, capacity: int):
    """The slot of the pair of row-order rank ``rank`` (0 <= rank < capacity) in an interleaved table.

    With A = :func:`interleave_lanes` lanes and B = capacity / A, rank x B + y goes to slot y A + x: neighbouring
    slots hold pairs B apart in row order, so of different disks.  In row order the scatter-add of the pair
    forces onto their first disks updates the same row several times in a row, and each update waits for the
    last one's store: at N = 16 000 that scatter took 160 us against 45 us interleaved (XLA's CPU backend; the
    scatter onto the second disks, in no particular order, 55 us).
    """
    lanes = interleave_lanes(capacity)
    per_lane = jnp.asarray(capacity // lanes, rank.dtype)
    # C-style remainder and quotient (rank >= 0): jnp's % and // add sign corrections
    return jax.lax.rem(rank, per_lane) * lanes + jax.lax.div(rank, per_lane)


def wall_table(pos, active, diameter, params: Params, skin, capacity: int):
    """(wall_disks, wall_mask, count): the wall list, the active disks within d_i / 2 + ``skin`` of a parallel
    at ``pos`` (the bottom one widened by the drive amplitude |A|) [d], ascending, in ``capacity`` slots padded
    with N - 1 (masked); ``count`` is their number (more than ``capacity``: the excess is dropped and the
    caller flags an overflow).

    It holds every disk that touches a wall at any time while each disk stays within skin / 2 of ``pos``: a
    wall gap R (theta - theta_top), R (theta_bot + A sin(2 pi f t) / R - theta) moves by at most the distance a
    disk moves along the sphere (on the strip, y), and the drive by at most |A|; the margin is twice that
    bound, which also covers the round-off of the polar angle.
    """
    n = pos.shape[0]
    near = near_walls(pos, active, diameter, params, skin)
    count = jnp.sum(near, dtype=jnp.int32)
    slot = jnp.where(near, _exclusive_cumsum(near.astype(jnp.int32)), capacity)
    disks = jnp.full((capacity,), n, jnp.int32).at[slot].set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    valid = disks < n
    disks = jnp.where(valid, disks, n - 1)
    return disks, valid & active[disks], count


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
    grid           static: (nx, ny), cells across the band (theta) and along it (phi)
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


# --- the chart and the cells -----------------------------------------------------------------------------

def _aligned(slots: int) -> int:
    """``slots`` rounded up to a multiple of SLOT_ALIGNMENT."""
    return -(-slots // SLOT_ALIGNMENT) * SLOT_ALIGNMENT


def _chart_extents(params: Params, cutoff):
    """Chart lengths of the cells' axes [d] (the surface's cell chart; the band's: across 2 R L, around
    2 pi R sin(theta_min'), strip 2 pi R)."""
    return params.surface.cell_extents(params.latitude, cutoff)


def grid_for(params: Params, cutoff: float) -> tuple[int, ...]:
    """Static cell counts per chart axis for the band(s) of ``params`` (host; leaves may be arrays over ensemble
    members).

    The smallest band decides, so every member's cells are at least ``cutoff`` (times a round-off safety
    factor) wide along every chart axis.
    """
    extents = _chart_extents(params, jnp.asarray(cutoff))
    width = cutoff * _CELL_SAFETY
    return tuple(max(1, math.floor(float(np.min(np.asarray(extent))) / width)) for extent in extents)


def _grid_ok(params: Params, cutoff, grid):
    """Traced check that this band's cells are at least the cutoff wide (always true for 1 or 2 cells)."""
    ok = jnp.asarray(True)
    for count, extent in zip(grid, _chart_extents(params, cutoff), strict=True):
        if count > 2:
            ok = ok & (extent / count >= cutoff)
    return ok


def _cell_coordinates(pos, params: Params, grid):
    """Integer cell coordinates of each disk along each chart axis (band: ix across, iy around), each (N,) int32."""
    fractions = params.surface.cell_fractions(pos, params.latitude)
    return tuple(jnp.clip(jnp.floor(f * count), 0, count - 1).astype(jnp.int32)
                 for f, count in zip(fractions, grid, strict=True))


def _stencil(grid, periodic):
    """Static offsets of the neighbouring cells, one per axis (3 x 3 on the band), without duplicates along a
    periodic axis of fewer than 3 cells."""
    offsets = [(tuple(range(count)) if count < 3 else (-1, 0, 1)) if wraps else (-1, 0, 1)
               for count, wraps in zip(grid, periodic, strict=True)]
    return list(itertools.product(*offsets))


def _flat_cell(coordinates, grid):
    """Row-major cell id of integer cell coordinates."""
    cell = coordinates[0]
    for c, count in zip(coordinates[1:], grid[1:], strict=True):
        cell = cell * count + c
    return cell


def _cells(pos, active, params: Params, grid):
    """Cell coordinates of each disk, the sort order, starts and counts (inactive disks in the sentinel cell
    prod(grid))."""
    n_cells = math.prod(grid)
    coordinates = _cell_coordinates(pos, params, grid)
    cell = jnp.where(active, _flat_cell(coordinates, grid), n_cells).astype(jnp.int32)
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
    return coordinates, order, starts, counts


def _candidates(pos, active, params: Params, grid, cell_capacity):
    """Per disk, the disks of its neighbouring cells: (cand (N, S * C) int32, valid (N, S * C), max occupancy)."""
    n = pos.shape[0]
    periodic = params.surface.cell_periodic
    # Materialised (a barrier, kept in sphere_md.simulation.advance): fused into the gathers below, the cell
    # coordinates (two arctan2 polynomials) and the counts were recomputed for each of the 9 cells of each disk.
    coordinates, order, starts, counts = jax.lax.optimization_barrier(_cells(pos, active, params, grid))
    stencil = _stencil(grid, periodic)
    inside = jnp.ones((n, len(stencil)), bool)
    shifted = []
    for axis, (c, count, wraps) in enumerate(zip(coordinates, grid, periodic, strict=True)):
        offset = jnp.array([o[axis] for o in stencil], jnp.int32)
        moved = c[:, None] + offset[None, :]
        if wraps:
            moved = jnp.mod(moved, count)
        else:
            inside = inside & (moved >= 0) & (moved < count)
        shifted.append(moved)
    cell = jnp.where(inside, _flat_cell(shifted, grid), 0)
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
    cand, valid, max_occupancy = _candidates(pos, active, params, grid, cell_capacity)
    close2 = _squared_chord(pos[:, None, :], pos[cand], params) < _chord_threshold(params, cutoff, pos.dtype)
    close = valid & close2 & (cand != jnp.arange(n, dtype=jnp.int32)[:, None])
    return cand, close, max_occupancy


def _row_words(mask):
    """A boolean (N, M) mask as (N, W) uint32 words, W = ceil(M / 32): bit c % 32 of word c // 32 is column c."""
    n, m = mask.shape
    words = -(-m // 32)
    padded = jnp.pad(mask, ((0, 0), (0, 32 * words - m))).reshape(n, words, 32).astype(jnp.uint32)
    # distinct powers of two: their sum is their bitwise or
    return jnp.sum(padded << jnp.arange(32, dtype=jnp.uint32), axis=2, dtype=jnp.uint32)


def _ranks_in_row(mask):
    """Per element of a boolean (N, M) mask, the number of True entries before it in its row: an exclusive
    prefix count by population counts of the row's bit words (XLA's CPU cumsum over rows costs 6x more)."""
    n, m = mask.shape
    words = _row_words(mask)
    counts = jax.lax.population_count(words).astype(jnp.int32)
    blocks, before = [], jnp.zeros((n, 1), jnp.int32)
    for w in range(words.shape[1]):
        width = min(32, m - 32 * w)
        below = (jnp.uint32(1) << jnp.arange(width, dtype=jnp.uint32)) - jnp.uint32(1)     # the lower bits of each column
        blocks.append(before + jax.lax.population_count(words[:, w:w + 1] & below[None, :]).astype(jnp.int32))
        before = before + counts[:, w:w + 1]
    return jnp.concatenate(blocks, axis=1)


def _compact_rows(values, mask, width: int, fill):
    """Each row's ``values`` (N, M) where ``mask``, in column order, in the first slots of ``width``, the rest
    ``fill`` (entries beyond ``width`` are dropped: the caller compares the row counts with it).

    By the bit words of the mask: slot k of a row takes the column of the lowest set bit of its first nonzero
    word, which is then cleared (x & (x - 1)); the column of the lowest set bit of x is popcount((x & -x) - 1).
    A few elementwise passes over the (N, W) words per slot (a scan over the slots) and one gather, instead of a
    sort of every row (0.7 against 4.4 ms for N = 16 000 rows of 45 candidates, 9 slots).
    """
    n, m = mask.shape
    words = _row_words(mask)
    word_index = jnp.arange(words.shape[1], dtype=jnp.int32)
    one = jnp.uint32(1)

    def next_column(words, _):
        first = jnp.min(jnp.where(words != 0, word_index, words.shape[1]), axis=1)        # W: an empty row
        chosen = word_index[None, :] == first[:, None]
        x = jnp.sum(jnp.where(chosen, words, 0), axis=1, dtype=jnp.uint32)
        lowest = x & (~x + one)
        column = jnp.where(x != 0, 32 * first + jax.lax.population_count(lowest - one).astype(jnp.int32), m)
        return jnp.where(chosen, (x & (x - one))[:, None], words), column

    _, columns = jax.lax.scan(next_column, words, None, length=width)
    columns = columns.T
    picked = jnp.take_along_axis(values, jnp.minimum(columns, m - 1), axis=1)
    return jnp.where(columns < m, picked, fill)


def _exclusive_cumsum(x, block: int = 128):
    """Exclusive prefix sum of a 1-D int array, blocked (a cumsum within blocks of 128, then over the blocks):
    XLA's CPU cumsum over 16 000 entries takes 1.5x longer in one piece."""
    n = x.shape[0]
    blocks = -(-n // block)
    inner = jnp.cumsum(jnp.pad(x, (0, blocks * block - n)).reshape(blocks, block), axis=1)
    offsets = jnp.cumsum(inner[:, -1]) - inner[:, -1]
    return (inner + offsets[:, None]).reshape(-1)[:n] - x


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
                | ~_grid_ok(params, cutoff, grid))
    return (idx, pair_i, pair_j, overflow, max_occupancy.astype(jnp.int32), max_count.astype(jnp.int32),
            pair_count.astype(jnp.int32))


# --- the public API --------------------------------------------------------------------------------------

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
    (skin - contact skin) / 2 = 11/24 skin of the list's build (module docstring).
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


def _ensemble_params(params: Params, members: int) -> Params:
    """params with every leaf broadcast to (members,), for vmapping over members."""

    changes = {k: jnp.broadcast_to(jnp.asarray(getattr(params, k)), (members,)) for k in LEAF_NAMES}
    return dataclasses.replace(params, **changes)


def _maybe_vmap(fn, batched):
    return jax.vmap(fn) if batched else fn


# Module-level jitted pieces of allocate (static: grid, capacities, batching), so that allocating again for the
# same shapes (a resumed run, a redone chunk, an ensemble) compiles nothing.
@functools.partial(jax.jit, static_argnames=("grid", "batched"))
def _max_occupancy(pos, active, params, grid, batched):
    return _maybe_vmap(lambda p, a, q: _cells(p, a, q, grid)[-1][:-1].max(initial=0), batched)(pos, active, params)


@functools.partial(jax.jit, static_argnames=("grid", "cell_capacity", "batched"))
def _max_count(pos, active, params, cutoff, grid, cell_capacity, batched):
    """(largest row count, number of unordered pairs) at pos."""
    def one(p, a, q):
        per_row = jnp.sum(_close_candidates(p, a, q, grid, cell_capacity, cutoff.astype(p.dtype))[1], 1)
        return jnp.max(per_row, initial=0), jnp.sum(per_row) // 2

    return _maybe_vmap(one, batched)(pos, active, params)


@functools.partial(jax.jit, static_argnames=("grid", "cell_capacity", "max_neighbors", "max_pairs", "batched"))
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


@functools.partial(jax.jit, static_argnames=("batched",))
def _wall_count(nbrs, pos, active, diameter, params, batched):
    """The number of wall-list disks at pos (for the contact skin of ``nbrs``)."""
    def one(nb, p, a, d, q):
        return jnp.sum(near_walls(p, a, d, q, nb.contact_skin), dtype=jnp.int32)

    return _maybe_vmap(one, batched)(nbrs, pos, active, diameter, params)


@functools.partial(jax.jit, static_argnames=("batched",))
def _contact_count(nbrs, pos, active, diameter, params, batched):
    """The number of contact-list pairs at pos (the pairs of the list ``nbrs`` built there)."""
    def one(nb, p, a, d, q):
        return jnp.sum(_near_pairs(nb.pair_i, nb.pair_j, p, a, d, q, nb.contact_skin), dtype=jnp.int32)

    return _maybe_vmap(one, batched)(nbrs, pos, active, diameter, params)


def allocate(pos, active, diameter, params: Params, skin: float = 0.3, capacity_multiplier: float = 1.25,
             cell_capacity: int | None = None, max_neighbors: int | None = None, max_pairs: int | None = None,
             max_contacts: int | None = None, min_cell_capacity: int = 1, min_neighbors: int = 1, min_pairs: int = 1,
             min_contacts: int = 1, max_walls: int | None = None, min_walls: int = 1) -> NeighborList:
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
    """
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
        occupancy = _max_occupancy(pos, active, params, grid, batched)
        cell_capacity = max(grow(int(np.max(occupancy))), min_cell_capacity)
    if max_neighbors is None or max_pairs is None:
        counts, pairs = _max_count(pos, active, params, cutoff_arr, grid, int(cell_capacity), batched)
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
                                                     params, batched)), initial=0))
        margin = int(CONTACT_MARGIN * pos.shape[-2])
        max_contacts = min(_aligned(max(int(math.ceil(found * CONTACT_MULTIPLIER)) + margin, found + 1, min_contacts)),
                           int(max_pairs))
    if max_contacts == 0:
        max_walls = 0
    elif max_walls is None:
        found = int(np.max(np.asarray(_wall_count(nbrs, pos, jnp.asarray(active), jnp.asarray(diameter, pos.dtype),
                                                  params, batched)), initial=0))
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


# --- the pair loop over the list -------------------------------------------------------------------------

def neighbor_pairs(pos, vel, active, diameter, mass, params: Params, idx, frames=None, spin=None):
    """The pair loop over a neighbor list: the same outputs as :func:`sphere_md.pair_loops.all_pairs`.

    ``idx`` is a :class:`NeighborList` (its half list ``pair_i``, ``pair_j`` is used) or a dense symmetric
    (N, K) index array with fill value N (its half list is then made here, with N K slots).  Each unordered pair
    is evaluated once by :func:`sphere_md.laws.contact_pair_forces`; the two disks' forces are summed
    per disk by scatter-adds, and the pair's dissipative power comes out whole (no partner lookup).  The
    per-pair constants come from the list's :class:`PairTable` when it has one (the run loop's), else they
    are made here.
    Padding slots and inactive disks are masked.

    Returns (force (N, 3) [m g], dissipated power (-sum of the dissipative forces' power), elastic energy
    [m g d], n_contacts, (max overlap ratio, its disk), max_pair_power).

    ``spin`` = (omega, v_half, omega_half, xi, dt) (per disk, and xi per slot of the list's half list) for
    the model with spin (:mod:`sphere_md.rotation`): then an eighth output (torque (N,), xi after the step
    (P,), spring energy removed by resets) follows, and the energy includes the springs'.
    """
    table = None
    if isinstance(idx, NeighborList):
        pair_i, pair_j, table = idx.pair_i, idx.pair_j, idx.table
    else:
        pair_i, pair_j, _ = half_list(idx)
    n = pos.shape[0]
    if table is None:
        table = pair_table(pair_i, pair_j, active, diameter, mass)
    # Unsigned, so that jnp's indexing adds no wrap-around of negative indices to every gather and scatter (the
    # slots hold 0..N-1): 0.03-0.05 ms a step at N = 16 000.
    i, j, pair_mask = table.i.astype(jnp.uint32), table.j.astype(jnp.uint32), table.mask
    fi = fj = None
    if frames is not None:
        fi = (frames[0][i], frames[1][i])
        fj = (frames[0][j], frames[1][j])
    spin_pairs = None
    order = table.order
    if spin is not None:
        omega, v_half, omega_half, xi, dt = spin
        if order is not None:   # the springs live per half-list slot: into the table's interleaved order
            xi = xi[order]
        spin_pairs = (omega[i], omega[j], v_half[i], v_half[j], omega_half[i], omega_half[j], xi, dt)
    if frames is not None:   # an ablation evaluated from each end (sphere_md.ablations), with the disks' own frames
        return _ablated_pairs(pos, vel, params, table, i, j, pair_mask, fi, fj, n)
    terms = contact_pair_forces(pos[i], pos[j], vel[i], vel[j], None, None, None, None, pair_mask, params,
                                spin=spin_pairs, constants=(table.contact_diameter, table.effective_mass))
    # Materialise the pair terms once: otherwise XLA fuses the whole pair chain (gathers, geometry, law) into
    # each of the reductions below and recomputes it for every one that a caller keeps.
    terms = jax.lax.optimization_barrier(terms)
    force_i, force_j, power, energy, touching, ratio = terms[:6]
    # Both ends scattered into one buffer (i, then j): 0.30 against 0.44 ms for two segment sums and their sum at
    # N = 16 000 (one zero-filled (N, 3) buffer and one pass over it fewer).
    force = jnp.zeros((n,) + force_i.shape[1:], force_i.dtype).at[i].add(force_i).at[j].add(force_j)
    out = (force, -jnp.sum(power), jnp.sum(energy), jnp.sum(touching), deepest(ratio, n, i),
           jnp.max(jnp.where(pair_mask, power, 0.0), initial=0.0), no_ablation(pos))
    if spin is None:
        return out
    torque_pair, xi_new, removed = terms[6:]
    torque = jnp.zeros((n,), torque_pair.dtype).at[i].add(torque_pair, indices_are_sorted=order is None)
    torque = torque.at[j].add(torque_pair)
    if order is not None:       # back to the half list's row order
        xi_new = xi_new[interleaved_slot(jnp.arange(xi_new.shape[0], dtype=jnp.int32), xi_new.shape[0])]
    return out + ((torque, xi_new, jnp.sum(removed)),)


def _ablated_pairs(pos, vel, params: Params, table, i, j, pair_mask, frames_i, frames_j, n):
    """:func:`neighbor_pairs` for an ablation evaluated from each end: the law once from i and once from j
    (:func:`sphere_md.ablations.ablated_pair_end`); the outputs of :func:`sphere_md.pair_loops.all_pairs`."""
    constants = (table.contact_diameter, table.effective_mass)
    end_i = ablated_pair_end(pos[i], pos[j], vel[i], vel[j], *constants, pair_mask, params, frames_i, frames_j,
                             normal_and_shear)
    end_j = ablated_pair_end(pos[j], pos[i], vel[j], vel[i], *constants, pair_mask, params, frames_j, frames_i,
                             normal_and_shear)
    force = jnp.zeros((n, 3), pos.dtype).at[i].add(end_i[0]).at[j].add(end_j[0])
    radial = jnp.zeros((n,), pos.dtype).at[i].add(end_i[6]).at[j].add(end_j[6])
    law_power = jnp.where(pair_mask, end_i[7] + end_j[7], 0.0)
    return (force, -jnp.sum(end_i[1] + end_j[1]), jnp.sum(end_i[2]), jnp.sum(end_i[3]), deepest(end_i[4], n, i),
            jnp.max(law_power, initial=0.0), (jnp.sum(end_i[5] + end_j[5]), radial))
