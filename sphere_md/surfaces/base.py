"""The surface interface: everything geometric a run asks, owned by one object.

A surface is a frozen dataclass registered as a JAX pytree whose leaves are its traced parameters (the radius:
``jax.grad`` and ``jax.vmap`` see it).  Positions are stored in the chart (theta, phi) (``State``, contract.md);
forces and the Verlet drift work on the surface's embedding in R^3, where the geometry is exact:

  embed(theta, phi, v_theta, v_phi) -> (pos, vel)         chart -> embedding, each (..., 3)
  chart(pos, vel) -> (theta, phi, v_theta, v_phi)         its inverse, phi in [0, 2 pi)
  polar_angle(pos) -> (theta, e_theta)                    the coordinate the parallels (walls) are levels of
  along_parallel(pos) -> e_phi                            the unit tangent along the parallels
  cell_angles(pos) -> (theta, phi)                        fast chart angles for the neighbor list's cells
  height(pos), up_tangent(pos)                            gravity's potential [d] and the tangential "up"
  pair_geometry(pos_i, pos_j) -> (s, t_ij, t_ji, b)       geodesic distance and the pair's unit tangents
  lever_arm(s)                                            a contact's lever arm for spin torques [d]
  drift(pos, vel, accel, dt)                              free flight for dt, vel and accel transported
  squared_chord(pos_i, pos_j), chord_threshold(...),      the neighbor list's cheap distance test
  chord_scale                                             (chord * chord_scale ~ distance [d])
  axis_lever(theta)                                       distance to the axis of L_z (strip: 1, P_x)
  zone_area(latitude), parallel_length(theta)             areas and lengths of the band [d^2, d]
  generalized(...), from_generalized(...), ...            the coordinates Gear integrates (sphere_md.integrators.gear)
  space()                                                 the jax-md (displacement_fn, shift_fn) pair on (theta, phi)
  placement_region(half)                                  host-side (numpy) sampler and mover for placement

No module downstream branches on which surface it got; ``curved`` says whether the surface has curvature at all
(the ablations of physics.md section 3 are mistakes of curved geometry and reduce to the correct model on a
flat one).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np


def array_module(*values):
    """numpy for host values (Python and numpy numbers and arrays: placement, capacities, float64 always), jax.numpy
    for anything else (traced or device arrays), so a length or an area is computed where it is asked."""
    host = all(isinstance(v, (int, float, np.ndarray, np.generic)) for v in values)
    return np if host else jnp


class Surface:
    """Base class of the surfaces (:mod:`sphere_md.surfaces.sphere`, :mod:`sphere_md.surfaces.strip`)."""

    #: the name ``--surface`` gives it (contract.md), and what it is, for the CLI's help
    name: str = ""
    description: str = ""
    #: whether the surface is curved (the paper's ablations need curvature)
    curved: bool = True
    #: whether the band's two parallels bound it (sphere_md.boundaries.Parallels; else NoWalls)
    walls: bool = True
    #: whether Gear's generalized coordinates (:meth:`generalized`) cover every position the disks reach
    gear_coordinates: bool = True

    # --- the neighbor list's cell chart (sphere_md.neighbors): the band's, by default ---------------------------
    #: per chart axis, whether the cells wrap around (the band: across no, along the parallels yes)
    cell_periodic = (False, True)

    def cell_extents(self, latitude, cutoff):
        """Chart lengths of the cell axes [d]: across the band 2 R L, along it the parallel nearest the pole the
        cells reach, theta_min' = theta_top - cutoff / R (the narrowest cells; every level alike on the strip).

        The chart X = R (theta - theta_top), Y = R sin(theta_min') phi never exceeds geodesic distances in
        [theta_min', pi - theta_min'] (sphere_md.neighbors), so cells at least the cutoff wide hold every close pair
        in neighbouring cells."""
        xp = array_module(latitude, cutoff, self.radius)
        theta_top = xp.pi / 2 - latitude
        across = 2.0 * self.radius * latitude
        around = self.parallel_length(xp.clip(theta_top - cutoff / self.radius, 0.0, xp.pi / 2))
        return across, around

    def cell_fractions(self, pos, latitude):
        """Per disk, its fractional chart coordinates in [0, 1) along each cell axis (clipped by the caller)."""
        theta, phi = self.cell_angles(pos)
        theta_top, theta_bot = jnp.pi / 2 - latitude, jnp.pi / 2 + latitude
        return (theta - theta_top) / (theta_bot - theta_top), jnp.mod(phi, 2 * jnp.pi) / (2 * jnp.pi)

    def cell_dimensions(self, latitude, grid):
        """Host: lengths (a, b) [d] of a rectangle at least as large as any cell of ``grid``: across 2 R L / nx,
        along at most the equator's 2 pi R / ny (the cells are narrowest near the parallels)."""
        return 2.0 * float(self.radius) * float(latitude) / grid[0], 2.0 * math.pi * float(self.radius) / grid[1]

    # --- momenta of rigid rotation (sphere_md.observables) --------------------------------------------------------
    #: series this surface records beyond contract.md's (name -> trailing dims); the whole sphere adds
    #: ``angular_momentum`` (component)
    extra_series: dict = {}

    def angular_momentum_z(self, state):
        """L_z = sum m rho v_phi over the active disks, rho = :meth:`axis_lever` (the strip: P_x)."""
        mass = jnp.where(state.active, state.mass, 0.0)
        return jnp.sum(mass * self.axis_lever(state.theta) * state.v_phi, axis=-1)

    def kinetic_energy_rotation(self, state):
        """L_z^2 / (2 sum m rho^2): the KE a rigid rotation about z with that L_z carries (strip: a drift)."""
        mass = jnp.where(state.active, state.mass, 0.0)
        inertia = jnp.sum(mass * self.axis_lever(state.theta) ** 2, axis=-1)
        return self.angular_momentum_z(state) ** 2 / (2.0 * jnp.where(inertia > 0, inertia, 1.0))

    def extra_observables(self, state):
        """The values of :attr:`extra_series` at ``state`` (none on the band and the strip)."""
        return {}

    # --- placement (host) -----------------------------------------------------------------------------------------
    def placement_half(self, latitude, sizes):
        """Half-width [rad] of the zone a centre of diameter d_i may occupy, |theta - pi/2| <= L - d_i / 2R (scalar
        or per disk; negative when the band is narrower than the disk)."""
        return latitude - sizes / (2 * float(self.radius))

    def host_remove_rotation(self, theta, phi, v_theta, v_phi):
        """(v_theta, v_phi) without the rigid rotation about z (equal masses): v_phi - Omega rho with
        Omega = sum rho v_phi / sum rho^2, rho = :meth:`axis_lever` (the strip: the mean drift)."""
        lever = self.axis_lever(theta)
        omega = np.sum(lever * v_phi) / np.sum(lever**2)
        return v_theta, v_phi - omega * lever
