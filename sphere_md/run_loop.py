"""The run loop: one compiled program, ``lax.scan`` over records, each a ``lax.scan`` over steps.

:func:`scan_records` advances a :class:`SimCarry` (the integrator's carry, the step counter, the compensated sums
of the dissipated and injected work, the guard's fault, the neighbor list) by whole records, with the run-time
guards evaluated every step (a non-finite position or velocity, an overlap deeper than half a diameter, a disk
centre outside the band, a disk moving more than half its diameter in a step); :func:`advance` is its jitted form
and :func:`observe` what a record holds.  The host-side driver around it is :mod:`sphere_md.simulation`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from sphere_md import neighbors as nl
from sphere_md import rotation
from sphere_md import series as series_table
from sphere_md._pytree import dataclass
from sphere_md.compile_options import RUN_ONCE
from sphere_md.forces import AllPairs, ContactState, ForceModel, VerletList, deepest_contact, outside_band
from sphere_md.integrators import get_integrator
from sphere_md.integrators.base import positions_of
from sphere_md.observables import angular_momentum_z, kinetic_energy, kinetic_energy_rotation
from sphere_md.pair_sources import contact_state
from sphere_md.params import Params
from sphere_md.program_store import stored_jit
from sphere_md.state import State

# The record keys, from the one table of recorded series (sphere_md.series: units, long names, file variables).
SERIES = tuple(s.name for s in series_table.ALWAYS)


# Per-disk series recorded with ``trajectory=True``: positions and velocities (time, particle).
TRAJECTORY_SERIES = tuple(s.name for s in series_table.TRAJECTORY)


def recorded_series(params: Params, trajectory: bool) -> list[str]:
    """The names of a run's records, in order: SERIES, the pair-power monitor, the spin's KE with spin, the
    surface's own (:attr:`sphere_md.surfaces.base.Surface.extra_series`), the trajectory when kept."""
    return (list(SERIES) + [series_table.PAIR_POWER.name] + ([series_table.SPIN.name] if params.spin else [])
            + list(params.surface.extra_series) + (list(TRAJECTORY_SERIES) if trajectory else []))


FAULTS = {
    1: "non-finite position or velocity",
    2: "overlap deeper than half a diameter",
    3: "a disk centre left the band",
    # a blow-up the other guards can miss: along the parallels a disk's speed can grow without bound while it
    # stays in the band (an unstable ablation); contacts are missed long before, and its float32 KE overflows
    4: "a disk moved more than half its diameter in one step",
}


@dataclass
class KahanSum:
    """A compensated running sum (Kahan): total and the low-order bits lost so far."""

    total: jnp.ndarray
    compensation: jnp.ndarray

    def add(self, x) -> KahanSum:
        y = x - self.compensation
        total = self.total + y
        return KahanSum(total, (total - self.total) - y)


@dataclass
class SimCarry:
    """Everything a run carries from step to step; saving it is an exact checkpoint."""

    integrator: Any
    step: jnp.ndarray
    dissipated: KahanSum
    injected: KahanSum        # drive work + ablation energy (contract.md: injected_energy)
    ablation: KahanSum        # the ablation's part alone (ablation_energy; zero without an ablation)
    fault: jnp.ndarray
    fault_step: jnp.ndarray
    fault_disk: jnp.ndarray
    neighbor_capacity: jnp.ndarray
    neighbor_skin: jnp.ndarray
    neighbors: Any = None
    springs: Any = None       # with spin: the contacts' tangential springs (rotation.ContactHistory), else None;
                              # with ``neighbors`` the force model's state (sphere_md.pair_sources.ContactState)

    @property
    def force_state(self):
        """The force model's state: None, the neighbor list, or with spin the list and the springs."""
        return self.neighbors if self.springs is None else ContactState(self.neighbors, self.springs)


# (cell_capacity, max_neighbors, max_pairs, contact_capacity, wall_capacity): the list's static capacities, kept
# in the carry.
CAPACITY_FIELDS = len(nl.Capacities.FIELDS)


