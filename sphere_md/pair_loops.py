"""The O(N^2) pair loop over all ordered pairs, and the reductions every pair loop shares.

:func:`all_pairs` is the default loop of :func:`sphere_md.forces.interactions` (small N, and forward-mode
derivatives); :mod:`sphere_md.neighbors` gives the O(N) loop with the same outputs, and
:mod:`sphere_md.pair_gradient` the same loop with a chunked reverse pass.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp

from sphere_md import ablations
from sphere_md.laws import contact_pair_terms, normal_and_shear, pair_constants
from sphere_md.params import Params


def all_pairs(pos, vel, active, diameter, mass, params: Params, frames=None, law=None, ablation=None):
    """The pair loop over all N^2 ordered pairs (i != j, both active); :func:`interactions` uses it by default.

    Returns (force (N, 3), dissipated power, elastic energy, n_contacts, (max_overlap_ratio, its disk),
    max_pair_power, (ablation power, radial load (N,))): with an ablation evaluated from each end
    (:func:`sphere_md.ablations.is_per_end`; ``frames`` = (e_theta, e_phi) of every disk) the force is the
    ablation's, the dissipated power, energy, contacts and overlap the correct law's at the same state,
    max_pair_power the ablated law's, and the last pair its extra power sum_i (F_i^ablation - F_i^correct) . v_i
    and the chord family's radial load sum_j F_n,ij sin(a_ij) per disk (zeros for the correct law).

    ``law`` and ``ablation``: the force model's elastic law and ablation strategy (:class:`sphere_md.forces.ForceModel`;
    None: those ``params`` names).
    """
    n = pos.shape[0]
    pair_mask = active[:, None] & active[None, :] & ~jnp.eye(n, dtype=bool)
    ablation = ablations.ablation_of(params) if ablation is None else ablation
    if ablation.per_end:
        d_ij, m_e = pair_constants(diameter[:, None], diameter[None, :], mass[:, None], mass[None, :])
        fi = (frames[0][:, None, :], frames[1][:, None, :])
        fj = (frames[0][None, :, :], frames[1][None, :, :])
        force, power, energy, touching, ratio, extra_power, radial, law_power = ablations.ablated_pair_end(
            pos[:, None, :], pos[None, :, :], vel[:, None, :], vel[None, :, :], d_ij, m_e, pair_mask, params, fi, fj,
            functools.partial(normal_and_shear, law=law), ablation)
        return (jnp.sum(force, axis=1), -jnp.sum(power), 0.5 * jnp.sum(energy), jnp.sum(touching) // 2,
                deepest(jnp.triu(ratio, 1).reshape(-1), n), jnp.max(law_power + law_power.T, initial=0.0),
                (jnp.sum(extra_power), jnp.sum(radial, axis=1)))
    force, power, energy, touching, ratio = contact_pair_terms(
        pos[:, None, :], pos[None, :, :], vel[:, None, :], vel[None, :, :],
        diameter[:, None], diameter[None, :], mass[:, None], mass[None, :], pair_mask, params, law)
    pair_power = power + power.T
    return (jnp.sum(force, axis=1), -jnp.sum(power), 0.5 * jnp.sum(energy),
            jnp.sum(touching) // 2, deepest(jnp.triu(ratio, 1).reshape(-1), n), jnp.max(pair_power, initial=0.0),
            no_ablation(pos))


def no_ablation(pos):
    """The (ablation power, radial load (N,)) of the correct law: zeros."""
    return jnp.zeros((), pos.dtype), jnp.zeros(pos.shape[:1], pos.dtype)


def deepest(ratio, n, rows=None):
    """(max overlap ratio, the disk of that pair): ``ratio`` flat over pairs, ``rows`` their first disk, the
    smaller index (default: an N x N matrix flattened, row = index // N; all_pairs passes its upper triangle, so
    both loops name the smaller index of the deepest pair, its ratio computed from that end).

    The disk is that of the first pair in row order holding the maximum: the smallest index where ratio ==
    max, row = index // N, without ``rows``; with them, the smallest first disk among those pairs, which is
    the same for a list in any slot order (the contact list is interleaved).  jnp.argmax's answer, but plain
    reductions that XLA's CPU backend splits over threads (argmax's variadic reduce runs on one: 82 against
    29 us for 40 000 pairs).
    """
    if ratio.size == 0:
        return jnp.zeros((), ratio.dtype), jnp.zeros((), jnp.int32)
    largest = jnp.max(ratio)
    if rows is None:
        k = jnp.min(jnp.where(ratio == largest, jnp.arange(ratio.size, dtype=jnp.int32), ratio.size - 1))
        disk = k // n
    else:   # the first such pair in row order has the smallest first disk: the same in any slot order
        disk = jnp.min(jnp.where(ratio == largest, rows.astype(jnp.int32), n - 1))
    return jnp.maximum(largest, 0.0), disk.astype(jnp.int32)
