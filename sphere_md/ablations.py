"""The mistakes of physics.md section 3 as laws: what each ablation changes in a pair's force, and the energy it
injects (science only: the correct model is ``ablation="none"``).

Every ablation is measured against the correct model *at the same state*: the dissipated work W and the potential
energy PE stay the correct model's, and the ablation's extra power goes to ``ablation_energy`` (part of
``injected_energy``), so that KE + PE + W - E_inj = const remains a test of the integrator alone:

    E_inj(t) = int_0^t sum_i (F_i^ablation - F_i^correct) . v_i dt'  +  sum over steps of the KE change of any
               velocity rewrite (the chord family's kick, the no-connection drift)

The ablations (a = s_ij / (2 R) half the angle between the centres; c_ij = cos(a) t_ij - sin(a) n_i the chord
direction at i):

``no-connection``         (integrators) the Christoffel terms dropped: the coordinate drift in Verlet, theta'' =
                          F_theta / (m R) in Gear; spurious power (m / R) u w^2 cot(theta) per disk.
``frame-difference``      v_j's (v_theta, v_phi) components re-used in i's frame as the relative velocity.
``radial-to-tangential``  F_n the correct one (geodesic overlap, ds/dt), along the chord: -F_n c_ij on i, +F_n c_ij
                          on j.  Tangent part -F_n cos(a) t_ij; the radial part F_n sin(a) n_i is not discarded but
                          turned into speed: rho_i = (h / m) sum_j F_n,ij sin(a_ij) (signed: the unclamped dashpot
                          can pull), then v_i <- w_i + |rho_i| w_i / |w_i| in each half kick of length h
                          (no change when w_i = 0; in Verlet's second half the rewrite precedes the kick, the
                          mirror image of the first: :mod:`sphere_md.integrators.verlet`).
                          Gear: the force |sum_j F_n,ij sin(a_ij)| v_i / |v_i|.
``norm-kept-projection``  the same kick, v_i <- |w_i + rho_i n_i| w_i / |w_i| = sqrt(|w_i|^2 + rho_i^2) w_i / |w_i|
                          (adds m rho_i^2 / 2 a kick: power ~ dt, no continuous-time form, so Verlet only).
``coordinate-normal``     the paper's literal n and s, at each disk in its own frame: d theta = theta_j - theta_i,
                          d phi = phi_j - phi_i wrapped to (-pi, pi], n_i = (d theta e_theta + sin(theta_i) d phi
                          e_phi) / |.|, s_i = N_i x n_i, overlap d_ij - r_ij with r_ij = R sqrt(d theta^2 +
                          sin^2(theta_i) d phi^2), and the relative velocity the difference of the (v_theta, v_phi)
                          components (what a code written in (theta, phi) computes).  The forces on i and j are
                          then not opposite.
``coordinate-normal-transported``  the same n, s and r_ij with the correct relative velocity v_i - T_(j->i) v_j
                          (v_j parallel-transported to i): the force error alone, without the frame difference.

This module is a law layer: it builds on :mod:`sphere_md.space` and the correct law of :mod:`sphere_md.forces`
(which calls it back for the per-end ablations).
"""

from __future__ import annotations

import jax.numpy as jnp

from sphere_md.backend import safe_norm
from sphere_md.surfaces.sphere import angles_of

#: Ablations evaluated from each end of a pair (their two forces are not opposite, or carry a radial load).
PER_END = ("frame-difference", "radial-to-tangential", "norm-kept-projection", "coordinate-normal",
           "coordinate-normal-transported")
#: The chord-force family: a radial load per disk that a velocity rewrite (Verlet) or a thrust (Gear) turns into KE.
CHORD = ("radial-to-tangential", "norm-kept-projection")
#: Ablations no continuous-time integrator can carry (Gear refuses them).
VERLET_ONLY = ("norm-kept-projection",)