def _neighbor_fields(neighbors, dtype):
    if neighbors is None:
        return jnp.zeros((CAPACITY_FIELDS,), jnp.int32), jnp.zeros((), dtype)
    return neighbors.capacities.as_array(), jnp.asarray(neighbors.skin, dtype)


def run_forces(neighbors, pairs=None, axis_name=None) -> ForceModel:
    """The force model of a run whose carry holds ``neighbors``: with a list, the Verlet list refreshed at every
    force evaluation (the members of the vmapped axis ``axis_name`` rebuilding together); without one, the
    all-pairs source ``pairs`` (default :class:`AllPairs`, JAX's own backward)."""
    if neighbors is not None:
        if pairs is not None and not isinstance(pairs, VerletList):
            raise ValueError(f"a run with a neighbor list takes its pairs from it, not from {pairs!r}")
        return ForceModel(VerletList(refresh=True, axis_name=axis_name))
    if pairs is not None and not isinstance(pairs, AllPairs):
        raise ValueError(f"the pair source {pairs!r} needs a neighbor list in the carry")
    return ForceModel(AllPairs() if pairs is None else pairs)


def run_integrator(integrator, neighbors, pairs=None, axis_name=None):
    """The integrator ``integrator`` (a name or an Integrator) over the run's force model (:func:`run_forces`).
    An integrator of one's own without a factory cannot be given the refreshed list: refused with one line."""
    integ = get_integrator(integrator)
    if integ.factory is None and neighbors is not None:
        raise ValueError(f"the integrator {integ.name!r} has no factory over a force model (Integrator.factory), so "
                         "it cannot refresh the neighbor list: run it with pairs='all' or give it a factory")
    return integ.over(run_forces(neighbors, pairs, axis_name))


def initial_carry(state: State, params: Params, integrator: str, t0=0.0, step0=0, neighbors=None,
                  pairs=None) -> SimCarry:
    """The carry at the start of a run (zero dissipated and injected work).

    ``neighbors``: a :class:`sphere_md.neighbors.NeighborList` valid at ``state`` (from
    :func:`sphere_md.neighbors.allocate`) to run with the O(N) pair loop, or None for all pairs (the source
    ``pairs``, :func:`run_forces`).
    """
    dtype = state.theta.dtype
    zero = jnp.zeros((), dtype)
    springs = contact_state(neighbors, dtype).springs if (params.spin and neighbors is not None) else None
    force_state = neighbors if springs is None else ContactState(neighbors, springs)
    kwargs = {} if neighbors is None else {"neighbors": force_state}
    capacity, skin = _neighbor_fields(neighbors, dtype)
    integ = run_integrator(integrator, neighbors, pairs)
    return SimCarry(integ.init(state, params, jnp.asarray(t0, dtype), **kwargs),
                    jnp.asarray(step0, jnp.int64 if jax.config.jax_enable_x64 else jnp.int32),
                    KahanSum(zero, zero), KahanSum(zero, zero), KahanSum(zero, zero),
                    jnp.zeros((), jnp.int32), jnp.full((), -1, jnp.int32), jnp.full((), -1, jnp.int32),
                    capacity, skin, neighbors, springs)


