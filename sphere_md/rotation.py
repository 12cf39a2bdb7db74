"""Disk spin and the Cundall-Strack tangential spring (``Params(spin=True)``; off in the paper's model).

Each disk i has a spin omega_i about its normal n_i [sqrt(g/d)] (positive counter-clockwise seen from outside
the sphere; on the strip, about +z) and the moment of inertia of a uniform disk, I_i = m_i d_i^2 / 8.

Contact point and lever arm.  The tangential force of a contact acts at the geodesic midpoint of the pair,
at the lever arm l = R tan(s / 2R) from both centres (l = s / 2 on the strip), s the geodesic distance.  That
is the distance, in each disk's tangent plane, to the point where the two tangent planes meet above the
midpoint; with it the contact torques and the orbital torques of the tangential forces cancel exactly in the
total angular momentum about z (below), for equal and unequal disks alike (the contact point of unequal
disks then sits at the midpoint, not at d_i / 2 - delta / 2: a difference of (d_i - d_j) / 4 in the lever
arm that the exact conservation law is worth).

Slip velocity at the contact (i relative to j, along b = n_i x n_j / |.|, the tangent normal to the line
of centres, the same vector at both ends):
    v_s = (v_i - v_j) . b + l (omega_i + omega_j)
Tangential force on i: F_t b, on j: -F_t b; torques on both: tau_i = tau_j = l F_t (about their normals).
Cundall-Strack spring: the elastic displacement xi of a contact (a scalar along b: on a surface b is the
only tangent direction normal to the contact, so xi is carried along with the contact by construction)
    xi(t + dt) = xi(t) + dt v_s(t + dt/2)   (the half-step velocities, like the positions)
    sliding: the spring never holds more than the Coulomb force, xi <- clip(xi, +-mu |F_n| / k_t), and
    F_t = clip(-k_t xi - m_e gamma_s v_s, +-mu |F_n|)
    xi = 0 when the contact opens (not touching at a force evaluation).
    (LAMMPS's gran/hooke/history instead resets xi = -(F_t + m_e gamma_s v_s) / k_t when capped; with strong
    damping that can raise |xi|, i.e. create spring energy in a reset.  The clip never does: every reset
    removes energy, and the rest of the tangential force, F_t + k_t xi, always opposes the slip.)
With k_t = 0 this is the paper's viscous, Coulomb-capped shear with the spin in the slip velocity.

Energy: the spring energy k_t xi^2 / 2 is potential energy; the tangential dissipation is the power
(F_t + k_t xi) v_s = -m_e gamma_s v_s^2 <= 0 plus the spring energy removed at a reset (sliding, opening),
which a step adds to the dissipated work as it happens.

Walls (``wall_friction`` mu_w > 0): a disk touching a parallel slips at v_c = v_phi + omega d_i / 2 at the
bottom wall (contact point at +e_theta d_i / 2) and v_c = v_phi - omega d_i / 2 at the top; the wall's
tangential force along e_phi is -sign(v_c) min(m gamma_s |v_c|, mu_w F_wall) (viscous, Coulomb capped, no
spring), with torque +-(d_i / 2) times it.  At mu_w = 0 the parallels are frictionless.

Free flight and the exact angular momentum.  A spinning disk held on a sphere is a gyroscope: its total
angular momentum J = m R n x v + I omega n is constant in free flight (the sphere's rotational symmetry), so
n does not follow a great circle but precesses about J with angular velocity J / (m R^2) (a small circle);
the equivalent force on the orbital motion is (I omega / R^2) n x v, which does no work.  The drift of
:func:`spin_drift` is that exact rotation (for omega = 0 it is the geodesic drift).  Kicks change v and omega
by forces and torques whose total z-moment sum_i (R n_i x F_i + tau_i n_i) . z vanishes for every contact
(the lever arm above), for gravity and for frictionless walls, so the integrator conserves
L_z = sum_i (m_i R (n_i x v_i) . z + I_i omega_i n_i . z) to round-off.  On the strip the spin does not
couple to the translation in free flight.
"""

from __future__ import annotations

import jax.numpy as jnp

from sphere_md._pytree import dataclass
from sphere_md.backend import sincos
from sphere_md.params import Params


def moment_of_inertia(mass, diameter):
    """I = m d^2 / 8 of a uniform disk about its axis [m d^2]."""
    return mass * diameter * diameter / 8.0


@dataclass
class ContactHistory:
    """The tangential springs of the contacts: xi[p] for the pair (pair_i[p], pair_j[p]) of a half list.

    Self-describing (it names its pairs), so that a rebuilt neighbor list, or a run resumed from a
    checkpoint, finds each contact's spring again by its pair (:func:`remap_history`).  Padding: pair_i = N.
    """

    pair_i: jnp.ndarray
    pair_j: jnp.ndarray
    xi: jnp.ndarray


@dataclass
class SpinCarry:
    """Spin state of an integrator carry: omega (N,) [sqrt(g/d)] and its rate alpha = torque / I (N,).  (The
    springs are the force model's state, with its neighbor list: :class:`sphere_md.pair_sources.ContactState`.)"""

    omega: jnp.ndarray
    alpha: jnp.ndarray


def empty_history(nbrs, dtype) -> ContactHistory:
    """No contact has a spring yet: the pairs of ``nbrs`` with xi = 0."""
    return ContactHistory(nbrs.pair_i, nbrs.pair_j, jnp.zeros(nbrs.pair_i.shape, dtype))


