"""The one stepping interface every integrator implements (jax-md style: pure functions built over the forces).

An integrator is made by a factory over a force model (:class:`sphere_md.forces.ForceModel`, which owns the pair
source and its state, the neighbor list), as jax-md's ``nve(force_fn, shift_fn, dt)`` is over its force:

    integrator = verlet.velocity_verlet(ForceModel(VerletList()))     # or get_integrator("verlet", forces)
    carry = integrator.init(state, params, t, neighbors=None)          # from a State at time t
    carry, info = integrator.step(carry, params, t, dt, neighbors=None) # advance t -> t + dt
    state = integrator.to_state(carry, params)                         # back to (theta, phi, v_theta, v_phi)
    pos = integrator.positions(carry, params)                          # embedded positions (N, 3)

``neighbors`` is the force model's state: None (all pairs) or a :class:`sphere_md.neighbors.NeighborList`.  The
step hands it to the model at the positions of its force evaluation (after Verlet's drift, at Gear's predicted
positions: :meth:`sphere_md.forces.ForceModel.apply`), which refreshes it there when its source says so (the run
loop's :class:`sphere_md.pair_sources.VerletList`), and returns the state it used in ``info.neighbors``.  Over the
default model (``ForceModel()``) a list is used as given and must be valid at the evaluation.
``positions`` is optional (default: through ``to_state`` and the embedding).  ``factory`` (forces -> Integrator)
lets a driver rebuild the integrator over its own force model (:meth:`Integrator.over`): the run loop's neighbor
list, the sensitivity's all-pairs backward; an integrator without one is used as it is.

``info`` is a :class:`StepInfo`: the work done by the dissipative forces, by the driven wall and by an
ablation (its extra force power and the KE of its velocity rewrites, :mod:`sphere_md.ablations`) during the
step (integrated with the same quadrature the scheme uses for the forces, from the forces' own power, never
inferred from the energy change) and the :class:`sphere_md.forces.Interactions` of the step's last force
evaluation (used by the run-time guards), and the force model's state after the step.  The simulation loop
treats all integrators alike.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax.numpy as jnp

from sphere_md.forces import ForceModel, Interactions


class StepInfo(NamedTuple):
    dissipated_work: jnp.ndarray
    injected_work: jnp.ndarray
    interactions: Interactions
    neighbors: Any = None
    ablation_work: Any = 0.0      # the energy an ablation put in during the step (sphere_md.ablations) [m g d]


@dataclasses.dataclass(frozen=True)
class Bound:
    """``function`` with ``forces=`` fixed: an integrator function over one force model.  Equal (and hashed) by its
    two fields, so integrators built over equal models are equal static arguments (one compiled program)."""

    function: Callable
    forces: ForceModel

    def __call__(self, *args, **kwargs):
        return self.function(*args, forces=self.forces, **kwargs)


class Integrator(NamedTuple):
    name: str
    init: Callable
    step: Callable
    to_state: Callable
    positions: Callable | None = None
    factory: Callable | None = None     # forces -> the same scheme over that ForceModel

    def over(self, forces: ForceModel) -> Integrator:
        """This scheme over the force model ``forces`` (itself when it has no factory)."""
        return self if self.factory is None else self.factory(forces)


def positions_of(integrator: Integrator, carry, params):
    """Embedded positions (N, 3) of an integrator's carry (unit normals; (x, y, 0) on the strip)."""
    if integrator.positions is not None:
        return integrator.positions(carry, params)
    state = integrator.to_state(carry, params)
    return params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)[0]


_REGISTRY: dict[str, Callable[[], Integrator]] = {}


def register(name: str):
    """Register an integrator factory ``forces -> Integrator`` under ``name`` (the value of ``--integrator``); the
    registered function takes an optional ForceModel (default ``ForceModel()``) and is cached, so equal models give
    the same object."""

    def decorate(factory):
        @functools.cache
        @functools.wraps(factory)
        def build(forces: ForceModel | None = None) -> Integrator:
            return factory(ForceModel() if forces is None else forces)._replace(factory=build)

        _REGISTRY[name] = build
        return build

    return decorate


def available() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def get_integrator(name_or_integrator, forces: ForceModel | None = None) -> Integrator:
    """The integrator called ``name`` (a registered one) over ``forces`` (default ``ForceModel()``), or the
    :class:`Integrator` given (yours: any ``init``, ``step``, ``to_state`` of this interface; over ``forces``
    through its factory when both are given); raises ValueError naming the allowed choices.

    The drivers resolve a name once, at the boundary (:class:`sphere_md.RunConfig`), and hand the compiled code
    the object (a static argument: its functions are module-level, so equal objects share one program)."""
    if isinstance(name_or_integrator, Integrator):
        return name_or_integrator if forces is None else name_or_integrator.over(forces)
    if name_or_integrator not in _REGISTRY:
        raise ValueError(f"integrator must be one of {', '.join(available())} or an Integrator, "
                         f"got {name_or_integrator!r}")
    return _REGISTRY[name_or_integrator](forces)
