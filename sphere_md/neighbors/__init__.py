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
neighbouring).  The grid dimensions (nx, ny) of the arrays are static: :func:`allocate` picks them on the host,
the largest grid of all members; each member builds on its own grid (``member_grid``: as many cells as its band
allows at least the cutoff wide, at most the static grid), recomputed from its params at every build, so the
larger radii of a sweep do not get cells many times the cutoff; :func:`update` checks the width again (and flags
``overflow`` if it fails).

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
pairs closer than d_ij + s at its own build, s = CONTACT_FRACTION skin (1/4), compacted into ``contact_capacity``
slots and interleaved so that neighbouring slots hold different disks (:func:`contact_table`, kept as the list's
:class:`PairTable` with its build positions as ``reference``).  It holds every touching pair at a force evaluation
if (1) every disk is within s / 2 of the contact list's build (a pair touching now was closer than d_ij + s then)
and (2) at that build every disk was within (skin - s) / 2 of the list's own build (so such a pair was closer than
d_ij + s + (skin - s) <= d_max + skin at the list's build: it is in the half list).  :func:`update` keeps both at
the positions it is given: it remakes the contact list alone from the half list (~0.6 ms at N = 16 000, against
~6.5 ms for the whole list) when a disk has moved REBUILD_FRACTION s = s / 2 (1 - 1e-2) since its build, and the
whole list as well when some disk is then beyond CONTACT_BUILD_FRACTION skin = (skin - s) / 2 = 3/8 skin of the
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

from sphere_md.neighbors.allocation import (  # noqa: F401
    _contact_count,
    _ensemble_params,
    _fresh,
    _max_count,
    _max_occupancy,
    _maybe_vmap,
    _wall_count,
    allocate,
    capacity_of,
    reallocate,
)
from sphere_md.neighbors.cells import (  # noqa: F401
    _candidates,
    _cell_coordinates,
    _cells,
    _chart_extents,
    _chord_threshold,
    _close_candidates,
    _flat_cell,
    _grid_ok,
    _squared_chord,
    _stencil,
    grid_for,
    member_grid,
    member_grid_for,
)
from sphere_md.neighbors.compaction import (  # noqa: F401
    _compact_rows,
    _exclusive_cumsum,
    _ranks_in_row,
    _row_words,
    interleave_lanes,
    interleaved_rank,
    interleaved_slot,
)
from sphere_md.neighbors.constants import (  # noqa: F401
    _CELL_SAFETY,
    CONTACT_BUILD_FRACTION,
    CONTACT_FRACTION,
    CONTACT_MARGIN,
    CONTACT_MULTIPLIER,
    REBUILD_FRACTION,
    SLOT_ALIGNMENT,
    VALID_FRACTION,
)
from sphere_md.neighbors.pair_loop import _ablated_pairs, neighbor_pairs  # noqa: F401
from sphere_md.neighbors.tables import PairTable, _near_pairs, contact_table, pair_table, spin_table, wall_table  # noqa: F401
from sphere_md.neighbors.verlet_list import (  # noqa: F401
    Capacities,
    NeighborList,
    _aligned,
    _build,
    check_step,
    half_list,
    needs_contact_rebuild,
    needs_rebuild,
    rebuild,
    rebuild_contacts,
    update,
    uses_contacts,
)
