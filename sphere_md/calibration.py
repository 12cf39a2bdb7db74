"""Calibration of contact parameters by gradient descent (optax) through simulated dynamics (issue 6).

Two problems, each a differentiable function of the parameters plus an optax loop:

(a) Restitution.  Two disks on the equator move head-on, each at speed v0, gravity off; after one simulated
    collision (geodesic velocity Verlet, dt = 1e-4 by default) the restitution is

        e_sim(gamma_n) = (v_phi,2 - v_phi,1)_after / (v_phi,1 - v_phi,2)_before     [-]

    (the speeds along the equator, a great circle).  :func:`calibrate_restitution` minimises
    (log(-log e_sim) - log(-log e_target))^2 over u = log(gamma_n) with optax.sgd (nearly a parabola
    in u).  The analytic reference inverts
    e = exp(-beta t_c), t_c = pi / sqrt(omega0^2 - beta^2), beta = gamma_n, omega0^2 = 2 k_n (m_eff = m/2):

        gamma_n = -ln(e) omega0 / sqrt(pi^2 + ln(e)^2)                                  [sqrt(g/d)]

    (:func:`analytic_gamma_n`).  e_sim is piecewise smooth in gamma_n: when the step at which the overlap
    returns to zero changes, the unclamped dashpot's pull of that step (m gamma_n |ds/dt| dt) appears or
    disappears, a jump of about gamma_n dt in e (1e-3 at dt = 1e-4).  The derivative is that of the smooth
    piece; the loop stops once |e_sim - e_target| <= tol, which a smooth piece reaches unless the target falls
    in one of those jumps (:func:`restitution_curve` shows them).

(b) Steady kinetic energy.  :func:`calibrate_steady_ke` adjusts (gamma_n, k_n) (in log space) so that the
    ensemble-mean, time-averaged driven KE (:mod:`sphere_md.sensitivity`) matches a target, loss
    (log J - log J_target)^2 on common initial states, with the gradient of the truncated-window estimator
    (``window``) or central differences of the ensemble mean (``fd_step``; the robust choice, see there).
    One target does not determine two parameters: the optimiser follows the gradient from the start point
    and stops on the level set J = J_target nearest to it in that sense.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md.integrators import get_integrator
from sphere_md.params import Params, pair_contact_time
from sphere_md.sensitivity import finite_difference, objective_replicas, sensitivity
from sphere_md.simulation import initial_carry, scan_records
from sphere_md.state import State, make_state

# --- (a) two-disk restitution ------------------------------------------------------------------------------

def collision_params(k_n: float = 2000.0, gamma_n: float = 25.0, radius: float = 10.0) -> Params:
    """The paper's model with gravity off (the two-disk collision test of physics.md section 5)."""
    return Params(radius=radius, k_n=k_n, gamma_n=gamma_n, gravity=0.0)


def head_on_state(params: Params, speed: float = 1.0, gap: float = 0.01, dtype=None) -> State:
    """Two unit disks on the equator, surface gap ``gap`` [d], approaching each other at ``speed`` each."""
    half = (1.0 + gap) / (2.0 * float(params.radius))
    return make_state([math.pi / 2, math.pi / 2], [2 * math.pi - half, half], [0.0, 0.0], [speed, -speed],
                      dtype=dtype or jnp.float64)


def collision_steps(params: Params, dt: float, speed: float = 1.0, gap: float = 0.01, margin: float = 2.0) -> int:
    """Steps for the approach, ``margin`` analytic contact times and a little separation [-].

    The contact time is that of ``params`` with gamma_n capped at 0.9 omega0 (kept underdamped), so one
    number of steps serves every gamma_n up to ``params.gamma_n`` (the contact lasts longer as gamma_n grows).
    """

    omega0 = math.sqrt(2.0 * float(params.k_n))
    capped = params.replace(gamma_n=min(float(params.gamma_n), 0.9 * omega0))
    t_c = float(pair_contact_time(capped))
    return int(math.ceil((gap / (2 * speed) + margin * t_c + 0.01) / dt))


def simulated_restitution(params: Params, state: State, *, dt: float = 1e-4, steps: int | None = None,
                          integrator: str = "verlet"):
    """e_sim of one head-on collision (a traced, differentiable function of ``params``' leaves)."""
    steps = steps if steps is not None else collision_steps(params, dt)
    params = params.astype(state.theta.dtype)
    carry = initial_carry(state, params, integrator)
    carry, _ = scan_records(carry, params, jnp.asarray(dt, state.theta.dtype), jnp.asarray(0.0, state.theta.dtype),
                            integrator=integrator, n_records=1, record_every=steps, guards=False)

    final = get_integrator(integrator).to_state(carry.integrator, params)
    return (final.v_phi[1] - final.v_phi[0]) / (state.v_phi[0] - state.v_phi[1])


