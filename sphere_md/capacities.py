"""Neighbor-list capacities sized for the densest packing a run can reach, so that a run compiles once.

A list's capacities (slots per cell, per row, in the half list, the contact list and the wall list) are static
shapes of the compiled run loop.  Sized from the counts at the start (a falling gas), they overflow as the disks
pile up, and every overflow re-allocates the list and recompiles the loop (the default run compiled it five
times).  :func:`run_capacities` instead sizes them for the disks packed as densely as the run can pack them: every
pair closer than its contact distance by at most the packing compression eta = PACKING_COMPRESSION d_min, i.e.
centres at least m = d_min (1 - eta) apart.  Then, with c the list's cutoff (d_max + skin) and s the contact
skin (:data:`sphere_md.neighbors.CONTACT_FRACTION` of it):

    row (disks within c of one disk)   <= ((2 c + m) / m)^2 - 1       disks of radius m / 2 around the centres
                                                                      are disjoint and lie in a disk of radius
                                                                      c + m / 2 (on the sphere too: a cap's area
                                                                      grows slower than the flat disk's)
    cell (disks in one chart cell)     <= (a + m)(b + m) / (pi m^2 / 4)   a x b the cell's true extent (the
                                                                      chart shrinks lengths along the band by
                                                                      up to sin(theta_min'), module docstring of
                                                                      sphere_md.neighbors)
    half list (pairs within c)         <= N (H(c / m) + 2) / 2        H(x): the neighbours within x of a site of
                                                                      the hexagonal lattice (the densest
                                                                      packing), plus 2 per disk for disorder
    contact list (within d_ij + s)     <= 3 N                         the pairs form a planar graph when
                                                                      (d_max + s) / m < sqrt(2) cos-corrected
                                                                      (two crossing pairs would put a third
                                                                      pair closer than m), and a planar graph
                                                                      of N vertices has at most 3 N - 6 edges
    wall list (within d_i / 2 + s [+ |A|] of a parallel)
                                       <= 2 (L / sqrt(m^2 - w^2) + 1)  one row per parallel of length L when
                                                                      its width w < m (else an area bound)

The row and cell bounds are exact for any packing at that compression; the half-list bound is exact for the
hexagonal packing and has a margin of two pairs per disk for disordered piles.  The compression eta = 0.2 d is ten
times the static overlap at the bottom of the deepest pile the benchmarks run (m g H / K_n ~ 0.02 d at R = 60).  A
fall's impacts go deeper (:func:`overlap_bound`, a head-on pair at twice the fall speed: 0.17 d at the default
R = 10, 0.41 d at R = 60), but momentarily and for few disks at once: on the falling pile the largest counts met
stay 1.25-4.1x below the bounds at N = 100, 4 000 and 16 000 (the default skin) (experiments/capacity_margins.py,
docs/results/capacity/falling_pile_counts.json).  Where a run still goes beyond (overlaps deeper than eta for many
disks at once, a forced packing), the overflow check and its redo with a larger list stay the safety net
(:func:`sphere_md.neighbors.reallocate`, which keeps at least the capacities it had): a contact is never dropped,
the run only compiles again.

Host side (numpy on concrete values); params leaves may be arrays over ensemble members (the largest bound
wins).  Units: lengths in d.
"""

from __future__ import annotations

import math

import numpy as np

from sphere_md import neighbors as nl
from sphere_md.ablations import reach_margin
from sphere_md.params import Params

# The depth of overlap, as a fraction of the smallest diameter, that the bounds allow every pair at once.
PACKING_COMPRESSION = 0.2
# Extra neighbours per disk over the hexagonal packing's, in the half-list bound (disordered piles).
DISORDER_MARGIN = 2


def hexagonal_neighbors(reach: float) -> int:
    """H(x): the sites of the unit hexagonal lattice at distance in (0, x] from a site (6 for 1 <= x < sqrt 3)."""
    reach = float(reach)
    span = int(math.ceil(reach)) + 1
    count = 0
    for a in range(-2 * span, 2 * span + 1):
        for b in range(-2 * span, 2 * span + 1):
            r2 = a * a + a * b + b * b
            if 0 < r2 <= reach * reach * (1 + 1e-12):
                count += 1
    return count


