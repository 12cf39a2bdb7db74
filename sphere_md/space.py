"""Geometry of the sphere (and of its flat limit): embeddings, tangent frames, geodesics, jax-md spaces.

Positions are stored in the chart (theta, phi) (polar angle from the north pole, longitude); the forces and
the geodesic integrator work on the embedding, where the geometry is exact and free of coordinate
singularities:

* sphere: the unit normal n = (sin t cos p, sin t sin p, cos t) (the disk centre is R n) and the tangent
  velocity v = v_theta e_theta + v_phi e_phi in R^3, with
  e_theta = (cos t cos p, cos t sin p, -sin t), e_phi = (-sin p, cos p, 0)  (physics.md section 1);
* flat strip (R -> infinity at fixed band width): the point (x, y, 0) with x = R phi (periodic, length
  2 pi R) and y = R (pi/2 - theta), so that e_theta = -y_hat and e_phi = x_hat, gravity along -y.

``sphere_space(radius)`` and ``strip_space(radius)`` return jax-md style ``(displacement_fn, shift_fn)``
pairs on (theta, phi) positions: ``displacement_fn(Ra, Rb)`` is log_Rb(Ra), the tangent vector at Rb that
points to Ra, as components on (e_theta, e_phi) at Rb, with norm the geodesic distance; ``shift_fn(Rb, dR)``
moves Rb along the geodesic with initial tangent dR (the exp map).
"""

from __future__ import annotations

import jax.numpy as jnp


def safe_norm(x, axis=-1):
    """|x| along ``axis`` with a zero (not NaN) gradient at x = 0 (self-pairs, coincident points)."""
    sq = jnp.sum(x * x, axis=axis)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def _safe_divide(x, norm):
    """x / norm, with 0 where norm == 0 (broadcast over the last axis of x)."""
    positive = norm > 0
    return x * jnp.where(positive, 1.0 / jnp.where(positive, norm, 1.0), 0.0)[..., None]


def spherical_frame(theta, phi):
    """Unit normal n and the orthonormal tangent frame (e_theta, e_phi) at (theta, phi), each (..., 3)."""
    st, ct = jnp.sin(theta), jnp.cos(theta)
    sp, cp = jnp.sin(phi), jnp.cos(phi)
    n = jnp.stack([st * cp, st * sp, ct], axis=-1)
    e_theta = jnp.stack([ct * cp, ct * sp, -st], axis=-1)
    e_phi = jnp.stack([-sp, cp, jnp.zeros_like(sp)], axis=-1)
    return n, e_theta, e_phi


def angles_of(n):
    """(theta, phi) of a point n of the unit sphere (any norm: only its direction counts), phi in (-pi, pi]."""
    rho = jnp.hypot(n[..., 0], n[..., 1])
    return jnp.arctan2(rho, n[..., 2]), jnp.arctan2(n[..., 1], n[..., 0])


def frame_of(n):
    """(e_theta, e_phi) at the point n of the unit sphere, from n itself (no trigonometric round trip)."""
    rho = jnp.hypot(n[..., 0], n[..., 1])
    inv_rho = 1.0 / jnp.where(rho > 0, rho, 1.0)
    cos_phi, sin_phi = n[..., 0] * inv_rho, n[..., 1] * inv_rho
    e_theta = jnp.stack([n[..., 2] * cos_phi, n[..., 2] * sin_phi, -rho], axis=-1)
    e_phi = jnp.stack([-sin_phi, cos_phi, jnp.zeros_like(rho)], axis=-1)
    return e_theta, e_phi


# --- the embedding used by forces and integrators --------------------------------------------------------

def to_embedded(theta, phi, v_theta, v_phi, radius, flat: bool):
    """Chart (theta, phi, v_theta, v_phi) -> embedded positions and velocities, each (N, 3).

    Sphere: the unit normal n and v = v_theta e_theta + v_phi e_phi.  Strip: (x, y, 0) and (v_phi, -v_theta, 0).
    """
    if flat:
        zeros = jnp.zeros_like(theta)
        pos = jnp.stack([radius * phi, radius * (jnp.pi / 2 - theta), zeros], axis=-1)
        vel = jnp.stack([v_phi, -v_theta, zeros], axis=-1)
        return pos, vel
    n, e_theta, e_phi = spherical_frame(theta, phi)
    return n, v_theta[..., None] * e_theta + v_phi[..., None] * e_phi


def from_embedded(pos, vel, radius, flat: bool):
    """Inverse of :func:`to_embedded`: (theta, phi, v_theta, v_phi); phi in [0, 2 pi)."""
    if flat:
        phi = jnp.mod(pos[..., 0] / radius, 2 * jnp.pi)
        theta = jnp.pi / 2 - pos[..., 1] / radius
        return theta, phi, -vel[..., 1], vel[..., 0]
    theta, phi = angles_of(pos)
    e_theta, e_phi = frame_of(pos)
    return theta, jnp.mod(phi, 2 * jnp.pi), jnp.sum(vel * e_theta, -1), jnp.sum(vel * e_phi, -1)


def chart_theta(pos, radius, flat: bool):
    """Polar angle theta and the unit vector e_theta at embedded positions (the walls are parallels)."""
    if flat:
        theta = jnp.pi / 2 - pos[..., 1] / radius
        e_theta = jnp.broadcast_to(jnp.array([0.0, -1.0, 0.0], pos.dtype), pos.shape)
        return theta, e_theta
    theta, _ = angles_of(pos)
    e_theta, _ = frame_of(pos)
    return theta, e_theta


def height(pos, radius, flat: bool):
    """Height along gravity's axis [d]: z = R cos(theta) on the sphere, y on the strip."""
    return pos[..., 1] if flat else radius * pos[..., 2]


