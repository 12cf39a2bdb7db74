"""Time integration as one compiled program: ``lax.scan`` over records, each a ``lax.scan`` over steps.

:func:`simulate` is the Python entry point.  It runs the compiled :func:`advance` in chunks (so a long run can
report progress and be checkpointed between chunks) and returns a :class:`SimulationResult` holding the
recorded series (contract.md names), the final State and the run's status.

Run-time guards, cheap enough to leave on, are evaluated every step inside the scan: a non-finite position
or velocity, an overlap deeper than half a diameter, a disk centre outside the band.  The first fault freezes
the carry (later steps keep the pre-fault state), and the host keeps every record up to the fault and marks
the run ``failed: <why> at step <k> (disk <i>)``.

Pairs: ``pairs="all"`` evaluates the contacts over all N^2 pairs; ``pairs="neighbor"`` over an O(N) neighbor list
(:mod:`sphere_md.neighbors`) that the carry holds (``SimCarry.neighbors``).  Inside the scan the list is updated at
every force evaluation, at the positions of that evaluation (the integrator calls the run loop's refresh function
there: rebuilt when a disk has moved more than skin / 2 (1 - 1e-2) since its last build), so no contact is ever
missed, however long a step; the law runs over its contact list (the pairs closer than d_ij + skin / 12, remade from
the list with the same rule at a twelfth of the skin) unless the model has spin.  Every chunk starts with a fresh
build at the chunk's positions, so a chunk's result depends only on the carry (and the list's capacities, which the
carry keeps in ``neighbor_capacity``): a run resumed from a checkpoint, whose list is rebuilt, stays bitwise equal
to the uninterrupted one.  After every chunk the host checks the list's overflow flag; if set, the list is
re-allocated with larger capacities and the chunk is redone from the pre-chunk carry: pairs are never
dropped.  ``pairs="auto"`` (the default) takes all pairs below ``AUTO_NEIGHBOR_MIN_N`` disk slots, where they are
faster (measured: benchmarks/throughput.py, docs/performance.md).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sphere_md import capacities, records, rotation
from sphere_md import neighbors as nl
from sphere_md._pytree import dataclass
from sphere_md.forces import deepest_contact, interactions, outside_band
from sphere_md.integrators import get_integrator
from sphere_md.integrators.base import positions_of
from sphere_md.observables import angular_momentum_z, kinetic_energy, kinetic_energy_rotation
from sphere_md.params import Params
from sphere_md.rotation import ContactHistory, SpinCarry, remap_history
from sphere_md.state import State

SERIES = ("kinetic_energy", "potential_energy", "total_energy", "dissipated_energy", "n_contacts",
          "angular_momentum_z", "kinetic_energy_rotation", "injected_energy", "ablation_energy")

# Per-disk series recorded with ``trajectory=True``: positions and velocities (time, particle).
TRAJECTORY_SERIES = ("trajectory_theta", "trajectory_phi", "trajectory_v_theta", "trajectory_v_phi")


def recorded_series(params: Params, trajectory: bool) -> list[str]:
    """The names of a run's records, in order: SERIES, the pair-power monitor, the spin's KE with spin, the
    surface's own (:attr:`sphere_md.surfaces.base.Surface.extra_series`), the trajectory when kept."""
    return (list(SERIES) + ["max_pair_power"] + (["kinetic_energy_spin"] if params.spin else [])
            + list(params.surface.extra_series) + (list(TRAJECTORY_SERIES) if trajectory else []))

FAULTS = {
    1: "non-finite position or velocity",
    2: "overlap deeper than half a diameter",
    3: "a disk centre left the band",
    # a blow-up the other guards can miss: along the parallels a disk's speed can grow without bound while it
    # stays in the band (an unstable ablation); contacts are missed long before, and its float32 KE overflows
    4: "a disk moved more than half its diameter in one step",
}

PAIRS = ("auto", "all", "neighbor")
# "auto" uses the neighbor list from this many disk slots on.  Measured on CPU (float32, area fraction 0.6,
# docs/performance.md): all pairs is faster only below N ~ 16-32, the list 4x faster at 64 and 20x at 256;
# below 64 either costs well under a millisecond a step, and the tiny systems keep the all-pairs path.
# (On a GPU the dense all-pairs loop is relatively cheaper; the crossover there is unmeasured.)
AUTO_NEIGHBOR_MIN_N = 64
# Verlet skin of the neighbor list [d]: rebuilds every ~skin / (4 v dt) steps against (1 + skin)^2 more pairs.
DEFAULT_SKIN = 0.3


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


