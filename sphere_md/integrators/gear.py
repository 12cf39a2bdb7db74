"""Gear predictor-corrector (5-value, second-order form; Allen & Tildesley, Gear 1971) on the chart (theta, phi).

The equations of motion are those of physics.md section 3 in coordinate form, Christoffel terms included:

    theta'' = sin(theta) cos(theta) phi'^2          + F_theta / (m R)
    phi''   = -2 cot(theta) theta' phi'             + F_phi / (m R sin(theta))

with F_theta = F . e_theta, F_phi = F . e_phi the components of the tangent force of
:func:`sphere_md.forces.interactions` [m g], R in d, so theta'', phi'' are in g/d.  The velocity fed to the
forces (dashpots, shear) is v = R theta' e_theta + R sin(theta) phi' e_phi.  On the flat strip the same scheme
runs on Cartesian (x, y), x = R phi periodic with period 2 pi R, y = R (pi/2 - theta): x'' = F_x / m, y'' = F_y / m.

One step (unscaled Nordsieck vector q_k = d^k q / dt^k, k = 0..4, stored per disk as (N, 5, 2)):

    predict   q_k^p = sum_{j >= k} q_j dt^(j-k) / (j-k)!          (Taylor series = Pascal matrix in scaled form)
    evaluate  a = q''(q_0^p, q_1^p)  from the forces at the predicted position *and velocity*, time t + dt
    correct   q_k = q_k^p + c_k (k! / dt^k) (dt^2 / 2) (a - q_2^p)

Coefficients (scaled form) c = (19/90, 3/4, 1, 1/2, 1/12).  Allen & Tildesley's table gives c_0 = 19/120 for
forces that depend on positions only and 19/90 when they depend on velocities (Gear 1971; the same choice as
the 6-value 3/16 -> 3/20).  Here the right-hand side always depends on the velocity (the Christoffel terms
theta'^2, theta' phi' and the dashpots), so 19/90 is used; :data:`COEFFICIENTS_POSITION_ONLY` keeps the other.
A single correction per step (P-E-C): one force evaluation per step, as in Verlet.

Initial derivatives: q_2 from the equations of motion; q_3 = d/dt a(q(t), q'(t), t) by the central difference
(a(t + h) - a(t - h)) / (2 h) along the Taylor polynomial q_0 + s q_1 + s^2 q_2 / 2 (its velocity error
s^2 q_3 / 2 is even in s and cancels), with h = STARTUP_STEP * t_c far below every time scale tau of the model
(t_c = contact time): relative error O((h / tau)^2) + round-off eps tau / h.  q_4 = 0.  Measured on the smooth
two-disk case of tests/test_integrators.py: q_3 = q_4 = 0 leaves an O(dt^3) start-up error in
r_3 = dt^3 q_3 / 6 that shows as a *second-order* global error (fitted slope 2.00); this start keeps the
scheme's fourth order (slope 3.99; 3.95 with q_4 exact too, by nested jvp, at a much higher compile cost).

Dissipated and injected work: the trapezoid dt/2 (P_k + P_(k+1)) of the true power of the dissipative forces
(and of the driven wall), each P evaluated with the step's force call (predicted state; its difference from the
corrected state is O(dt^5)).  This is a second-order quadrature: the energy audit E + W - E0 is then of order
min(order of the scheme, 2) on smooth dissipative motion.  With contacts the dashpot force jumps at contact onset,
which bounds any multistep method; measured (tests/test_integrators.py, N = 50, R = 10, paper defaults,
dt = 1e-3 .. 2.5e-4, T = 2) the audit residual still falls with slope 2.40 (Verlet: 1.99) and is 5-10x smaller
than Verlet's (1.4e-3 vs 7.8e-3 at dt = 1e-3); at dt = 5e-4 over T = 5 it is 1.1e-2 against 8.4e-2 for Verlet.
On smooth conservative motion W = 0 and the audit has the scheme's order (measured 4.09).

``ablation="no-connection"`` drops the Christoffel terms (theta'' = F_theta/(m R), phi'' = F_phi/(m R sin theta))
while the kinetic energy is still m (R^2 theta'^2 + R^2 sin^2(theta) phi'^2) / 2: the classic mistake of
physics.md section 3; its spurious power m R^2 sin(theta) cos(theta) theta' phi'^2 = (m / R) u w^2 cot(theta)
per disk is its injected power.  ``radial-to-tangential`` adds the thrust |sum_j F_n,ij sin(a_ij)| v_i / |v_i|
(:mod:`sphere_md.ablations`), whose power |.| |v_i| is injected too; ``norm-kept-projection`` has no
continuous-time form and is refused.  The pair-law ablations live in the forces (:mod:`sphere_md.ablations`);
every ablation's power is integrated with the dissipation's trapezoid.

Precision: the carry holds theta and phi (wrapped to [0, 2 pi)) themselves.  A step moves them by ~ 1e-4 rad,
so in float32 plain addition would round every increment by up to ulp(phi) / 2 ~ 2.4e-7 rad, the same way
step after step for a steady motion: a systematic error in the path that showed as a linear drift of the energy
audit (0.042 over 2 time units, N = 50, dt = 1e-3, vs 0.0024 in float64).  The position is therefore summed with
compensation (Kahan/two-sum: ``position_low`` carries the bits lost), which removes that drift (float32 audit
then 0.0024, as in float64).

Units: m = g = d = 1; angles in rad, time in sqrt(d/g), forces in m g, accelerations q'' in rad g / d.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from sphere_md._pytree import dataclass
from sphere_md.backend import safe_norm
from sphere_md.forces import ForceModel
from sphere_md.integrators.base import Bound, Integrator, StepInfo, register
from sphere_md.params import Params, contact_time
from sphere_md.state import State

VALUES = 5
STARTUP_STEP = 1e-3  # h / t_c of the finite-difference start (q_3)
COEFFICIENTS_VELOCITY_DEPENDENT = (19.0 / 90.0, 3.0 / 4.0, 1.0, 1.0 / 2.0, 1.0 / 12.0)
COEFFICIENTS_POSITION_ONLY = (19.0 / 120.0, 3.0 / 4.0, 1.0, 1.0 / 2.0, 1.0 / 12.0)
COEFFICIENTS = COEFFICIENTS_VELOCITY_DEPENDENT


@dataclass
class GearCarry:
    """Gear's state: the unscaled Nordsieck vector and the dissipated/injected power of the last force call.

    derivatives   (N, 5, 2): d^k/dt^k of (theta, phi) [rad / time^k] on the sphere, of (x, y) [d / time^k]
                  on the strip, k = 0..4 (unscaled, so a checkpoint does not depend on dt)
    position_low  (N, 2): the low-order part of q_0 (compensated summation): q_0 = derivatives[:, 0] + position_low
    """

    derivatives: jnp.ndarray
    position_low: jnp.ndarray
    dissipated_power: jnp.ndarray
    injected_power: jnp.ndarray
    active: jnp.ndarray
    diameter: jnp.ndarray
    mass: jnp.ndarray
    ablation_power: jnp.ndarray       # an ablation's injected power at the last force call (0 without one)


# The force model of the module's own functions: all pairs, or a list given valid at the evaluation.
DEFAULT_FORCES = ForceModel()


def coordinate_acceleration(q, q_dot, active, diameter, mass, params: Params, t, neighbors=None,
                            forces: ForceModel = DEFAULT_FORCES):
    """q'' of every disk (N, 2) and the :class:`sphere_md.forces.Interactions` at (q, q', t).

    Sphere: theta'' = sin cos phi'^2 + F_theta / (m R), phi'' = -2 cot(theta) theta' phi' + F_phi / (m R sin theta)
    (Christoffel terms dropped for the no-connection ablation).  Strip: (x'', y'') = (F_x, F_y) / m.
    ``neighbors``: the force model's state valid at q (None = all pairs, or a neighbor list), passed to ``forces``.
    With an ablation, the returned interactions' ``force`` and ``ablation_power`` include the integrator's part
    (the radial-to-tangential thrust, the no-connection power; module docstring).
    """
    ablation = forces.parts(params).ablation
    if ablation.verlet_only:
        raise ValueError(f"the {params.ablation} ablation is a velocity rewrite of Verlet's kicks with no "
                         "continuous-time form: Gear cannot carry it (use the verlet integrator)")
    pos, vel, frame = params.surface.from_generalized(q, q_dot)
    inter = forces.evaluate(neighbors, pos, vel, active, diameter, mass, params, t)
    surface = params.surface
    if ablation.chord:   # the radial-to-tangential kick's continuous form: a thrust along v
        speed = safe_norm(vel)
        thrust = jnp.abs(inter.radial_load) * jnp.where(speed > 0, 1.0, 0.0)
        direction = vel * jnp.where(speed > 0, 1.0 / jnp.where(speed > 0, speed, 1.0), 0.0)[..., None]
        inter = inter._replace(force=inter.force + thrust[..., None] * direction,
                               ablation_power=inter.ablation_power + jnp.sum(jnp.where(active, thrust * speed, 0.0)))
    elif ablation.coordinate_drift:
        sin_t, cos_t = jnp.sin(q[..., 0]), jnp.cos(q[..., 0])
        spurious = mass * params.radius**2 * sin_t * cos_t * q_dot[..., 0] * q_dot[..., 1]**2
        inter = inter._replace(ablation_power=inter.ablation_power + jnp.sum(jnp.where(active, spurious, 0.0)))
    christoffel = not ablation.coordinate_drift
    return surface.generalized_acceleration(q, q_dot, inter.force, mass, frame, christoffel), inter


@functools.partial(jax.jit, static_argnames=("forces",))
def _initial_carry(state: State, params: Params, t, neighbors=None, forces: ForceModel = DEFAULT_FORCES) -> GearCarry:
    q0, q1 = params.surface.generalized(state.theta, state.phi, state.v_theta, state.v_phi)
    args = (state.active, state.diameter, state.mass, params)
    q2, inter = coordinate_acceleration(q0, q1, *args, t, neighbors, forces)
    h = STARTUP_STEP * contact_time(params).astype(q0.dtype)

    def along(s):
        """q'' at time t + s on the second-order Taylor polynomial of the motion."""
        return coordinate_acceleration(q0 + s * q1 + (s * s / 2) * q2, q1 + s * q2, *args, t + s, neighbors,
                                       forces)[0]

    ahead_behind = jax.vmap(along)(jnp.stack([h, -h]))
    q3 = (ahead_behind[0] - ahead_behind[1]) / (2 * h)
    derivatives = jnp.stack([q0, q1, q2, q3, jnp.zeros_like(q0)], axis=-2)
    return GearCarry(derivatives, jnp.zeros_like(q0), inter.dissipated_power, inter.injected_power, state.active,
                     state.diameter, state.mass, inter.ablation_power)


def init(state: State, params: Params, t=0.0, neighbors=None, forces: ForceModel = DEFAULT_FORCES) -> GearCarry:
    """The Nordsieck vector at t from a State: q, q' given, q'' from the forces, q''' by a difference, q'''' = 0.

    ``neighbors``: the force model's state valid at ``state`` (None = all pairs); the start-up difference moves the disks
    by ~ 1e-3 t_c |v|, far inside any skin, so the same list serves it.
    """
    if not params.surface.gear_coordinates:
        raise ValueError(f"Gear integrates (theta, phi), singular at the poles the surface {params.surface.name!r} "
                         "crosses: use the verlet integrator")
    return _initial_carry(state, params, jnp.asarray(t, state.theta.dtype), neighbors, forces)


def _taylor_matrix(dt, dtype):
    """M[k, j] = dt^(j-k) / (j-k)! for j >= k: the predictor on unscaled derivatives."""
    rows = []
    for k in range(VALUES):
        rows.append([dt ** (j - k) / math.factorial(j - k) if j >= k else jnp.zeros((), dtype) * dt
                     for j in range(VALUES)])
    return jnp.stack([jnp.stack(r) for r in rows]).astype(dtype)


def correction_gains(dt, coefficients=COEFFICIENTS):
    """g_k = c_k k! dt^(2-k) / 2: q_k += g_k (a - q_2^p) (the corrector in unscaled variables)."""
    return jnp.stack([c * math.factorial(k) * dt ** (2 - k) / 2 for k, c in enumerate(coefficients)])


def step(carry: GearCarry, params: Params, t, dt, neighbors=None, coefficients=COEFFICIENTS,
         forces: ForceModel = DEFAULT_FORCES):
    """One predict-evaluate-correct step t -> t + dt (see the module docstring).

    ``neighbors``: the force model's state (None = all pairs, or a neighbor list), handed to ``forces`` at the
    predicted positions for the step's one force evaluation (:mod:`sphere_md.integrators.base`; the state it used
    is returned in ``info``).
    """
    dtype = carry.derivatives.dtype
    dt = jnp.asarray(dt, dtype)
    taylor = _taylor_matrix(dt, dtype)
    predicted = jnp.einsum("kj,njd->nkd", taylor[1:], carry.derivatives)
    q0 = carry.derivatives[:, 0]
    increment = jnp.einsum("j,njd->nd", taylor[0, 1:], carry.derivatives[:, 1:])
    q_predicted = q0 + (increment + carry.position_low)
    # the same embedding as coordinate_acceleration's (computed once: XLA merges the two)
    neighbors = forces.update(neighbors, params.surface.from_generalized(q_predicted, predicted[:, 0])[0],
                              carry.active, carry.diameter, carry.mass, params)
    accel, inter = coordinate_acceleration(q_predicted, predicted[:, 0], carry.active, carry.diameter, carry.mass,
                                           params, t + dt, neighbors, forces)
    error = accel - predicted[:, 1]
    gains = correction_gains(dt, coefficients).astype(dtype)
    higher = predicted + gains[None, 1:, None] * error[:, None, :]
    # q_0 += increment + c_0 correction, summed with compensation (two-sum: `low` keeps what rounding lost).
    y = increment + gains[0] * error + carry.position_low
    total = q0 + y
    low = y - (total - q0)
    derivatives = jnp.concatenate([params.surface.wrap_generalized(total)[:, None], higher], axis=1)
    info = StepInfo(0.5 * dt * (carry.dissipated_power + inter.dissipated_power),
                    0.5 * dt * (carry.injected_power + inter.injected_power), inter, neighbors,
                    0.5 * dt * (carry.ablation_power + inter.ablation_power))
    new = GearCarry(derivatives, low, inter.dissipated_power, inter.injected_power, carry.active, carry.diameter,
                    carry.mass, inter.ablation_power)
    return new, info


def to_state(carry: GearCarry, params: Params) -> State:
    """Back to (theta, phi, v_theta, v_phi): v_theta = R theta', v_phi = R sin(theta) phi' (strip: the chart map)."""
    q, q_dot = carry.derivatives[:, 0] + carry.position_low, carry.derivatives[:, 1]
    theta, phi, v_theta, v_phi = params.surface.chart_of_generalized(q, q_dot)
    return State(theta, phi, v_theta, v_phi, carry.active, carry.diameter, carry.mass)


def positions(carry: GearCarry, params: Params):
    """Embedded positions (N, 3) of the carry (unit normals; (x, y, 0) on the strip), for the neighbor list."""
    q = carry.derivatives[:, 0] + carry.position_low
    return params.surface.from_generalized(q, carry.derivatives[:, 1])[0]


@register("gear")
def gear_predictor_corrector(forces: ForceModel) -> Integrator:
    """The 5-value Gear predictor-corrector on (theta, phi) (``--integrator gear``) over the force model ``forces``."""
    return Integrator("gear", Bound(init, forces), Bound(step, forces), to_state, positions)