def observe(carry: SimCarry, params: Params, t, integrator: str, trajectory: bool = False, pairs=None) -> dict:
    """The recorded quantities at the carry's current state (one extra force evaluation, per record, with the
    run's force model as it is: its list is valid there)."""
    state = get_integrator(integrator).to_state(carry.integrator, params)
    pos_vel = _embedded(state, params)
    inter = run_forces(carry.neighbors, pairs).evaluate(carry.neighbors, *pos_vel, state.active, state.diameter,
                                                        state.mass, params, t)
    ke = kinetic_energy(state)
    l_z = angular_momentum_z(state, params)
    extra = {}
    if params.spin:
        spin = carry.integrator.spin
        ke_spin = rotation.spin_kinetic_energy(spin.omega, state.mass, state.diameter, state.active)
        l_z = l_z + rotation.spin_angular_momentum_z(pos_vel[0], spin.omega, state.mass, state.diameter,
                                                     state.active, params.surface)
        extra = {"kinetic_energy_spin": ke_spin}
    # the springs' energy is not in this evaluation (it has no history): add the carry's
    pe = inter.potential_energy
    if params.spin:
        pe = pe + 0.5 * params.k_t * jnp.sum(carry.springs.xi ** 2)
    record = {
        "kinetic_energy": ke,
        "potential_energy": pe,
        "total_energy": ke + extra.get("kinetic_energy_spin", 0.0) + pe,
        "dissipated_energy": carry.dissipated.total,
        "injected_energy": carry.injected.total,
        "ablation_energy": carry.ablation.total,
        "n_contacts": inter.n_contacts,
        "angular_momentum_z": l_z,
        "kinetic_energy_rotation": kinetic_energy_rotation(state, params),
        "max_pair_power": inter.max_pair_power,
        **extra,
        **params.surface.extra_observables(state),
    }
    if trajectory:
        record["trajectory_theta"] = state.theta
        record["trajectory_phi"] = state.phi
        record["trajectory_v_theta"] = state.v_theta
        record["trajectory_v_phi"] = state.v_phi
    return record


def _embedded(state: State, params: Params):
    return params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)


def _guard(info, integrator_state_leaves, pos, active, diameter, params: Params, t, neighbors, speed_squared=None,
           dt=None):
    """Fault code (0 = fine) and disk index of the step just taken (the disk only matters when code > 0).

    ``pos``, ``active``, ``diameter``: the disks after the step, at time ``t``; ``neighbors`` the list the step used;
    ``speed_squared`` (N,) |v_i|^2 after the step and ``dt`` the step: fault 4 when |v_i| dt > d_i / 2.
    Per step only four scalar reductions run (non-finite leaves, the deepest overlap ratio, a centre outside
    the band without the polar angle, the fastest disk); the disk is searched only at a fault (the cond's other
    branch).
    """
    inter = info.interactions
    # x * 0 is 0 for a finite x and NaN for an infinite or NaN one.
    def poison(axis):
        return sum(jnp.sum(x * 0, axis=axis(x)) for x in integrator_state_leaves)

    # Leaves of one shape summed first, then one reduction per shape: a sum is non-finite when a term is (or it
    # overflows, itself a blow-up), and one pass over the (N, 3) leaves instead of three is 0.04 ms a step at
    # N = 16 000.
    by_shape = {}
    for x in integrator_state_leaves:
        by_shape[x.shape] = by_shape[x.shape] + x if x.shape in by_shape else x
    finite = sum(jnp.sum(x * 0) for x in by_shape.values()) == 0
    deep = inter.max_overlap_ratio > 0.5
    outside = jnp.any(outside_band(pos, active, params, t))
    if speed_squared is None:
        fast = jnp.zeros((), bool)
        too_fast = jnp.zeros(active.shape, bool)
    else:
        too_fast = active & (speed_squared * (dt * dt) > 0.25 * diameter * diameter)
        fast = jnp.any(too_fast)
    code = jnp.where(~finite, 1, jnp.where(deep, 2, jnp.where(outside, 3, jnp.where(fast, 4, 0))))

    def which_disk():
        finite_disks = poison(lambda x: tuple(range(1, x.ndim))) == 0
        deepest = deepest_contact(pos, active, diameter, params, neighbors)[1]
        return jnp.where(code == 1, jnp.argmin(finite_disks),
                         jnp.where(code == 2, deepest,
                                   jnp.where(code == 3, jnp.argmax(outside_band(pos, active, params, t)),
                                             jnp.argmax(too_fast)))).astype(jnp.int32)

    # Under vmap the cond becomes a select: both branches run.
    disk = jax.lax.cond(code > 0, which_disk, lambda: jnp.zeros((), jnp.int32))
    return code.astype(jnp.int32), disk


def _per_disk_leaves(tree, n):
    return [x for x in jax.tree_util.tree_leaves(tree)
            if x.ndim >= 1 and x.shape[0] == n and jnp.issubdtype(x.dtype, jnp.floating)]


