"""Geodesic velocity Verlet on the sphere (Leimkuhler & Matthews 2016: kick, geodesic drift, kick).

One step of length dt, on the embedding (unit normal n, tangent velocity v in R^3):

    v_half  = v + (dt/2) a(n, v_est)
    n', v_half' = rotate n and v_half together in their plane by the angle |v_half| dt / R
                  (the exact geodesic; the rotation parallel-transports v_half), a_old' = a_old transported
    v_pred  = v_half' + (dt/2) a_old'     (second-order velocity for the velocity-dependent forces)
    a'      = F(n', v_pred) / m
    v'      = v_half' + (dt/2) a'

Symplectic and time reversible for the conservative part; second order with the dashpots because they see
v_pred, not v_half.  The dissipated work of the step is the trapezoid (dt/2)(P(t) + P(t + dt)) of the
dissipative forces' true power.  On the strip the drift is the straight line (x periodic).

``"verlet-half"`` is the same step with v_pred replaced by v_half: the textbook convention of LAMMPS's
``fix nve``, identical for conservative forces (same positions, same velocities) and first order in the
dashpot velocity; experiments/lammps_crosscheck.py uses it to reproduce LAMMPS step for step.

``ablation="no-connection"`` replaces the geodesic drift by the coordinate drift theta += theta' dt,
phi += phi' dt that keeps the coordinate velocities (theta', phi') (and the coordinate acceleration):
the classic mistake of dropping the Christoffel terms (physics.md section 3); the KE change of the drift is its
injected energy.  The chord family (``radial-to-tangential``, ``norm-kept-projection``) rewrites the velocity
in each half kick with the radial load of the force evaluation that kick uses
(:func:`sphere_md.ablations.chord_kick`; the KE it adds is injected energy): after the first half kick, and
before the second (its mirror image, so that the splitting is symmetric and the audit second order: measured
residual ratio 4.06 when dt halves, docs/results/mechanism/audit__radial-to-tangential.nc); v_pred gets the same
rewrite with the old load.  An ablation's extra force power is integrated with the dissipation's trapezoid.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from sphere_md import rotation
from sphere_md._pytree import dataclass
from sphere_md.ablations import chord_kick
from sphere_md.forces import ContactState, ForceModel
from sphere_md.integrators.base import Bound, Integrator, StepInfo, register
from sphere_md.params import Params
from sphere_md.state import State
from sphere_md.surfaces.sphere import angles_of, frame_of, spherical_frame


@dataclass
class VerletCarry:
    pos: jnp.ndarray
    vel: jnp.ndarray
    accel: jnp.ndarray
    dissipated_power: jnp.ndarray
    injected_power: jnp.ndarray
    active: jnp.ndarray
    diameter: jnp.ndarray
    mass: jnp.ndarray
    ablation_power: jnp.ndarray       # an ablation's extra force power at the last evaluation (0 without one)
    radial_load: jnp.ndarray          # (N,) the chord family's radial load there (sphere_md.ablations), else 0
    spin: Any = None          # rotation.SpinCarry with Params(spin=True), else None (its springs: the force model's)


def coordinate_drift(n, v, a, radius, dt):
    """The no-connection ablation: theta, phi advance with constant coordinate velocities (theta', phi').

    The physical components are rebuilt at the new point from the kept coordinate rates:
    v_theta' = R theta', v_phi' = R sin(theta_new) phi' (likewise the acceleration), so |v| changes.
    """
    theta, phi = angles_of(n)
    e_theta, e_phi = frame_of(n)
    sin_theta = jnp.sin(theta)
    theta_rate = jnp.sum(v * e_theta, -1) / radius
    phi_rate = jnp.sum(v * e_phi, -1) / (radius * sin_theta)
    theta_acc = jnp.sum(a * e_theta, -1) / radius
    phi_acc = jnp.sum(a * e_phi, -1) / (radius * sin_theta)
    theta_new = theta + theta_rate * dt
    phi_new = phi + phi_rate * dt
    n_new, e_theta_new, e_phi_new = spherical_frame(theta_new, phi_new)
    sin_new = jnp.sin(theta_new)
    v_new = (radius * theta_rate)[..., None] * e_theta_new + (radius * sin_new * phi_rate)[..., None] * e_phi_new
    a_new = (radius * theta_acc)[..., None] * e_theta_new + (radius * sin_new * phi_acc)[..., None] * e_phi_new
    return n_new, v_new, a_new


# The force model of the module's own functions: all pairs, or a list given valid at the evaluation.
DEFAULT_FORCES = ForceModel()


def _evaluate(forces: ForceModel, pos, vel, carry, params, t, neighbors, spin=None):
    return forces.evaluate(neighbors, pos, vel, carry.active, carry.diameter, carry.mass, params, t, spin)


def _apply(forces: ForceModel, pos, vel, carry, params, t, neighbors, spin=None):
    return forces.apply(neighbors, pos, vel, carry.active, carry.diameter, carry.mass, params, t, spin)


def _init_spin(state: State, params: Params, pos, vel, carry, t, neighbors, forces: ForceModel):
    """The SpinCarry at ``state`` (zero spin unless the state has one) and the interactions there; ``neighbors`` is
    the force model's :class:`sphere_md.pair_sources.ContactState` (the list and its springs)."""
    if not isinstance(neighbors, ContactState):
        raise ValueError("Params(spin=True) needs the neighbor list and its springs (pairs='neighbor'): the "
                         "tangential springs are kept per pair of its half list (sphere_md.pair_sources.ContactState)")
    omega = jnp.zeros_like(state.theta) if state.omega is None else state.omega
    inter = _evaluate(forces, pos, vel, carry, params, t, neighbors, (omega, vel, omega, 0.0))
    alpha = inter.torque / rotation.moment_of_inertia(state.mass, state.diameter)
    return rotation.SpinCarry(omega, alpha), inter


