"""Derivatives of the (steady) kinetic energy with respect to the model parameters (issue 6).

The objective of one trajectory is the time average of the recorded kinetic energy,

    J(p) = sum_{k in S} w_k KE(t_k; p) / sum_{k in S} w_k,     S = {k : t_k >= average_from},
    t_k  = t0 + s_k dt,  s_0 = 0,  s_k = min(k record_every, steps)       (t_0 = t0 is recorded, as in a run file)

[m g d], with w_k the interval record k closes (sphere_md.records: all equal, so J is the plain mean, when steps
is a multiple of record_every; the shorter last interval weighs less otherwise), so J is exactly the time
average of a ``sphere-md run`` file's ``kinetic_energy`` over ``time >= average_from``.
Its derivative dJ/dp with respect to any traced leaf p of :class:`sphere_md.params.Params` (k_n [m g / d],
gamma_n and gamma_s [sqrt(g/d)], mu, wall_restitution [-], ...) is the exact derivative of the discrete map
(the integrator's steps), computed by automatic differentiation:

* ``mode="reverse"``: ``jax.grad`` through the whole ``lax.scan`` of
  :func:`sphere_md.simulation.scan_records` with nested ``jax.checkpoint`` (``remat=True``: each step and each
  record is rematerialised), so reverse mode stores one carry per record plus one per step of a record,
  O((steps / record_every + record_every) N) memory, plus one step's backward pass through the pair loop
  (O(N^2) with all pairs, O(N) with the neighbor list), instead of O(steps N^2);
* ``mode="forward"``: ``jax.jacfwd`` (one tangent per parameter, carried along with the rollout; memory
  independent of the number of steps) -- the better choice for a few parameters.

Both give the same number to round-off.  The pair loop is chosen as in :func:`sphere_md.simulate` (``pairs``:
"auto" takes all N^2 pairs below AUTO_NEIGHBOR_MIN_N disks and the O(N) neighbor list from there on).  The
list's indices are integers, so no derivative flows through them, and its rebuild (a ``lax.cond`` inside the
differentiated scan) only selects which pairs are evaluated: the derivative is that of the same discrete map,
equal to the all-pairs one to round-off.  Its capacities are sized on the host by a forward run (objective
only), redone with a larger list after an overflow, as ``simulate`` redoes a chunk; the derivative run checks
its own list again.

Reverse mode differentiates the all-pairs loop with the chunked custom VJP of :mod:`sphere_md.pair_gradient`
(``pair_backward="blocked"``, default; "autodiff" for JAX's own transpose, which keeps the step's (N, N)
intermediates); forward mode always uses JAX's own derivative.  Cost at N = 100, 20 000 steps
(benchmarks/gradient_memory.py, docs/results/sensitivity.md): reverse with all pairs 2.7x the memory and 3.7x
the time of the forward run; forward mode with the neighbor list 1.5x and 3.3x; reverse with the list 3.9x the
time but 18x the memory of its O(N) forward run (reverse mode keeps ~300 checkpointed carries).

An ensemble (``replicas`` K > 1, seeds seed .. seed + K - 1 drawn with :func:`sphere_md.initial.random_state`
exactly as ``sphere-md run --seed`` draws them) is one ``vmap``; the result is the ensemble mean of J and of
each dJ/dp with the standard error std / sqrt(K) (ddof = 1).

What the derivative is at the kinks of the law (sphere_md.forces; the derivative is that of the branch the
discrete trajectory takes, i.e. a one-sided derivative, never NaN):
  contact onset/end (delta = 0)   the pair (or wall) is "not touching" at delta = 0 exactly: zero force and
                                  zero derivative; a contact that starts or ends inside a step changes the
                                  trajectory by a jump of order m gamma_n |ds/dt| dt (the unclamped dashpot
                                  jumps at onset), which the derivative does not see: finite differences
                                  whose +-h straddle such an event disagree with it.
  sign(v_s) at v_s = 0            sign(0) = 0: the shear force -sign(v_s) min(...) is continuous (it goes
                                  through zero linearly), derivative 0 from the sign, the min's from |v_s|
                                  (d|v|/dv = sign(v) = 0 at 0).
  Coulomb cap min(gamma_s |v_s|, mu |F_n|)   the derivative of the active branch; at an exact tie JAX splits
                                  it half and half between the two branches.
  clamp_normal max(F_n, 0)        the active branch's derivative (half each at an exact tie).
  self-pairs, coincident disks    distances and unit vectors use norms with a zero gradient at zero
                                  (sphere_md.space.safe_norm); the Hertz sqrt(delta) is taken of a masked
                                  argument, so non-touching pairs give 0, not 0 * inf.

Chaos: for a chaotic rollout the single-trajectory derivative grows like exp(lambda_max T) (Metz et al.
2021) and stops describing the derivative of the ensemble-mean objective after a few time units.  The remedy
offered here is truncated backpropagation: with ``window = tau`` the rollout is cut into consecutive windows
of length tau starting at t0, and at the start of every window the whole integrator carry is passed through
``lax.stop_gradient``.  The value of J is unchanged; its derivative becomes

    dJ_tau/dp = (1 / |S|) sum_{k in S} dKE(t_k)/dp |_{carry at the start of t_k's window held fixed},

which keeps the response of KE to parameter changes over lags up to tau (the windowed estimator is biased
by the response beyond that lag, and its variance grows only like exp(2 lambda tau), not exp(2 lambda T)).
``experiments/gradient_horizon.py`` measures both against central finite differences of the ensemble mean.

Run-time guards stay on (``guards=True``): the where-freezing of sphere_md.simulation acts only after a fault
(before it, jnp.where passes the cotangent to the live branch unchanged, the frozen branch gets zero), so it
does not alter a fault-free gradient (the reverse-mode gradient matches central differences with the guards
on, tests/test_sensitivity.py); a faulted replica marks the
result's status ``failed: ...`` and its numbers are then those of the frozen trajectory.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from sphere_md import records
from sphere_md.io import attr_value, library_versions, params_attrs
from sphere_md.objectives import (
    DEFAULT_WRT,
    DIFFERENTIABLE,  # noqa: F401  (public: the leaves a derivative may be taken with respect to)
    _mean_stderr,
    _objective_batch,
    _prepare,
    _series_jacobian_batch,
    _status,
    _until_fits,
    as_ensemble,
    average_mask,
    check_wrt,
    ensemble_states,
    neighbor_list_for,
    record_times,
    stack_states,  # noqa: F401  (public)
)
from sphere_md.params import Params
from sphere_md.run_config import DEFAULT_SKIN, Adjoint, RunConfig, adjoint_of, run_config_of
from sphere_md.shadowing import steady_state_shadowing
from sphere_md.state import State
from sphere_md.validation import InputError

# --- results ------------------------------------------------------------------------------------------------

@dataclasses.dataclass
class SensitivityResult:
    """The objective and its derivatives: ensemble means, standard errors, and every replica's values.

    objective            mean over replicas of J [m g d]
    gradient             {name: mean of dJ/d name}
    objective_stderr     std(J) / sqrt(K) (NaN for K = 1); ``gradient_stderr`` likewise per name
    objective_replicas   J of each replica (K,); ``gradient_replicas`` {name: (K,)}
    time, kinetic_energy the recorded times (T,) and each replica's KE series (K, T)
    status               "complete", or "failed: replica r: <why> at step s (disk i)"
    """

    objective: float
    objective_stderr: float
    gradient: dict
    gradient_stderr: dict
    objective_replicas: np.ndarray
    gradient_replicas: dict
    time: np.ndarray
    kinetic_energy: np.ndarray
    status: str
    params: Params
    options: dict

    @classmethod
    def of_replicas(cls, value, grad, wrt, times, kinetic_energy, status, params, options) -> SensitivityResult:
        """The result of each replica's J (K,) and dJ/dp (K, P) for the names ``wrt``: means and standard errors."""
        j_mean, j_err = _mean_stderr(value)
        g_mean, g_err = _mean_stderr(grad)
        return cls(objective=float(j_mean), objective_stderr=float(j_err),
                   gradient={name: float(g_mean[i]) for i, name in enumerate(wrt)},
                   gradient_stderr={name: float(g_err[i]) for i, name in enumerate(wrt)},
                   objective_replicas=np.asarray(value, np.float64),
                   gradient_replicas={name: np.asarray(grad[:, i], np.float64) for i, name in enumerate(wrt)},
                   time=times, kinetic_energy=np.asarray(kinetic_energy, np.float64), status=status, params=params,
                   options=options)

    def to_xarray(self, attrs: dict | None = None):
        """The contract.md ``sensitivity`` layout: ``objective``, ``d_objective_d_<name>``, and with K > 1
        ``<variable>_stderr``; plus each replica's values (``*_replicas`` over ``replica``) and KE series."""
        import xarray as xr

        k = self.objective_replicas.shape[0]
        data = {"objective": ((), self.objective)}
        if k > 1:
            data["objective_stderr"] = ((), self.objective_stderr)
        for name in self.gradient:
            data[f"d_objective_d_{name}"] = ((), self.gradient[name])
            if k > 1:
                data[f"d_objective_d_{name}_stderr"] = ((), self.gradient_stderr[name])
        data["objective_replicas"] = ("replica", self.objective_replicas)
        for name in self.gradient:
            data[f"d_objective_d_{name}_replicas"] = ("replica", self.gradient_replicas[name])
        data["kinetic_energy"] = (("replica", "time"), self.kinetic_energy)
        ds = xr.Dataset(data, coords={"time": np.asarray(self.time, np.float64), "replica": np.arange(k)})
        ds["objective"].attrs.update(units="m g d", long_name="time average of kinetic_energy over time >= "
                                     f"{self.options['average_from']:g}" + (" (ensemble mean)" if k > 1 else ""))
        for name in self.gradient:
            ds[f"d_objective_d_{name}"].attrs["long_name"] = f"derivative of objective with respect to {name}"
        ds["kinetic_energy"].attrs.update(units="m g d", long_name="sum of m v^2 / 2 over the disks")
        ds.time.attrs["units"] = "sqrt(d / g)"
        out = {"format": "sphere_md", "kind": "sensitivity", **params_attrs(self.params), **library_versions()}
        out.update(self.options)
        out["wrt"] = ",".join(self.gradient)
        out["status"] = self.status
        if attrs:
            out.update(attrs)
        ds.attrs = {key: attr_value(value) for key, value in out.items()}
        return ds