def row_bound(cutoff: float, min_distance: float) -> int:
    """The most disks with centres at least ``min_distance`` apart within ``cutoff`` of one of them (excluded):
    floor(((2 c + m) / m)^2) - 1, the area bound of disks of radius m / 2 in a disk of radius c + m / 2."""
    return max(int(math.floor(((2 * cutoff + min_distance) / min_distance) ** 2 * (1 + 1e-12))) - 1, 1)


def cell_bound(width: float, length: float, min_distance: float) -> int:
    """The most centres at least m apart in a ``width`` x ``length`` rectangle: (a + m)(b + m) / (pi m^2 / 4)."""
    m = min_distance
    return max(int(math.floor((width + m) * (length + m) / (math.pi * m * m / 4))), 1)


def planar(contact_reach: float, min_distance: float, radius: float | None) -> bool:
    """Whether pairs closer than ``contact_reach`` among centres at least ``min_distance`` apart form a planar
    graph: two crossing pairs AB, CD span a convex quadrilateral whose largest angle (at C, say) is >= 90 deg,
    so |AB|^2 >= |AC|^2 + |CB|^2 >= 2 m^2.  On a sphere of radius R the law of cosines weakens this to
    cos(|AB| / R) <= cos^2(m / R)."""
    if radius is None or not np.isfinite(radius):
        return contact_reach < math.sqrt(2.0) * min_distance
    x = min(min_distance / radius, math.pi / 2)
    return contact_reach < radius * math.acos(min(math.cos(x) ** 2, 1.0))


def wall_bound(length: float, width: float, min_distance: float) -> int:
    """The most centres at least m apart within ``width`` of a closed parallel of ``length``: one row
    (length / sqrt(m^2 - w^2) + 1) when w < m, else an area bound."""
    m = min_distance
    if width < m:
        return int(math.floor(length / math.sqrt(m * m - width * width))) + 1
    return cell_bound(width, length, m)


def _max(x) -> float:
    return float(np.max(np.asarray(x)))


def _min(x) -> float:
    return float(np.min(np.asarray(x)))


