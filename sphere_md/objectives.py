"""The differentiable objective of an ensemble, as compiled programs (the engine of :mod:`sphere_md.sensitivity`).

The time-averaged kinetic energy J of each replica (the record weights of :mod:`sphere_md.records`, the averaging
mask over t >= average_from), its derivative by reverse mode (nested remat) or forward mode, optionally windowed
(the carry's derivative cut at the start of every window), the per-record Jacobian, the replicas' initial states
and the neighbor list they share; :mod:`sphere_md.sensitivity` turns these into results, files and estimators.
The equations are in that module's docstring.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md import neighbors as nl
from sphere_md import records
from sphere_md.initial import bidisperse_diameters_for, random_state
from sphere_md.observables import kinetic_energy
from sphere_md.pair_sources import AllPairs
from sphere_md.params import LEAF_NAMES, Params
from sphere_md.run_config import ADJOINT_MODES, DEFAULT_SKIN
from sphere_md.simulation import FAULTS, initial_carry, resolve_pairs, scan_records, until_fits
from sphere_md.state import State

#: Params leaves a derivative may be taken with respect to (every traced leaf).
DIFFERENTIABLE = LEAF_NAMES
DEFAULT_WRT = ("gamma_n", "gamma_s", "k_n")
MODES = ADJOINT_MODES
# The vmapped replica axis: members of an ensemble agree on when to rebuild their neighbor lists (one lax.cond).
_REPLICA_AXIS = "replica"


def check_wrt(wrt) -> tuple[str, ...]:
    """``wrt`` as a tuple of names (a comma-separated string is accepted); ValueError naming the allowed ones."""
    if isinstance(wrt, str):
        wrt = tuple(w.strip() for w in wrt.split(",") if w.strip())
    wrt = tuple(wrt)
    bad = [w for w in wrt if w not in DIFFERENTIABLE]
    if bad or not wrt:
        what = f"unknown parameter name(s) {', '.join(repr(b) for b in bad)}" if bad else "no parameter named"
        raise ValueError(f"{what}; allowed: {', '.join(DIFFERENTIABLE)}")
    if len(set(wrt)) != len(wrt):
        raise ValueError(f"parameter names repeated in {','.join(wrt)}")
    return wrt


# --- states -------------------------------------------------------------------------------------------------

def ensemble_states(params: Params, n: int, replicas: int = 1, *, seed: int = 0, speed: float = 1.0,
                    zero_momentum: bool = False, dtype=None, bidisperse=None, **placement) -> State:
    """K = ``replicas`` initial States stacked on a leading axis; replica r is ``run --seed seed+r``'s state.

    ``bidisperse`` (D1, D2, FRAC): replica r's diameters are ``run --bidisperse D1:D2:FRAC --seed seed+r``'s
    (:func:`sphere_md.initial.bidisperse_diameters_for`), masses d_i^2.
    ``placement``: further keywords of :func:`sphere_md.initial.random_state` (``max_area_fraction``).
    """
    def diameter(r):
        return 1.0 if bidisperse is None else bidisperse_diameters_for(bidisperse, n, seed + r)

    return stack_states([random_state(params, n, seed=seed + r, speed=speed, zero_momentum=zero_momentum,
                                      dtype=dtype, diameter=diameter(r), **placement) for r in range(replicas)])


def stack_states(states: Sequence[State]) -> State:
    """Stack States of equal N on a new leading (replica) axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)


def as_ensemble(state_or_states) -> State:
    """A State with a leading replica axis from one State (K = 1), a batched State, or a list of States."""
    if isinstance(state_or_states, State):
        return state_or_states if jnp.ndim(state_or_states.theta) == 2 else stack_states([state_or_states])
    return stack_states(list(state_or_states))


# --- the rollout --------------------------------------------------------------------------------------------

def record_times(steps: int, dt: float, record_every: int, t0: float = 0.0) -> np.ndarray:
    """The recorded times t0 + s_k dt, s_0 = 0, s_k = min(k record_every, steps) (t0 included and the last
    step always recorded, as in run files: sphere_md.records)."""
    return t0 + dt * np.concatenate([[0], records.record_steps(steps, record_every)])