def scan_records(carry: SimCarry, params: Params, dt, t_start, *, integrator: str, n_records: int,
            record_every: int, trajectory: bool = False, guards: bool = True, remat: bool = False,
            axis_name=None, stop_step=None, pairs=None):
    """Advance ``n_records * record_every`` steps from ``carry``; return the new carry and the records.

    Pure and unjitted (differentiate it, vmap it, or jit it: :func:`advance` is its jitted form).
    Time is t_start + step * dt with the global step counter in the carry, so chunks compose exactly.
    Records are dicts of the SERIES names (plus ``max_pair_power``, and the trajectory if asked), each with
    a leading axis of length n_records.
    ``remat=True`` (static) wraps each step and each record in ``jax.checkpoint`` (nested remat): reverse mode
    then stores one carry per record plus one per step of the record being differentiated, not every step's
    intermediates, at the price of recomputing each step's forward twice.  Values are unchanged.
    ``pairs`` (static): the all-pairs source of a run without a list (:func:`run_forces`; the sensitivity's
    blocked backward).  The integrator is run over the run's force model (:func:`run_integrator`).
    With a neighbor list in the carry (``carry.neighbors``) the list is rebuilt at the start and updated at
    every step's force evaluation (module docstring); its ``overflow`` flag in the returned carry
    says whether the chunk must be redone with a larger list.  ``axis_name`` (static): the name of the vmapped
    member axis, so that the members of an ensemble agree on when to rebuild their lists.
    ``stop_step`` (traced, or None for no end): the run's last step.  A step that would go beyond it leaves the
    carry as it was (its result is discarded by a select), so the last record of a run whose ``steps`` is not a
    multiple of ``record_every`` closes a shorter interval at ``stop_step`` with the same compiled program
    (sphere_md.records).  The neighbor list alone is not held back: after the run's end nothing steps with it.
    """
    integ = run_integrator(integrator, carry.neighbors, pairs, axis_name)

    def one_step(c: SimCarry, _):
        t = t_start + c.step * dt
        nbrs = c.neighbors
        if nbrs is None:
            icarry, info = integ.step(c.integrator, params, t, dt)
        else:
            # the force model refreshes the list at the step's force evaluation: valid there by construction
            # (sphere_md.neighbors)
            icarry, info = integ.step(c.integrator, params, t, dt, neighbors=c.force_state)
            nbrs = info.neighbors
        springs = c.springs
        if isinstance(nbrs, ContactState):
            nbrs, springs = nbrs.neighbors, nbrs.springs
        new = SimCarry(icarry, c.step + 1, c.dissipated.add(info.dissipated_work),
                       c.injected.add(info.injected_work + info.ablation_work), c.ablation.add(info.ablation_work),
                       c.fault, c.fault_step, c.fault_disk, c.neighbor_capacity, c.neighbor_skin, nbrs, springs)
        beyond = None if stop_step is None else c.step >= stop_step
        if guards:
            # The disks' constants (diameters, masses, the active mask) pass through a step unchanged and cannot
            # turn non-finite in it: only the state the step made is checked.
            made = dataclasses.replace(icarry, active=None, diameter=None, mass=None)
            leaves = _per_disk_leaves(made, info.interactions.force.shape[0])
            after = integ.to_state(icarry, params)
            code, disk = _guard(info, leaves, positions_of(integ, icarry, params), after.active, after.diameter,
                                params, t + dt, nbrs, after.v_theta * after.v_theta + after.v_phi * after.v_phi, dt)
            first = (c.fault == 0) & (code > 0)
            if beyond is not None:
                first = first & ~beyond     # a discarded step cannot fault the run
            new = dataclasses.replace(
                new,
                fault=jnp.where(first, code, c.fault),
                fault_step=jnp.where(first, (c.step + 1).astype(jnp.int32), c.fault_step),
                fault_disk=jnp.where(first, disk, c.fault_disk))
            frozen = new.fault > 0
            if beyond is not None:
                frozen = frozen | beyond
            # Keep the last good state once faulted (the record then shows it, the host cuts it off).  A select
            # per leaf: 0.06-0.12 ms a step faster than a lax.cond at N = 16 000 (the cond copied the (N, 3)
            # leaves into its output buffers every step); under vmap a cond would become this select anyway.
            def keep(old, fresh):
                return jnp.where(frozen, old, fresh)

            new = dataclasses.replace(
                new, integrator=jax.tree_util.tree_map(keep, c.integrator, new.integrator),
                springs=jax.tree_util.tree_map(keep, c.springs, new.springs),
                step=keep(c.step, new.step), dissipated=jax.tree_util.tree_map(keep, c.dissipated, new.dissipated),
                injected=jax.tree_util.tree_map(keep, c.injected, new.injected),
                ablation=jax.tree_util.tree_map(keep, c.ablation, new.ablation))
        elif beyond is not None:
            def keep_before_end(old, fresh):
                return jnp.where(beyond, old, fresh)

            held = jax.tree_util.tree_map(keep_before_end, dataclasses.replace(c, neighbors=None),
                                          dataclasses.replace(new, neighbors=None))
            new = dataclasses.replace(held, neighbors=nbrs)
        return new, None

    if remat:
        one_step = jax.checkpoint(one_step)

    def one_record(c: SimCarry, _):
        c, _ = jax.lax.scan(one_step, c, None, length=record_every)
        return c, observe(c, params, t_start + c.step * dt, integrator, trajectory, pairs)

    if remat:
        one_record = jax.checkpoint(one_record)
    if carry.neighbors is None:
        return jax.lax.scan(one_record, carry, None, length=n_records)
    # A fresh build: the chunk then depends on the carry alone, not on the list's history (exact resume).  It
    # makes the list's pair table, which every rebuild of the chunk remakes, and which is dropped at the end so
    # that the returned carry has the structure of the one given (one compilation for every chunk).
    state = integ.to_state(carry.integrator, params)
    carry = dataclasses.replace(carry, neighbors=nl.rebuild(
        carry.neighbors, positions_of(integ, carry.integrator, params), state.active, params,
        statics=(state.diameter, state.mass)))
    carry, recorded = jax.lax.scan(one_record, carry, None, length=n_records)
    return dataclasses.replace(carry, neighbors=dataclasses.replace(carry.neighbors, table=None)), recorded