def analytic_gamma_n(e: float, k_n: float = 2000.0, mass: float = 1.0) -> float:
    """gamma_n whose unclamped linear dashpot gives e = exp(-beta t_c) (beta = gamma_n, omega0^2 = 2 k_n / m)."""
    omega0 = math.sqrt(2.0 * k_n / mass)
    log_e = math.log(e)
    return -log_e * omega0 / math.sqrt(math.pi**2 + log_e**2)


@dataclasses.dataclass
class CalibrationResult:
    """Outcome of an optax calibration: the parameters found, the history, and whether it converged."""

    values: dict
    achieved: float
    target: float
    converged: bool
    iterations: int
    history: list
    reference: dict

    def summary(self) -> str:
        ref = ", ".join(f"{k} = {v:.6g}" for k, v in self.reference.items())
        vals = ", ".join(f"{k} = {v:.6g}" for k, v in self.values.items())
        return (f"{'converged' if self.converged else 'NOT converged'} in {self.iterations} steps: {vals}; "
                f"achieved {self.achieved:.6g} for target {self.target:.6g}" + (f"; reference {ref}" if ref else ""))


@functools.partial(jax.jit, static_argnames=("steps", "integrator"))
def _restitution_value_and_grad(log_gamma, params, state, dt, *, steps, integrator):
    def e_of(u):
        return simulated_restitution(params.replace(gamma_n=jnp.exp(u)), state, dt=dt, steps=steps,
                                     integrator=integrator)

    return jax.value_and_grad(e_of)(log_gamma)


def restitution_curve(gammas, *, k_n: float = 2000.0, dt: float = 1e-4, speed: float = 1.0, gap: float = 0.01,
                      integrator: str = "verlet"):
    """e_sim and de_sim/dgamma_n on a grid of gamma_n (one compilation): shows the smooth pieces and jumps."""
    params = collision_params(k_n=k_n, gamma_n=float(np.max(gammas)))
    state = head_on_state(params, speed, gap)
    steps = collision_steps(params, dt, speed, gap)
    fn = jax.jit(jax.vmap(lambda u: _restitution_value_and_grad(u, params, state, dt, steps=steps,
                                                                integrator=integrator)))
    e, de_du = jax.device_get(fn(jnp.log(jnp.asarray(gammas, jnp.float64))))
    return np.asarray(e), np.asarray(de_du) / np.asarray(gammas)


def calibrate_restitution(target: float = 0.5, *, k_n: float = 2000.0, gamma_n0: float = 25.0, dt: float = 1e-4,
                          speed: float = 1.0, gap: float = 0.01, learning_rate: float = 0.5, optimizer: str = "sgd",
                          tol: float = 1e-4, max_steps: int = 50, integrator: str = "verlet") -> CalibrationResult:
    """gamma_n with e_sim(gamma_n) = ``target`` by optax gradient descent on u = log gamma_n.

    Loss L(u) = (log(-log e_sim) - log(-log target))^2.  Why this form: -log e = beta t_c is nearly
    proportional to gamma_n (exactly, up to the factor 1/sqrt(1 - beta^2/omega0^2)), so log(-log e) is nearly
    u + const and L is nearly the parabola (u - u*)^2 for every target in (0, 1): plain gradient descent
    (``optimizer="sgd"``, ``learning_rate`` 0.5, the Newton step of that parabola) then converges in a few
    steps at e = 0.3 and at e = 0.9 alike, where (e_sim - e)^2 has slopes differing by 4x and a fixed-step
    Adam oscillates or crawls.  ``optimizer="adam"`` is offered for comparison.  Stops at the first iterate
    with |e_sim - target| <= ``tol``; ``achieved`` is e_sim re-simulated at the returned gamma_n.
    ``reference`` holds the analytic gamma_n (:func:`analytic_gamma_n`) and the relative difference.
    Needs float64 (``jax_enable_x64``).
    """
    import optax

    if not 0.0 < target < 1.0:
        raise ValueError(f"target restitution must be in (0, 1), got {target}")
    analytic = analytic_gamma_n(target, k_n)
    # The run must outlast the longest contact met on the way: that of the larger of start and answer.
    params = collision_params(k_n=k_n, gamma_n=max(gamma_n0, analytic))
    state = head_on_state(params, speed, gap)
    steps = collision_steps(params, dt, speed, gap)
    optimiser = {"sgd": optax.sgd, "adam": optax.adam}[optimizer](learning_rate)
    goal = math.log(-math.log(target))
    u = jnp.asarray(math.log(gamma_n0), jnp.float64)
    opt_state = optimiser.init(u)
    history = []
    converged = False
    for it in range(max_steps + 1):
        e, de_du = _restitution_value_and_grad(u, params, state, dt, steps=steps, integrator=integrator)
        history.append(dict(step=it, gamma_n=math.exp(float(u)), restitution=float(e)))
        if abs(float(e) - target) <= tol:
            converged = True
            break
        if it == max_steps:
            break
        # dL/du = 2 (log(-log e) - goal) * de/du / (e log e)
        grad = 2.0 * (jnp.log(-jnp.log(e)) - goal) * de_du / (e * jnp.log(e))
        updates, opt_state = optimiser.update(grad, opt_state, u)
        u = optax.apply_updates(u, updates)
    gamma = math.exp(float(u))
    # Re-simulate at the answer (a fresh evaluation, not the optimiser's bookkeeping).
    achieved = float(_restitution_value_and_grad(jnp.log(jnp.asarray(gamma, jnp.float64)), params, state, dt,
                                                 steps=steps, integrator=integrator)[0])
    return CalibrationResult(values={"gamma_n": gamma}, achieved=achieved, target=target,
                             converged=converged and abs(achieved - target) <= tol, iterations=len(history) - 1,
                             history=history,
                             reference={"analytic_gamma_n": analytic, "relative_difference": gamma / analytic - 1})


