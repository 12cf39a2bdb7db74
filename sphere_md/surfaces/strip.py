"""The flat strip: the R -> infinity limit of the band at fixed width, periodic along the band.

The chart (theta, phi) of the sphere is kept so that every State, file and option means the same thing: the
point is (x, y, 0) with x = R phi (periodic, length 2 pi R) and y = R (pi/2 - theta), so e_theta = -y_hat,
e_phi = x_hat and gravity acts along -y.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from scipy.spatial import Delaunay, cKDTree

from sphere_md._pytree import dataclass, static_field
from sphere_md.backend import safe_divide, safe_norm
from sphere_md.surfaces.base import Surface, array_module


def strip_pair_geometry(pos_i, pos_j, radius):
    """(s, t_ij, t_ji, b) of pairs on the strip: the minimum-image separation along the periodic x,
    t_ji = -t_ij, b = z x t_ij (the flat limit of the sphere's, same conventions)."""
    period = 2 * jnp.pi * radius
    delta = pos_j - pos_i
    dx = delta[..., 0] - period * jnp.round(delta[..., 0] / period)
    delta = jnp.stack([dx, delta[..., 1], jnp.zeros_like(dx)], axis=-1)
    s = safe_norm(delta)
    t_ij = safe_divide(delta, s)
    b = jnp.stack([-t_ij[..., 1], t_ij[..., 0], jnp.zeros_like(dx)], axis=-1)
    return s, t_ij, -t_ij, b


def _embed(theta, phi, v_theta, v_phi, radius):
    zeros = jnp.zeros_like(theta)
    pos = jnp.stack([radius * phi, radius * (jnp.pi / 2 - theta), zeros], axis=-1)
    vel = jnp.stack([v_phi, -v_theta, zeros], axis=-1)
    return pos, vel


def strip_space(radius):
    """jax-md ``(displacement_fn, shift_fn)`` for the flat strip, in the same (theta, phi) chart.

    x = R phi is periodic with length 2 pi R, y = R (pi/2 - theta); displacements are on (e_theta, e_phi)
    = (-y, x), so code written for the sphere's space runs unchanged on the strip.
    """

    def displacement_fn(Ra, Rb, **unused_kwargs):
        pa, _ = _embed(Ra[..., 0], Ra[..., 1], Ra[..., 0] * 0, Ra[..., 0] * 0, radius)
        pb, _ = _embed(Rb[..., 0], Rb[..., 1], Rb[..., 0] * 0, Rb[..., 0] * 0, radius)
        s, t_ba, _, _ = strip_pair_geometry(pb, pa, radius)
        return s[..., None] * jnp.stack([-t_ba[..., 1], t_ba[..., 0]], -1)

    def shift_fn(Rb, dR, **unused_kwargs):
        theta = Rb[..., 0] + dR[..., 0] / radius
        phi = jnp.mod(Rb[..., 1] + dR[..., 1] / radius, 2 * jnp.pi)
        return jnp.stack([theta, phi], -1)

    return displacement_fn, shift_fn


def _constant(vector, pos):
    return jnp.broadcast_to(jnp.array(vector, pos.dtype), pos.shape)


@dataclass
class Strip(Surface):
    """The strip of length 2 pi R along x (periodic) [d]; ``radius`` (a traced leaf) sets the length only."""

    radius: jnp.ndarray = 10.0
    name: str = static_field(default="strip")      # part of the structure (sphere_md.surfaces.sphere.Sphere)
    description = "its flat limit, periodic along the band, = --flat"
    curved = False
    walls = True

    def embed(self, theta, phi, v_theta, v_phi):
        """(theta, phi, v_theta, v_phi) -> ((x, y, 0), (v_phi, -v_theta, 0))."""
        return _embed(theta, phi, v_theta, v_phi, self.radius)

    def chart(self, pos, vel):
        """Inverse of :meth:`embed`: (theta, phi, v_theta, v_phi); phi in [0, 2 pi)."""
        phi = jnp.mod(pos[..., 0] / self.radius, 2 * jnp.pi)
        theta = jnp.pi / 2 - pos[..., 1] / self.radius
        return theta, phi, -vel[..., 1], vel[..., 0]

    def polar_angle(self, pos):
        """theta = pi/2 - y / R and e_theta = -y_hat."""
        return jnp.pi / 2 - pos[..., 1] / self.radius, _constant([0.0, -1.0, 0.0], pos)

    def polar_level(self, pos):
        """A coordinate that decreases with theta: y [d]."""
        return pos[..., 1]

    def level_of_polar(self, theta, offset=0.0):
        """:meth:`polar_level` at the chart level theta + offset, R (pi/2 - theta - offset) [d]."""
        return self.radius * (jnp.pi / 2 - theta - offset)

    def along_parallel(self, pos):
        """e_phi = x_hat."""
        return _constant([1.0, 0.0, 0.0], pos)

    def frame(self, pos):
        """(e_theta, e_phi) = (-y_hat, x_hat)."""
        return _constant([0.0, -1.0, 0.0], pos), _constant([1.0, 0.0, 0.0], pos)

    def cell_angles(self, pos):
        """(theta, phi) = (pi/2 - y / R, x / R)."""
        return jnp.pi / 2 - pos[..., 1] / self.radius, pos[..., 0] / self.radius

    def height(self, pos):
        """Height along gravity's axis, y [d]."""
        return pos[..., 1]

    def up_tangent(self, pos):
        """'Up' is y_hat, tangent everywhere."""
        return _constant([0.0, 1.0, 0.0], pos)

    def pair_geometry(self, pos_i, pos_j):
        """(s, t_ij, t_ji, b) of pairs (:func:`strip_pair_geometry`)."""
        return strip_pair_geometry(pos_i, pos_j, self.radius)

    def lever_arm(self, s):
        """s / 2 [d]: the contact point half way between the centres."""
        return 0.5 * s

    def squared_chord(self, pos_i, pos_j):
        """The squared minimum-image distance (x periodic) [d^2]."""
        delta = pos_j - pos_i
        period = 2 * jnp.pi * self.radius
        dx = delta[..., 0] - period * jnp.round(delta[..., 0] / period)
        return dx * dx + delta[..., 1] * delta[..., 1]

    def chord_threshold(self, distance, dtype, widen: bool):
        """distance^2, moved outward (``widen``) or inward by 64 ulps [d^2]."""
        eps = float(jnp.finfo(dtype).eps)
        sign = 1.0 if widen else -1.0
        return distance * distance * (1.0 + sign * 64 * eps)

    @property
    def chord_scale(self):
        """Distances are lengths already."""
        return 1.0

    def drift(self, pos, vel, accel, dt):
        """The straight line for dt, x wrapped into [0, 2 pi R); vel and accel unchanged."""
        period = 2 * jnp.pi * self.radius
        pos = pos + dt * vel
        return pos.at[..., 0].set(jnp.mod(pos[..., 0], period)), vel, accel

    # --- Gear's generalized coordinates q = (x, y) --------------------------------------------------------------
    def generalized(self, theta, phi, v_theta, v_phi):
        """(q, q') = ((x, y), (v_x, v_y))."""
        q = jnp.stack([self.radius * phi, self.radius * (jnp.pi / 2 - theta)], -1)
        return q, jnp.stack([v_phi, -v_theta], -1)

    def from_generalized(self, q, q_dot):
        """(q, q') -> ((x, y, 0), (x', y', 0), None): no frame is needed on the plane."""
        zeros = jnp.zeros_like(q[..., 0])
        pos = jnp.stack([q[..., 0], q[..., 1], zeros], -1)
        vel = jnp.stack([q_dot[..., 0], q_dot[..., 1], zeros], -1)
        return pos, vel, None

    def generalized_acceleration(self, q, q_dot, force, mass, frame, christoffel: bool = True):
        """(x'', y'') = (F_x, F_y) / m: the plane has no connection terms."""
        return force[..., :2] / mass[..., None]

    def chart_of_generalized(self, q, q_dot):
        """(q, q') -> (theta, phi, v_theta, v_phi), phi in [0, 2 pi)."""
        phi = jnp.mod(q[..., 0] / self.radius, 2 * jnp.pi)
        theta = jnp.pi / 2 - q[..., 1] / self.radius
        return theta, phi, -q_dot[..., 1], q_dot[..., 0]

    def wrap_generalized(self, q):
        """x into [0, 2 pi R)."""
        return q.at[..., 0].set(jnp.mod(q[..., 0], 2 * jnp.pi * self.radius))

    def axis_lever(self, theta):
        """1: on the strip "L_z" is the momentum along the band, P_x = sum m v_x."""
        xp = array_module(self.radius, theta)
        return xp.ones_like(theta)

    def spin_axis_component(self, pos):
        """0: spins are not part of P_x."""
        return jnp.zeros_like(pos[..., 2])

    def zone_area(self, latitude):
        """Area of the strip of width 2 R L, 2 pi R x 2 R L [d^2]."""
        xp = array_module(self.radius, latitude)
        return 2.0 * xp.pi * self.radius * (2.0 * self.radius * latitude)

    def zone_height(self, latitude):
        """The strip's extent along gravity, 2 R L [d]."""
        array_module(self.radius, latitude)
        return 2.0 * self.radius * latitude

    def parallel_length(self, theta):
        """2 pi R at every level [d]."""
        xp = array_module(self.radius, theta)
        return 2.0 * xp.pi * self.radius * xp.ones_like(theta)

    def space(self):
        """The jax-md (displacement_fn, shift_fn) pair on (theta, phi) positions (:func:`strip_space`)."""
        return strip_space(self.radius)

    def lame_coefficients(self, theta):
        """(h_theta, h_phi) = (R, R) [d]: the chart is a uniform scaling of (x, y)."""
        return self.radius, self.radius * jnp.ones_like(theta)


    # --- host side (numpy): analysis --------------------------------------------------------------------------
    #: units of the "angular velocity" of a bin: on the strip the mean drift v_x
    angular_velocity_units = "sqrt(g d)"

    def host_close_pairs(self, pos, cutoff):
        """Unordered pairs (i < j) closer than ``cutoff`` [d]: a k-d tree periodic along x (the y "period" wider
        than any separation plus the cutoff)."""
        period = 2 * math.pi * float(self.radius)
        y = pos[:, 1] - pos[:, 1].min()
        box_y = float(y.max()) + 2 * cutoff + 1.0
        points = np.stack([np.mod(pos[:, 0], period), y], -1)
        points[:, 0] = np.where(points[:, 0] >= period, 0.0, points[:, 0])
        tree = cKDTree(points, boxsize=[period, box_y])
        return tree.query_pairs(r=cutoff, output_type="ndarray")

    def host_delaunay_edges(self, pos):
        """Edges (E, 2) of the periodic Delaunay triangulation (repeats, any order): planar Delaunay of the disks
        and their images at x -+ 2 pi R, the edges touching the central copy, images mapped to their disk."""
        n = pos.shape[0]
        period = 2 * math.pi * float(self.radius)
        xy = pos[:, :2]
        images = np.concatenate([xy - [period, 0.0], xy, xy + [period, 0.0]])
        simplices = Delaunay(images).simplices
        edges = np.concatenate([simplices[:, [0, 1]], simplices[:, [1, 2]], simplices[:, [0, 2]]])
        central = (edges >= n) & (edges < 2 * n)
        return edges[central.any(axis=1)] % n

    def host_uniform_level(self, theta):
        """The coordinate uniform-by-area centres are uniform in, at chart level theta: y = R (pi/2 - theta)."""
        return float(self.radius) * (np.pi / 2 - theta)

    def host_level_area(self, lo, hi):
        """Area between two levels of :meth:`host_uniform_level`, 2 pi R (hi - lo) [d^2]."""
        return 2 * np.pi * float(self.radius) * (hi - lo)

    def host_circle_levels(self, theta, s):
        """The circle of radius s about a centre at level theta, in y: y_i + s cos(psi), full length 2 pi s.
        Returns (centre, spread, full length [d]), broadcast over theta and s."""
        return self.host_uniform_level(theta), s, 2 * np.pi * s

    def host_contact_frame(self, pos_i, pos_j, t_ij, frame):
        """(t_ij, -y_hat, x_hat): on the plane the frame is the same everywhere."""
        e_theta, e_phi = (np.broadcast_to(np.array(v), t_ij.shape) for v in ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0]))
        return t_ij, e_theta, e_phi

    # --- host side (numpy): placement and files -----------------------------------------------------------
    def placement_region(self, half):
        """The host-side sampler and mover of placement in |y| <= R half (sphere_md.initial)."""
        return StripBandRegion(float(self.radius), half)

    def host_embedding(self, theta, phi, v_theta=None, v_phi=None):
        """numpy (positions [d] with x in [-pi R, pi R), velocities or None, identity orientations)."""
        radius = float(self.radius)
        period = 2 * math.pi * radius
        x = np.mod(radius * phi + 0.5 * period, period) - 0.5 * period
        pos = np.stack([x, radius * (np.pi / 2 - theta), np.zeros_like(x)], -1)
        vel = None if v_theta is None else np.stack([v_phi, -v_theta, np.zeros_like(v_phi)], -1)
        orient = np.tile([1.0, 0.0, 0.0, 0.0], (theta.shape[0], 1))
        return pos, vel, orient

    def host_box(self, band_width, d_max):
        """(GSD box, dimensions): 2 pi R along x, the band's width plus a disk each side along y; 2D."""
        return [2 * math.pi * float(self.radius), float(band_width) + 2 * d_max, 0.0, 0.0, 0.0, 0.0], 2


