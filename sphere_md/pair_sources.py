"""Where a force evaluation gets its contact pairs: the pair sources of the force model (:mod:`sphere_md.forces`).

A pair source is a small frozen (hashable, static) object with three jobs:

    state = source.init(state, pos, active, diameter, mass, params)     # its state built at pos
    state = source.update(state, pos, active, diameter, mass, params)   # its state made valid at pos
    terms = source.pair_loop(state, pos, vel, active, diameter, mass, params, frames, spin, law, ablation)

``update`` is called at the positions of a force evaluation, before ``pair_loop`` there (by
:meth:`sphere_md.forces.ForceModel.apply`), so a list that the integrator's drift moved is valid where it is
used.  ``pair_loop`` returns the tuple every pair loop shares (:func:`sphere_md.pair_loops.all_pairs`): force
(N, 3), dissipated power, elastic energy, contacts, (max overlap ratio, its disk), max pair power, (ablation power,
radial load), and with spin (torque, springs, removed spring energy).

* :class:`AllPairs`: the O(N^2) loop over every pair; no state (None).  ``backward`` is how reverse mode
  differentiates it: "autodiff" (JAX's own transpose, which keeps every (N, N) intermediate of a step; forward mode
  works) or "blocked" (:mod:`sphere_md.pair_gradient`: a custom VJP recomputing the law in chunks of pairs,
  O(N^2 / blocks) memory, reverse mode only).  Forces and trajectories are the same either way.
* :class:`VerletList`: the O(N) loop over a :class:`sphere_md.neighbors.NeighborList` (its state; with spin a
  :class:`ContactState`, the list and the contacts' tangential springs, kept on the list's pairs).  With
  ``refresh`` (the run loop's) ``update`` rebuilds the list where a disk has moved too far
  (:func:`sphere_md.neighbors.update`; ``axis_name``, the vmapped member axis, makes an ensemble's members rebuild
  together); without it the list is used as given and must be valid at the evaluation.

Equal sources compare equal, so the integrators built over them (:mod:`sphere_md.integrators`) share one compiled
program.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Hashable

import jax
import jax.numpy as jnp

from sphere_md import neighbors as nl
from sphere_md._pytree import dataclass
from sphere_md.inputs import InputError
from sphere_md.pair_gradient import all_pairs_blocked_backward
from sphere_md.pair_loops import all_pairs
from sphere_md.params import Params
from sphere_md.rotation import ContactHistory, empty_history, remap_history

PAIR_BACKWARDS = ("autodiff", "blocked")


@dataclass
class ContactState:
    """The Verlet list's state with spin: the list and the contacts' tangential springs (keyed by pair, so that a
    rebuilt list finds them again: :func:`sphere_md.rotation.remap_history`)."""

    neighbors: nl.NeighborList
    springs: ContactHistory


def contact_state(neighbors, dtype) -> ContactState:
    """The state of a run with spin at its start: the list, no spring stretched yet."""
    return ContactState(neighbors, empty_history(neighbors, dtype))


def springs_on(springs: ContactHistory, neighbors) -> ContactHistory:
    """The springs on the pairs of ``neighbors`` (remapped only when the list holds other pairs: a rebuild inside
    the scan is a ``lax.cond``, a list of another size a remap)."""
    n = neighbors.idx.shape[0]
    if springs.pair_i.shape != neighbors.pair_i.shape:      # a re-allocated list (a redone chunk, a resume)
        return remap_history(springs, neighbors, n)
    same = jnp.all(springs.pair_i == neighbors.pair_i) & jnp.all(springs.pair_j == neighbors.pair_j)
    return jax.lax.cond(same, lambda: springs, lambda: remap_history(springs, neighbors, n))


@dataclasses.dataclass(frozen=True)
class AllPairs:
    """Every pair of active disks, O(N^2) per evaluation; ``backward`` "autodiff" or "blocked" (module docstring)."""

    backward: str = "autodiff"

    def __post_init__(self):
        if self.backward not in PAIR_BACKWARDS:
            raise InputError(f"pair_backward must be one of {', '.join(PAIR_BACKWARDS)}, got {self.backward!r}")

    def init(self, state, pos, active, diameter, mass, params: Params):
        del pos, active, diameter, mass, params
        return self.update(state, None, None, None, None, None)

    def update(self, state, pos, active, diameter, mass, params: Params):
        del pos, active, diameter, mass, params
        if state is not None:
            raise ValueError("the all-pairs source keeps no neighbor list: got one (use VerletList)")
        return None

    def pair_loop(self, state, pos, vel, active, diameter, mass, params: Params, frames=None, spin=None, law=None,
                  ablation=None):
        del state
        if spin is not None:
            raise ValueError("the model with spin keeps its tangential springs per neighbor-list pair: pass neighbors")
        # the blocked backward has no per-end (ablated) form: those laws keep JAX's own transpose
        if self.backward == "blocked" and frames is None:
            return all_pairs_blocked_backward(pos, vel, active, diameter, mass, params, law=law)
        return all_pairs(pos, vel, active, diameter, mass, params, frames, law, ablation)


@dataclasses.dataclass(frozen=True)
class VerletList:
    """The pairs of a :class:`sphere_md.neighbors.NeighborList` (the source's state), O(N) per evaluation.

    refresh    ``update`` brings the list up to date at the evaluation's positions (the run loop's); off: the list
               given must already be valid there
    axis_name  the ``jax.vmap`` axis of an ensemble's members (they then agree on when to rebuild), or None
    """

    refresh: bool = True
    axis_name: Hashable | None = None

    def init(self, state, pos, active, diameter, mass, params: Params):
        """The list (from :func:`sphere_md.neighbors.allocate`) built at ``pos`` with its pair tables (its contact
        and wall lists), as the run loop builds it at every chunk's start: the structure ``update`` keeps (with
        spin, a :class:`ContactState`: its springs moved onto the built list's pairs)."""
        if state is None:
            raise ValueError("the neighbor-list source needs its list: pass neighbors (sphere_md.neighbors.allocate)")
        if isinstance(state, ContactState):
            built = nl.rebuild(state.neighbors, pos, active, params, statics=(diameter, mass))
            return ContactState(built, springs_on(state.springs, built))
        return nl.rebuild(state, pos, active, params, statics=(diameter, mass))

    def update(self, state, pos, active, diameter, mass, params: Params):
        if state is None:
            raise ValueError("the neighbor-list source needs its list: pass neighbors (sphere_md.neighbors.allocate)")
        if isinstance(state, ContactState):
            updated = self.update(state.neighbors, pos, active, diameter, mass, params)
            return ContactState(updated, springs_on(state.springs, updated))
        if not self.refresh:
            return state
        return nl.update(state, pos, active, params, self.axis_name, statics=(diameter, mass))

    def pair_loop(self, state, pos, vel, active, diameter, mass, params: Params, frames=None, spin=None, law=None,
                  ablation=None):
        return nl.neighbor_pairs(pos, vel, active, diameter, mass, params, state, frames, spin, law, ablation)


def source_for(neighbors, backward: str = "autodiff"):
    """The source a bare force evaluation uses: all pairs for ``neighbors=None``, else that list as given."""
    return AllPairs(backward) if neighbors is None else VerletList(refresh=False)
