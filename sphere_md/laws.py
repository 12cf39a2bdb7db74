"""The disk-disk contact law, evaluated per pair on the surface's embedding (physics.md section 2).

Sign conventions, for the disk-disk contact (on disk i; j gets the mirror image):
  overlap        delta = d_ij - s_ij,  d_ij = (d_i + d_j) / 2
  approach rate  ds/dt = -(v_i . t_ij) - (v_j . t_ji)   (negative while approaching)
  normal force   F_n = K_n delta - m_e gamma_n ds/dt     acting along -t_ij (repulsive when positive)
                 (K_n delta^(3/2) for contact_law="hertz"; F_n >= 0 enforced only with clamp_normal)
  shear force    v_s = (v_i - v_j) . b_ij, F_s = -sign(v_s) min(m_e gamma_s |v_s|, mu |F_n|) along b_ij
  m_e            2 m_i m_j / (m_i + m_j), the paper's "mass of one disk" (= m for equal disks)
The dissipative part of F_n is F_n - K_n delta; its power on the pair is (F_n - K_n delta) ds/dt <= 0, the
shear power is -min(...) |v_s| <= 0.  Kinks: at delta = 0 the force is taken as zero (one-sided
derivative from outside), at v_s = 0 sign(0) = 0, and at the Coulomb switch the derivative is the active
branch's (jnp.minimum picks one); no norm is differentiated at zero.

The pair geometry (s, t_ij, t_ji, b) comes from ``params.surface`` (:mod:`sphere_md.surfaces`), so the law is the
same on every surface.  The pair loops that sum it are :mod:`sphere_md.pair_loops` (all pairs),
:mod:`sphere_md.neighbors` (the lists) and :mod:`sphere_md.pair_gradient` (the blocked backward pass).
"""

from __future__ import annotations

import jax.numpy as jnp

from sphere_md.params import Params, contact_law
from sphere_md.rotation import tangential_force


def pair_constants(diam_i, diam_j, mass_i, mass_j):
    """(d_ij, m_e) of pairs: the contact distance (d_i + d_j) / 2 [d] and the effective mass
    2 m_i m_j / (m_i + m_j) [m] (module docstring)."""
    return 0.5 * (diam_i + diam_j), 2.0 * mass_i * mass_j / (mass_i + mass_j)


def contact_pair_terms(pos_i, pos_j, vel_i, vel_j, diam_i, diam_j, mass_i, mass_j, pair_mask, params: Params,
                       law=None):
    """The disk-disk law for a batch of (i, j) rows, broadcast over leading axes (the correct law; the ablations
    evaluated from each end are :func:`sphere_md.ablations.ablated_pair_end`).

    Returns (force_i (..., 3), dissipative_power_i (...), elastic_energy (...), touching (...),
    overlap_ratio (...)): the force of j on i, the power F_diss,ij . v_i of its dissipative part, the
    elastic energy of the pair (counted once per row, so a double loop halves it), the contact indicator.
    """
    s, t_ij, t_ji, b = params.surface.pair_geometry(pos_i, pos_j)
    d_ij, m_e = pair_constants(diam_i, diam_j, mass_i, mass_j)
    overlap = d_ij - s
    touching = pair_mask & (overlap > 0)
    s_dot = -jnp.sum(vel_i * t_ij, -1) - jnp.sum(vel_j * t_ji, -1)
    v_s = jnp.sum((vel_i - vel_j) * b, -1)
    elastic, energy, normal, shear = normal_and_shear(overlap, touching, s_dot, v_s, m_e, params, law)
    normal_dissipative = normal - elastic
    shear_force = shear[..., None] * b
    force = -normal[..., None] * t_ij + shear_force
    dissipative_force = -normal_dissipative[..., None] * t_ij + shear_force
    power = jnp.sum(dissipative_force * vel_i, -1)
    return force, power, energy, touching, jnp.where(touching, overlap / d_ij, 0.0)


