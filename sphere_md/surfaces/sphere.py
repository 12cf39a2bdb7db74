"""The sphere of radius R (the paper's band lives on it): embedding, frames, geodesics, the drift, the chart.

Positions are stored in the chart (theta, phi) (polar angle from the north pole, longitude); the forces and the
geodesic integrator work on the embedding, where the geometry is exact and free of coordinate singularities:
the unit normal n = (sin t cos p, sin t sin p, cos t) (the disk centre is R n) and the tangent velocity
v = v_theta e_theta + v_phi e_phi in R^3, with e_theta = (cos t cos p, cos t sin p, -sin t),
e_phi = (-sin p, cos p, 0) (physics.md section 1).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from sphere_md._pytree import dataclass, static_field
from sphere_md.backend import arctan2
from sphere_md.surfaces.base import Surface, array_module
from sphere_md.surfaces.sphere_geometry import (  # noqa: F401  (the kernels, re-exported)
    angles_of,
    frame_of,
    geodesic_drift,
    sphere_pair_geometry,
    sphere_space,
    spherical_frame,
)


@dataclass
class Sphere(Surface):
    """The sphere of radius ``radius`` [d] (a traced leaf), embedded as unit normals n (the centre is R n)."""

    radius: jnp.ndarray = 10.0
    # a static field, so that the pytree structures of two surfaces differ: jax 0.10.1 compares custom nodes'
    # structures without their classes (tree_structure(Sphere(1)) == tree_structure(Strip(1)) is True while their
    # hashes differ), so a jitted function taking surfaces could, at a hash-bucket collision, run one surface's
    # program on another's positions (seen: tests/test_analysis.py's strip g(s) ~ 0 in ~1 of 10 processes)
    name: str = static_field(default="band")
    description = "the paper's band of the sphere between two parallels"
    curved = True
    walls = True

    # --- chart <-> embedding ----------------------------------------------------------------------------
    def embed(self, theta, phi, v_theta, v_phi):
        """(theta, phi, v_theta, v_phi) -> (n, v) each (..., 3): n the unit normal, v = v_theta e_theta + v_phi e_phi."""
        n, e_theta, e_phi = spherical_frame(theta, phi)
        return n, v_theta[..., None] * e_theta + v_phi[..., None] * e_phi

    def chart(self, pos, vel):
        """Inverse of :meth:`embed`: (theta, phi, v_theta, v_phi); phi in [0, 2 pi)."""
        theta, phi = angles_of(pos)
        e_theta, e_phi = frame_of(pos)
        return theta, jnp.mod(phi, 2 * jnp.pi), jnp.sum(vel * e_theta, -1), jnp.sum(vel * e_phi, -1)

    def polar_angle(self, pos):
        """theta and the unit vector e_theta at unit normals (the parallels are levels of theta)."""
        # angles_of and frame_of, fused for the unit normals of the embedding (rho = |(x, y)| = sin theta once)
        rho = jnp.sqrt(pos[..., 0] * pos[..., 0] + pos[..., 1] * pos[..., 1])
        theta = arctan2(rho, pos[..., 2])
        z_over_rho = pos[..., 2] / jnp.where(rho > 0, rho, 1.0)
        e_theta = jnp.stack([z_over_rho * pos[..., 0], z_over_rho * pos[..., 1], -rho], axis=-1)
        return theta, e_theta

    def polar_level(self, pos):
        """A coordinate that decreases with theta, cheap from the embedding: z = cos(theta) [-]."""
        return pos[..., 2]

    def level_of_polar(self, theta, offset=0.0):
        """:meth:`polar_level` at the polar angle theta + offset (clamped at the south pole)."""
        return jnp.cos(jnp.minimum(theta + offset, jnp.pi))

    def along_parallel(self, pos):
        """e_phi at unit normals."""
        return frame_of(pos)[1]

    def frame(self, pos):
        """(e_theta, e_phi) at unit normals."""
        return frame_of(pos)

    def cell_angles(self, pos):
        """(theta, phi) of unit normals by the vectorised arctan2 (the neighbor list's cells; a cell index may
        differ from jnp.arctan2's in the last ulp at a cell boundary, which the cells' safety factor covers)."""
        rho = jnp.sqrt(pos[..., 0] * pos[..., 0] + pos[..., 1] * pos[..., 1])
        return arctan2(rho, pos[..., 2]), arctan2(pos[..., 1], pos[..., 0])

    # --- gravity --------------------------------------------------------------------------------------------
    def height(self, pos):
        """Height along gravity's axis z = R cos(theta) [d]."""
        return self.radius * pos[..., 2]

    def up_tangent(self, pos):
        """Tangential part of the 'up' unit vector z: z - (z . n) n."""
        z = jnp.array([0.0, 0.0, 1.0], pos.dtype)
        return z - pos[..., 2:3] * pos

    # --- pairs ----------------------------------------------------------------------------------------------
    def pair_geometry(self, pos_i, pos_j):
        """(s, t_ij, t_ji, b) of pairs (:func:`sphere_pair_geometry`)."""
        return sphere_pair_geometry(pos_i, pos_j, self.radius)

    def lever_arm(self, s):
        """l = R tan(s / 2R) [d]: the distance from a disk's centre to the contact point along the geodesic's
        tangent where the two tangent planes meet (sphere_md.rotation)."""
        return self.radius * jnp.tan(0.5 * s / self.radius)

    def squared_chord(self, pos_i, pos_j):
        """|n_i - n_j|^2 of unit normals [-]."""
        delta = pos_j - pos_i
        return jnp.sum(delta * delta, axis=-1)

    def chord_threshold(self, distance, dtype, widen: bool):
        """The squared chord of unit normals equivalent to the geodesic ``distance`` [d], moved by round-off.

        s = 2 R asin(chord / 2) grows with the chord: s < distance <=> chord^2 < (2 sin(distance / 2R))^2 (every
        pair when distance >= pi R).  The relative error of a squared chord of nearby points is ~ eps R /
        distance: the threshold moves outward when ``widen`` (a neighbour is never lost), inward otherwise.
        """
        eps = float(jnp.finfo(dtype).eps)
        sign = 1.0 if widen else -1.0
        half_angle = jnp.minimum(0.5 * distance / self.radius, 0.5 * jnp.pi)
        chord = 2.0 * jnp.sin(half_angle)
        tolerance = 64 * eps * jnp.maximum(1.0, self.radius / distance)
        return jnp.where(half_angle >= 0.5 * jnp.pi, 5.0 if widen else 4.0, chord * chord * (1.0 + sign * tolerance))

    @property
    def chord_scale(self):
        """Chord lengths of unit normals times this are lengths [d] (to first order in chord / 2)."""
        return self.radius

    # --- motion ---------------------------------------------------------------------------------------------
    def drift(self, pos, vel, accel, dt):
        """Free flight along the great circle of each velocity for dt (:func:`geodesic_drift`)."""
        return geodesic_drift(pos, vel, accel, self.radius, dt)

    # --- Gear's generalized coordinates q = (theta, phi) -------------------------------------------------------
    def generalized(self, theta, phi, v_theta, v_phi):
        """(q, q') = ((theta, phi), (v_theta / R, v_phi / (R sin theta))), each (..., 2)."""
        q = jnp.stack([theta, phi], -1)
        rate = jnp.stack([v_theta / self.radius, v_phi / (self.radius * jnp.sin(theta))], -1)
        return q, rate

    def from_generalized(self, q, q_dot):
        """(q, q') -> (n, v, (e_theta, e_phi)): v = R theta' e_theta + R sin(theta) phi' e_phi."""
        theta = q[..., 0]
        n, e_theta, e_phi = spherical_frame(theta, q[..., 1])
        v_theta = self.radius * q_dot[..., 0]
        v_phi = self.radius * jnp.sin(theta) * q_dot[..., 1]
        return n, v_theta[..., None] * e_theta + v_phi[..., None] * e_phi, (e_theta, e_phi)

    def generalized_acceleration(self, q, q_dot, force, mass, frame, christoffel: bool = True):
        """q'' of the geodesic equation with a tangent force (N, 3):
        theta'' = sin cos phi'^2 + F_theta / (m R), phi'' = -2 cot(theta) theta' phi' + F_phi / (m R sin theta)
        (``christoffel=False``: without the connection terms, the no-connection ablation)."""
        e_theta, e_phi = frame
        theta = q[..., 0]
        sin_t, cos_t = jnp.sin(theta), jnp.cos(theta)
        theta_dot, phi_dot = q_dot[..., 0], q_dot[..., 1]
        m_r = mass * self.radius
        theta_dd = jnp.sum(force * e_theta, -1) / m_r
        phi_dd = jnp.sum(force * e_phi, -1) / (m_r * sin_t)
        if christoffel:
            theta_dd = theta_dd + sin_t * cos_t * phi_dot**2
            phi_dd = phi_dd - 2.0 * (cos_t / sin_t) * theta_dot * phi_dot
        return jnp.stack([theta_dd, phi_dd], -1)

    def chart_of_generalized(self, q, q_dot):
        """(q, q') -> (theta, phi, v_theta, v_phi), phi in [0, 2 pi)."""
        theta = q[..., 0]
        return (theta, jnp.mod(q[..., 1], 2 * jnp.pi), self.radius * q_dot[..., 0],
                self.radius * jnp.sin(theta) * q_dot[..., 1])

    def wrap_generalized(self, q):
        """phi into [0, 2 pi): the periodic generalized coordinate."""
        return q.at[..., 1].set(jnp.mod(q[..., 1], 2 * jnp.pi))

    # --- lengths, areas, momenta ----------------------------------------------------------------------------
    def axis_lever(self, theta):
        """Distance rho = R sin(theta) to the z axis [d] (L_z = sum m rho v_phi)."""
        xp = array_module(self.radius, theta)
        return self.radius * xp.sin(theta)

    def spin_axis_component(self, pos):
        """n . z of each disk: the part of its spin I omega n that counts in L_z."""
        return pos[..., 2]

    def zone_area(self, latitude):
        """Area of the band between latitudes -L and +L, the spherical zone 4 pi R^2 sin(L) [d^2]."""
        xp = array_module(self.radius, latitude)
        return 4.0 * xp.pi * self.radius**2 * xp.sin(latitude)

    def zone_height(self, latitude):
        """The band's extent along gravity, 2 R sin(L) [d]."""
        xp = array_module(self.radius, latitude)
        return 2.0 * self.radius * xp.sin(latitude)

    def parallel_length(self, theta):
        """Length of the parallel at polar angle theta, 2 pi R sin(theta) [d]."""
        xp = array_module(self.radius, theta)
        return 2.0 * xp.pi * self.radius * xp.sin(theta)

    def space(self):
        """The jax-md (displacement_fn, shift_fn) pair on (theta, phi) positions (:func:`sphere_space`)."""
        return sphere_space(self.radius)

    def lame_coefficients(self, theta):
        """(h_theta, h_phi) = (R, R sin theta) [d]: ds^2 = h_theta^2 dtheta^2 + h_phi^2 dphi^2, so a force's
        (e_theta, e_phi) components are -(dU/dtheta / h_theta, dU/dphi / h_phi)."""
        return self.radius, self.radius * jnp.sin(theta)


    # --- host side (numpy): analysis --------------------------------------------------------------------------
    #: units of an angular velocity about the axis of L_z
    angular_velocity_units = "sqrt(g / d)"

    def host_close_pairs(self, pos, cutoff):
        """Unordered pairs (i < j) whose geodesic distance may be <= cutoff: a k-d tree on the chords
        |R n_i - R n_j| <= s_ij (no close pair is missed)."""
        return cKDTree(float(self.radius) * pos).query_pairs(r=cutoff, output_type="ndarray")

    def host_delaunay_edges(self, pos):
        """Edges (E, 2) of the Delaunay triangulation (each twice at most, any order): the convex hull of the
        unit normals is the spherical Delaunay triangulation (the dual of scipy.spatial.SphericalVoronoi)."""
        simplices = ConvexHull(pos).simplices
        return np.concatenate([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [0, 2]]])

    def host_uniform_level(self, theta):
        """The coordinate uniform-by-area centres are uniform in, at polar angle theta: z = cos(theta)."""
        return np.cos(theta)

    def host_level_area(self, lo, hi):
        """Area between two levels of :meth:`host_uniform_level`, 2 pi R^2 (hi - lo) [d^2]."""
        return 2 * np.pi * float(self.radius) ** 2 * (hi - lo)

    def host_circle_levels(self, theta, s):
        """The geodesic circle of radius s about a centre at polar angle theta, in the uniform level: it is
        z = centre + spread cos(psi) with centre = cos(alpha) z_i, spread = sin(alpha) rho_i (alpha = s / R), of
        full length 2 pi R sin(alpha).  Returns (centre, spread, full length [d]), broadcast over theta and s."""
        radius = float(self.radius)
        alpha = s / radius
        z, rho = np.cos(theta), np.sin(theta)
        return np.cos(alpha) * z, np.sin(alpha) * rho, 2 * np.pi * radius * np.sin(alpha)

    def host_contact_frame(self, pos_i, pos_j, t_ij, frame):
        """(direction of the chord from i to j, e_theta, e_phi at the pair's geodesic midpoint): the frame a
        contact's force and branch vector are resolved in (``frame`` is the jitted :meth:`frame`)."""
        chord = pos_j - pos_i
        mid = pos_i + pos_j
        e_theta, e_phi = frame(mid / np.linalg.norm(mid, axis=-1, keepdims=True))
        return chord / np.linalg.norm(chord, axis=-1, keepdims=True), e_theta, e_phi

    # --- host side (numpy): placement and files -----------------------------------------------------------
    def placement_region(self, half):
        """The host-side sampler and mover of placement in |theta - pi/2| <= half (sphere_md.initial)."""
        return SphereBandRegion(float(self.radius), half)

    def host_embedding(self, theta, phi, v_theta=None, v_phi=None):
        """numpy (positions [d], velocities or None, orientations (N, 4), w first) in 3D, for files and viewers.

        The orientation turns z onto n: axis z x n, half-angle form q = (1 + n_z, -n_y, n_x, 0) / norm (n != -z).
        """
        radius = float(self.radius)
        st, ct, sp, cp = np.sin(theta), np.cos(theta), np.sin(phi), np.cos(phi)
        n = np.stack([st * cp, st * sp, ct], -1)
        vel = None
        if v_theta is not None:
            e_theta = np.stack([ct * cp, ct * sp, -st], -1)
            e_phi = np.stack([-sp, cp, np.zeros_like(sp)], -1)
            vel = v_theta[:, None] * e_theta + v_phi[:, None] * e_phi
        q = np.stack([1.0 + n[:, 2], -n[:, 1], n[:, 0], np.zeros_like(ct)], -1)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        return radius * n, vel, q

    def host_box(self, band_width, d_max):
        """(GSD box [Lx, Ly, Lz, xy, xz, yz], dimensions) holding the embedded disks."""
        side = 2 * float(self.radius) + 2 * d_max
        return [side, side, side, 0.0, 0.0, 0.0], 3


