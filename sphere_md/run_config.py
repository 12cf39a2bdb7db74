"""How a run is stepped and recorded, as one small frozen object validated once (diffrax's config objects).

    config = RunConfig(steps=20000, dt=1e-3, record_every=100)       # validated here, nowhere else
    sm.simulate(params, state, config=config)                        # = sm.simulate(params, state, steps=..., ...)
    sm.sweep(params, radii, ns, replicas, config=config)

A :class:`RunConfig` holds the options every driver shares: the number of steps and their length, the record
interval, the integrator, the start time, whether the trajectory is kept, the run-time guards, the chunk length
(progress, checkpoints) and the contact pair source with its Verlet skin.  It derives the record and chunk counts
(:attr:`RunConfig.n_records`, :attr:`RunConfig.chunk_records`) that :func:`sphere_md.driver.run_chunks` and the
compiled run loop use, so they are computed in one place.  The drivers also take the options as keywords (the
README's form); :func:`run_config_of` turns either into one RunConfig.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sphere_md import records
from sphere_md.inputs import InputError, check_int, check_range
from sphere_md.integrators import Integrator, get_integrator
from sphere_md.integrators import available as available_integrators
from sphere_md.neighbors import constants as nl_constants
from sphere_md.pair_sources import PAIR_BACKWARDS
from sphere_md.validation import validate_run_options

PAIRS = ("auto", "all", "neighbor")

# "auto" uses the neighbor list from this many disk slots on.  Measured on CPU (float32, area fraction 0.6,
# docs/performance.md): all pairs is faster only below N ~ 16-32, the list 4x faster at 64 and 20x at 256;
# below 64 either costs well under a millisecond a step, and the tiny systems keep the all-pairs path.
# (On a GPU the dense all-pairs loop is relatively cheaper; the crossover there is unmeasured.)
AUTO_NEIGHBOR_MIN_N = 64

# Verlet skin of the neighbor list [d] (sphere_md.neighbors.constants has the measurement behind it).
DEFAULT_SKIN = nl_constants.DEFAULT_SKIN


def choose_chunk(n_records: int, target: int) -> int:
    """The largest divisor of n_records not above target, so every chunk has one shape (one compilation)."""
    target = max(1, min(target, n_records))
    for size in range(target, 0, -1):
        if n_records % size == 0:
            return size
    return 1


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """The run options of :func:`sphere_md.simulate`, :func:`sphere_md.sweep` and :func:`sphere_md.sensitivity`.

    steps         steps to take (>= 0; 0 records the start alone)
    dt            the step [sqrt(d / g)], > 0
    record_every  steps between records (>= 1; the last record closes a shorter interval when ``steps`` is not a
                  multiple of it: sphere_md.records)
    integrator    "verlet", "gear", ... (``sphere-md info``'s list; sphere_md.integrators), or an
                  :class:`sphere_md.integrators.Integrator` of your own (files store its ``name``; only a
                  registered name can be resumed from a file)
    t0            the time of the first record [sqrt(d / g)]
    trajectory    record every disk's position and velocity at each record
    guards        the run-time guards (non-finite values, deep overlaps, a disk leaving the band, a too-fast disk)
    chunk_steps   steps per compiled chunk (about: a chunk is a whole number of records that divides the run), the
                  unit of progress reports and checkpoints (>= 1)
    pairs         "all" (the N^2 pair loop), "neighbor" (the O(N) Verlet list) or "auto" (the list from
                  AUTO_NEIGHBOR_MIN_N disk slots on, and always with spin)
    skin          the list's Verlet skin [d], > 0

    Every value is checked when the object is made (:class:`sphere_md.InputError`, a ValueError, naming the value
    and its allowed range), so a driver given a RunConfig never re-validates it.
    """

    steps: int = 10000
    dt: float = 1e-3
    record_every: int = 100
    integrator: str = "verlet"
    t0: float = 0.0
    trajectory: bool = False
    guards: bool = True
    chunk_steps: int = 20000
    pairs: str = "auto"
    skin: float = DEFAULT_SKIN

    def __post_init__(self):
        # plain Python values (so the object is hashable and its fields go into files and static arguments as
        # they are), each checked once with one sentence naming the value and its range (InputError, a ValueError)
        steps, dt, record_every = validate_run_options(self.steps, self.dt, self.record_every)
        values = dict(steps=steps, dt=dt, record_every=record_every,
                      chunk_steps=check_int("chunk_steps", self.chunk_steps, 1),
                      skin=check_range("skin", self.skin, 0.0, None, low_open=True), t0=check_range("t0", self.t0),
                      trajectory=bool(self.trajectory), guards=bool(self.guards))
        if not isinstance(self.integrator, Integrator) and self.integrator not in available_integrators():
            raise InputError(f"integrator must be one of {', '.join(available_integrators())} or an Integrator, "
                             f"got {self.integrator!r}")
        if self.pairs not in PAIRS:
            raise InputError(f"pairs must be one of {', '.join(PAIRS)}, got {self.pairs!r}")
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def stepper(self) -> Integrator:
        """The integrator object the compiled run loop is given (the name resolved once, here)."""
        return get_integrator(self.integrator)

    @property
    def integrator_name(self) -> str:
        """The integrator's name, as files store it."""
        return self.stepper.name

    def replace(self, **changes) -> RunConfig:
        return dataclasses.replace(self, **changes)

    @property
    def n_records(self) -> int:
        """Records after the start: one per ``record_every`` steps and one at the last step (sphere_md.records)."""
        return records.n_records(self.steps, self.record_every)

    @property
    def chunk_records(self) -> int:
        """Records per compiled chunk: the largest divisor of :attr:`n_records` within ``chunk_steps``."""
        return choose_chunk(self.n_records, max(1, self.chunk_steps // self.record_every))

    @property
    def record_steps(self) -> np.ndarray:
        """The step of each record after the start, (n_records,) int."""
        return records.record_steps(self.steps, self.record_every)


ADJOINT_MODES = ("reverse", "forward")
SENSITIVITY_METHODS = ("window", "shadowing")


@dataclasses.dataclass(frozen=True)
class Adjoint:
    """How :func:`sphere_md.sensitivity` differentiates the run (the derivative's options, validated once).

    mode           "reverse" (``jax.value_and_grad`` through the rollout) or "forward" (``jax.jacfwd``)
    remat          reverse mode rematerialises every step and every record (nested ``jax.checkpoint``): memory
                   O((records + record_every) N) instead of O(steps N)
    window         None (the exact derivative of the whole rollout) or tau [sqrt(d / g)]: truncated
                   backpropagation, the carry's derivative cut at the start of every window of length tau (a
                   multiple of record_every * dt, checked against the run's RunConfig)
    pair_backward  reverse mode's derivative of the all-pairs loop: "blocked" (the chunked custom VJP of
                   sphere_md.pair_gradient) or "autodiff"; the values are the same
    method         "window": the derivative of the rollout (exact, or truncated with ``window``), as above;
                   "shadowing": non-intrusive least-squares shadowing over [average_from, T]
                   (:mod:`sphere_md.shadowing`), forward tangents only (mode, remat and pair_backward unused)
    unstable       shadowing: the number m of homogeneous tangents, at least the positive Lyapunov exponents
    segment_steps  shadowing: steps per segment between two QR factorisations
    """

    mode: str = "reverse"
    remat: bool = True
    window: float | None = None
    pair_backward: str = "blocked"
    method: str = "window"
    unstable: int = 64
    segment_steps: int = 100

    def __post_init__(self):
        if self.method not in SENSITIVITY_METHODS:
            raise InputError(f"method must be one of {', '.join(SENSITIVITY_METHODS)}, got {self.method!r}")
        if self.method == "shadowing" and self.window is not None:
            raise InputError(f"window {self.window:g} is the window method's truncation; the shadowing method has "
                             "none (drop the window)")
        object.__setattr__(self, "unstable", check_int("unstable", self.unstable, 1))
        object.__setattr__(self, "segment_steps", check_int("segment_steps", self.segment_steps, 1))
        if self.mode not in ADJOINT_MODES:
            raise InputError(f"mode must be one of {', '.join(ADJOINT_MODES)}, got {self.mode!r}")
        if self.pair_backward not in PAIR_BACKWARDS:
            raise InputError(f"pair_backward must be one of {', '.join(PAIR_BACKWARDS)}, got {self.pair_backward!r}")
        if self.window is not None:
            object.__setattr__(self, "window", check_range("window", self.window, 0.0, None, low_open=True))
        object.__setattr__(self, "remat", bool(self.remat))


RUN_OPTIONS = tuple(f.name for f in dataclasses.fields(RunConfig))
def run_config_of(config: RunConfig | None, **options) -> RunConfig:
    """``config``, or a RunConfig from the keywords ``options`` (the drivers' keyword form).

    The two forms do not mix: with ``config`` given, every keyword must keep its default (TypeError otherwise), so
    that no option given by keyword is silently overridden.
    """
    return _object_of(RunConfig, config, options, "config")


def adjoint_of(adjoint: Adjoint | None, **options) -> Adjoint:
    """``adjoint``, or an Adjoint from the keywords ``options`` (mode, remat, window, pair_backward); not both."""
    return _object_of(Adjoint, adjoint, options, "adjoint")


def _object_of(kind, given, options, argument):
    fields = tuple(f.name for f in dataclasses.fields(kind))
    unknown = set(options) - set(fields)
    if unknown:
        raise TypeError(f"unknown options {', '.join(sorted(unknown))}; {kind.__name__} has {', '.join(fields)}")
    if given is None:
        return kind(**options)
    if not isinstance(given, kind):
        raise TypeError(f"{argument} must be a sphere_md.{kind.__name__}, got {type(given).__name__}")
    defaults = kind()
    changed = [k for k, v in options.items() if not _same(v, getattr(defaults, k))]
    if changed:
        raise TypeError(f"pass the options either in {argument} or as keywords, not both (got {', '.join(changed)} "
                        f"beside {argument})")
    return given


def _same(a, b) -> bool:
    return a is b or (type(a) is type(b) and a == b)
