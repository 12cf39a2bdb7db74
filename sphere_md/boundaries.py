"""The two parallels: soft frictionless walls, the bottom one optionally vibrated (physics.md section 2).

A disk whose centre is closer than d_i/2 to a parallel feels a linear spring K_n delta_w along the inward normal
(-e_theta at the bottom, +e_theta at the top) plus a dashpot m gamma_w (rate of delta_w) with gamma_w from
:func:`sphere_md.params.wall_damping`; frictionless.  The bottom parallel may vibrate, theta_bot(t) = theta_bot +
(A/R) sin(2 pi f t): the dashpot then acts on the speed relative to the wall, and the wall's force times the
wall's speed is the injected power.  The parallels are levels of the surface's polar angle
(``params.surface.polar_angle``), so the same walls bound the band on the sphere and the strip.
"""

from __future__ import annotations

import jax.numpy as jnp

from sphere_md.params import Params, theta_bounds, wall_damping


def _parallels_outside_band(pos, active, params: Params, t):
    """Per disk, whether its centre is outside the band at time t (a wall gap < 0 in :func:`wall_terms`).

    Without the polar angle, on the surface's level coordinate that decreases with theta (z = cos(theta) for the
    unit normals, y on the strip): theta < theta_top <=> level > level(theta_top), theta > theta_bot(t) <=>
    level < level(theta_bot(t)).  A few ulps from the angle test at the parallels, where a disk is already half way
    into the wall's spring.
    """
    theta_top, theta_bot = theta_bounds(params)
    offset, _ = wall_drive(params, t)
    surface = params.surface
    level = surface.polar_level(pos)
    out = (level > surface.level_of_polar(theta_top)) | (level < surface.level_of_polar(theta_bot, offset))
    return active & out


def wall_drive(params: Params, t):
    """Bottom-wall offset and speed along e_theta: (A/R) sin(2 pi f t) [rad], 2 pi f A cos(2 pi f t) [d/time]."""
    omega = 2.0 * jnp.pi * params.drive_frequency
    return (params.drive_amplitude / params.radius) * jnp.sin(omega * t), params.drive_amplitude * omega * jnp.cos(omega * t)


def _wall_law(theta, e_theta, vel, active, diameter, mass, params: Params, t):
    """The two parallels' law for a batch of disks (per disk, broadcast over leading axes): (force (..., 3),
    dashpot power (...), injected power (...), elastic energy (...), gap to the nearer wall (...), pushes
    (bottom, top) (...)) [m g, m g^(3/2) d^(1/2), m g d, d]; zero for a disk touching neither."""
    u = jnp.sum(vel * e_theta, -1)
    theta_top, theta_bot = theta_bounds(params)
    offset, wall_speed = wall_drive(params, t)
    gamma_w = wall_damping(params)
    half = 0.5 * diameter
    gap_bottom = params.radius * (theta_bot + offset - theta)
    gap_top = params.radius * (theta - theta_top)

    def one_wall(gap, closing_speed):
        overlap = half - gap
        touching = active & (overlap > 0)
        delta = jnp.where(touching, overlap, 0.0)
        elastic = params.k_n * delta
        push = elastic + mass * gamma_w * closing_speed
        if params.clamp_normal:
            push = jnp.maximum(push, 0.0)
        push = jnp.where(touching, push, 0.0)
        # The disk moves away from this wall at -closing_speed in the wall's frame.
        dashpot_power = -(push - elastic) * closing_speed
        return push, dashpot_power, 0.5 * params.k_n * delta * delta

    push_bottom, power_bottom, energy_bottom = one_wall(gap_bottom, u - wall_speed)
    push_top, power_top, energy_top = one_wall(gap_top, -u)
    force = (push_top - push_bottom)[..., None] * e_theta
    gaps = jnp.where(active, jnp.minimum(gap_bottom, gap_top), jnp.inf)
    return (force, power_bottom + power_top, -push_bottom * wall_speed, energy_bottom + energy_top, gaps,
            (push_bottom, push_top))


def _parallels_wall_terms(pos, vel, active, diameter, mass, params: Params, t, with_pushes: bool = False):
    """Soft frictionless parallels: (force (N, 3), dissipated power, injected power, elastic energy, gaps (N,)),
    and the walls' normal forces (bottom, top) (N,) each when ``with_pushes``."""
    theta, e_theta = params.surface.polar_angle(pos)
    force, power, injected, energy, gaps, pushes = _wall_law(theta, e_theta, vel, active, diameter, mass, params, t)
    out = (force, -jnp.sum(power), jnp.sum(injected), jnp.sum(energy), gaps)
    return out + (pushes,) if with_pushes else out