def sensitivity(params: Params, state_or_states=None, wrt=DEFAULT_WRT, *, steps: int | None = None,
                dt: float = 1e-3, record_every: int = 100, average_from: float = 0.0, integrator: str = "verlet",
                mode: str = "reverse", window: float | None = None, n: int | None = None, replicas: int = 1,
                seed: int = 0, speed: float = 1.0, zero_momentum: bool = False, t0: float = 0.0,
                guards: bool = True, remat: bool = True, dtype=None, pairs: str = "auto",
                skin: float = DEFAULT_SKIN, pair_backward: str = "blocked", method: str = "window",
                unstable: int = 64, segment_steps: int = 100,
                config: RunConfig | None = None, adjoint: Adjoint | None = None) -> SensitivityResult:
    """Time-averaged kinetic energy J and its derivatives dJ/dp for p in ``wrt`` (see the module docstring).

    ``state_or_states``: a State, a State batched on a leading replica axis, or a list of States; if None,
    ``replicas`` states of ``n`` disks are drawn from seeds seed .. seed + replicas - 1 (``speed``,
    ``zero_momentum`` as for ``sphere-md run``).  ``steps``, ``dt``, ``record_every``, ``integrator``: as for
    :func:`sphere_md.simulate`.  ``average_from``: J averages the records with t >= average_from [sqrt(d/g)].
    ``mode``: "reverse" (value_and_grad, nested remat when ``remat``) or "forward" (jacfwd).
    ``window``: truncated-backpropagation window tau [sqrt(d/g)], a multiple of record_every * dt (None: the
    exact derivative through the whole rollout).  Params and states share the states' float dtype.
    ``pairs``, ``skin``: the pair loop, as for :func:`sphere_md.simulate` ("auto": all N^2 pairs below
    AUTO_NEIGHBOR_MIN_N disk slots, the O(N) neighbor list from there on; the choice is
    ``result.options["pairs"]``).  The derivative is that of the same discrete map either way (the list's
    integer indices carry no derivative); with the list, a forward run (objective only) first sizes it, redone
    with a larger list after an overflow, and the derivative run is redone likewise if its list overflows.
    ``pair_backward``: how reverse mode differentiates the all-pairs loop (:class:`sphere_md.pair_sources.AllPairs`):
    "blocked" (the chunked custom VJP of :mod:`sphere_md.pair_gradient`, ~1.7x less memory) or "autodiff";
    forward mode and the neighbor list always use JAX's own derivative.  The values are the same either way.
    ``config``: the run options (steps, dt, record_every, integrator, t0, guards, pairs, skin) as one
    :class:`sphere_md.RunConfig` instead of keywords (the derivative run is one program: no chunks, no
    trajectory); ``adjoint``: the derivative's options (mode, remat, window, pair_backward) as one
    :class:`sphere_md.Adjoint`.
    ``method``: "window" (the above) or "shadowing" (:mod:`sphere_md.shadowing`: NILSS over [average_from, T]
    with ``unstable`` tangents on segments of ``segment_steps``, all pairs; J is then the mean KE at every step
    of that window, and ``options`` give the Lyapunov exponents found); the result says which.
    """
    if config is None and steps is None:
        raise TypeError("sensitivity needs the number of steps (steps=...) or a RunConfig (config=...)")
    config = run_config_of(config, **({} if steps is None else dict(steps=steps)), dt=dt, record_every=record_every,
                           integrator=integrator, t0=t0, guards=guards, pairs=pairs, skin=skin)
    if config.trajectory:
        raise ValueError("sensitivity records the kinetic energy only: use a RunConfig with trajectory=False")
    steps, dt, record_every, integrator = config.steps, config.dt, config.record_every, config.stepper
    t0, guards, pairs, skin = config.t0, config.guards, config.pairs, config.skin
    adjoint = adjoint_of(adjoint, mode=mode, remat=remat, window=window, pair_backward=pair_backward, method=method,
                         unstable=unstable, segment_steps=segment_steps)
    mode, remat, window, pair_backward = adjoint.mode, adjoint.remat, adjoint.window, adjoint.pair_backward
    if state_or_states is None:
        if n is None:
            raise ValueError("give the initial states or the number of disks n")
        states = ensemble_states(params, n, replicas, seed=seed, speed=speed, zero_momentum=zero_momentum,
                                 dtype=dtype)
    else:
        states = as_ensemble(state_or_states)
    if adjoint.method == "shadowing":
        return _by_shadowing(params, states, check_wrt(wrt), config, average_from, adjoint,
                             seed if state_or_states is None else "none")
    # the all-pairs source's backward rule (sphere_md.pair_sources.AllPairs; forward mode keeps JAX's own)
    x, p, static, dt_arr, t0_arr = _prepare(params, states, wrt, steps, dt, record_every, window, integrator,
                                            guards, remat, t0, pair_backward)
    times = record_times(steps, dt, record_every, t0)
    mask = jnp.asarray(average_mask(times, average_from, dt, record_every), states.theta.dtype)

    def run(with_gradient):
        return lambda nb: _objective_batch(x, p, states, nb, dt_arr, t0_arr, mask, mode=mode,
                                           with_gradient=with_gradient, **static)

    nbrs = neighbor_list_for(p, states, pairs, skin)
    if nbrs is not None:
        _, nbrs = _until_fits(run(False), nbrs, p, states)
    (value, grad, ke, fault, _), nbrs = _until_fits(run(True), nbrs, p, states)
    wrt = static["wrt"]
    options = dict(steps=steps, dt=dt, record_every=record_every, average_from=average_from,
                   integrator=integrator.name, method="window", mode=mode, window=window, replicas=int(value.shape[0]),
                   t0=t0,
                   seed=seed if state_or_states is None else "none", remat=int(remat), guards=int(guards),
                   pairs="all" if nbrs is None else "neighbor",
                   pair_backward=pair_backward if (mode == "reverse" and nbrs is None) else "autodiff")
    if nbrs is not None:
        options["skin"] = float(np.max(np.asarray(nbrs.skin)))
    return SensitivityResult.of_replicas(value, grad, wrt, times, ke, _status(fault), params, options)