class SphereBandRegion:
    """Unit normals n (N, 3) of centres in the band |theta - pi/2| <= half (scalar or per disk); arcs in d.

    The host-side geometry of placement (sphere_md.initial): sampling uniform by area, chart maps, k-d tree
    points, pair geometry, and a mover that keeps each centre in its part of the band.
    """

    def __init__(self, radius, half):
        self.radius = radius
        if np.ndim(half) == 0:
            self.z_lo, self.z_hi = math.cos(np.pi / 2 + half), math.cos(np.pi / 2 - half)
        else:  # one bound per disk (polydisperse: margin d_i / 2R)
            self.z_lo, self.z_hi = np.cos(np.pi / 2 + half), np.cos(np.pi / 2 - half)

    def sample_theta(self, rng, half, n):
        """Polar angles uniform by area in |theta - pi/2| <= half: z = cos(theta) uniform."""
        return np.arccos(rng.uniform(np.cos(np.pi / 2 + half), np.cos(np.pi / 2 - half), n))

    def points(self, theta, phi):
        return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)

    def chart(self, x):
        return np.arctan2(np.hypot(x[:, 0], x[:, 1]), x[:, 2]), np.mod(np.arctan2(x[:, 1], x[:, 0]), 2 * np.pi)

    def chord_points(self, x):
        return self.radius * x

    def pairs(self, x, i, j):
        """Geodesic distance s and unit tangents t_ij (at i, to j), t_ji (at j, to i) of the pairs."""
        cross = np.cross(x[i], x[j])
        sin_a = np.sqrt(np.sum(cross * cross, -1))
        s = self.radius * np.arctan2(sin_a, np.sum(x[i] * x[j], -1))
        b = cross / np.maximum(sin_a, 1e-300)[:, None]
        return s, np.cross(b, x[i]), np.cross(x[j], b)

    def move(self, x, v, dt):
        """x += v dt along the tangent plane (renormalised), clipped into the band; v kept tangent."""
        x = x + (dt / self.radius) * v
        x /= np.linalg.norm(x, axis=-1, keepdims=True)
        z = np.clip(x[:, 2], self.z_lo, self.z_hi)
        out = z != x[:, 2]
        if np.any(out):
            scale = np.sqrt(np.maximum(1 - z[out] ** 2, 0.0)) / np.hypot(x[out, 0], x[out, 1])
            x[out, 0] *= scale
            x[out, 1] *= scale
            x[out, 2] = z[out]
            v[out] -= np.sum(v[out] * _meridian(x[out]), -1, keepdims=True) * _meridian(x[out])
        v -= np.sum(v * x, -1, keepdims=True) * x
        return x, v

    def displacement(self, x, ref):
        return self.radius * np.linalg.norm(x - ref, axis=-1)


def _meridian(x):
    """Unit e_theta at unit normals x (away from the poles)."""
    rho = np.hypot(x[:, 0], x[:, 1])
    return np.stack([x[:, 2] * x[:, 0] / rho, x[:, 2] * x[:, 1] / rho, -rho], -1)
