"""All forces of the model in one fused pass: contacts, walls, gravity (physics.md section 2).

Everything works on the embedding of the run's surface (:mod:`sphere_md.surfaces`: unit normals n and tangent
velocities in R^3, or (x, y, 0) on the strip) and returns tangent forces in R^3, so the same code serves every
surface and every integrator.  One call gives the force, the dissipated and injected power, the potential energy and
the contact statistics, so an integrator never evaluates the pairs twice; XLA drops what a caller ignores.

The parts: the contact law (:mod:`sphere_md.laws`), the walls (:mod:`sphere_md.boundaries`), the pair loops
(:mod:`sphere_md.pair_loops`, :mod:`sphere_md.neighbors`, :mod:`sphere_md.pair_gradient`) behind the pair sources
(:mod:`sphere_md.pair_sources`: :class:`AllPairs`, :class:`VerletList`), spin and wall friction
(:mod:`sphere_md.rotation`).  A :class:`ForceModel` composes a pair source with the rest (jax-md's ``(init,
apply)`` shape; its state is the source's, the neighbor list):

    forces = ForceModel(VerletList())                  # or ForceModel(AllPairs(backward="blocked")), ...
    state = forces.init(neighbors, pos, active, diameter, mass, params)   # None for all pairs
    inter, state = forces.apply(state, pos, vel, active, diameter, mass, params, t)

The integrators are built over one (:mod:`sphere_md.integrators`); :func:`interactions` is one evaluation with
the source its ``neighbors`` argument implies.

The other parts of a model are the surface (:mod:`sphere_md.surfaces`), its boundary
(:mod:`sphere_md.boundaries`: Parallels, NoWalls), the elastic law (:mod:`sphere_md.contact_laws`) and the ablation
strategy (:mod:`sphere_md.ablations`); :func:`force_model` composes them with a pair source:

    forces = force_model(surface=Sphere, boundary=Parallels, law=HertzLaw, pairs=VerletList())

and the pair loops are handed the law and the ablation, the walls' terms come from the boundary, every geometric
question goes to the surface.  A part left out is the one the call's ``params`` names, which is what the run
driver does: ``Params`` is the model's one description, the one the files record (its static choices
surface_name, contact_law and ablation beside its traced leaves), so a part given must agree with the Params
it is evaluated with, and a disagreement is refused with one line (:meth:`ForceModel.parts`) instead of running
a model the files would misname.  A new law is a class with ``name`` and ``elastic`` (and its contact time and
restitution, for the time-step rule) registered with :func:`sphere_md.contact_laws.register`; a new surface a
class in :mod:`sphere_md.surfaces`; neither needs an edit here.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax.numpy as jnp

from sphere_md.ablations import ABLATION_RULES, Ablation, ablation_of
from sphere_md.boundaries import (  # noqa: F401  (the wall functions re-exported)
    NoWalls,
    Parallels,
    boundary_of,
    listed_wall_terms,
    outside_band,
    wall_drive,
    wall_terms,
)
from sphere_md.contact_laws import CONTACT_LAWS
from sphere_md.laws import contact_pair_forces, contact_pair_terms, normal_and_shear, pair_constants  # noqa: F401
from sphere_md.neighbors import pair_table
from sphere_md.pair_loops import all_pairs, deepest, no_ablation  # noqa: F401  (re-exported)
from sphere_md.pair_sources import AllPairs, ContactState, VerletList, source_for  # noqa: F401  (re-exported)
from sphere_md.params import Params, contact_law
from sphere_md.rotation import ContactHistory, wall_friction_terms
from sphere_md.surfaces import SURFACES, Surface


class Interactions(NamedTuple):
    """Result of one force evaluation (per system; arrays are per disk).

    force               total tangent force on each disk, (N, 3) [m g]
    dissipated_power    -sum F_diss . v over all dissipative forces (>= 0 for a correct law) [m g^(3/2) d^(1/2)]
    injected_power      power delivered by the driven wall [same units]
    potential_energy    gravity + elastic contact + elastic wall energy [m g d]
    n_contacts          number of touching disk pairs
    max_overlap_ratio   max over contacts of delta / d_ij (the guard stops a run above 1/2), scalar
    max_overlap_disk    the disk of that contact (the smaller index of the first such pair in row order)
    min_wall_gap        per disk, distance of the centre inside the band [d] (< 0: outside), (N,)
    max_pair_power      max over pairs of the power of that pair's dissipative forces (> 0 exposes a law that
                        is not purely dissipative, such as the frame-difference ablation)
    torque              with spin (:mod:`sphere_md.rotation`): torque about each disk's normal (N,) [m g d]
    spring              with spin: the contacts' tangential springs xi after the step (per half-list slot)
    spring_removed      with spin: spring energy removed by resets in this evaluation [m g d] (dissipated)
    ablation_power      sum_i (F_i^ablation - F_i^correct) . v_i of the pair law's ablation (0 without one) [same
                        units as the powers]; the integrators add what their own part of an ablation injects
    radial_load         per disk, sum_j F_n,ij sin(s_ij / 2R) (the chord family's radial load, else 0) (N,) [m g]

    With an ablation (:mod:`sphere_md.ablations`) ``force`` is the ablated model's, while dissipated_power,
    potential_energy, n_contacts and the overlaps are the correct model's at the same state.
    """

    force: jnp.ndarray
    dissipated_power: jnp.ndarray
    injected_power: jnp.ndarray
    potential_energy: jnp.ndarray
    n_contacts: jnp.ndarray
    max_overlap_ratio: jnp.ndarray
    max_overlap_disk: jnp.ndarray
    min_wall_gap: jnp.ndarray
    max_pair_power: jnp.ndarray
    torque: jnp.ndarray | None = None
    spring: jnp.ndarray | None = None
    spring_removed: jnp.ndarray | None = None
    ablation_power: jnp.ndarray | None = None
    radial_load: jnp.ndarray | None = None


def deepest_contact(pos, active, diameter, params: Params, neighbors=None):
    """(max overlap ratio delta / d_ij over the touching pairs, the disk of that pair) at ``pos``: the values
    :func:`interactions` reports as max_overlap_ratio / max_overlap_disk (same pair order, same tie rule), from
    the geometry alone, for the run-time guard to name the disk only at a fault.

    ``neighbors``: None (all pairs) or a :class:`sphere_md.neighbors.NeighborList` valid at ``pos`` (its table
    when it has one: a contact list holds every touching pair, in the half list's order).
    """
    n = pos.shape[0]
    if neighbors is None:
        s = params.surface.pair_geometry(pos[:, None, :], pos[None, :, :])[0]
        d_ij = 0.5 * (diameter[:, None] + diameter[None, :])
        mask = active[:, None] & active[None, :] & ~jnp.eye(n, dtype=bool)
        rows = None
    else:
        table = neighbors.table
        if table is None:   # the half list's (only d_ij is used: the diameters stand in for the masses)
            table = pair_table(neighbors.pair_i, neighbors.pair_j, active, diameter, diameter)
        s = params.surface.pair_geometry(pos[table.i], pos[table.j])[0]
        d_ij, mask, rows = table.contact_diameter, table.mask, table.i
    overlap = d_ij - s
    ratio = jnp.where(mask & (overlap > 0), overlap / d_ij, 0.0)
    if neighbors is None:
        ratio = jnp.triu(ratio, 1).reshape(-1)
    return deepest(ratio, n, rows)


def interactions(pos, vel, active, diameter, mass, params: Params, t, neighbors=None, spin=None,
                 pair_backward: str = "autodiff") -> Interactions:
    """Every force on every disk at one instant (see the module docstring for the laws).

    ``neighbors``: None for the O(N^2) loop over all pairs (:class:`AllPairs`, ``pair_backward`` its reverse-mode
    rule), or a :class:`sphere_md.neighbors.NeighborList` valid at ``pos`` (every pair closer than the largest
    diameter is in it) for the O(N) loop over its pairs (:func:`sphere_md.neighbors.neighbor_pairs`).  Both give the
    same outputs up to the round-off of the summation order.

    ``spin`` = (omega, v_half, omega_half, xi, dt) for ``Params(spin=True)`` (:mod:`sphere_md.rotation`; needs
    ``neighbors``): adds the contacts' springs and torques and the walls' friction.  (No ablation with spin:
    :func:`sphere_md.validation.validate_params` refuses the pair.)
    """
    return evaluate(source_for(neighbors, pair_backward), neighbors, pos, vel, active, diameter, mass, params, t, spin)


def evaluate(source, neighbors, pos, vel, active, diameter, mass, params: Params, t, spin=None,
             parts: ModelParts | None = None) -> Interactions:
    """:func:`interactions` over the pair source ``source`` (:mod:`sphere_md.pair_sources`) in its state
    ``neighbors`` (None or a list valid at ``pos``), with the model's ``parts`` (default: those ``params``
    names, :meth:`ForceModel.parts`)."""
    parts = ForceModel().parts(params) if parts is None else parts
    surface, boundary = parts.surface, parts.boundary
    act = active.astype(pos.dtype)
    frames = surface.frame(pos) if parts.ablation.per_end else None
    pair_loop = source.pair_loop(neighbors, pos, vel, active, diameter, mass, params, frames, spin, parts.law,
                                 parts.ablation)
    f_pair, diss_pair, e_pair, n_contacts, (max_ratio, max_disk), max_pair_power = pair_loop[:6]
    ablation_power, radial_load = pair_loop[6]
    table, f_wall = getattr(neighbors, "table", None), None
    if spin is None and table is not None and table.wall_disks is not None:
        # The run loop's wall list (sphere_md.neighbors): the wall law over the disks near a parallel only, their
        # forces added into the pair loop's buffer.
        f_contacts, diss_wall, injected, e_wall = boundary.listed_wall_terms(f_pair, pos, vel, diameter, mass, params,
                                                                             t, table.wall_disks, table.wall_mask)
        wall_gap = boundary.wall_terms(pos, vel, active, diameter, mass, params, t)[4]     # dropped where unused
    else:
        f_wall, diss_wall, injected, e_wall, wall_gap, pushes = boundary.wall_terms(
            pos, vel, active, diameter, mass, params, t, with_pushes=True)
    extra = {}
    if spin is not None:
        torque, spring, removed = pair_loop[7]
        e_phi = surface.along_parallel(pos)
        f_tan, wall_torque, diss_friction = wall_friction_terms(jnp.sum(vel * e_phi, -1), spin[0], diameter, mass,
                                                                *pushes, params)
        f_wall = f_wall + f_tan[..., None] * e_phi
        diss_wall = diss_wall + diss_friction
        extra = dict(torque=(torque + wall_torque) * act, spring=spring, spring_removed=removed)
    if f_wall is not None:
        f_contacts = f_pair + f_wall
    f_gravity = -(params.gravity * mass * act)[..., None] * surface.up_tangent(pos)
    e_gravity = jnp.sum(params.gravity * mass * act * surface.height(pos))
    return Interactions(
        force=(f_contacts + f_gravity) * act[..., None],
        dissipated_power=diss_pair + diss_wall,
        injected_power=injected,
        potential_energy=e_gravity + e_pair + e_wall,
        n_contacts=n_contacts,
        max_overlap_ratio=max_ratio,
        max_overlap_disk=max_disk,
        min_wall_gap=wall_gap,
        max_pair_power=max_pair_power,
        ablation_power=ablation_power,
        radial_load=radial_load * act,
        **extra,
    )


class ModelParts(NamedTuple):
    """The parts of a force model for one evaluation: the surface (built on the call's radius leaf), the boundary,
    the elastic law and the ablation strategy."""

    surface: Surface
    boundary: Any
    law: Any
    ablation: Ablation


@dataclasses.dataclass(frozen=True)
class ForceModel:
    """The model's forces over one pair source, as ``(init, apply)`` (module docstring).

    pairs     a pair source (:mod:`sphere_md.pair_sources`), or None: then each call takes the source its state
              implies (:func:`sphere_md.pair_sources.source_for`: all pairs for None, a given list as it is), the
              default of an integrator used on its own
    surface   a surface class of :data:`sphere_md.surfaces.SURFACES` (its traced radius is the call's), or None
    boundary  :class:`sphere_md.boundaries.Parallels` or :class:`~sphere_md.boundaries.NoWalls`, or None
    law       an elastic law of :data:`sphere_md.contact_laws.CONTACT_LAWS`, or None
    ablation  an :class:`sphere_md.ablations.Ablation` strategy, or None
    A part left None is the one the call's ``params`` names; a part given must agree with it (:meth:`parts`).

    The state is the source's: None for all pairs, the :class:`sphere_md.neighbors.NeighborList` for a list.
    Frozen and hashable: an integrator built over an equal model is the same static object (one compilation).
    """

    pairs: AllPairs | VerletList | None = None
    surface: type | None = None
    boundary: type | None = None
    law: type | None = None
    ablation: Ablation | None = None

    def parts(self, params: Params) -> ModelParts:
        """The surface, boundary, law and ablation an evaluation with ``params`` uses: the model's, each checked
        against the one ``params`` names (ValueError, one line, on a disagreement: Params is what the files
        record), and those params name where the model leaves a part out.  On a flat surface every ablation is the
        correct model (:func:`sphere_md.ablations.ablation_of`)."""
        named = force_model_of(params)
        for field, what in (("surface", "surface"), ("boundary", "boundary"), ("law", "contact law"),
                            ("ablation", "ablation")):
            mine, theirs = getattr(self, field), getattr(named, field)
            if mine is not None and mine != theirs:
                raise ValueError(f"this force model's {what} is {_name(mine)!r} and the Params it is evaluated "
                                 f"with name {_name(theirs)!r}: build the Params with the same {what}")
        return ModelParts(params.surface, named.boundary, named.law, ablation_of(params))

    def source(self, state):
        return source_for(state.neighbors if isinstance(state, ContactState) else state) if self.pairs is None \
            else self.pairs

    def init(self, neighbors=None, pos=None, active=None, diameter=None, mass=None, params: Params | None = None):
        """The model's state at ``pos``: None with all pairs; for the Verlet list the list given (from
        :func:`sphere_md.neighbors.allocate`) built there with its pair tables, the structure :meth:`apply` keeps
        (the run loop builds it so at each chunk's start); with spin a :class:`ContactState` (the list and the
        springs, :func:`sphere_md.pair_sources.contact_state`).  Without ``pos`` the state is the one given."""
        if pos is None:
            if isinstance(self.pairs, VerletList) and neighbors is None:
                raise ValueError("the neighbor-list source needs its list: pass neighbors "
                                 "(sphere_md.neighbors.allocate)")
            return neighbors
        return self.source(neighbors).init(neighbors, pos, active, diameter, mass, params)

    def update(self, state, pos, active, diameter, mass, params: Params):
        """The state made valid for an evaluation at ``pos`` (a list refreshed there and the springs moved onto its
        pairs; nothing for all pairs)."""
        return self.source(state).update(state, pos, active, diameter, mass, params)

    def evaluate(self, state, pos, vel, active, diameter, mass, params: Params, t, spin=None) -> Interactions:
        """The :class:`Interactions` at ``pos`` with ``state`` as it is (valid there).  With a
        :class:`ContactState`, ``spin`` = (omega, v_half, omega_half, dt): the disks' spin kinematics, the springs
        being the state's (:mod:`sphere_md.rotation`)."""
        if isinstance(state, ContactState):
            if spin is None:
                raise ValueError("a state with springs is evaluated with the spins: pass spin=(omega, v_half, "
                                 "omega_half, dt)")
            omega, v_half, omega_half, dt = spin
            return evaluate(self.source(state), state.neighbors, pos, vel, active, diameter, mass, params, t,
                            (omega, v_half, omega_half, state.springs.xi, dt), self.parts(params))
        return evaluate(self.source(state), state, pos, vel, active, diameter, mass, params, t, spin,
                        self.parts(params))

    def apply(self, state, pos, vel, active, diameter, mass, params: Params, t, spin=None):
        """(the :class:`Interactions` at ``pos``, the state after the evaluation): :meth:`update` there, then
        :meth:`evaluate`; with springs, the state holds their values after the step."""
        state = self.update(state, pos, active, diameter, mass, params)
        inter = self.evaluate(state, pos, vel, active, diameter, mass, params, t, spin)
        if isinstance(state, ContactState):
            springs = state.springs
            state = ContactState(state.neighbors, ContactHistory(springs.pair_i, springs.pair_j, inter.spring))
        return inter, state


def _name(part) -> str:
    return str(getattr(part, "name", getattr(part, "__name__", part)))


def force_model(surface=None, boundary=None, law=None, pairs=None, ablation=None) -> ForceModel:
    """A :class:`ForceModel` from its parts (module docstring), each an object or its name (None: the Params'):

    surface   a :data:`sphere_md.surfaces.SURFACES` class, an instance of one, or a name ("band", "strip",
              "sphere-full")
    boundary  :class:`sphere_md.boundaries.Parallels` / :class:`~sphere_md.boundaries.NoWalls`, or "parallels" /
              "none"
    law       a :data:`sphere_md.contact_laws.CONTACT_LAWS` law or its name ("linear", "hertz")
    pairs     a pair source (:class:`AllPairs`, :class:`VerletList`)
    ablation  an :class:`sphere_md.ablations.Ablation` or its ``--ablation`` name
    """
    def pick(value, table, what):
        if value is None or not isinstance(value, str):
            return value
        if value not in table:
            raise ValueError(f"{what} must be one of {', '.join(table)}, got {value!r}")
        return table[value]

    surface = pick(surface, SURFACES, "surface")
    if surface is not None and not isinstance(surface, type):
        surface = type(surface)
    return ForceModel(pairs=pairs, surface=surface,
                      boundary=pick(boundary, {"parallels": Parallels, "none": NoWalls}, "boundary"),
                      law=pick(law, CONTACT_LAWS, "law"), ablation=pick(ablation, ABLATION_RULES, "ablation"))


def force_model_of(params: Params, pairs=None) -> ForceModel:
    """The force model ``params`` describes, every part named (its surface, boundary, law and ablation)."""
    return ForceModel(pairs=pairs, surface=type(params.surface), boundary=boundary_of(params),
                      law=contact_law(params), ablation=ABLATION_RULES[params.ablation])