def _by_shadowing(params, states, wrt, config, average_from, adjoint, seed) -> SensitivityResult:
    """:func:`sensitivity` with ``method="shadowing"`` (:func:`sphere_md.shadowing.steady_state_shadowing`)."""
    if config.pairs == "neighbor":
        raise InputError("the shadowing method runs on all pairs (the neighbor list's overflow redo has no place "
                         "inside the tangent run): use pairs='all'")
    value, grad, exponents, norms = steady_state_shadowing(params, states, wrt, config, average_from,
                                                           adjoint.unstable, adjoint.segment_steps)
    ke, status = kinetic_energy_series(params, states, steps=config.steps, dt=config.dt,
                                       record_every=config.record_every, integrator=config.stepper.name,
                                       t0=config.t0, guards=config.guards, pairs="all")
    mean_exponents = exponents.mean(axis=0)
    options = dict(steps=config.steps, dt=config.dt, record_every=config.record_every, average_from=average_from,
                   integrator=config.stepper.name, method="shadowing", unstable=adjoint.unstable,
                   segment_steps=adjoint.segment_steps, replicas=int(value.shape[0]), t0=config.t0, seed=seed,
                   guards=int(config.guards), pairs="all", window=None,
                   largest_exponent=float(mean_exponents.max()), last_exponent=float(mean_exponents[-1]),
                   positive_exponents=int(np.sum(mean_exponents > 0)))
    return SensitivityResult.of_replicas(value, grad, wrt, record_times(config.steps, config.dt, config.record_every,
                                                                        config.t0), ke, status, params, options)


