"""Pair tables: the half list's pairs with their constants, the contact list (the pairs near contact, interleaved),
the wall list and the spin model's interleaved half list (sphere_md.neighbors)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from sphere_md._pytree import dataclass
from sphere_md.ablations import reach_margin
from sphere_md.boundaries import near_walls
from sphere_md.laws import pair_constants
from sphere_md.neighbors.cells import _chord_threshold, _squared_chord
from sphere_md.neighbors.compaction import _exclusive_cumsum, interleaved_rank, interleaved_slot
from sphere_md.params import Params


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