# SimCarry fields:
#   neighbor_capacity  (5,) int32: (cell_capacity, max_neighbors, max_pairs, contact_capacity, wall_capacity) of
#                      the neighbor list, zeros for all pairs;
#                      kept in checkpoints so that a resumed run rebuilds a list of the same shapes
#   neighbor_skin      the list's skin [d] (0 for all pairs)
#   neighbors          the NeighborList (None for all pairs); not part of a checkpoint (SimulationResult.carry
#                      has None here): it is rebuilt from the positions and neighbor_capacity


# (cell_capacity, max_neighbors, max_pairs, contact_capacity, wall_capacity): the list's static capacities, kept
# in the carry.
CAPACITY_FIELDS = 5


def _neighbor_fields(neighbors, dtype):
    if neighbors is None:
        return jnp.zeros((CAPACITY_FIELDS,), jnp.int32), jnp.zeros((), dtype)
    return (jnp.array([neighbors.cell_capacity, neighbors.max_neighbors, neighbors.max_pairs,
                       neighbors.contact_capacity, neighbors.wall_capacity], jnp.int32),
            jnp.asarray(neighbors.skin, dtype))


def initial_carry(state: State, params: Params, integrator: str, t0=0.0, step0=0, neighbors=None) -> SimCarry:
    """The carry at the start of a run (zero dissipated and injected work).

    ``neighbors``: a :class:`sphere_md.neighbors.NeighborList` valid at ``state`` (from
    :func:`sphere_md.neighbors.allocate`) to run with the O(N) pair loop, or None for all pairs.
    """
    dtype = state.theta.dtype
    zero = jnp.zeros((), dtype)
    kwargs = {} if neighbors is None else {"neighbors": neighbors}
    capacity, skin = _neighbor_fields(neighbors, dtype)
    return SimCarry(get_integrator(integrator).init(state, params, jnp.asarray(t0, dtype), **kwargs),
                    jnp.asarray(step0, jnp.int64 if jax.config.jax_enable_x64 else jnp.int32),
                    KahanSum(zero, zero), KahanSum(zero, zero), KahanSum(zero, zero),
                    jnp.zeros((), jnp.int32), jnp.full((), -1, jnp.int32), jnp.full((), -1, jnp.int32),
                    capacity, skin, neighbors)


def checkpoint_template(state: State, params: Params, integrator: str, spring_slots: int = 0,
                        members: int | None = None) -> SimCarry:
    """The structure, shapes and dtypes (``jax.ShapeDtypeStruct`` leaves) of a checkpointed carry: the SimCarry
    of :func:`initial_carry` at ``state`` (arrays or ShapeDtypeStructs of one run) without its neighbor list.

    With ``params.spin`` the carry also holds the spins and the springs' history, whose length is the list's
    pair capacity at the checkpoint (``spring_slots``: its ``neighbor_capacity[2]``); the list itself is not
    needed.  ``members``: prepend a member axis of that length to every leaf (a sweep's carry).
    """
    plain = dataclasses.replace(params, spin=False)
    carry = jax.eval_shape(lambda s, p: initial_carry(s, p, integrator), state, plain)
    if params.spin:
        n, dtype = state.theta.shape[-1], state.theta.dtype
        spin = SpinCarry(jax.ShapeDtypeStruct((n,), dtype), jax.ShapeDtypeStruct((n,), dtype),
                         ContactHistory(jax.ShapeDtypeStruct((spring_slots,), jnp.int32),
                                        jax.ShapeDtypeStruct((spring_slots,), jnp.int32),
                                        jax.ShapeDtypeStruct((spring_slots,), dtype)))
        carry = dataclasses.replace(carry, integrator=dataclasses.replace(carry.integrator, spin=spin))
    if members is not None:
        carry = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct((members,) + tuple(x.shape), x.dtype), carry)
    return carry