def objective_replicas(params: Params, states: State, *, steps: int, dt: float, record_every: int,
                       average_from: float = 0.0, integrator: str = "verlet", t0: float = 0.0,
                       guards: bool = True, pairs: str = "auto", skin: float = DEFAULT_SKIN):
    """J of each replica (K,) without derivatives, and the status (for finite differences).

    ``pairs``, ``skin``: as for :func:`sensitivity` (the same default, so differences check its derivative)."""
    states = as_ensemble(states)
    x, p, static, dt_arr, t0_arr = _prepare(params, states, ("gamma_n",), steps, dt, record_every, None,
                                            integrator, guards, False, t0)
    mask = jnp.asarray(average_mask(record_times(steps, dt, record_every, t0), average_from, dt, record_every),
                       states.theta.dtype)
    (value, _, _, fault, _), _ = _until_fits(
        lambda nb: _objective_batch(x, p, states, nb, dt_arr, t0_arr, mask, mode="reverse", with_gradient=False,
                                    **static), neighbor_list_for(p, states, pairs, skin), p, states)
    return np.asarray(value, np.float64), _status(fault)


def kinetic_energy_series(params: Params, states: State, *, steps: int, dt: float, record_every: int,
                          integrator: str = "verlet", t0: float = 0.0, guards: bool = True, pairs: str = "auto",
                          skin: float = DEFAULT_SKIN):
    """Each replica's recorded KE series (K, n_records + 1) [m g d] without derivatives, and the status.

    The objective of any averaging window is a mean of these columns, so one run at p + h and one at p - h
    give the central differences of every horizon at once (experiments/gradient_horizon.py).
    """
    states = as_ensemble(states)
    x, p, static, dt_arr, t0_arr = _prepare(params, states, ("gamma_n",), steps, dt, record_every, None,
                                            integrator, guards, False, t0)
    mask = jnp.ones(records.n_records(steps, record_every) + 1, states.theta.dtype)
    (_, _, ke, fault, _), _ = _until_fits(
        lambda nb: _objective_batch(x, p, states, nb, dt_arr, t0_arr, mask, mode="reverse", with_gradient=False,
                                    **static), neighbor_list_for(p, states, pairs, skin), p, states)
    return np.asarray(ke, np.float64), _status(fault)


