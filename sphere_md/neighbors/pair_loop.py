"""The O(N) pair loop over a neighbor list: the same outputs as sphere_md.pair_loops.all_pairs."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from sphere_md.ablations import ablated_pair_end
from sphere_md.laws import contact_pair_forces, normal_and_shear
from sphere_md.neighbors.compaction import interleaved_slot
from sphere_md.neighbors.tables import pair_table
from sphere_md.neighbors.verlet_list import NeighborList, half_list
from sphere_md.pair_loops import deepest, no_ablation
from sphere_md.params import Params


def neighbor_pairs(pos, vel, active, diameter, mass, params: Params, idx, frames=None, spin=None, law=None,
                   ablation=None):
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

    ``law`` and ``ablation``: the force model's elastic law and ablation strategy (None: those ``params`` names;
    the ablation is evaluated from each end when ``frames`` are given).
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
        return _ablated_pairs(pos, vel, params, table, i, j, pair_mask, fi, fj, n, law, ablation)
    terms = contact_pair_forces(pos[i], pos[j], vel[i], vel[j], None, None, None, None, pair_mask, params,
                                spin=spin_pairs, constants=(table.contact_diameter, table.effective_mass), law=law)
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


def _ablated_pairs(pos, vel, params: Params, table, i, j, pair_mask, frames_i, frames_j, n, law=None, ablation=None):
    """:func:`neighbor_pairs` for an ablation evaluated from each end: the law once from i and once from j
    (:func:`sphere_md.ablations.ablated_pair_end`); the outputs of :func:`sphere_md.pair_loops.all_pairs`."""
    constants = (table.contact_diameter, table.effective_mass)
    law_fn = functools.partial(normal_and_shear, law=law)
    end_i = ablated_pair_end(pos[i], pos[j], vel[i], vel[j], *constants, pair_mask, params, frames_i, frames_j,
                             law_fn, ablation)
    end_j = ablated_pair_end(pos[j], pos[i], vel[j], vel[i], *constants, pair_mask, params, frames_j, frames_i,
                             law_fn, ablation)
    force = jnp.zeros((n, 3), pos.dtype).at[i].add(end_i[0]).at[j].add(end_j[0])
    radial = jnp.zeros((n,), pos.dtype).at[i].add(end_i[6]).at[j].add(end_j[6])
    law_power = jnp.where(pair_mask, end_i[7] + end_j[7], 0.0)
    return (force, -jnp.sum(end_i[1] + end_j[1]), jnp.sum(end_i[2]), jnp.sum(end_i[3]), deepest(end_i[4], n, i),
            jnp.max(law_power, initial=0.0), (jnp.sum(end_i[5] + end_j[5]), radial))