def up_tangent(pos, flat: bool):
    """Tangential part of the 'up' unit vector (z on the sphere, y on the strip): z - (z.n) n."""
    if flat:
        return jnp.broadcast_to(jnp.array([0.0, 1.0, 0.0], pos.dtype), pos.shape)
    z = jnp.array([0.0, 0.0, 1.0], pos.dtype)
    return z - pos[..., 2:3] * pos


def pair_geometry(pos_i, pos_j, radius, flat: bool):
    """Geodesic distance s_ij [d] and the unit vectors of a pair, broadcast over leading axes.

    Returns (s, t_ij, t_ji, b):
      s     = R atan2(|n_i x n_j|, n_i . n_j)  (atan2: exact for nearby and for near-antipodal points)
      t_ij  = unit tangent at i pointing to j, t_ji the same at j
      b     = n_i x n_j / |n_i x n_j|, normal to the great circle through i and j: the tangent perpendicular
              to t_ij at i *and* to t_ji at j (its own parallel transport along that geodesic)
    On the strip: minimum-image separation along the periodic x, t_ji = -t_ij, b = z x t_ij.
    All are finite with finite gradients for coincident points (s = 0, vectors 0).
    """
    if flat:
        period = 2 * jnp.pi * radius
        delta = pos_j - pos_i
        dx = delta[..., 0] - period * jnp.round(delta[..., 0] / period)
        delta = jnp.stack([dx, delta[..., 1], jnp.zeros_like(dx)], axis=-1)
        s = safe_norm(delta)
        t_ij = _safe_divide(delta, s)
        b = jnp.stack([-t_ij[..., 1], t_ij[..., 0], jnp.zeros_like(dx)], axis=-1)
        return s, t_ij, -t_ij, b
    cross = jnp.cross(pos_i, pos_j)
    sin_angle = safe_norm(cross)
    cos_angle = jnp.sum(pos_i * pos_j, axis=-1)
    s = radius * jnp.arctan2(sin_angle, cos_angle)
    b = _safe_divide(cross, sin_angle)
    t_ij = jnp.cross(b, pos_i)
    t_ji = jnp.cross(pos_j, b)
    return s, t_ij, t_ji, b


def geodesic_distance(theta_a, phi_a, theta_b, phi_b, radius):
    """Great-circle distance R atan2(|n_a x n_b|, n_a . n_b) between two chart points [d]."""
    n_a, _, _ = spherical_frame(theta_a, phi_a)
    n_b, _, _ = spherical_frame(theta_b, phi_b)
    return pair_geometry(n_a, n_b, radius, False)[0]


# --- jax-md spaces on (theta, phi) positions -------------------------------------------------------------

def sphere_space(radius):
    """jax-md ``(displacement_fn, shift_fn)`` for the sphere of radius R on (theta, phi) positions.

    displacement_fn(Ra, Rb) = log_Rb(Ra) on (e_theta, e_phi) at Rb [d]; |.| = geodesic distance.
    shift_fn(Rb, dR) = exp_Rb(dR): move a distance |dR| along the great circle leaving Rb along dR.
    ``radius`` may be a traced value; extra keyword arguments (jax-md passes ``t=...``) are ignored.
    """

    def displacement_fn(Ra, Rb, **unused_kwargs):
        n_a, _, _ = spherical_frame(Ra[..., 0], Ra[..., 1])
        n_b, e_theta, e_phi = spherical_frame(Rb[..., 0], Rb[..., 1])
        s, t_ba, _, _ = pair_geometry(n_b, n_a, radius, False)
        return s[..., None] * jnp.stack([jnp.sum(t_ba * e_theta, -1), jnp.sum(t_ba * e_phi, -1)], -1)

    def shift_fn(Rb, dR, **unused_kwargs):
        n, e_theta, e_phi = spherical_frame(Rb[..., 0], Rb[..., 1])
        tangent = dR[..., 0:1] * e_theta + dR[..., 1:2] * e_phi
        length = safe_norm(tangent)
        direction = _safe_divide(tangent, length)
        angle = (length / radius)[..., None]
        moved = n * jnp.cos(angle) + direction * jnp.sin(angle)
        theta, phi = angles_of(moved)
        return jnp.stack([theta, jnp.mod(phi, 2 * jnp.pi)], -1)

    return displacement_fn, shift_fn


def strip_space(radius):
    """jax-md ``(displacement_fn, shift_fn)`` for the flat strip, in the same (theta, phi) chart.

    x = R phi is periodic with length 2 pi R, y = R (pi/2 - theta); displacements are on (e_theta, e_phi)
    = (-y, x), so code written for :func:`sphere_space` runs unchanged on the strip.
    """

    def displacement_fn(Ra, Rb, **unused_kwargs):
        pa, _ = to_embedded(Ra[..., 0], Ra[..., 1], Ra[..., 0] * 0, Ra[..., 0] * 0, radius, True)
        pb, _ = to_embedded(Rb[..., 0], Rb[..., 1], Rb[..., 0] * 0, Rb[..., 0] * 0, radius, True)
        s, t_ba, _, _ = pair_geometry(pb, pa, radius, True)
        return s[..., None] * jnp.stack([-t_ba[..., 1], t_ba[..., 0]], -1)

    def shift_fn(Rb, dR, **unused_kwargs):
        theta = Rb[..., 0] + dR[..., 0] / radius
        phi = jnp.mod(Rb[..., 1] + dR[..., 1] / radius, 2 * jnp.pi)
        return jnp.stack([theta, phi], -1)

    return displacement_fn, shift_fn