def spring_slots_of(ds, group: str = "carry") -> int:
    """The springs' history length of a checkpoint in ``ds`` (0 without one): its list's pair capacity."""
    name = f"checkpoint_{group}_neighbor_capacity"
    if name not in ds:
        return 0
    return int(np.asarray(ds[name].values).reshape(-1, CAPACITY_FIELDS).max(axis=0)[2])


def observe(carry: SimCarry, params: Params, t, integrator: str, trajectory: bool = False) -> dict:
    """The recorded quantities at the carry's current state (one extra force evaluation, per record)."""
    state = get_integrator(integrator).to_state(carry.integrator, params)
    pos_vel = _embedded(state, params)
    inter = interactions(*pos_vel, state.active, state.diameter, state.mass, params, t, carry.neighbors)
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
        pe = pe + 0.5 * params.k_t * jnp.sum(carry.integrator.spin.history.xi ** 2)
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
            axis_name=None, stop_step=None):
    """Advance ``n_records * record_every`` steps from ``carry``; return the new carry and the records.

    Pure and unjitted (differentiate it, vmap it, or jit it: :func:`advance` is its jitted form).
    Time is t_start + step * dt with the global step counter in the carry, so chunks compose exactly.
    Records are dicts of the SERIES names (plus ``max_pair_power``, and the trajectory if asked), each with
    a leading axis of length n_records.
    ``remat=True`` (static) wraps each step and each record in ``jax.checkpoint`` (nested remat): reverse mode
    then stores one carry per record plus one per step of the record being differentiated, not every step's
    intermediates, at the price of recomputing each step's forward twice.  Values are unchanged.
    With a neighbor list in the carry (``carry.neighbors``) the list is rebuilt at the start and updated at
    every step's force evaluation (module docstring); its ``overflow`` flag in the returned carry
    says whether the chunk must be redone with a larger list.  ``axis_name`` (static): the name of the vmapped
    member axis, so that the members of an ensemble agree on when to rebuild their lists.
    ``stop_step`` (traced, or None for no end): the run's last step.  A step that would go beyond it leaves the
    carry as it was (its result is discarded by a select), so the last record of a run whose ``steps`` is not a
    multiple of ``record_every`` closes a shorter interval at ``stop_step`` with the same compiled program
    (sphere_md.records).  The neighbor list alone is not held back: after the run's end nothing steps with it.
    """
    integ = get_integrator(integrator)

    def one_step(c: SimCarry, _):
        t = t_start + c.step * dt
        nbrs = c.neighbors
        if nbrs is None:
            icarry, info = integ.step(c.integrator, params, t, dt)
        else:
            state = integ.to_state(c.integrator, params)
            statics = (state.diameter, state.mass)

            def refresh(pos):
                # at the step's force evaluation: the list is valid there by construction (sphere_md.neighbors)
                return nl.update(nbrs, pos, state.active, params, axis_name, statics=statics)

            icarry, info = integ.step(c.integrator, params, t, dt, neighbors=refresh)
            nbrs = info.neighbors
        new = SimCarry(icarry, c.step + 1, c.dissipated.add(info.dissipated_work),
                       c.injected.add(info.injected_work + info.ablation_work), c.ablation.add(info.ablation_work),
                       c.fault, c.fault_step, c.fault_disk, c.neighbor_capacity, c.neighbor_skin, nbrs)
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
        return c, observe(c, params, t_start + c.step * dt, integrator, trajectory)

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
    return jax.jit(scan_records, static_argnames=("integrator", "n_records", "record_every", "trajectory", "guards",
                                                  "remat", "axis_name"),
                   compiler_options=BARRIER_COMPILER_OPTIONS if backend == "cpu" else None)


def advance(carry: SimCarry, params: Params, dt, t_start, **options):
    """Jitted :func:`scan_records` (one compilation per integrator, chunk length and record interval; on the CPU
    compiled with BARRIER_COMPILER_OPTIONS).  ``advance.lower(...)`` gives its lowering."""
    return _advance_for(jax.default_backend())(carry, params, dt, t_start, **options)


advance.lower = lambda *args, **kwargs: _advance_for(jax.default_backend()).lower(*args, **kwargs)