# --- (b) driven steady kinetic energy ----------------------------------------------------------------------

def calibrate_steady_ke(params: Params, states: State, target: float, *, names=("gamma_n", "k_n"), steps: int,
                        dt: float, record_every: int, average_from: float = 0.0, window: float | None = None,
                        learning_rate: float = 0.05, decay: float = 0.97, rtol: float = 0.01, max_steps: int = 40,
                        integrator: str = "verlet", mode: str = "forward", n_stderr: float = 0.0,
                        fd_step: float | None = None, callback=None) -> CalibrationResult:
    """Parameters ``names`` (log space, optax.adam) so that the ensemble-mean J of ``states`` equals ``target``.

    J is :func:`sphere_md.sensitivity.sensitivity`'s objective (time-averaged KE over t >= average_from) on
    the fixed ensemble ``states`` (common random numbers across iterations), its gradient the windowed
    estimator (``window`` tau; None = exact derivative, trustworthy only on short horizons).  Loss:
    (log J - log target)^2; stops when |J - target| <= max(``rtol`` target, ``n_stderr`` se(J)), se(J) the
    ensemble's standard error: a time average of a chaotic run is a rough function of the parameters (jitter of
    the order of se(J) even with common random numbers), so matching it much closer than its own statistical
    error is luck, not calibration.  ``callback(history_entry)`` after each step.
    ``mode``: "forward" (default: two parameters, one tangent each) or "reverse".
    ``fd_step``: instead of autodiff, central differences of the ensemble mean with common random numbers at
    h = fd_step * p (e.g. 0.1): smooth over the chaotic jitter and free of the window's bias, at 2 runs per
    parameter.  Measured (docs/results/sensitivity.md): the tau = 2 windowed dJ/dk_n has the wrong sign in the
    driven bed, so the windowed descent drifts; the finite-difference gradient is the robust choice there.
    """
    import optax

    names = tuple(names)
    u = jnp.log(jnp.asarray([float(getattr(params, k)) for k in names], jnp.float64))
    optimiser = optax.adam(optax.exponential_decay(learning_rate, transition_steps=1, decay_rate=decay))
    opt_state = optimiser.init(u)
    history = []
    converged = False
    value = None
    for it in range(max_steps + 1):
        current = params.replace(**{k: float(jnp.exp(u[i])) for i, k in enumerate(names)})
        if fd_step is None:
            res = sensitivity(current, states, names, steps=steps, dt=dt, record_every=record_every,
                              average_from=average_from, window=window, integrator=integrator, mode=mode)
            if res.status != "complete":
                raise RuntimeError(f"calibration step {it}: {res.status}")
            value, value_stderr, gradient = res.objective, res.objective_stderr, res.gradient
        else:
            run = dict(steps=steps, dt=dt, record_every=record_every, average_from=average_from,
                       integrator=integrator)
            each, status = objective_replicas(current, states, **run)
            if status != "complete":
                raise RuntimeError(f"calibration step {it}: {status}")
            value = float(each.mean())
            value_stderr = float(each.std(ddof=1) / math.sqrt(each.size)) if each.size > 1 else float("nan")
            gradient = {k: finite_difference(current, states, k, fd_step * float(getattr(current, k)), **run)[0]
                        for k in names}
        entry = dict(step=it, objective=value, objective_stderr=value_stderr,
                     **{k: float(getattr(current, k)) for k in names},
                     **{f"d_objective_d_{k}": gradient[k] for k in names})
        history.append(entry)
        if callback is not None:
            callback(entry)
        stderr = value_stderr if np.isfinite(value_stderr) else 0.0
        if abs(value - target) <= max(rtol * abs(target), n_stderr * stderr):
            converged = True
            break
        if it == max_steps:
            break
        # d loss / d log p = 2 (log J - log J*) (p / J) dJ/dp
        grad = jnp.asarray([2.0 * math.log(value / target) * float(getattr(current, k)) * gradient[k] / value
                            for k in names])
        updates, opt_state = optimiser.update(grad, opt_state, u)
        u = optax.apply_updates(u, updates)
    final = {k: history[-1][k] for k in names}
    return CalibrationResult(values=final, achieved=value, target=target, converged=converged,
                             iterations=len(history) - 1, history=history, reference={})