def init(state: State, params: Params, t=0.0, neighbors=None, forces: ForceModel = DEFAULT_FORCES) -> VerletCarry:
    """The carry at ``state``: embedded position and velocity, and the acceleration and powers there.

    ``neighbors``: the force model's state, valid at ``state`` (None = all pairs, or a neighbor list).
    """
    pos, vel = params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)
    zero = jnp.zeros((), pos.dtype)
    carry = VerletCarry(pos, vel, jnp.zeros_like(vel), zero, zero, state.active, state.diameter, state.mass, zero,
                        jnp.zeros_like(state.theta))
    spin = None
    if params.spin:
        spin, inter = _init_spin(state, params, pos, vel, carry, t, neighbors, forces)
    else:
        inter = _evaluate(forces, pos, vel, carry, params, t, neighbors)
    return VerletCarry(pos, vel, inter.force / state.mass[..., None], inter.dissipated_power,
                       inter.injected_power, state.active, state.diameter, state.mass, inter.ablation_power,
                       inter.radial_load, spin)


def _drift(carry: VerletCarry, v_half, params: Params, dt, omega_half=None, coordinate: bool = False):
    """(positions, v_half, a_old) after the drift: the surface's free flight (the geodesic on the sphere, the
    straight line on the strip), on a curved surface the coordinate drift of the no-connection ablation, or with
    spin on it the rotation about J (``coordinate``: the ablation's strategy asks for the coordinate drift)."""
    surface = params.surface
    if not surface.curved:
        return surface.drift(carry.pos, v_half, carry.accel, dt)
    if omega_half is not None:
        return rotation.spin_drift(carry.pos, v_half, carry.accel, omega_half, carry.mass, carry.diameter,
                                   params.radius, dt)
    if coordinate:
        return coordinate_drift(carry.pos, v_half, carry.accel, params.radius, dt)
    return surface.drift(carry.pos, v_half, carry.accel, dt)


def step(carry: VerletCarry, params: Params, t, dt, neighbors=None, second_order_velocity: bool = True,
         forces: ForceModel = DEFAULT_FORCES):
    """One kick-drift-kick step t -> t + dt (module docstring).

    ``second_order_velocity=False`` evaluates the velocity-dependent forces at v_half (``"verlet-half"``).

    ``neighbors``: the force model's state (None = all pairs, or a neighbor list), handed to ``forces`` at the
    positions after the drift (:mod:`sphere_md.integrators.base`; the state it used is returned in ``info``).
    """
    if params.spin:
        return _step_spin(carry, params, t, dt, neighbors, second_order_velocity, forces)
    ablation = forces.parts(params).ablation
    chord = ablation.chord
    gained = jnp.zeros((), carry.pos.dtype)          # KE an ablation's velocity rewrites add in this step
    v_half = carry.vel + 0.5 * dt * carry.accel
    if chord:
        v_half, kick = chord_kick(v_half, carry.radial_load, carry.mass, carry.active, 0.5 * dt, ablation)
        gained = gained + kick
    v_before_drift = v_half
    pos, v_half, accel_old = _drift(carry, v_half, params, dt, coordinate=ablation.coordinate_drift)
    if ablation.coordinate_drift:
        # the coordinate drift keeps (theta', phi'), not |v|: its KE change is the ablation's
        gained = gained + 0.5 * jnp.sum(jnp.where(carry.active, carry.mass * (
            jnp.sum(v_half * v_half, -1) - jnp.sum(v_before_drift * v_before_drift, -1)), 0.0))
    v_pred = v_half
    if chord and second_order_velocity:
        v_pred = chord_kick(v_pred, carry.radial_load, carry.mass, carry.active, 0.5 * dt, ablation)[0]
    v_pred = v_pred + 0.5 * dt * accel_old if second_order_velocity else v_pred
    # The drift's outputs materialised before the pair loop gathers them (else the drift is fused into the gathers
    # and recomputed per pair slot); see sphere_md.surfaces.sphere.geodesic_drift.
    pos, v_pred, v_half = jax.lax.optimization_barrier((pos, v_pred, v_half))
    inter, neighbors = _apply(forces, pos, v_pred, carry, params, t + dt, neighbors)
    accel = inter.force / carry.mass[..., None]
    vel = v_half
    if chord:   # rewrite, then kick: the mirror image of the first half (a symmetric, second-order splitting)
        vel, kick = chord_kick(vel, inter.radial_load, carry.mass, carry.active, 0.5 * dt, ablation)
        gained = gained + kick
    vel = vel + 0.5 * dt * accel
    info = StepInfo(0.5 * dt * (carry.dissipated_power + inter.dissipated_power),
                    0.5 * dt * (carry.injected_power + inter.injected_power), inter, neighbors,
                    gained + 0.5 * dt * (carry.ablation_power + inter.ablation_power))
    new = VerletCarry(pos, vel, accel, inter.dissipated_power, inter.injected_power,
                      carry.active, carry.diameter, carry.mass, inter.ablation_power, inter.radial_load)
    return new, info


