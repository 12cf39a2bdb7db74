"""Derivatives of long-time averages of a chaotic map by non-intrusive least-squares shadowing (NILSS; issue 23,
item 3).

For a map u_{k+1} = f(u_k, p) and the average J_bar = (1/K) sum_k J(u_k, p) over a long trajectory, the derivative
of the *infinite-time* average is sum_k (dJ/du . v_k + dJ/dp) / K along a shadowing direction v_k: a tangent
solution v_{k+1} = Df v_k + df/dp that stays bounded.  Single-trajectory tangents (what ``jax.jvp`` of a rollout
gives) grow like exp(lambda t) and are useless beyond a few Lyapunov times; the bounded one differs from any
tangent solution by a component in the unstable subspace, so it is found by adding to one particular solution
v* a combination W a of m homogeneous solutions that span the unstable directions, the combination minimising
sum_k |v_k|^2 (Ni & Wang, J. Comput. Phys. 347 (2017) 56, the discrete-time form of their section 3; no time
dilation term for a map).  On segments i = 0..S-1 of L steps each:

    W_i(0) = Q_i,  v*_i(0) = (1 - Q_i Q_i^T) v*_{i-1}(L)     (m + P tangents, P parameters, by one vmapped jvp)
    W_i(L) = Q_{i+1} R_{i+1},  b_{i+1} = Q_{i+1}^T v*_i(L)     (QR at the segment's end)
    v_i = v*_i + W_i a_i,  continuity  a_{i+1} = R_{i+1} a_i + b_{i+1}
    minimise sum_i a_i^T C_i a_i + 2 d_i^T a_i,  C_i = sum_k W^T W, d_i = sum_k W^T v*    (KKT, one dense solve)
    dJ_bar/dp = (1/K) sum_i (h_i + g_i . a_i),  g_i = sum_k (dJ/du) W,  h_i = sum_k (dJ/du . v* + dJ/dp)

m must be at least the number of non-negative Lyapunov exponents of the map (a flow's neutral direction
included); more costs m + P tangents per step and does no harm.  The state may be any pytree: its inexact leaves
are the differentiated state, the others (step counters, index tables, masks) are carried along as they are.
Costs: m + P jvps of f per step (one primal), memory O(m + P) states (no trajectory is stored).

What the method assumes, and sphere_md's contact law breaks: a map that is differentiable along the trajectory
with a bounded shadowing direction (uniform hyperbolicity, or close enough).  The unclamped dashpot's force jumps
by m_e gamma_n |ds/dt| when a contact opens, and the tangent of the discrete map never sees a parameter move an
opening to another step; :mod:`sphere_md.sensitivity` says which estimator it used, and
experiments/ compares each with the finite-difference reference.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md.params import LEAF_NAMES
from sphere_md.run_loop import initial_carry, scan_records


class ShadowingResult(NamedTuple):
    """value: the trajectory's mean objective J_bar; gradient: dJ_bar/dp per parameter (P,); coefficients (S, m, P)
    the shadowing combination a_i of each segment; growth (S, m) log |R_i,jj| / L, the growth rate per step of the
    m tangents on each segment (their mean over segments after the first is the Lyapunov spectrum's first m
    exponents per step, Benettin's algorithm: :attr:`exponents`); shadow_norm (P,) the shadowing direction's mean
    squared norm per step, |v|^2 (large: the m tangents do not span the unstable subspace, or no bounded
    shadow exists)."""

    value: float
    gradient: np.ndarray
    coefficients: np.ndarray
    growth: np.ndarray
    shadow_norm: np.ndarray

    @property
    def exponents(self) -> np.ndarray:
        """The first m Lyapunov exponents per step (the first segment, where the tangents align, left out)."""
        return self.growth[1:].mean(axis=0) if len(self.growth) > 1 else self.growth.mean(axis=0)


def _float_mask(tree):
    leaves = jax.tree_util.tree_leaves(tree)
    return [jnp.issubdtype(jnp.result_type(x), jnp.inexact) for x in leaves]


def flat_state(tree):
    """(x, rest, join): the pytree's inexact leaves as one vector x, its other leaves ``rest``, and join(x, rest)
    the pytree back."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    mask = _float_mask(tree)
    shapes = [jnp.shape(x) for x in leaves]
    sizes = [int(np.prod(s)) for s in shapes]
    dtypes = [jnp.result_type(x) for x in leaves]
    floats = [jnp.ravel(x) for x, f in zip(leaves, mask, strict=True) if f]
    x = jnp.concatenate(floats) if floats else jnp.zeros((0,))
    rest = [x_ for x_, f in zip(leaves, mask, strict=True) if not f]

    def join(vector, others):
        out, offset, k = [], 0, 0
        for shape, size, dtype, f in zip(shapes, sizes, dtypes, mask, strict=True):
            if f:
                out.append(vector[offset:offset + size].reshape(shape).astype(dtype))
                offset += size
            else:
                out.append(others[k])
                k += 1
        return jax.tree_util.tree_unflatten(treedef, out)

    return x, rest, join


def nilss(step, objective, state, params, *, segments: int, segment_steps: int, unstable: int, seed: int = 0,
          directions=None) -> ShadowingResult:
    """NILSS derivative of the mean of ``objective`` over ``segments * segment_steps`` steps of ``step`` from
    ``state`` (module docstring).

    step(state, params) -> state and objective(state, params) -> scalar are pure and differentiable in the inexact
    leaves of both; ``params`` is a pytree whose ``directions`` (default: every inexact leaf, each a scalar) are
    the parameters differentiated, as a list of pytrees like params (the tangent of each parameter).
    ``unstable`` = m, the number of homogeneous tangents.  Start from a state on the attractor (spin up first).
    """
    x0, rest0, join = flat_state(state)
    p_leaves, p_def = jax.tree_util.tree_flatten(params)
    if directions is None:
        directions = []
        for k, leaf in enumerate(p_leaves):
            if jnp.issubdtype(jnp.result_type(leaf), jnp.inexact):
                unit = [jnp.zeros_like(jnp.asarray(x)) for x in p_leaves]
                unit[k] = jnp.ones_like(jnp.asarray(leaf))
                directions.append(jax.tree_util.tree_unflatten(p_def, unit))
    n_params = len(directions)
    dtype = x0.dtype
    p_tangents = jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x, dtype) for x in xs]), *directions)
    zero_p = jax.tree_util.tree_map(lambda x: jnp.zeros_like(jnp.asarray(x, dtype)), params)
    params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)

    def flat_step(x, rest, p):
        out = step(join(x, rest), p)
        y, rest_new, _ = flat_state(out)
        return y, rest_new

    def flat_objective(x, rest, p):
        return objective(join(x, rest), p)

    def tangent_step(x, rest, p, tx, tp):
        (y, rest_new), (ty, _) = jax.jvp(lambda x_, p_: flat_step(x_, rest, p_), (x, p), (tx, tp))
        return y, rest_new, ty

    def objective_tangent(x, rest, p, tx, tp):
        return jax.jvp(lambda x_, p_: flat_objective(x_, rest, p_), (x, p), (tx, tp))

    @jax.jit
    def run_segment(x, rest, w, vstar):
        """One segment: (x, rest, W, v*) at its end, and its sums C, d, |v*|^2, g, h, sum J."""
        m = w.shape[0]

        def one(carry, _):
            x, rest, w, vstar, c, d, e, g, h, total = carry
            value, jw = jax.vmap(lambda t: objective_tangent(x, rest, params, t, zero_p))(w)
            _, jv = jax.vmap(lambda t, tp: objective_tangent(x, rest, params, t, tp))(vstar, p_tangents)
            c = c + w @ w.T
            d = d + w @ vstar.T
            e = e + jnp.sum(vstar * vstar, axis=1)
            g = g + jw
            h = h + jv
            total = total + value[0]
            y, rest_new, w_new = jax.vmap(lambda t: tangent_step(x, rest, params, t, zero_p), out_axes=(None, None, 0))(w)
            _, _, v_new = jax.vmap(lambda t, tp: tangent_step(x, rest, params, t, tp), out_axes=(None, None, 0))(
                vstar, p_tangents)
            return (y, rest_new, w_new, v_new, c, d, e, g, h, total), None

        init = (x, rest, w, vstar, jnp.zeros((m, m), dtype), jnp.zeros((m, n_params), dtype),
                jnp.zeros((n_params,), dtype), jnp.zeros((m,), dtype), jnp.zeros((n_params,), dtype),
                jnp.zeros((), dtype))
        out, _ = jax.lax.scan(one, init, None, length=segment_steps)
        return out

    m = int(unstable)
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((x0.size, m)))
    w = jnp.asarray(q.T, dtype)
    vstar = jnp.zeros((n_params, x0.size), dtype)
    x, rest = x0, rest0
    cs, ds, es, gs, hs, rs, bs = [], [], [], [], [], [], []
    total = 0.0
    for _ in range(segments):
        x, rest, w_end, v_end, c, d, e, g, h, seg_total = run_segment(x, rest, w, vstar)
        cs.append(np.asarray(c))
        ds.append(np.asarray(d))
        es.append(np.asarray(e))
        gs.append(np.asarray(g))
        hs.append(np.asarray(h))
        total += float(seg_total)
        q_new, r_new = np.linalg.qr(np.asarray(w_end).T)
        b_new = q_new.T @ np.asarray(v_end).T            # (m, P)
        rs.append(r_new)
        bs.append(b_new)
        w = jnp.asarray(q_new.T, dtype)
        vstar = jnp.asarray(np.asarray(v_end) - (q_new @ b_new).T, dtype)
    coefficients = _least_squares_shadow(cs, ds, rs[:-1], bs[:-1])
    steps = segments * segment_steps
    gradient = sum(hs[i] + gs[i] @ coefficients[i] for i in range(segments)) / steps
    norm = np.array([sum(float(es[i][q] + a[:, q] @ cs[i] @ a[:, q] + 2 * ds[i][:, q] @ a[:, q])
                         for i, a in enumerate(coefficients)) for q in range(n_params)]) / steps
    growth = np.array([np.log(np.abs(np.diag(r))) for r in rs]) / segment_steps
    return ShadowingResult(total / steps, np.asarray(gradient), np.asarray(coefficients), growth, norm)