def remap_history(history: ContactHistory, nbrs, n: int) -> ContactHistory:
    """The springs of ``history`` moved to the pairs of the list ``nbrs`` (0 for pairs it does not hold).

    Both are half lists in row order (pair_i ascending): a new pair (i, j) looks for j among the entries of
    row i of ``history``, which start at searchsorted(history.pair_i, i); a row holds at most K entries
    (the list's row capacity), so K comparisons per pair suffice.
    """
    k = nbrs.max_neighbors
    size = history.pair_i.shape[0]
    start = jnp.searchsorted(history.pair_i, nbrs.pair_i)
    probe = jnp.clip(start[:, None] + jnp.arange(k)[None, :], 0, size - 1)
    match = (history.pair_i[probe] == nbrs.pair_i[:, None]) & (history.pair_j[probe] == nbrs.pair_j[:, None])
    match = match & (nbrs.pair_i < n)[:, None]
    found = jnp.any(match, axis=1)
    where = probe[jnp.arange(probe.shape[0]), jnp.argmax(match, axis=1)]
    xi = jnp.where(found, history.xi[where], 0.0)
    return ContactHistory(nbrs.pair_i, nbrs.pair_j, xi)


def tangential_force(v_s, xi_half, normal, m_e, touching, params: Params):
    """(F_t, xi after the step, tangential dissipated power, spring energy, spring energy removed) of contacts.

    ``v_s``: slip velocity at the force evaluation (second-order estimate), ``xi_half``: xi(t) + dt v_s(t+dt/2).
    """
    k_t = params.k_t
    cap = params.mu * jnp.abs(normal)
    has_spring = k_t > 0
    spring_cap = cap / jnp.where(has_spring, k_t, 1.0)
    xi = jnp.where(touching & has_spring, jnp.clip(xi_half, -spring_cap, spring_cap), 0.0)
    force = jnp.clip(-k_t * xi - m_e * params.gamma_s * v_s, -cap, cap)
    force = jnp.where(touching, force, 0.0)
    energy = 0.5 * k_t * xi * xi
    removed = 0.5 * k_t * (xi_half * xi_half - xi * xi)
    power = (force + k_t * xi) * v_s
    return force, xi, power, energy, removed


def wall_friction_terms(v_phi, omega, diameter, mass, push_bottom, push_top, params: Params):
    """Tangential wall forces along e_phi and their torques: (force (N,), torque (N,), dissipated power).

    ``push_*`` are the walls' normal forces (>= 0 where touching, 0 elsewhere).
    """
    half = 0.5 * diameter

    def one(slip, push):
        f = -jnp.sign(slip) * jnp.minimum(mass * params.gamma_s * jnp.abs(slip), params.wall_friction * jnp.abs(push))
        return jnp.where(push != 0, f, 0.0)

    slip_bottom = v_phi + omega * half
    slip_top = v_phi - omega * half
    f_bottom, f_top = one(slip_bottom, push_bottom), one(slip_top, push_top)
    torque = half * (f_bottom - f_top)
    power = jnp.sum(f_bottom * slip_bottom + f_top * slip_top)
    return f_bottom + f_top, torque, -power


def spin_drift(n, v, a, omega, mass, diameter, radius, dt):
    """Free flight of spinning disks on the sphere for a time dt: rotate n, v and a about J (module docstring).

    J = m R n x v + I omega n; n, v (and the tangent vector a, carried along) rotate rigidly about J / |J| by
    the angle |J| dt / (m R^2).  For omega = 0 the axis is n x v and the angle |v| dt / R: the geodesic drift.
    """
    inertia = moment_of_inertia(mass, diameter)
    j = (mass * radius)[..., None] * jnp.cross(n, v) + (inertia * omega)[..., None] * n
    j_norm2 = jnp.sum(j * j, -1)
    positive = j_norm2 > 0
    j_norm = jnp.where(positive, jnp.sqrt(jnp.where(positive, j_norm2, 1.0)), 0.0)
    axis = j * jnp.where(positive, 1.0 / jnp.where(positive, j_norm, 1.0), 0.0)[..., None]
    cos_a, sin_a = sincos(j_norm * dt / (mass * radius * radius))
    cos_a, sin_a = cos_a[..., None], sin_a[..., None]

    def rotate(x):  # Rodrigues
        return x * cos_a + jnp.cross(axis, x) * sin_a + axis * jnp.sum(axis * x, -1, keepdims=True) * (1.0 - cos_a)

    n_new = rotate(n)
    n_new = n_new / jnp.linalg.norm(n_new, axis=-1, keepdims=True)

    def project(x):
        return x - jnp.sum(x * n_new, -1, keepdims=True) * n_new

    return n_new, project(rotate(v)), project(rotate(a))


def spin_angular_momentum_z(pos, omega, mass, diameter, active, surface):
    """sum_i I_i omega_i n_i . z over active disks (strip: 0, the spin is not part of P_x)."""
    axis = surface.spin_axis_component(pos)
    return jnp.sum(jnp.where(active, moment_of_inertia(mass, diameter) * omega * axis, 0.0))


def spin_kinetic_energy(omega, mass, diameter, active):
    """sum_i I_i omega_i^2 / 2 over active disks [m g d]."""
    return 0.5 * jnp.sum(jnp.where(active, moment_of_inertia(mass, diameter) * omega * omega, 0.0))