def _parallels_listed_wall_terms(force, pos, vel, diameter, mass, params: Params, t, wall_disks, wall_mask):
    """``force`` (N, 3) plus the walls' force, and the dissipated power, injected power and elastic energy of
    :func:`wall_terms`, from the disks of a wall list alone (``wall_disks`` (W,) int32, ascending, padded with
    N - 1; ``wall_mask`` (W,): a real slot of an active disk).  Equal to wall_terms' when the list holds every
    disk that touches a wall (the others feel no wall force): :mod:`sphere_md.neighbors` keeps that invariant in
    the run loop.  The slots' forces are added into ``force`` (the pair loop's buffer) rather than into a
    zeroed (N, 3) one of their own: one pass over the disks fewer."""
    wall_disks = wall_disks.astype(jnp.uint32)       # no wrap-around of negative indices (see neighbor_pairs)
    theta, e_theta = params.surface.polar_angle(pos[wall_disks])
    slot_force, power, injected, energy, _, _ = _wall_law(theta, e_theta, vel[wall_disks], wall_mask,
                                                          diameter[wall_disks], mass[wall_disks], params, t)
    force = force.at[wall_disks].add(slot_force, indices_are_sorted=True)
    return force, -jnp.sum(power), jnp.sum(injected), jnp.sum(energy)


def _parallels_near_walls(pos, active, diameter, params: Params, margin):
    """Per disk, whether its centre is within d_i / 2 + ``margin`` [d] of a parallel (the bottom one widened by
    the drive amplitude |A|, so that the test holds at every phase of the drive): the wall list's test."""
    theta, _ = params.surface.polar_angle(pos)
    theta_top, theta_bot = theta_bounds(params)
    reach = 0.5 * diameter + margin
    return active & ((params.radius * (theta - theta_top) < reach)
                     | (params.radius * (theta_bot - theta) < reach + jnp.abs(params.drive_amplitude)))


class Parallels:
    """The band's two parallels at latitudes -L and +L (``params.latitude``), the bottom one driven: the walls
    of the sphere's band and of the strip (module docstring)."""

    outside = staticmethod(_parallels_outside_band)
    wall_terms = staticmethod(_parallels_wall_terms)
    listed_wall_terms = staticmethod(_parallels_listed_wall_terms)
    near_walls = staticmethod(_parallels_near_walls)


class NoWalls:
    """No boundary (a closed surface such as the whole sphere): no wall force, no disk outside, none near a wall."""

    @staticmethod
    def outside(pos, active, params: Params, t):
        return jnp.zeros_like(active)

    @staticmethod
    def wall_terms(pos, vel, active, diameter, mass, params: Params, t, with_pushes: bool = False):
        zero = jnp.zeros((), pos.dtype)
        zeros = jnp.zeros(pos.shape[:1], pos.dtype)
        out = (jnp.zeros_like(pos), zero, zero, zero, jnp.full(pos.shape[:1], jnp.inf, pos.dtype))
        return out + ((zeros, zeros),) if with_pushes else out

    @staticmethod
    def listed_wall_terms(force, pos, vel, diameter, mass, params: Params, t, wall_disks, wall_mask):
        zero = jnp.zeros((), pos.dtype)
        return force, zero, zero, zero

    @staticmethod
    def near_walls(pos, active, diameter, params: Params, margin):
        return jnp.zeros_like(active)


def boundary_of(params: Params):
    """The boundary of the run's surface: :class:`Parallels` where it has walls (``surface.walls``), else
    :class:`NoWalls`."""
    return Parallels if params.surface.walls else NoWalls


def outside_band(pos, active, params: Params, t):
    """Per disk, whether its centre is outside the band at time t (a wall gap < 0 in :func:`wall_terms`)."""
    return boundary_of(params).outside(pos, active, params, t)


def wall_terms(pos, vel, active, diameter, mass, params: Params, t, with_pushes: bool = False):
    """The walls: (force (N, 3), dissipated power, injected power, elastic energy, gaps (N,)), and the walls'
    normal forces (bottom, top) (N,) each when ``with_pushes``."""
    return boundary_of(params).wall_terms(pos, vel, active, diameter, mass, params, t, with_pushes)


def listed_wall_terms(force, pos, vel, diameter, mass, params: Params, t, wall_disks, wall_mask):
    """``force`` plus the walls' force over a wall list, and the walls' powers and energy (the Parallels' docs)."""
    return boundary_of(params).listed_wall_terms(force, pos, vel, diameter, mass, params, t, wall_disks, wall_mask)


def near_walls(pos, active, diameter, params: Params, margin):
    """Per disk, whether its centre is within d_i / 2 + ``margin`` [d] of a wall: the wall list's test."""
    return boundary_of(params).near_walls(pos, active, diameter, params, margin)