def _least_squares_shadow(cs, ds, rs, bs):
    """The a_i (S, m, P) minimising sum_i a_i^T C_i a_i + 2 d_i^T a_i subject to a_{i+1} = R_{i+1} a_i + b_{i+1}:
    the KKT system [[C, B^T], [B, 0]] [a; lambda] = [-d; b] with B the constraints' block-bidiagonal matrix."""
    segments, m = len(cs), cs[0].shape[0]
    n_a, n_c = segments * m, (segments - 1) * m
    kkt = np.zeros((n_a + n_c, n_a + n_c))
    rhs = np.zeros((n_a + n_c, ds[0].shape[1]))
    for i in range(segments):
        kkt[i * m:(i + 1) * m, i * m:(i + 1) * m] = cs[i]
        rhs[i * m:(i + 1) * m] = -ds[i]
    for i in range(segments - 1):          # R_{i+1} a_i - a_{i+1} = -b_{i+1}
        row = n_a + i * m
        kkt[row:row + m, i * m:(i + 1) * m] = rs[i]
        kkt[row:row + m, (i + 1) * m:(i + 2) * m] = -np.eye(m)
        rhs[row:row + m] = -bs[i]
    kkt[:n_a, n_a:] = kkt[n_a:, :n_a].T
    solution = np.linalg.solve(kkt, rhs)
    return solution[:n_a].reshape(segments, m, -1)