def average_mask(times: np.ndarray, average_from: float, dt: float, record_every: int | None = None) -> np.ndarray:
    """The weight of each record in J: 0.0 before average_from (a 1e-6 dt tolerance for round-off), else the
    interval the record closes in units of record_every dt (sphere_md.records.record_weights): exactly 1.0 for
    every record when steps is a multiple of record_every, less for a shorter last interval."""
    mask = (times >= average_from - 1e-6 * dt).astype(np.float64)
    if not mask.any():
        raise ValueError(f"average_from = {average_from:g} is after the last recorded time {times[-1]:g}")
    if record_every is None or times.size < 2:
        return mask
    # from the integer steps, not the float times: equal intervals weigh exactly 1
    steps_of = np.rint((times - times[0]) / dt).astype(np.int64)
    return mask * records.record_weights(steps_of) / record_every


def _with_leaves(params: Params, wrt: tuple[str, ...], x) -> Params:
    return params.replace(**{name: x[i] for i, name in enumerate(wrt)})


def _stop(tree):
    return jax.tree_util.tree_map(jax.lax.stop_gradient, tree)


def _ke_series(x, params: Params, state: State, nbrs, dt, t0, *, wrt, integrator, n_records, record_every,
               window_records, guards, remat, stop_step, pair_backward="autodiff"):
    """KE at t_0 .. t_{n_records} of one trajectory (n_records + 1,), its (fault, step, disk) triple, and the
    final neighbor list (None with all pairs; its ``overflow`` flag says whether the run must be redone).
    ``pair_backward``: the reverse-mode rule of the all-pairs source (:class:`sphere_md.pair_sources.AllPairs`)."""
    params = _with_leaves(params, wrt, x)
    pairs = AllPairs(pair_backward) if nbrs is None else None
    carry = initial_carry(state, params, integrator, t0, neighbors=nbrs, pairs=pairs)
    options = dict(integrator=integrator, record_every=record_every, guards=guards, remat=remat,
                   axis_name=None if nbrs is None else _REPLICA_AXIS, stop_step=jnp.asarray(stop_step), pairs=pairs)
    t0 = jnp.asarray(t0, dt.dtype)
    pieces = [kinetic_energy(state)[None]]
    if window_records is None or window_records >= n_records:
        carry, records = scan_records(carry, params, dt, t0, n_records=n_records, **options)
        pieces.append(records["kinetic_energy"])
    else:
        n_windows, rest = divmod(n_records, window_records)

        def window(c, _):
            c, rec = scan_records(_stop(c), params, dt, t0, n_records=window_records, **options)
            return c, rec["kinetic_energy"]

        carry, ke = jax.lax.scan(window, carry, None, length=n_windows)
        pieces.append(ke.reshape(-1))
        if rest:
            carry, records = scan_records(_stop(carry), params, dt, t0, n_records=rest, **options)
            pieces.append(records["kinetic_energy"])
    return jnp.concatenate(pieces), (carry.fault, carry.fault_step, carry.fault_disk), carry.neighbors


_STATIC = ("wrt", "integrator", "n_records", "record_every", "window_records", "guards", "remat", "stop_step",
           "pair_backward")


@functools.partial(jax.jit, static_argnames=_STATIC + ("mode", "with_gradient"))
def _objective_batch(x, params, states, nbrs, dt, t0, mask, *, mode, with_gradient, **static):
    """Per replica: objective (K,), gradient (K, len(wrt)) (zeros without ``with_gradient``), KE series, faults,
    final neighbor lists (``nbrs``: None for all pairs, or lists with a leading replica axis)."""

    if mode == "forward":
        # jvp is not defined for the custom VJP of the blocked all-pairs backward (sphere_md.pair_gradient)
        static = dict(static, pair_backward="autodiff")

    def one(state, nb):
        def objective(x_):
            ke, fault, final = _ke_series(x_, params, state, nb, dt, t0, **static)
            value = jnp.sum(ke * mask) / jnp.sum(mask)
            return value, (value, ke, fault, final)

        if not with_gradient:
            _, (value, *aux) = objective(x)
            return value, jnp.zeros_like(x), *aux
        if mode == "reverse":
            grad, (value, *aux) = jax.grad(objective, has_aux=True)(x)
        else:
            grad, (value, *aux) = jax.jacfwd(objective, has_aux=True)(x)
        return value, grad, *aux

    return jax.vmap(one, axis_name=_REPLICA_AXIS)(states, nbrs)


