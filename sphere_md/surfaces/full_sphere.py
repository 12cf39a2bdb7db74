"""The whole sphere: no parallels, disks everywhere, across both poles (``--surface sphere-full``).

The geometry is the band's sphere (:class:`sphere_md.surfaces.sphere.Sphere`: the embedding in unit normals,
geodesic pairs, the great-circle drift), which never uses the (theta, phi) chart in the hot loop; what changes is
what the chart cannot do at a pole:

* cells: a 3D grid over the embedding, cubes of side 2R / n in the coordinates R (x, y, z).  A pair closer than
  the cutoff along the sphere is closer in the chord |R n_i - R n_j| <= s_ij, so it sits in neighbouring cubes
  (a 3 x 3 x 3 stencil) wherever it is: no pole, no seam.  The grid has n^3 cells for a surface of area 4 pi R^2,
  most of them empty (n = 9 at R = 6; ~ 8 R^3 / cutoff^3 in general: fine to R ~ 50, a cube-sphere grid beyond);
* no walls (sphere_md.boundaries.NoWalls); gravity, when on, pulls toward the south pole as on the band;
* Gear integrates (theta, phi), singular at the poles: it is refused;
* momenta: all three components of L = sum m R n x v are conserved without gravity and friction; the files get
  ``angular_momentum`` (time, component), ``kinetic_energy_rotation`` is (1/2) L . I^-1 L with the inertia tensor
  I = sum m R^2 (1 - n n^T), and ``--zero-momentum`` removes the whole rigid rotation omega = I^-1 L;
* the State keeps (theta, phi, v_theta, v_phi) (contract.md); at a pole phi is a convention (that of atan2) and
  the run's carry keeps the embedding, so nothing of the motion is lost there.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from sphere_md._pytree import dataclass, static_field
from sphere_md.surfaces.sphere import Sphere, spherical_frame


def _rigid_rotation(n, v, mass, radius, xp):
    """(L, I) of disks at unit normals n with tangent velocities v: L = sum m R n x v, I = sum m R^2 (1 - n n^T)."""
    angular = xp.sum((mass * radius)[..., None] * xp.cross(n, v), axis=-2)
    eye = xp.eye(3, dtype=n.dtype)
    weight = (mass * radius * radius)[..., None, None]
    inertia = xp.sum(weight * (eye - n[..., :, None] * n[..., None, :]), axis=-3)
    return angular, inertia


@dataclass
class FullSphere(Sphere):
    """The whole sphere of radius ``radius`` [d] (a traced leaf): the band's geometry without its parallels."""

    name: str = static_field(default="sphere-full")  # part of the structure (sphere_md.surfaces.sphere.Sphere)
    description = "the whole sphere, no parallels, across the poles (verlet only)"
    curved = True
    walls = False
    gear_coordinates = False
    cell_periodic = (False, False, False)
    extra_series = {"angular_momentum": ("component",)}

    # --- cells: a cubic grid over the embedding ---------------------------------------------------------------------
    def cell_extents(self, latitude, cutoff):
        """The grid's extent along x, y and z, 2R each [d] (cubes of side 2R / n)."""
        side = 2.0 * self.radius
        return side, side, side

    def cell_fractions(self, pos, latitude):
        """((x + 1) / 2, (y + 1) / 2, (z + 1) / 2) of the unit normals, in [0, 1]."""
        return tuple(0.5 * (pos[..., k] + 1.0) for k in range(3))

    def cell_dimensions(self, latitude, grid):
        """A square at least as large as the part of the sphere inside one cube of side c = 2R / n: the part lies
        in the cube's circumscribed ball of diameter sqrt(3) c, a cap of area <= pi (sqrt(3) c / 2)^2 (1 +
        small curvature terms), well inside sqrt(3) c x sqrt(3) c."""
        side = 2.0 * float(self.radius) / min(grid)
        return math.sqrt(3.0) * side, math.sqrt(3.0) * side

    # --- areas and placement -----------------------------------------------------------------------------------------
    def zone_area(self, latitude):
        """The whole sphere, 4 pi R^2 [d^2] (there is no band: ``latitude`` is not used)."""
        return 4.0 * math.pi * self.radius**2

    def zone_height(self, latitude):
        """The extent along gravity, 2R [d]."""
        return 2.0 * self.radius

    def placement_half(self, latitude, sizes):
        """pi / 2 for every disk: centres anywhere from pole to pole."""
        return np.full(np.shape(sizes), np.pi / 2) if np.ndim(sizes) else np.pi / 2

    def host_remove_rotation(self, theta, phi, v_theta, v_phi):
        """(v_theta, v_phi) without the rigid rotation of the disks (equal masses): v - omega x R n, omega = I^-1 L."""
        n, e_theta, e_phi = (np.asarray(x) for x in spherical_frame(jnp.asarray(theta, jnp.float64),
                                                                    jnp.asarray(phi, jnp.float64)))
        v = v_theta[:, None] * e_theta + v_phi[:, None] * e_phi
        angular, inertia = _rigid_rotation(n, v, np.ones(n.shape[0]), float(self.radius), np)
        omega = np.linalg.solve(inertia, angular)
        v = v - float(self.radius) * np.cross(omega, n)
        return np.sum(v * e_theta, -1), np.sum(v * e_phi, -1)

    # --- momenta ---------------------------------------------------------------------------------------------------
    def _momenta(self, state):
        n, v = self.embed(state.theta, state.phi, state.v_theta, state.v_phi)
        mass = jnp.where(state.active, state.mass, 0.0)
        return _rigid_rotation(n, v, mass, self.radius, jnp)

    def kinetic_energy_rotation(self, state):
        """(1/2) L . I^-1 L: the KE of the rigid rotation with the disks' angular momentum [m g d]."""
        angular, inertia = self._momenta(state)
        # I is positive definite for three or more disks not on one great circle; a pseudo-inverse keeps the
        # degenerate cases (one disk, two disks) finite
        return 0.5 * jnp.dot(angular, jnp.linalg.pinv(inertia) @ angular)

    def extra_observables(self, state):
        """``angular_momentum``: the three components of L = sum m R n x v [m d sqrt(g d)]."""
        return {"angular_momentum": self._momenta(state)[0]}
