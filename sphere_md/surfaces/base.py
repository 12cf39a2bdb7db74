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

import jax.numpy as jnp
import numpy as np


def array_module(*values):
    """numpy for host values (Python and numpy numbers and arrays: placement, capacities, float64 always), jax.numpy
    for anything else (traced or device arrays), so a length or an area is computed where it is asked."""
    host = all(isinstance(v, (int, float, np.ndarray, np.generic)) for v in values)
    return np if host else jnp


class Surface:
    """Base class of the surfaces (:mod:`sphere_md.surfaces.sphere`, :mod:`sphere_md.surfaces.strip`)."""

    #: the name ``--surface`` gives it (contract.md)
    name: str = ""
    #: whether the surface is curved (the paper's ablations need curvature)
    curved: bool = True

    def speed_of(self, vel):
        """|v| of embedded velocities (..., 3) [d / time]."""
        return jnp.sqrt(jnp.sum(vel * vel, -1))