@functools.partial(jax.jit, static_argnames=_STATIC)
def _series_jacobian_batch(x, params, states, nbrs, dt, t0, **static):
    """Per replica: KE series (K, T), its forward-mode Jacobian d KE(t_k) / d x (K, T, len(wrt)), faults, lists."""
    static = dict(static, pair_backward="autodiff")  # forward mode: JAX's own derivative of the pair loop

    def one(state, nb):
        def with_value(x_):
            ke, fault, final = _ke_series(x_, params, state, nb, dt, t0, **static)
            return ke, (ke, fault, final)

        jac, (ke, fault, final) = jax.jacfwd(with_value, has_aux=True)(x)
        return ke, jac, fault, final

    return jax.vmap(one, axis_name=_REPLICA_AXIS)(states, nbrs)


# --- the pair loop: all pairs or a neighbor list, sized on the host ----------------------------------------

def neighbor_list_for(params: Params, states: State, pairs: str = "auto", skin: float = DEFAULT_SKIN):
    """None (all pairs) or a neighbor list with a leading replica axis, allocated at ``states``' positions.

    ``pairs`` as for :func:`sphere_md.simulate` ("auto": the list from AUTO_NEIGHBOR_MIN_N disk slots on).
    Its capacities are those found at the initial positions; a rollout that outgrows them sets the list's
    ``overflow`` flag and is redone with a larger one (:func:`_until_fits`).
    """
    if resolve_pairs(pairs, int(states.theta.shape[-1]), spin=bool(getattr(params, "spin", False))) == "all":
        return None
    pos, _ = params.surface.embed(states.theta, states.phi, states.v_theta, states.v_phi)
    return nl.allocate(pos, states.active, states.diameter, params, skin=skin)


def _until_fits(run, nbrs, params: Params, states: State):
    """Host: ``run(nbrs)``, whose outputs end with the final lists, redone with a larger list while any replica's
    list overflowed (as :func:`sphere_md.simulate` redoes a chunk: pairs are never dropped).
    Returns (outputs on the host, the list that fitted)."""
    def regrow(_, out):
        pos, _ = params.surface.embed(states.theta, states.phi, states.v_theta, states.v_phi)
        return nl.reallocate(out[-1], pos, states.active, states.diameter, params)

    nbrs, out, _ = until_fits(lambda nb: jax.device_get(run(nb)), nbrs, regrow,
                              lambda out: out[-1] is not None and bool(np.any(np.asarray(out[-1].overflow))))
    return out, nbrs


def _prepare(params: Params, states: State, wrt, steps, dt, record_every, window, integrator, guards, remat,
             t0, pair_backward: str = "autodiff"):
    wrt = check_wrt(wrt)
    if steps < 1 or record_every < 1:
        raise ValueError(f"steps ({steps}) must be >= 1 (nothing to average otherwise) and record_every "
                         f"({record_every}) >= 1")
    n_records = records.n_records(steps, record_every)
    dtype = states.theta.dtype
    params = params.astype(dtype)
    window_records = None
    if window is not None:
        per_record = record_every * dt
        ratio = window / per_record
        window_records = int(round(ratio))
        if window_records < 1 or not math.isclose(ratio, window_records, rel_tol=1e-9, abs_tol=1e-9):
            raise ValueError(f"window = {window:g} must be a positive multiple of record_every * dt = {per_record:g}")
    x = jnp.stack([jnp.asarray(getattr(params, name), dtype) for name in wrt])
    static = dict(wrt=wrt, integrator=integrator, n_records=n_records, record_every=record_every,
                  window_records=window_records, guards=guards, remat=remat, stop_step=steps,
                  pair_backward=AllPairs(pair_backward).backward)
    return x, params, static, jnp.asarray(dt, dtype), jnp.asarray(t0, dtype)


def _status(fault) -> str:
    code, step, disk = (np.asarray(f) for f in fault)
    bad = np.flatnonzero(code)
    if not bad.size:
        return "complete"
    r = int(bad[0])
    return (f"failed: replica {r}: {FAULTS[int(code[r])]} at step {int(step[r])} (disk {int(disk[r])})"
            + (f" (and {bad.size - 1} more replicas)" if bad.size > 1 else ""))


def _mean_stderr(values: np.ndarray):
    values = np.asarray(values, dtype=np.float64)
    k = values.shape[0]
    mean = values.mean(axis=0)
    stderr = values.std(axis=0, ddof=1) / math.sqrt(k) if k > 1 else np.full_like(mean, np.nan)
    return mean, stderr


