"""The simulation state: disk positions and velocities on the sphere, as a pytree."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md._pytree import dataclass


@dataclass
class State:
    """Positions and tangent velocities of N disks (padded slots have ``active = False``).

    theta, phi      polar angle from the north pole and longitude [rad], shape (N,)
    v_theta, v_phi  velocity components on the orthonormal unit vectors e_theta, e_phi [sqrt(g d)], (N,)
    active          bool mask (N,): inactive slots feel and exert nothing and count in no observable
    diameter        disk diameter [d], (N,): all 1 in the paper's model (room for polydispersity)
    mass            disk mass [m], (N,): all 1 in the paper's model
    omega           spin about the normal [sqrt(g/d)], (N,), or None (the paper's model has no spin;
                    ``Params(spin=True)`` starts from zero spin when it is None)

    On the flat strip the same fields hold the strip's chart: x = R phi along the band,
    y = R (pi/2 - theta) across it, v_x = v_phi, v_y = -v_theta.
    """

    theta: jnp.ndarray
    phi: jnp.ndarray
    v_theta: jnp.ndarray
    v_phi: jnp.ndarray
    active: jnp.ndarray
    diameter: jnp.ndarray
    mass: jnp.ndarray
    omega: jnp.ndarray | None = None

    @property
    def n(self) -> int:
        return self.theta.shape[-1]


def make_state(theta, phi, v_theta, v_phi, active=None, diameter=None, mass=None, dtype=None, omega=None) -> State:
    """Build a State from arrays; missing ``active``/``diameter``/``mass`` default to all-True / 1 / 1."""
    theta = jnp.asarray(theta, dtype)
    dtype = theta.dtype
    # made on the host where the state is host data (an eager jnp.ones compiles a program), traced where it is not
    xp = jnp if isinstance(theta, jax.core.Tracer) else np
    ones = jnp.asarray(xp.ones(theta.shape, dtype))
    return State(
        theta=theta,
        phi=jnp.asarray(phi, dtype),
        v_theta=jnp.asarray(v_theta, dtype),
        v_phi=jnp.asarray(v_phi, dtype),
        active=jnp.asarray(xp.ones(theta.shape, bool)) if active is None else jnp.asarray(active, bool),
        diameter=ones if diameter is None else jnp.asarray(diameter, dtype),
        mass=ones if mass is None else jnp.asarray(mass, dtype),
        omega=None if omega is None else jnp.asarray(omega, dtype),
    )