def finite_difference(params: Params, states: State, name: str, h: float, **run):
    """Central difference [J(p + h) - J(p - h)] / (2 h) of each replica with common random numbers.

    Returns (mean, stderr, per-replica values (K,)); the stderr is that of the paired differences, i.e. of the
    ensemble-mean objective's central difference.  ``run``: the keyword options of :func:`objective_replicas`.
    """
    check_wrt((name,))
    value = float(getattr(params, name))
    plus, status_plus = objective_replicas(params.replace(**{name: value + h}), states, **run)
    minus, status_minus = objective_replicas(params.replace(**{name: value - h}), states, **run)
    if status_plus != "complete" or status_minus != "complete":
        raise RuntimeError(f"finite difference of {name}: {status_plus} / {status_minus}")
    each = (plus - minus) / (2.0 * h)
    mean, stderr = _mean_stderr(each)
    return float(mean), float(stderr), each


def kinetic_energy_jacobian(params: Params, states: State, wrt=DEFAULT_WRT, *, steps: int, dt: float,
                            record_every: int, integrator: str = "verlet", window: float | None = None,
                            t0: float = 0.0, guards: bool = True, pairs: str = "auto", skin: float = DEFAULT_SKIN):
    """Each replica's KE series (K, T) and its forward-mode Jacobian dKE(t_k)/dp (K, T, len(wrt)), with status.

    One forward pass gives the derivative of the average over *every* horizon: the derivative of the mean of
    KE over t_k <= T is the running mean of the Jacobian (what experiments/gradient_horizon.py uses).  With
    ``window`` the tangents are reset at every window start (the truncated estimator of the module docstring).
    ``pairs``, ``skin``: as for :func:`sensitivity`.
    """
    states = as_ensemble(states)
    x, p, static, dt_arr, t0_arr = _prepare(params, states, wrt, steps, dt, record_every, window, integrator,
                                            guards, False, t0)
    (ke, jac, fault, _), _ = _until_fits(lambda nb: _series_jacobian_batch(x, p, states, nb, dt_arr, t0_arr, **static),
                                         neighbor_list_for(p, states, pairs, skin), p, states)
    return np.asarray(ke, np.float64), np.asarray(jac, np.float64), _status(fault)
