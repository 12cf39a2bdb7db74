"""A memory-lean reverse-mode derivative of the all-pairs loop (``AllPairs(backward="blocked")``).

JAX's own transpose of :func:`sphere_md.pair_loops.all_pairs` keeps every (N, N) and (N, N, 3) intermediate of
the contact law (geometry, unit vectors, forces, masks) until the backward pass of that step: at N = 100 in
float64 about 4.5 MiB per step, three times the whole forward run.  This module gives the same loop a
``jax.custom_vjp``:

  forward   exactly :func:`sphere_md.pair_loops.all_pairs` (the same function: bit for bit under XLA's default CPU
            pipeline); it saves only its inputs (positions, velocities, diameters, masses, Params: O(N));
  backward  the pullback of the same law, recomputed in ``blocks`` chunks of the N (N - 1) / 2 unordered
            pairs i < j (a ``lax.scan`` over chunks of C = ceil(N (N - 1) / 2 / blocks) pairs; each pair is
            evaluated once for both disks with :func:`sphere_md.laws.contact_pair_forces`, half the work of
            the ordered N^2 loop), so at most one chunk's residuals, O(C), are alive at a time.  For chunk c

                F_i = sum_{(i, j) in c} F_ij + sum_{(j, i) in c} F_ij,   P_c = -sum_{pairs in c} P_pair,
                U_c = sum_{pairs in c} U_pair

            with P_pair = F_diss,i . v_i + F_diss,j . v_j, and F = sum_c F_c, P = sum_c P_c, U = sum_c U_c are
            the forward's outputs (all_pairs' double sum over ordered pairs halves U, and its P counts both
            ends of each pair).  The cotangents of all inputs are accumulated over the chunks:
            dL/dx = sum_c (dF_c/dx)^T g_F + (dP_c/dx) g_P + (dU_c/dx) g_U, the exact derivative of the same
            function (only the summation order differs: round-off; tests/test_pair_gradient.py, 1e-12).

The cost: the backward pass evaluates the law once more (the chunks' recomputation, over half the ordered
pairs), in exchange for the (N, N) residuals; with ``blocks`` = 4 at N = 100, the memory of a 20 000-step
gradient drops from 7.0 to 4.2 MiB at about the same time (benchmarks/gradient_memory.py,
docs/results/sensitivity.md).

Outputs without a derivative here: the contact count and the deepest pair's disk (integers), and the two
diagnostics max_overlap_ratio and max_pair_power (the guard's threshold and the ablation monitor: a max over
pairs, piecewise; the objective of :mod:`sphere_md.sensitivity` never depends on them).  Their cotangents are
ignored, so a derivative of those two diagnostics through this loop is zero; use ``AllPairs(backward="autodiff")``
to differentiate them.  Forward mode (jvp, jacfwd) is not defined for a custom VJP: use "autodiff" there
(:func:`sphere_md.sensitivity.sensitivity` does so for ``mode="forward"``).  The frame-difference ablation
keeps JAX's transpose (its law is not the default one).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md.laws import contact_pair_forces
from sphere_md.pair_loops import all_pairs
from sphere_md.params import Params

#: Chunks of pairs in the backward pass (memory of the pair backward / blocks, one more law evaluation).
DEFAULT_BLOCKS = 4


def all_pairs_blocked_backward(pos, vel, active, diameter, mass, params: Params, blocks: int = DEFAULT_BLOCKS,
                               law=None):
    """:func:`sphere_md.pair_loops.all_pairs` (same outputs) with the chunked reverse-mode derivative above
    (``law``: the elastic law, as for :func:`sphere_md.laws.normal_and_shear`)."""
    return _blocked(blocks, law, pos, vel, active, diameter, mass, params)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _blocked(blocks, law, pos, vel, active, diameter, mass, params):
    return all_pairs(pos, vel, active, diameter, mass, params, law=law)


def _forward(blocks, law, pos, vel, active, diameter, mass, params):
    return all_pairs(pos, vel, active, diameter, mass, params, law=law), (pos, vel, active, diameter, mass, params)


def _pair_chunks(n: int, blocks: int):
    """The N (N - 1) / 2 unordered pairs i < j in row order, cut into ``blocks`` chunks of C pairs (static numpy
    arrays (blocks, C); the last chunk is padded with the pair (0, 0), marked invalid)."""
    first, second = np.triu_indices(n, 1)
    count = first.size
    size = max(1, math.ceil(count / blocks))
    chunks = max(1, math.ceil(count / size))
    pad = chunks * size - count
    valid = np.concatenate([np.ones(count, bool), np.zeros(pad, bool)])
    first = np.concatenate([first, np.zeros(pad, first.dtype)]).astype(np.int32)
    second = np.concatenate([second, np.zeros(pad, second.dtype)]).astype(np.int32)
    return first.reshape(chunks, size), second.reshape(chunks, size), valid.reshape(chunks, size)


def _chunk_terms(pos_i, pos_j, vel_i, vel_j, diam_i, diam_j, mass_i, mass_j, pair_mask, params, law=None):
    """(F_ij on i (C, 3), F_ji on j (C, 3), P_c, U_c) of one chunk of unordered pairs: the law once per pair
    (:func:`sphere_md.laws.contact_pair_forces`), P_c = -sum of the pairs' dissipative power, U_c = sum of
    their elastic energy (each pair once, as all_pairs' halved double sum)."""
    force_i, force_j, pair_power, energy, _, _ = contact_pair_forces(
        pos_i, pos_j, vel_i, vel_j, diam_i, diam_j, mass_i, mass_j, pair_mask, params, law=law)
    return force_i, force_j, -jnp.sum(pair_power), jnp.sum(energy)


def _backward(blocks, law, residuals, cotangents):
    pos, vel, active, diameter, mass, params = residuals
    g_force, g_dissipated, g_energy = cotangents[0], cotangents[1], cotangents[2]
    n = pos.shape[0]
    first, second, valid = _pair_chunks(n, blocks)

    def one_chunk(total, chunk):
        i, j, ok = chunk
        pair_mask = ok & active[i] & active[j]
        primals = (pos[i], pos[j], vel[i], vel[j], diameter[i], diameter[j], mass[i], mass[j], params)
        _, pullback = jax.vjp(lambda *a: _chunk_terms(*a[:8], pair_mask, a[8], law), *primals)
        g_pi, g_pj, g_vi, g_vj, g_di, g_dj, g_mi, g_mj, g_params = pullback(
            (g_force[i], g_force[j], g_dissipated, g_energy))
        g_pos, g_vel, g_diameter, g_mass, g_total_params = total
        return (g_pos.at[i].add(g_pi).at[j].add(g_pj), g_vel.at[i].add(g_vi).at[j].add(g_vj),
                g_diameter.at[i].add(g_di).at[j].add(g_dj), g_mass.at[i].add(g_mi).at[j].add(g_mj),
                jax.tree_util.tree_map(jnp.add, g_total_params, g_params)), None

    zero = jax.tree_util.tree_map(jnp.zeros_like, (pos, vel, diameter, mass, params))
    (g_pos, g_vel, g_diameter, g_mass, g_params), _ = jax.lax.scan(
        one_chunk, zero, (jnp.asarray(first), jnp.asarray(second), jnp.asarray(valid)))
    return g_pos, g_vel, None, g_diameter, g_mass, g_params


_blocked.defvjp(_forward, _backward)