# One compiled program instead of ~100 op-by-op compilations (seconds at every CLI start).
_initial_carry_jit = jax.jit(initial_carry, static_argnames=("integrator",))


@functools.partial(jax.jit, static_argnames=("integrator", "trajectory"))
def _observe_jit(carry, params, t, integrator, trajectory):
    return observe(carry, params, t, integrator, trajectory)


# ------------------------------------------------------------------------------------- the neighbor list, host side
def resolve_pairs(pairs: str, n_slots: int, spin: bool = False) -> str:
    """"all" or "neighbor" for a ``pairs`` option ("auto": the list from AUTO_NEIGHBOR_MIN_N disk slots on, and
    always with ``spin``, whose tangential springs live on the list's pairs)."""
    if pairs not in PAIRS:
        raise ValueError(f"pairs must be one of {', '.join(PAIRS)}, got {pairs!r}")
    if spin:
        if pairs == "all":
            raise ValueError("the model with spin needs the neighbor list: use pairs='auto' or 'neighbor'")
        return "neighbor"
    if pairs == "auto":
        return "neighbor" if n_slots >= AUTO_NEIGHBOR_MIN_N else "all"
    return pairs


@functools.partial(jax.jit, static_argnames=("integrator", "batched"))
def _positions_jit(integrator_carry, params, integrator, batched=False):
    """(positions, active, diameter) of an integrator carry (each with a member axis when ``batched``)."""
    integ = get_integrator(integrator)

    def one(c, p):
        state = integ.to_state(c, p)
        return positions_of(integ, c, p), state.active, state.diameter

    return jax.vmap(one)(integrator_carry, params) if batched else one(integrator_carry, params)


@functools.partial(jax.jit, static_argnames=("batched",))
def _remap_springs(history, nbrs, batched):
    def one(h, nb):
        return remap_history(h, nb, nb.idx.shape[0])

    return jax.vmap(one)(history, nbrs) if batched else one(history, nbrs)


def _with_list(carry: SimCarry, nbrs, batched: bool) -> SimCarry:
    dtype = carry.neighbor_skin.dtype
    spin = getattr(carry.integrator, "spin", None)
    if spin is not None and nbrs is not None and spin.history.pair_i.shape != nbrs.pair_i.shape:
        # a list of another size (allocated, re-allocated): the springs move onto its pairs before the scan
        spin = dataclasses.replace(spin, history=_remap_springs(spin.history, nbrs, batched))
        carry = dataclasses.replace(carry, integrator=dataclasses.replace(carry.integrator, spin=spin))
    capacity, skin = _neighbor_fields(nbrs, dtype)
    if nbrs is not None:
        skin = jnp.asarray(nbrs.skin, dtype)
    if batched:
        members = carry.neighbor_capacity.shape[0]
        capacity = jnp.broadcast_to(capacity, (members, CAPACITY_FIELDS))
        skin = jnp.broadcast_to(skin, (members,))
    return dataclasses.replace(carry, neighbors=nbrs, neighbor_capacity=capacity, neighbor_skin=skin)


def attach_neighbors(carry: SimCarry, params: Params, integrator: str, mode: str, skin: float = DEFAULT_SKIN,
                     batched: bool = False) -> SimCarry:
    """``carry`` with a neighbor list allocated at its positions (``mode`` "neighbor") or with none ("all").

    Host side.  When the carry already names capacities (``neighbor_capacity``, e.g. from a checkpoint) the
    list gets exactly those and the stored skin, so the resumed run has the shapes of the uninterrupted one.
    ``batched``: the carry and params have a leading member axis (capacities shared by the members).
    """
    if mode == "all":
        return _with_list(carry, None, batched)
    pos, active, diameter = _positions_jit(carry.integrator, params, integrator, batched)
    stored = np.asarray(carry.neighbor_capacity).reshape(-1, CAPACITY_FIELDS).max(axis=0)
    if stored[1] > 0:
        nbrs = nl.allocate(pos, active, diameter, params, skin=float(np.max(np.asarray(carry.neighbor_skin))),
                           cell_capacity=int(stored[0]), max_neighbors=int(stored[1]),
                           max_pairs=int(stored[2]) if stored[2] > 0 else None,
                           max_contacts=int(stored[3]) if stored[3] > 0 else None,
                           max_walls=int(stored[4]) if stored[4] > 0 else None)
    else:
        nbrs = nl.allocate(pos, active, diameter, params, skin=skin)
    return _with_list(carry, nbrs, batched)


