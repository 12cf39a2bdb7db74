"""The one stepping interface every integrator implements (jax-md style: pure init/step functions).

An :class:`Integrator` is a named triple of pure functions over an integrator-specific carry (a pytree):

    carry = init(state, params, t, neighbors=None)      # from a State at time t
    carry, info = step(carry, params, t, dt, neighbors=None)   # advance t -> t + dt
    state = to_state(carry, params)                     # back to a State (theta, phi, v_theta, v_phi)
    pos = positions(carry, params)                      # embedded positions (N, 3), for the neighbor list

``neighbors`` is None (all pairs), a :class:`sphere_md.neighbors.NeighborList` that the caller keeps valid for
the step's force evaluation, or a refresh function ``pos -> NeighborList`` (the run loop's: it updates the list
at the positions it is given, :func:`sphere_md.neighbors.update`).  ``step`` calls a refresh function at the
positions (N, 3) of its force evaluation (:func:`resolve_neighbors`) and returns the list it got in
``info.neighbors``; either way the list goes to :func:`sphere_md.forces.interactions` unchanged.
``positions`` is optional (default: through ``to_state`` and the embedding).

``info`` is a :class:`StepInfo`: the work done by the dissipative forces, by the driven wall and by an
ablation (its extra force power and the KE of its velocity rewrites, :mod:`sphere_md.ablations`) during the
step (integrated with the same quadrature the scheme uses for the forces, from the forces' own power, never
inferred from the energy change) and the :class:`sphere_md.forces.Interactions` of the step's last force
evaluation (used by the run-time guards), and the neighbor list the step's force evaluation used when it was
given a refresh function (else None).  The simulation loop treats all integrators alike.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp

from sphere_md.forces import Interactions


class StepInfo(NamedTuple):
    dissipated_work: jnp.ndarray
    injected_work: jnp.ndarray
    interactions: Interactions
    neighbors: Any = None
    ablation_work: Any = 0.0      # the energy an ablation put in during the step (sphere_md.ablations) [m g d]


def resolve_neighbors(neighbors, positions):
    """The neighbor list for a force evaluation at ``positions``: ``neighbors(positions())`` for a refresh function,
    else ``neighbors`` itself (None or a list).  ``positions`` is a thunk giving the (N, 3) positions, so that an
    integrator that has them only inside its force evaluation computes them only when they are needed."""
    if callable(neighbors):
        return neighbors(positions())
    return neighbors


class Integrator(NamedTuple):
    name: str
    init: Callable
    step: Callable
    to_state: Callable
    positions: Callable | None = None


def positions_of(integrator: Integrator, carry, params):
    """Embedded positions (N, 3) of an integrator's carry (unit normals; (x, y, 0) on the strip)."""
    if integrator.positions is not None:
        return integrator.positions(carry, params)
    state = integrator.to_state(carry, params)
    return params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)[0]


_REGISTRY: dict[str, Callable[[], Integrator]] = {}


def register(name: str):
    """Register an integrator factory under ``name`` (the value of ``--integrator``)."""

    def decorate(factory):
        _REGISTRY[name] = factory
        return factory

    return decorate


def available() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def get_integrator(name_or_integrator) -> Integrator:
    """The integrator called ``name`` (a registered one), or the :class:`Integrator` given itself (yours: any
    ``init``, ``step``, ``to_state`` of this interface); raises ValueError naming the allowed choices.

    The drivers resolve a name once, at the boundary (:class:`sphere_md.RunConfig`), and hand the compiled code
    the object (a static argument: its functions are module-level, so equal objects share one program)."""
    if isinstance(name_or_integrator, Integrator):
        return name_or_integrator
    if name_or_integrator not in _REGISTRY:
        raise ValueError(f"integrator must be one of {', '.join(available())} or an Integrator, "
                         f"got {name_or_integrator!r}")
    return _REGISTRY[name_or_integrator]()