class StripBandRegion:
    """Points (x, y) of the strip, x periodic with period 2 pi R, |y| <= R half (half: scalar or per disk); in d."""

    def __init__(self, radius, half):
        self.radius = radius
        self.period = 2 * np.pi * radius
        self.y_max = radius * half

    def sample_theta(self, rng, half, n):
        """Chart levels uniform by area (y uniform) in |theta - pi/2| <= half."""
        return np.pi / 2 - rng.uniform(-half, half, n)

    def points(self, theta, phi):
        return np.stack([self.radius * phi, self.radius * (np.pi / 2 - theta)], -1)

    def chart(self, x):
        return np.pi / 2 - x[:, 1] / self.radius, np.mod(x[:, 0] / self.radius, 2 * np.pi)

    def chord_points(self, x):
        # The strip wrapped on a cylinder of radius R: chord <= arc along x, exact across.
        angle = x[:, 0] / self.radius
        return np.stack([self.radius * np.cos(angle), self.radius * np.sin(angle), x[:, 1]], -1)

    def pairs(self, x, i, j):
        delta = x[j] - x[i]
        delta[:, 0] -= self.period * np.round(delta[:, 0] / self.period)
        s = np.hypot(delta[:, 0], delta[:, 1])
        t = delta / np.maximum(s, 1e-300)[:, None]
        return s, t, -t

    def move(self, x, v, dt):
        x = x + dt * v
        x[:, 0] = np.mod(x[:, 0], self.period)
        out = np.abs(x[:, 1]) > self.y_max
        if np.any(out):
            y_max = self.y_max if np.ndim(self.y_max) == 0 else self.y_max[out]
            x[out, 1] = np.clip(x[out, 1], -y_max, y_max)
            v[out, 1] = 0.0
        return x, v

    def displacement(self, x, ref):
        delta = x - ref
        delta[:, 0] -= self.period * np.round(delta[:, 0] / self.period)
        return np.hypot(delta[:, 0], delta[:, 1])