def regrow_neighbors(before: SimCarry, overflowed: SimCarry, params: Params, integrator: str,
                     batched: bool = False) -> SimCarry:
    """The pre-chunk carry ``before`` with a list large enough for what the overflowed chunk met."""
    pos, active, diameter = _positions_jit(before.integrator, params, integrator, batched)
    return _with_list(before, nl.reallocate(overflowed.neighbors, pos, active, diameter, params), batched)


def without_neighbors(carry: SimCarry) -> SimCarry:
    """The checkpoint form of a carry: the list dropped (it is rebuilt on resume), its capacities kept."""
    return dataclasses.replace(carry, neighbors=None)


def overflowed(carry: SimCarry) -> bool:
    """Whether the carry's neighbor list (any member's) overflowed during the last chunk (host sync)."""
    return carry.neighbors is not None and bool(np.any(np.asarray(carry.neighbors.overflow)))


def until_fits(run, start, regrow, did_overflow=lambda outputs: overflowed(outputs[0])):
    """Host: ``outputs = run(start)``, redone from ``start = regrow(start, outputs)`` while
    ``did_overflow(outputs)``: a chunk whose neighbor list overflowed is redone from its beginning with a larger
    list, so a pair is never dropped.  The one redo loop of the package (run, sweep, sensitivity, benchmarks).

    By default ``outputs`` is ``(carry, recorded)`` of :func:`advance` and the overflow flag is the carry's list's.
    Returns (the start that fitted, its outputs, how many times the chunk was redone).
    """
    outputs = run(start)
    redone = 0
    while did_overflow(outputs):
        start = regrow(start, outputs)
        redone += 1
        outputs = run(start)
    return start, outputs, redone


@dataclasses.dataclass
class SimulationResult:
    """What a run returns: the series (numpy, by contract.md name), the final State, and the status.

    ``series['time']`` holds the record times; the other entries of ``series`` are the SERIES names (and,
    with ``trajectory=True``, ``trajectory_theta``/``trajectory_phi`` and the velocities
    ``trajectory_v_theta``/``trajectory_v_phi`` of shape (time, particle)).
    ``status`` is "complete", "running" (a checkpoint), or "failed: <why>".  ``carry`` is the exact
    checkpoint from which :func:`simulate` can continue (without its neighbor list, which a continuation rebuilds).
    """

    series: dict
    final_state: State
    status: str
    params: Params
    options: dict
    carry: SimCarry | None = None
    fault: dict | None = None
    neighbor_stats: dict | None = None


def choose_chunk(n_records: int, target: int) -> int:
    """The largest divisor of n_records not above target, so every chunk has one shape (one compilation)."""
    target = max(1, min(target, n_records))
    for size in range(target, 0, -1):
        if n_records % size == 0:
            return size
    return 1