def contact_pair_forces(pos_i, pos_j, vel_i, vel_j, diam_i, diam_j, mass_i, mass_j, pair_mask, params: Params,
                        spin=None, constants=None, law=None):
    """The disk-disk law evaluated once per unordered pair (i, j), for both disks (the half-list pair loop).

    The same law as :func:`contact_pair_terms` (module docstring), with one geometry evaluation for the pair:
    j sees the mirror geometry t_ji and b_ji = n_j x n_i / |.| = -b, the same s_dot and the same
    v_s = (v_j - v_i) . b_ji, hence the same F_n and F_s:

        force_i = -F_n t_ij + F_s b,    force_j = -F_n t_ji - F_s b
        pair_power = F_diss,i . v_i + F_diss,j . v_j = (F_n - K_n delta) ds/dt + F_s v_s   (<= 0)

    Returns (force_i (..., 3), force_j (..., 3), pair_power (...), elastic_energy (...) (once per pair),
    touching (...), overlap_ratio (...)) [m g, m g^(3/2) d^(1/2), m g d].  The correct law only: the ablations
    evaluated from each end are :func:`sphere_md.ablations.ablated_pair_end` (the pair loops call it).

    ``spin`` = (omega_i, omega_j, v_half_i, v_half_j, omega_half_i, omega_half_j, xi_old, dt) for disk spin and
    the Cundall-Strack spring (:mod:`sphere_md.rotation`): the spins at the force evaluation, the half-step
    velocities and spins (for the spring's increment), the springs before the step.  The slip then includes
    the spins, the energy the springs', and three outputs follow: torque (the same on both disks), xi after
    the step, spring energy removed by resets.

    ``constants`` = (d_ij, m_e) of each pair (:func:`pair_constants`), precomputed (then diam_* and mass_* are
    not used): the neighbor list keeps them between rebuilds (:class:`sphere_md.neighbors.PairTable`).
    ``law``: the elastic law, as for :func:`normal_and_shear`.
    """
    s, t_ij, t_ji, b = params.surface.pair_geometry(pos_i, pos_j)
    d_ij, m_e = pair_constants(diam_i, diam_j, mass_i, mass_j) if constants is None else constants
    overlap = d_ij - s
    touching = pair_mask & (overlap > 0)
    s_dot = -jnp.sum(vel_i * t_ij, -1) - jnp.sum(vel_j * t_ji, -1)
    v_s = jnp.sum((vel_i - vel_j) * b, -1)
    ratio = jnp.where(touching, overlap / d_ij, 0.0)
    if spin is None:
        elastic, energy, normal, shear = normal_and_shear(overlap, touching, s_dot, v_s, m_e, params, law)
        shear_power = shear * v_s
        extra = ()
    else:
        omega_i, omega_j, v_half_i, v_half_j, omega_half_i, omega_half_j, xi_old, dt = spin
        arm = params.surface.lever_arm(s)
        v_s = v_s + arm * (omega_i + omega_j)
        v_s_half = jnp.sum((v_half_i - v_half_j) * b, -1) + arm * (omega_half_i + omega_half_j)
        elastic, energy, normal, _ = normal_and_shear(overlap, touching, s_dot, v_s, m_e, params, law)
        # A spring exists while in contact and for the evaluation at which its contact opens (then reset, its
        # energy removed); pairs that were not touching have none (xi_old = 0 stays 0).
        xi_half = jnp.where(touching | (xi_old != 0), xi_old + dt * v_s_half, 0.0)
        shear, xi, shear_power, spring_energy, removed = tangential_force(v_s, xi_half, normal, m_e, touching,
                                                                          params)
        energy = energy + spring_energy
        extra = (arm * shear, xi, removed)
    shear_force = shear[..., None] * b
    force_i = -normal[..., None] * t_ij + shear_force
    force_j = -normal[..., None] * t_ji - shear_force
    pair_power = (normal - elastic) * s_dot + shear_power
    return (force_i, force_j, pair_power, energy, touching, ratio) + extra


def normal_and_shear(overlap, touching, s_dot, v_s, m_e, params: Params, law=None):
    """(elastic part K_n delta, elastic energy, F_n, F_s) of touching pairs (0 elsewhere); module docstring.

    ``law`` is the elastic law (:mod:`sphere_md.contact_laws`), the force model's
    (:class:`sphere_md.forces.ForceModel`); None: the one ``params.contact_law`` names."""
    elastic, energy = (contact_law(params) if law is None else law).elastic(params.k_n, overlap, touching)
    normal = elastic - m_e * params.gamma_n * s_dot
    if params.clamp_normal:
        normal = jnp.maximum(normal, 0.0)
    normal = jnp.where(touching, normal, 0.0)
    shear = -jnp.sign(v_s) * jnp.minimum(m_e * params.gamma_s * jnp.abs(v_s), params.mu * jnp.abs(normal))
    shear = jnp.where(touching, shear, 0.0)
    return elastic, energy, normal, shear