def is_per_end(params) -> bool:
    """Whether the pair law of ``params`` is an ablation evaluated from each end (never on the strip: every
    ablation needs curvature, and on the strip each reduces to the correct model)."""
    return params.ablation in PER_END and params.surface.curved


def reach_margin(params, diameter):
    """How much closer than the geodesic distance an ablation's own overlap test can see a pair [d]: the
    neighbor list widens its reach by it (0 for every law but the coordinate-normal family).

    r_ij = R sqrt(d theta^2 + sin^2(theta_i) d phi^2) uses disk i's sin(theta); against the geodesic distance s,
    r^2 - s^2 ~ -R^2 d phi^2 sin(theta) cos(theta) d theta, so |r - s| <~ s^2 |cot theta| / (2 R) with |cot theta|
    <= tan(L) in the band: the margin is twice that at s = ``diameter``, d^2 tan(L) / R.
    """
    if params.ablation not in ("coordinate-normal", "coordinate-normal-transported") or not params.surface.curved:
        return 0.0
    return diameter * diameter * jnp.tan(params.latitude) / params.radius


def ablated_pair_end(pos_i, pos_j, vel_i, vel_j, d_ij, m_e, pair_mask, params, frames_i, frames_j, normal_and_shear):
    """The law of an ablation seen from disk i of the (i, j) rows, broadcast over leading axes.

    ``normal_and_shear`` is the correct law's (overlap, touching, s_dot, v_s, m_e, params) -> (K_n delta,
    elastic energy, F_n, F_s) (:func:`sphere_md.laws.normal_and_shear`); ``frames_*`` = (e_theta, e_phi).

    Returns (force_i (..., 3) the ablation's tangent force of j on i, correct_power_i (...) the power on i of the
    correct law's dissipative force, correct_energy (...) the correct elastic energy (once per row), touching
    (...) the correct contact indicator, overlap_ratio (...) the correct delta / d_ij, ablation_power_i (...)
    (F_i^ablation - F_i^correct) . v_i, radial_load_i (...) F_n sin(a) (chord family, else 0),
    law_power_i (...) the power on i of the ablated law's own dissipative force (the monitor max_pair_power))
    [m g, m g^(3/2) d^(1/2), m g d].
    """
    s, t_ij, t_ji, b = params.surface.pair_geometry(pos_i, pos_j)
    overlap = d_ij - s
    touching = pair_mask & (overlap > 0)
    s_dot = -jnp.sum(vel_i * t_ij, -1) - jnp.sum(vel_j * t_ji, -1)
    v_s = jnp.sum((vel_i - vel_j) * b, -1)
    elastic, energy, normal, shear = normal_and_shear(overlap, touching, s_dot, v_s, m_e, params)
    correct_force = -normal[..., None] * t_ij + shear[..., None] * b
    correct_dissipative = -(normal - elastic)[..., None] * t_ij + shear[..., None] * b
    correct_power = jnp.sum(correct_dissipative * vel_i, -1)
    radial = jnp.zeros_like(s)
    ablation = params.ablation

    if ablation == "frame-difference":
        (e_theta_i, e_phi_i), (e_theta_j, e_phi_j) = frames_i, frames_j
        v_j_in_i = (jnp.sum(vel_j * e_theta_j, -1)[..., None] * e_theta_i
                    + jnp.sum(vel_j * e_phi_j, -1)[..., None] * e_phi_i)
        relative = vel_i - v_j_in_i
        el, _, fn, fs = normal_and_shear(overlap, touching, -jnp.sum(relative * t_ij, -1), jnp.sum(relative * b, -1),
                                         m_e, params)
        force = -fn[..., None] * t_ij + fs[..., None] * b
        law_dissipative = -(fn - el)[..., None] * t_ij + fs[..., None] * b
    elif ablation in CHORD:
        half_angle = s / (2.0 * params.radius)
        force = -(normal * jnp.cos(half_angle))[..., None] * t_ij + shear[..., None] * b
        radial = normal * jnp.sin(half_angle)
        law_dissipative = correct_dissipative
    elif ablation in ("coordinate-normal", "coordinate-normal-transported"):
        (e_theta_i, e_phi_i), (e_theta_j, e_phi_j) = frames_i, frames_j
        theta_i, phi_i = angles_of(pos_i)
        theta_j, phi_j = angles_of(pos_j)
        d_theta = theta_j - theta_i
        d_phi = jnp.mod(phi_j - phi_i + jnp.pi, 2.0 * jnp.pi) - jnp.pi
        sin_i = jnp.sin(theta_i)
        along = d_theta[..., None] * e_theta_i + (sin_i * d_phi)[..., None] * e_phi_i
        length = safe_norm(along)
        inverse = jnp.where(length > 0, 1.0 / jnp.where(length > 0, length, 1.0), 0.0)[..., None]
        n_coord = along * inverse
        s_coord = (d_theta[..., None] * e_phi_i - (sin_i * d_phi)[..., None] * e_theta_i) * inverse
        overlap_coord = d_ij - params.radius * length
        touching_coord = pair_mask & (overlap_coord > 0)
        if ablation == "coordinate-normal":
            relative = ((jnp.sum(vel_i * e_theta_i, -1) - jnp.sum(vel_j * e_theta_j, -1))[..., None] * e_theta_i
                        + (jnp.sum(vel_i * e_phi_i, -1) - jnp.sum(vel_j * e_phi_j, -1))[..., None] * e_phi_i)
        else:   # v_j transported along the geodesic to i: its t and b components kept, t_ji -> -t_ij
            relative = vel_i + jnp.sum(vel_j * t_ji, -1)[..., None] * t_ij - jnp.sum(vel_j * b, -1)[..., None] * b
        el, _, fn, fs = normal_and_shear(overlap_coord, touching_coord, -jnp.sum(relative * n_coord, -1),
                                         jnp.sum(relative * s_coord, -1), m_e, params)
        force = -fn[..., None] * n_coord + fs[..., None] * s_coord
        law_dissipative = -(fn - el)[..., None] * n_coord + fs[..., None] * s_coord
    else:
        raise ValueError(f"ablated_pair_end has no per-end law for ablation {ablation!r}")
    ablation_power = jnp.sum((force - correct_force) * vel_i, -1)
    return (force, correct_power, energy, touching, jnp.where(touching, overlap / d_ij, 0.0), ablation_power, radial,
            jnp.sum(law_dissipative * vel_i, -1))


