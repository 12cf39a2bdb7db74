"""The sphere's geometry as pure functions: the frame (e_theta, e_phi, n), the chart angles of a unit normal, the
pair geometry (geodesic distance and the tangents at both ends), the geodesic drift with parallel transport, and the
jax-md (displacement_fn, shift_fn) pair on (theta, phi).  :class:`sphere_md.surfaces.sphere.Sphere` is built on
them; the equations are in its module docstring and physics.md section 1.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sphere_md.backend import arctan2, safe_divide, safe_norm, sincos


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
    # jnp.arctan2 (correctly rounded in float64), not the faster backend.arctan2: this is the chart conversion
    # (records, rebuilds, the exp map), not per-step work, and nearby chart points keep every bit.
    return jnp.arctan2(rho, n[..., 2]), jnp.arctan2(n[..., 1], n[..., 0])


def frame_of(n):
    """(e_theta, e_phi) at the point n of the unit sphere, from n itself (no trigonometric round trip)."""
    rho = jnp.hypot(n[..., 0], n[..., 1])
    inv_rho = 1.0 / jnp.where(rho > 0, rho, 1.0)
    cos_phi, sin_phi = n[..., 0] * inv_rho, n[..., 1] * inv_rho
    e_theta = jnp.stack([n[..., 2] * cos_phi, n[..., 2] * sin_phi, -rho], axis=-1)
    e_phi = jnp.stack([-sin_phi, cos_phi, jnp.zeros_like(rho)], axis=-1)
    return e_theta, e_phi


def sphere_pair_geometry(pos_i, pos_j, radius):
    """Geodesic distance s_ij [d] and the unit vectors of a pair of unit normals, broadcast over leading axes.

    Returns (s, t_ij, t_ji, b):
      s     = R atan2(|n_i x n_j|, n_i . n_j)  (atan2: exact for nearby and for near-antipodal points)
      t_ij  = unit tangent at i pointing to j, t_ji the same at j
      b     = n_i x n_j / |n_i x n_j|, normal to the great circle through i and j: the tangent perpendicular
              to t_ij at i *and* to t_ji at j (its own parallel transport along that geodesic)
    All are finite with finite gradients for coincident points (s = 0, vectors 0).

    Evaluated from the difference D = n_j - n_i (for unit normals): n_i x n_j = n_i x D, n_i . n_j = 1 - h
    with h = |D|^2 / 2, and t_ij = b x n_i = (n_j - (n_i . n_j) n_i) / sin = (D + h n_i) / |n_i x D|,
    t_ji = (h n_j - D) / |n_i x D|.  The same values as the cross products of n_i and n_j, with two cross
    products fewer per pair and no cancellation (n_i x n_j of nearby points loses ~ -log2(s / R) bits).
    """
    delta = pos_j - pos_i
    cross = jnp.cross(pos_i, delta)
    sin_angle = safe_norm(cross)
    h = 0.5 * jnp.sum(delta * delta, axis=-1)
    s = radius * arctan2(sin_angle, 1.0 - h)
    positive = sin_angle > 0
    inv_sin = jnp.where(positive, 1.0 / jnp.where(positive, sin_angle, 1.0), 0.0)[..., None]
    b = cross * inv_sin
    t_ij = (delta + h[..., None] * pos_i) * inv_sin
    t_ji = (h[..., None] * pos_j - delta) * inv_sin
    return s, t_ij, t_ji, b


def geodesic_drift(n, v, a, radius, dt):
    """Move n along the great circle of its velocity for a time dt; transport v and a with it.

    n(t) = n cos(w t) + v_hat sin(w t) with w = |v| / R, v(t) = |v| (v_hat cos(w t) - n sin(w t)); a tangent
    vector a splits into (a . v_hat) v_hat, which turns with the geodesic, and the rest, which is constant.
    n is renormalised and v, a re-projected on the tangent plane (only round-off is removed).
    """
    speed = safe_norm(v)
    direction = v * jnp.where(speed > 0, 1.0 / jnp.where(speed > 0, speed, 1.0), 0.0)[..., None]
    cos_a, sin_a = sincos(speed * dt / radius)
    # Materialised once (where the compiler keeps barriers: sphere_md.simulation.advance on the CPU): XLA's CPU
    # fusion would otherwise recompute the series in each of the nine output components.
    speed, cos_a, sin_a = jax.lax.optimization_barrier((speed, cos_a, sin_a))
    cos_a, sin_a = cos_a[..., None], sin_a[..., None]
    new_direction = direction * cos_a - n * sin_a
    n_new = n * cos_a + direction * sin_a
    n_new = n_new / jnp.linalg.norm(n_new, axis=-1, keepdims=True)
    v_new = speed[..., None] * new_direction
    a_along = jnp.sum(a * direction, -1, keepdims=True)
    a_new = a + a_along * (new_direction - direction)

    def project(x):
        return x - jnp.sum(x * n_new, -1, keepdims=True) * n_new

    return n_new, project(v_new), project(a_new)


def sphere_space(radius):
    """jax-md ``(displacement_fn, shift_fn)`` for the sphere of radius R on (theta, phi) positions.

    displacement_fn(Ra, Rb) = log_Rb(Ra) on (e_theta, e_phi) at Rb [d]; |.| = geodesic distance.
    shift_fn(Rb, dR) = exp_Rb(dR): move a distance |dR| along the great circle leaving Rb along dR.
    ``radius`` may be a traced value; extra keyword arguments (jax-md passes ``t=...``) are ignored.
    """

    def displacement_fn(Ra, Rb, **unused_kwargs):
        n_a, _, _ = spherical_frame(Ra[..., 0], Ra[..., 1])
        n_b, e_theta, e_phi = spherical_frame(Rb[..., 0], Rb[..., 1])
        s, t_ba, _, _ = sphere_pair_geometry(n_b, n_a, radius)
        return s[..., None] * jnp.stack([jnp.sum(t_ba * e_theta, -1), jnp.sum(t_ba * e_phi, -1)], -1)

    def shift_fn(Rb, dR, **unused_kwargs):
        n, e_theta, e_phi = spherical_frame(Rb[..., 0], Rb[..., 1])
        tangent = dR[..., 0:1] * e_theta + dR[..., 1:2] * e_phi
        length = safe_norm(tangent)
        direction = safe_divide(tangent, length)
        angle = (length / radius)[..., None]
        moved = n * jnp.cos(angle) + direction * jnp.sin(angle)
        theta, phi = angles_of(moved)
        return jnp.stack([theta, jnp.mod(phi, 2 * jnp.pi)], -1)

    return displacement_fn, shift_fn