def run_capacities(params: Params, state, skin: float) -> nl.Capacities:
    """The capacities of a list for ``state`` (one system, or a leading member axis) with Verlet ``skin`` [d]:
    slots per cell, per row, in the half list, the contact list and the wall list (module docstring), each capped
    at what N disks can use.  Feed them to :func:`sphere_md.neighbors.allocate` as its ``minimum`` (a larger count
    at the start still wins)."""

    active = np.asarray(state.active, bool)
    diameter = np.asarray(state.diameter, np.float64)
    n = int(np.max(np.sum(active, axis=-1), initial=1))
    n_slots = int(active.shape[-1])
    d_max = float(np.max(np.where(active, diameter, 0.0), initial=0.0))
    if d_max <= 0:
        d_max = 1.0
    cutoff = d_max + float(skin) + _max(reach_margin(params, d_max))
    min_distance = packing_distance(state)
    contact_skin = nl.CONTACT_FRACTION * float(skin)

    row = min(row_bound(cutoff, min_distance), n_slots - 1 if n_slots > 1 else 1)
    pairs = min(n * (hexagonal_neighbors(cutoff / min_distance) + DISORDER_MARGIN) // 2, n * row // 2 + 1)

    radius = _min(params.radius)
    surface = params.surface
    if planar(d_max + contact_skin, min_distance, radius if surface.curved else None):
        contacts = 3 * n
    else:
        contacts = n * row_bound(d_max + contact_skin, min_distance) // 2
    contacts = min(contacts, pairs)

    # the largest cell of any member on its own grid (sphere_md.neighbors.member_grid), in true lengths: across,
    # 2 R L / nx; along, at most the equator's 2 pi R / ny (the chart's cells are narrowest there)
    counts = nl.member_grid_for(params, cutoff)
    radii, latitudes, *counts = np.broadcast_arrays(np.asarray(params.radius, np.float64),
                                                    np.asarray(params.latitude, np.float64), *counts)
    cell = 1
    for k in np.ndindex(radii.shape):
        across, around = type(surface)(float(radii[k])).cell_dimensions(float(latitudes[k]),
                                                                        tuple(int(c[k]) for c in counts))
        cell = max(cell, cell_bound(across, around, min_distance))
    cell = min(cell, n_slots)
    # the longest parallel a wall can be (the top one of the widest band; every level alike on the strip)
    r_max = _max(params.radius)
    parallel = float(type(surface)(r_max).parallel_length(math.pi / 2 - _min(params.latitude)))

    width = d_max / 2 + contact_skin + _max(np.abs(np.asarray(params.drive_amplitude)))
    walls = min(2 * wall_bound(parallel, width, min_distance), n_slots) if surface.walls else 1
    return nl.Capacities(cell=int(cell), row=int(row), pairs=int(pairs), contacts=int(contacts), walls=int(walls))


def overlap_bound(params: Params, state) -> float:
    """The overlap [d] of a head-on impact of two disks of the largest mass, each at the speed of a fall through
    the band's height from the fastest initial speed (plus the drive's peak speed): delta = v_rel sqrt(m_r / K_n)
    with v_rel = 2 v and m_r = m / 2 (linear law).  A scale for :data:`PACKING_COMPRESSION`, not a bound on
    every pair (reported by experiments/capacity_margins.py)."""
    active = np.asarray(state.active, bool)
    speed2 = np.asarray(state.v_theta) ** 2 + np.asarray(state.v_phi) ** 2
    v0 = float(np.sqrt(np.max(np.where(active, speed2, 0.0), initial=0.0)))
    r, lat = _max(params.radius), _max(params.latitude)
    height = float(type(params.surface)(r).zone_height(lat))
    drive = 2 * math.pi * _max(np.abs(np.asarray(params.drive_frequency) * np.asarray(params.drive_amplitude)))
    v = math.sqrt(v0 * v0 + 2 * _max(params.gravity) * height) + drive
    mass = float(np.max(np.where(active, np.asarray(state.mass), 0.0), initial=1.0))
    return 2 * v * math.sqrt(mass / 2 / _min(params.k_n))


def packing_distance(state) -> float:
    """m = d_min (1 - PACKING_COMPRESSION): the closest two centres may come in the packing the bounds assume [d]."""
    return _packing_distance(np.asarray(state.active, bool), np.asarray(state.diameter, np.float64))


def _packing_distance(active, diameter) -> float:
    d_min = float(np.min(np.where(active, diameter, np.inf), initial=np.inf))
    return (d_min if np.isfinite(d_min) else 1.0) * (1.0 - PACKING_COMPRESSION)


def within_packing(params: Params, pos, state) -> bool:
    """Whether no two active centres of a system are closer than :func:`packing_distance` (host, a k-d tree on
    the chord, which is never longer than the geodesic: a pair it does not find is at least that far apart), for
    one system or for every member of an ensemble (``pos`` (M, N, 3), per-member radii).  Then every bound of
    :func:`run_capacities` holds at ``pos`` as it does for any pile the run can reach."""
    active = np.asarray(state.active, bool)
    diameter = np.asarray(state.diameter, np.float64)
    pos = np.asarray(pos, np.float64)
    if pos.ndim == 2 and np.ndim(params.radius) == 0:
        members = [(params.surface, pos, active, diameter)]
    elif pos.ndim == 3 and active.shape == pos.shape[:2]:
        kind = type(params.surface)
        radii = np.broadcast_to(np.asarray(params.radius, np.float64), pos.shape[:1])
        diameters = np.broadcast_to(diameter, active.shape)
        members = [(kind(float(radii[m])), pos[m], active[m], diameters[m]) for m in range(pos.shape[0])]
    else:
        return False
    return all(len(surface.host_close_pairs(p[a], _packing_distance(a, d))) == 0 for surface, p, a, d in members)


def allocate(pos, state, params: Params, skin: float):
    """:func:`sphere_md.neighbors.allocate` at ``pos`` for the run loop: sized once for the pile the run can reach.

    At least :func:`run_capacities`.  A start that is :func:`within_packing` (one system, or every member of an
    ensemble) is not counted (the bounds hold there: four programs fewer to compile or load); otherwise (a start
    packed more densely than the bounds assume) the counts at ``pos`` are taken where they are larger.  Capacities
    never change a result, only whether a chunk overflows and is redone."""
    return nl.allocate(pos, state.active, state.diameter, params, skin=skin,
                       minimum=run_capacities(params, state, skin), count=not within_packing(params, pos, state))
