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

Each ablation is an :class:`Ablation` strategy (:data:`ABLATION_RULES`): its pair rule (the relative velocity,
the force's direction or the geometry it replaces), whether it leaves a chord load, whether Gear can carry it,
whether it replaces the drift.  The pair loops, the integrators and the validation ask the strategy
(:func:`ablation_of`), never the name.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from sphere_md.backend import safe_norm
from sphere_md.surfaces.sphere import angles_of


def is_per_end(params) -> bool:
    """Whether the pair law of ``params`` is an ablation evaluated from each end (never on the strip: every
    ablation needs curvature, and on the strip each reduces to the correct model)."""
    return ablation_of(params).per_end


def reach_margin(params, diameter):
    """How much closer than the geodesic distance an ablation's own overlap test can see a pair [d]: the
    neighbor list widens its reach by it (0 for every law but the coordinate-normal family).

    r_ij = R sqrt(d theta^2 + sin^2(theta_i) d phi^2) uses disk i's sin(theta); against the geodesic distance s,
    r^2 - s^2 ~ -R^2 d phi^2 sin(theta) cos(theta) d theta, so |r - s| <~ s^2 |cot theta| / (2 R) with |cot theta|
    <= tan(L) in the band: the margin is twice that at s = ``diameter``, d^2 tan(L) / R.
    """
    factor = ablation_of(params).reach_margin
    if not factor:
        return 0.0
    return factor * diameter * diameter * jnp.tan(params.latitude) / params.radius


def _frame_difference(geometry, correct, pos_i, pos_j, vel_i, vel_j, frames_i, frames_j, pair_mask, d_ij, m_e, params,
                      law):
    """The relative velocity v_i - (v_j's (v_theta, v_phi) read in i's frame); the correct normals and overlap."""
    s, t_ij, t_ji, b, overlap, touching = geometry
    (e_theta_i, e_phi_i), (e_theta_j, e_phi_j) = frames_i, frames_j
    v_j_in_i = (jnp.sum(vel_j * e_theta_j, -1)[..., None] * e_theta_i
                + jnp.sum(vel_j * e_phi_j, -1)[..., None] * e_phi_i)
    relative = vel_i - v_j_in_i
    el, _, fn, fs = law(overlap, touching, -jnp.sum(relative * t_ij, -1), jnp.sum(relative * b, -1), m_e, params)
    force = -fn[..., None] * t_ij + fs[..., None] * b
    return force, -(fn - el)[..., None] * t_ij + fs[..., None] * b, None


def _chord_direction(geometry, correct, pos_i, pos_j, vel_i, vel_j, frames_i, frames_j, pair_mask, d_ij, m_e, params,
                     law):
    """The correct F_n along the chord: its tangent part -F_n cos(a) t_ij, its radial part F_n sin(a) the load."""
    s, t_ij, t_ji, b, overlap, touching = geometry
    normal, shear, correct_dissipative = correct
    half_angle = s / (2.0 * params.radius)
    force = -(normal * jnp.cos(half_angle))[..., None] * t_ij + shear[..., None] * b
    return force, correct_dissipative, normal * jnp.sin(half_angle)


def _coordinate_normal(transported: bool):
    def rule(geometry, correct, pos_i, pos_j, vel_i, vel_j, frames_i, frames_j, pair_mask, d_ij, m_e, params, law):
        """The paper's literal n, s and r_ij in (theta, phi) at disk i; the relative velocity the difference of the
        components (``transported``: the correct v_i - T_(j->i) v_j)."""
        s, t_ij, t_ji, b, overlap, touching = geometry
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
        if not transported:
            relative = ((jnp.sum(vel_i * e_theta_i, -1) - jnp.sum(vel_j * e_theta_j, -1))[..., None] * e_theta_i
                        + (jnp.sum(vel_i * e_phi_i, -1) - jnp.sum(vel_j * e_phi_j, -1))[..., None] * e_phi_i)
        else:   # v_j transported along the geodesic to i: its t and b components kept, t_ji -> -t_ij
            relative = vel_i + jnp.sum(vel_j * t_ji, -1)[..., None] * t_ij - jnp.sum(vel_j * b, -1)[..., None] * b
        el, _, fn, fs = law(overlap_coord, touching_coord, -jnp.sum(relative * n_coord, -1),
                            jnp.sum(relative * s_coord, -1), m_e, params)
        force = -fn[..., None] * n_coord + fs[..., None] * s_coord
        return force, -(fn - el)[..., None] * n_coord + fs[..., None] * s_coord, None

    return rule


@dataclasses.dataclass(frozen=True)
class Ablation:
    """One mistake as a strategy: which parts of the model it replaces (module docstring for the equations).

    pair_rule         the pair law seen from each end (None: the correct law, evaluated once per pair)
    verlet_only       the rewrite has no continuous-time form: Gear refuses it
    coordinate_drift  Verlet's drift keeps the coordinate velocities and Gear drops the Christoffel terms
    reach_margin      the rule's own overlap test can see pairs this much closer than the geodesic one
                      (in units of d^2 tan(L) / R; the neighbor list widens its reach by it)
    kick_speed        the chord family's (|w|, rho) -> the speed after a half kick (:func:`chord_kick`), else None
    """

    name: str
    pair_rule: object = None
    verlet_only: bool = False
    coordinate_drift: bool = False
    reach_margin: float = 0.0
    kick_speed: object = None

    @property
    def per_end(self) -> bool:
        return self.pair_rule is not None

    @property
    def chord(self) -> bool:
        """The rule leaves a radial load per disk that the integrators turn into speed (:func:`chord_kick`)."""
        return self.kick_speed is not None


def _speed_plus_load(speed, rho):
    """radial-to-tangential: |w| + |rho|, the radial part turned wholly into speed along w."""
    return speed + jnp.abs(rho)


def _norm_kept(speed, rho):
    """norm-kept-projection: |w + rho n| = sqrt(|w|^2 + rho^2), the 3D norm kept by the projection."""
    return jnp.sqrt(speed * speed + rho * rho)


#: the ablations by their ``--ablation`` name
ABLATION_RULES = {a.name: a for a in (
    Ablation("none"),
    Ablation("no-connection", coordinate_drift=True),
    Ablation("frame-difference", pair_rule=_frame_difference),
    Ablation("radial-to-tangential", pair_rule=_chord_direction, kick_speed=_speed_plus_load),
    Ablation("norm-kept-projection", pair_rule=_chord_direction, kick_speed=_norm_kept, verlet_only=True),
    Ablation("coordinate-normal", pair_rule=_coordinate_normal(False), reach_margin=1.0),
    Ablation("coordinate-normal-transported", pair_rule=_coordinate_normal(True), reach_margin=1.0),
)}
NONE = ABLATION_RULES["none"]


def ablation_of(params) -> Ablation:
    """The strategy of ``params.ablation``: the correct model's ("none") on a flat surface, where every ablation,
    a mistake of curved geometry, reduces to the correct model."""
    return ABLATION_RULES[params.ablation] if params.surface.curved else NONE


def ablated_pair_end(pos_i, pos_j, vel_i, vel_j, d_ij, m_e, pair_mask, params, frames_i, frames_j, normal_and_shear,
                     ablation: Ablation | None = None):
    """The law of an ablation seen from disk i of the (i, j) rows, broadcast over leading axes.

    ``normal_and_shear`` is the correct law's (overlap, touching, s_dot, v_s, m_e, params) -> (K_n delta,
    elastic energy, F_n, F_s) (:func:`sphere_md.laws.normal_and_shear` over the force model's elastic law);
    ``frames_*`` = (e_theta, e_phi); ``ablation`` the strategy (the force model's; None: :func:`ablation_of`).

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
    ablation = ablation_of(params) if ablation is None else ablation
    rule = ablation.pair_rule
    if rule is None:
        raise ValueError(f"ablated_pair_end has no per-end law for ablation {ablation.name!r}")
    geometry = (s, t_ij, t_ji, b, overlap, touching)
    # every rule sees the pair's geometry and the correct law's (F_n, F_s, dissipative force) at it
    force, law_dissipative, radial = rule(geometry, (normal, shear, correct_dissipative), pos_i, pos_j, vel_i, vel_j,
                                          frames_i, frames_j, pair_mask, d_ij, m_e, params, normal_and_shear)
    radial = jnp.zeros_like(s) if radial is None else radial
    ablation_power = jnp.sum((force - correct_force) * vel_i, -1)
    return (force, correct_power, energy, touching, jnp.where(touching, overlap / d_ij, 0.0), ablation_power, radial,
            jnp.sum(law_dissipative * vel_i, -1))


def chord_kick(vel, radial_load, mass, active, half_dt, ablation: Ablation | str):
    """The chord family's velocity rewrite of one half kick: (new velocity (N, 3), KE it added [m g d]).

    rho_i = (h / m_i) radial_load_i [d / time] with h = ``half_dt``; w_i = ``vel`` (tangent); the new speed is
    the strategy's ``kick_speed(|w_i|, rho_i)`` (radial-to-tangential: w_i + |rho_i| w_i / |w_i|;
    norm-kept-projection: sqrt(|w_i|^2 + rho_i^2) w_i / |w_i|); no change where w_i = 0 or the disk is inactive.
    ``ablation``: the strategy (or its name).
    """
    ablation = ABLATION_RULES.get(ablation, NONE) if isinstance(ablation, str) else ablation
    if ablation.kick_speed is None:
        raise ValueError(f"chord_kick is for the chord family, got ablation {ablation.name!r}")
    rho = half_dt * radial_load / mass
    speed = safe_norm(vel)
    moving = active & (speed > 0)
    new_speed = jnp.where(moving, ablation.kick_speed(speed, rho), speed)
    scale = jnp.where(moving, new_speed / jnp.where(moving, speed, 1.0), 1.0)
    gained = 0.5 * mass * (new_speed * new_speed - speed * speed)
    return vel * scale[..., None], jnp.sum(jnp.where(moving, gained, 0.0))


# the names of earlier versions, derived from the strategies
PER_END = tuple(name for name, a in ABLATION_RULES.items() if a.per_end)
CHORD = tuple(name for name, a in ABLATION_RULES.items() if a.chord)
VERLET_ONLY = tuple(name for name, a in ABLATION_RULES.items() if a.verlet_only)
