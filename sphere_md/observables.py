"""Observables of a State (physics.md section 6), all restricted to active disks.

kinetic_energy            sum_i m_i (v_theta^2 + v_phi^2) / 2                        [m g d]
angular_momentum_z        L_z = sum_i m_i (x_i x v_i)_z = sum_i m_i R sin(theta_i) v_phi,i  [m d sqrt(g d)]
                          (on the strip: the momentum along the band, P_x = sum_i m_i v_x,i)
kinetic_energy_rotation   L_z^2 / (2 sum_i m_i rho_i^2), rho_i = R sin(theta_i): the KE of the rigid rotation
                          about z with that L_z (strip: P_x^2 / (2 M), a uniform drift)
Energies that need the contacts (potential energy, contact count) come from
:func:`sphere_md.forces.interactions`.
"""

from __future__ import annotations

import jax.numpy as jnp

from sphere_md.params import Params
from sphere_md.state import State


def _active_mass(state: State):
    return jnp.where(state.active, state.mass, 0.0)


def kinetic_energy(state: State):
    """Translational kinetic energy sum m v^2 / 2 of the active disks."""
    return 0.5 * jnp.sum(_active_mass(state) * (state.v_theta**2 + state.v_phi**2), axis=-1)


def angular_momentum_z(state: State, params: Params):
    """L_z = sum m R sin(theta) v_phi on the sphere; P_x = sum m v_x on the strip (``params.surface``'s)."""
    return params.surface.angular_momentum_z(state)


def kinetic_energy_rotation(state: State, params: Params):
    """The part of the KE a rigid rotation carries: L_z^2 / (2 sum m rho^2) about z on the band (strip: uniform
    drift); (1/2) L . I^-1 L on a surface that conserves the whole L (``params.surface``'s)."""
    return params.surface.kinetic_energy_rotation(state)
