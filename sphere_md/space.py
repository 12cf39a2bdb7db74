"""jax-md spaces on (theta, phi) positions, and the flag-taking geometry of earlier versions.

``sphere_space(radius)`` and ``strip_space(radius)`` return jax-md style ``(displacement_fn, shift_fn)``
pairs on (theta, phi) positions: ``displacement_fn(Ra, Rb)`` is log_Rb(Ra), the tangent vector at Rb that
points to Ra, as components on (e_theta, e_phi) at Rb, with norm the geodesic distance; ``shift_fn(Rb, dR)``
moves Rb along the geodesic with initial tangent dR (the exp map).  A surface gives its own pair as
``surface.space()`` (:mod:`sphere_md.surfaces`).

The geometry itself lives in the surface objects (:mod:`sphere_md.surfaces`); the functions below that take
``(radius, flat)`` are kept for scripts written against earlier versions (and the tests that predate the
surfaces) and delegate to them.  The package itself does not call them.
"""

from __future__ import annotations

from sphere_md.backend import arctan2, safe_norm, sincos
from sphere_md.surfaces import Sphere, Strip
from sphere_md.surfaces.sphere import angles_of, frame_of, sphere_pair_geometry, sphere_space, spherical_frame
from sphere_md.surfaces.strip import strip_space


def _surface(radius, flat: bool):
    return Strip(radius) if flat else Sphere(radius)


def to_embedded(theta, phi, v_theta, v_phi, radius, flat: bool):
    """Chart (theta, phi, v_theta, v_phi) -> embedded positions and velocities, each (N, 3) (``surface.embed``)."""
    return _surface(radius, flat).embed(theta, phi, v_theta, v_phi)


def from_embedded(pos, vel, radius, flat: bool):
    """Inverse of :func:`to_embedded`: (theta, phi, v_theta, v_phi); phi in [0, 2 pi) (``surface.chart``)."""
    return _surface(radius, flat).chart(pos, vel)


def chart_theta(pos, radius, flat: bool):
    """Polar angle theta and the unit vector e_theta at embedded positions (``surface.polar_angle``)."""
    return _surface(radius, flat).polar_angle(pos)


def height(pos, radius, flat: bool):
    """Height along gravity's axis [d]: z = R cos(theta) on the sphere, y on the strip (``surface.height``)."""
    return _surface(radius, flat).height(pos)


def up_tangent(pos, flat: bool):
    """Tangential part of the 'up' unit vector (``surface.up_tangent``; independent of the radius)."""
    return _surface(1.0, flat).up_tangent(pos)


def pair_geometry(pos_i, pos_j, radius, flat: bool):
    """Geodesic distance s_ij [d] and the unit vectors (t_ij, t_ji, b) of pairs (``surface.pair_geometry``)."""
    return _surface(radius, flat).pair_geometry(pos_i, pos_j)


def geodesic_distance(theta_a, phi_a, theta_b, phi_b, radius):
    """Great-circle distance R atan2(|n_a x n_b|, n_a . n_b) between two chart points [d]."""
    n_a, _, _ = spherical_frame(theta_a, phi_a)
    n_b, _, _ = spherical_frame(theta_b, phi_b)
    return sphere_pair_geometry(n_a, n_b, radius)[0]


__all__ = ["angles_of", "arctan2", "chart_theta", "frame_of", "from_embedded", "geodesic_distance", "height",
           "pair_geometry", "safe_norm", "sincos", "sphere_space", "spherical_frame", "strip_space", "to_embedded",
           "up_tangent"]