# XLA's CPU pipeline removes jax.lax.optimization_barrier before fusion (the pass "cse_barrier_expander"), so the
# barriers that keep a producer from being recomputed in every consumer fusion (the drift's outputs, the pair
# terms) would do nothing there.  The run loop keeps them: 5-8 % of a step at N = 16 000 (docs/performance.md).
# Only for the CPU: other backends keep their own pipelines.
BARRIER_COMPILER_OPTIONS = {"xla_disable_hlo_passes": "cse_barrier_expander"}


@functools.cache
def _advance_for(backend: str):
    return stored_jit(scan_records, static_argnames=("integrator", "n_records", "record_every", "trajectory",
                                                     "guards", "remat", "axis_name", "pairs"),
                      compiler_options=BARRIER_COMPILER_OPTIONS if backend == "cpu" else None)


def advance_program():
    """The jitted :func:`scan_records` of the default backend (``.lower(...)``, ``._cache_size()``, ...)."""
    return _advance_for(jax.default_backend())


def advance(carry: SimCarry, params: Params, dt, t_start, **options):
    """Jitted :func:`scan_records` (one compilation per integrator, chunk length and record interval; on the CPU
    compiled with BARRIER_COMPILER_OPTIONS); :func:`advance_program` is the jitted function itself."""
    return advance_program()(carry, params, dt, t_start, **options)


# One compiled program instead of ~100 op-by-op compilations (seconds at every CLI start).
_initial_carry_jit = jax.jit(initial_carry, static_argnames=("integrator",), compiler_options=RUN_ONCE)


@stored_jit(static_argnames=("integrator", "trajectory"), compiler_options=RUN_ONCE)
def _start_jit(state, params, integrator, t0, neighbors, trajectory):
    """(the initial carry, the record at t0): a run's start as one program (one compilation of ~1 s, not two)."""
    carry = initial_carry(state, params, integrator, t0, neighbors=neighbors)
    return carry, observe(carry, params, jnp.asarray(t0, state.theta.dtype), integrator, trajectory)