def chord_kick(vel, radial_load, mass, active, half_dt, ablation: str):
    """The chord family's velocity rewrite of one half kick: (new velocity (N, 3), KE it added [m g d]).

    rho_i = (h / m_i) radial_load_i [d / time] with h = ``half_dt``; w_i = ``vel`` (tangent);
    radial-to-tangential: w_i + |rho_i| w_i / |w_i|; norm-kept-projection: sqrt(|w_i|^2 + rho_i^2) w_i / |w_i|;
    no change where w_i = 0 or the disk is inactive.
    """
    rho = half_dt * radial_load / mass
    speed = safe_norm(vel)
    moving = active & (speed > 0)
    if ablation == "radial-to-tangential":
        new_speed = speed + jnp.abs(rho)
    elif ablation == "norm-kept-projection":
        new_speed = jnp.sqrt(speed * speed + rho * rho)
    else:
        raise ValueError(f"chord_kick is for the chord family, got ablation {ablation!r}")
    new_speed = jnp.where(moving, new_speed, speed)
    scale = jnp.where(moving, new_speed / jnp.where(moving, speed, 1.0), 1.0)
    gained = 0.5 * mass * (new_speed * new_speed - speed * speed)
    return vel * scale[..., None], jnp.sum(jnp.where(moving, gained, 0.0))