def steady_state_shadowing(params, states, wrt, config, average_from: float, unstable: int, segment_steps: int,
                           seed: int = 0):
    """NILSS derivatives of each replica's mean KE over [average_from, T] (the kinetic energy at every step),
    for :func:`sphere_md.sensitivity` with ``method="shadowing"``: per replica, the run up to ``average_from``
    without derivatives (the spin-up: the transient is not shadowed), then :func:`nilss` over the rest with
    ``unstable`` tangents on segments of ``segment_steps``; steps beyond the last whole segment are left out.
    All pairs (the list's overflow redo has no place inside the tangent run).  Replica r's first tangents are
    drawn from ``seed + r``.

    Returns (J (K,), dJ/dp (K, P), the first ``unstable`` Lyapunov exponents per time unit (K, m), |v|^2 (K, P)).
    """
    dt, t0 = config.dt, config.t0
    spin_steps = int(round((average_from - t0) / dt)) if average_from > t0 else 0
    segments = (config.steps - spin_steps) // segment_steps
    if segments < 2:
        raise ValueError(f"the shadowing method needs at least two segments of {segment_steps} steps after "
                         f"average_from = {average_from:g}; the run has {config.steps - spin_steps} steps there")
    dtype = states.theta.dtype
    params = params.astype(dtype)
    zero = params.replace(**{f: 0.0 for f in LEAF_NAMES})
    directions = [zero.replace(**{name: 1.0}) for name in wrt]
    integrator = config.stepper.name

    def advance(carry, p, n_records, record_every):
        return scan_records(carry, p, jnp.asarray(dt, dtype), jnp.asarray(t0, dtype), integrator=integrator,
                            n_records=n_records, record_every=record_every, guards=False)[0]

    spin_up = jax.jit(advance, static_argnums=(2, 3))

    def step(carry, p):
        return advance(carry, p, 1, 1)

    def kinetic_energy(carry, p):
        state = carry.integrator
        return 0.5 * jnp.sum(state.mass * state.active * jnp.sum(state.vel * state.vel, -1))

    values, gradients, exponents, norms = [], [], [], []
    for r in range(states.theta.shape[0]):
        state = jax.tree_util.tree_map(lambda x, r=r: x[r], states)
        carry = initial_carry(state, params, integrator, t0=t0)
        if spin_steps:
            carry = spin_up(carry, params, 1, spin_steps)      # one record: no force evaluation per step for it
        result = nilss(step, kinetic_energy, carry, params, segments=segments, segment_steps=segment_steps,
                       unstable=unstable, directions=directions, seed=seed + r)
        values.append(result.value)
        gradients.append(result.gradient)
        exponents.append(result.exponents / dt)
        norms.append(result.shadow_norm)
    return np.asarray(values), np.stack(gradients), np.stack(exponents), np.stack(norms)