def _step_spin(carry: VerletCarry, params: Params, t, dt, neighbors, second_order_velocity: bool,
               forces: ForceModel):
    """The step with spin (:mod:`sphere_md.rotation`): omega kicked like v, the drift about J on the sphere,
    the springs (the force model's state, ``neighbors``: a ContactState) advanced with the half-step slip velocity,
    their reset energy added to the dissipated work."""
    if not isinstance(neighbors, ContactState):
        raise ValueError("Params(spin=True) needs the neighbor list and its springs (pairs='neighbor')")
    spin = carry.spin
    inertia = rotation.moment_of_inertia(carry.mass, carry.diameter)
    v_half = carry.vel + 0.5 * dt * carry.accel
    omega_half = spin.omega + 0.5 * dt * spin.alpha
    pos, v_half, accel_old = _drift(carry, v_half, params, dt, omega_half)
    v_pred = v_half + 0.5 * dt * accel_old if second_order_velocity else v_half
    omega_pred = omega_half + 0.5 * dt * spin.alpha if second_order_velocity else omega_half
    inter, neighbors = _apply(forces, pos, v_pred, carry, params, t + dt, neighbors,
                              (omega_pred, v_half, omega_half, dt))
    accel = inter.force / carry.mass[..., None]
    alpha = inter.torque / inertia
    vel = v_half + 0.5 * dt * accel
    omega = omega_half + 0.5 * dt * alpha
    info = StepInfo(0.5 * dt * (carry.dissipated_power + inter.dissipated_power) + inter.spring_removed,
                    0.5 * dt * (carry.injected_power + inter.injected_power), inter, neighbors)
    new = VerletCarry(pos, vel, accel, inter.dissipated_power, inter.injected_power,
                      carry.active, carry.diameter, carry.mass, carry.ablation_power, carry.radial_load,
                      rotation.SpinCarry(omega, alpha))
    return new, info


def positions(carry: VerletCarry, params: Params):
    """Embedded positions (N, 3) of the carry, where the forces are evaluated (for the neighbor list)."""
    del params
    return carry.pos


def to_state(carry: VerletCarry, params: Params) -> State:
    theta, phi, v_theta, v_phi = params.surface.chart(carry.pos, carry.vel)
    omega = None if carry.spin is None else carry.spin.omega
    return State(theta, phi, v_theta, v_phi, carry.active, carry.diameter, carry.mass, omega)


@register("verlet")
def velocity_verlet(forces: ForceModel) -> Integrator:
    """The geodesic velocity Verlet integrator (the default) over the force model ``forces``."""
    return Integrator("verlet", Bound(init, forces), Bound(step, forces), to_state, positions)


def _step_half(carry: VerletCarry, params: Params, t, dt, neighbors=None, forces: ForceModel = DEFAULT_FORCES):
    return step(carry, params, t, dt, neighbors, second_order_velocity=False, forces=forces)


@register("verlet-half")
def velocity_verlet_half(forces: ForceModel) -> Integrator:
    """Velocity Verlet with the dashpots at v_half (LAMMPS's fix nve convention; first order in them)."""
    return Integrator("verlet-half", Bound(init, forces), Bound(_step_half, forces), to_state, positions)