def simulate(params: Params, state: State, *, steps: int = 10000, dt: float = 1e-3, record_every: int = 100,
             integrator: str = "verlet", t0: float = 0.0, trajectory: bool = False, guards: bool = True,
             chunk_steps: int = 20000, callback: Callable[[SimulationResult], Any] | None = None,
             carry: SimCarry | None = None, previous: dict | None = None, pairs: str = "auto",
             skin: float = DEFAULT_SKIN) -> SimulationResult:
    """Integrate ``state`` for ``steps`` steps of ``dt``, recording every ``record_every`` steps.

    Records at t0, after every ``record_every`` steps and at the last step (``steps`` need not be a multiple of
    ``record_every``; ``steps=0`` records t0 alone: sphere_md.records): kinetic, potential (gravity + contact + wall),
    total energy, the cumulative dissipated and injected work, contact count, L_z and its rigid-rotation KE.
    The run goes in chunks of about ``chunk_steps`` steps (one compiled function for all of them);
    ``callback(result_so_far)`` is called after each chunk (progress, checkpoints).  To continue a run pass
    the checkpoint ``carry`` and the ``previous`` series of the result it came from.
    ``params`` and ``state`` should share one float dtype (float32 by default, float64 with jax x64).
    ``pairs``: "all" (the N^2 pair loop), "neighbor" (the O(N) neighbor list with Verlet ``skin`` [d]) or "auto"
    (the faster of the two for this N: the list from AUTO_NEIGHBOR_MIN_N disks on); results agree to round-off.
    The choice made is ``result.options["pairs"]``; ``result.neighbor_stats["redone_chunks"]`` counts the
    chunks redone after a neighbor-list overflow, ``["builds"]`` the list's builds (one per chunk and one per
    rebuild) during this call (diagnostics only: not written to files, so a resumed run's file stays equal).
    """
    if steps < 0 or record_every < 1:
        raise ValueError(f"steps ({steps}) must be >= 0 and record_every ({record_every}) >= 1")
    dtype = state.theta.dtype
    given_params = params
    params = params.astype(dtype)
    n_records = records.n_records(steps, record_every)
    mode = resolve_pairs(pairs, int(state.theta.shape[-1]), params.spin)
    options = dict(steps=steps, dt=dt, record_every=record_every, integrator=integrator, t0=t0, pairs=mode)
    stats = dict(redone_chunks=0, builds=0)
    if carry is None:
        nbrs = None
        if mode == "neighbor":
            pos, _ = _embedded(state, params)
            # sized for the pile the run can reach (sphere_md.capacities), so that the run loop compiles once
            nbrs = capacities.allocate(pos, state, params, skin)
        carry = _initial_carry_jit(state, params, integrator, t0, neighbors=nbrs)
        first = jax.device_get(_observe_jit(carry, params, jnp.asarray(t0, dtype), integrator, trajectory))
        series = {k: [np.asarray(v)[None]] for k, v in first.items()}
        series["time"] = [np.array([t0])]
    else:
        series = {k: [np.asarray(v)] for k, v in previous.items()}
        carry = attach_neighbors(carry, params, integrator, mode, skin)
    done_records = records.records_done(int(carry.step), record_every)
    chunk = choose_chunk(n_records, max(1, chunk_steps // record_every))
    dt_arr, t0_arr = jnp.asarray(dt, dtype), jnp.asarray(t0, dtype)
    # traced, so that every run length shares one program; the last record closes at this step (sphere_md.records)
    stop_step = jnp.asarray(steps)
    all_steps = records.record_steps(steps, record_every)
    status = "complete"
    fault = None
    while done_records < n_records:
        before, (carry, recorded), redone = until_fits(
            lambda start: advance(start, params, dt_arr, t0_arr, integrator=integrator, n_records=chunk,
                                  record_every=record_every, trajectory=trajectory, guards=guards,
                                  stop_step=stop_step),
            carry, lambda start, out: regrow_neighbors(start, out[0], params, integrator))
        stats["redone_chunks"] += redone
        recorded = jax.device_get(recorded)
        if carry.neighbors is not None:
            stats["builds"] += int(carry.neighbors.n_builds) - int(before.neighbors.n_builds)
        steps_of_records = all_steps[done_records:done_records + chunk]
        fault_code = int(carry.fault)
        keep = chunk
        if fault_code:
            keep = int(np.sum(steps_of_records < int(carry.fault_step)))
        for k, v in recorded.items():
            series[k].append(np.asarray(v)[:keep])
        series["time"].append(t0 + steps_of_records[:keep] * dt)
        done_records += chunk
        if fault_code:
            fault = dict(code=fault_code, step=int(carry.fault_step), disk=int(carry.fault_disk),
                         reason=FAULTS[fault_code])
            status = f"failed: {FAULTS[fault_code]} at step {fault['step']} (disk {fault['disk']})"
            break
        if callback is not None and done_records < n_records:
            callback(_result(series, carry, params, given_params, integrator, "running", options, None, stats))
    return _result(series, carry, params, given_params, integrator, status, options, fault, stats)


def _result(series, carry, params, given_params, integrator, status, options, fault, stats=None) -> SimulationResult:
    joined = {k: np.concatenate(v) for k, v in series.items()}
    final = jax.device_get(get_integrator(integrator).to_state(carry.integrator, params))
    return SimulationResult(joined, final, status, given_params, dict(options), without_neighbors(carry), fault,
                            dict(stats or {}))
