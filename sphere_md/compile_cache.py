"""JAX's persistent compilation cache, on by default for the library and the CLI (issue 21, item 2).

A run's programs (the run loop, the observers, the list builds) take seconds to compile and are the same from one
process to the next; with the cache a second ``sphere-md run`` of the same shapes loads them from disk instead.

    folder     $SPHERE_MD_CACHE_DIR, else $XDG_CACHE_HOME/sphere_md/jax/<machine>, else
               ~/.cache/sphere_md/jax/<machine> (one folder per CPU type: :func:`machine_tag`)
    off        SPHERE_MD_CACHE_DIR=off (or none, 0, or empty), or ``sphere-md --no-cache COMMAND``
    yours      a cache folder you already gave JAX (JAX_COMPILATION_CACHE_DIR, or jax.config's
               jax_compilation_cache_dir set before sphere_md is imported) is kept as it is

Every program is stored, however fast it compiled (jax_persistent_cache_min_compile_time_secs = 0 unless
JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS says otherwise), so a warm run compiles nothing.
The cache is keyed by the program, the jax/jaxlib versions and the machine, so a stale entry is never used.

Noise: jaxlib 0.10.1's loader logs two spurious errors for every program it loads from the cache ("Target machine
feature +prefer-no-gather is not supported on the host machine ... could lead to execution errors such as
SIGILL": LLVM tuning preferences taken for CPU features, jax-ml/jax#38445, openxla/xla#44565), ~70 lines for a
warm default run; the entries load and run correctly (same machine, checked by the tests' bitwise resumes).
``import sphere_md`` therefore keeps XLA's C++ log to fatal messages (TF_CPP_MIN_LOG_LEVEL=3) unless the
environment already sets TF_CPP_MIN_LOG_LEVEL or jax was imported first; XLA errors that matter still reach
Python as exceptions.

Known risk: jaxlib 0.10.1 has crashed (segfault) inside LoadedExecutable.serialize(), the cache write, in pytest
processes that had compiled many hundreds of programs (~150 tests, 2026-12-14; tests/conftest.py, .ci/run).  A
CLI command compiles a handful; the mechanism grid runs each part in its own process.  No crash was seen in a
single command; if one is, SPHERE_MD_CACHE_DIR=off turns the cache off.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time

OFF = ("off", "none", "0", "")
ENVIRONMENT = "SPHERE_MD_CACHE_DIR"


def machine_tag() -> str:
    """A short name for this machine's CPU (architecture and a hash of its instruction-set flags): XLA:CPU code
    compiled for one CPU can crash (SIGILL) on another, and jaxlib's own check of that cannot be trusted (it
    rejects even its own machine's entries in words, jax-ml/jax#38445), so machines that share a home folder
    (a cluster's nodes) keep separate caches."""
    import hashlib
    import platform

    flags = ""
    try:
        with open("/proc/cpuinfo") as handle:
            flags = next((line for line in handle if line.startswith(("flags", "Features"))), "")
    except OSError:
        flags = platform.processor()
    digest = hashlib.sha1(" ".join(sorted(flags.split())).encode()).hexdigest()[:10]
    return f"{platform.machine() or 'cpu'}-{digest}"


def default_folder(environ=None) -> str:
    """$XDG_CACHE_HOME/sphere_md/jax/<machine>, or ~/.cache/sphere_md/jax/<machine> (:func:`machine_tag`)."""
    environ = os.environ if environ is None else environ
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "sphere_md", "jax", machine_tag())


def chosen_folder(environ=None) -> str | None:
    """The cache folder the environment asks for (None: off)."""
    environ = os.environ if environ is None else environ
    if ENVIRONMENT in environ:
        value = environ[ENVIRONMENT].strip()
        return None if value.lower() in OFF else os.path.expanduser(value)
    return default_folder(environ)


def enable(folder: str | None = None, *, force: bool = False) -> str | None:
    """Point JAX's persistent compilation cache at ``folder`` (default :func:`chosen_folder`); returns the folder
    in use, or None when off.  Leaves a folder already configured for JAX alone unless ``force``."""
    import jax

    current = jax.config.jax_compilation_cache_dir
    if current and not force:
        return current
    folder = chosen_folder() if folder is None else folder
    if folder is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return None            # an unwritable cache folder must never stop a run: compile instead
    jax.config.update("jax_compilation_cache_dir", folder)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        # every program, the small eager ones of placement and file writing too (~35 at 0.02-0.08 s each for a
        # default run): a warm run then compiles nothing
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder


def disable() -> None:
    """No persistent cache for the rest of this process (``sphere-md --no-cache``)."""
    import jax

    jax.config.update("jax_compilation_cache_dir", None)


#: the file attributes of :meth:`CompileTally.as_attrs` (measured by each run, never carried over on a resume)
TIMING_ATTRS = ("compile_time_s", "programs_compiled", "programs_loaded", "stepping_time_s")

#: JAX's compile-time events (jax.monitoring): tracing, lowering, and XLA's compilation (or a cache load)
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")


@dataclasses.dataclass
class CompileTally:
    """What a block of code spent on compilation, from JAX's own events (:func:`compile_time`).

    seconds       wall time during which the process was compiling [s]: the union of the events' intervals
                  (tracing, lowering to MLIR, XLA's compilation or a cache load), so a program compiled on another
                  thread while this one traces or runs (sphere_md.driver.CompileAhead) is not counted twice
    busy_seconds  the events' durations summed over threads [s] (at least ``seconds``)
    backend_runs  backend compilations JAX ran (a persistent-cache hit is one too: it loads instead)
    loaded        programs loaded from the persistent cache
    programs      programs XLA compiled: backend_runs - loaded
    """

    intervals: list = dataclasses.field(default_factory=list)
    backend_runs: int = 0
    loaded: int = 0

    @property
    def seconds(self) -> float:
        total, reach = 0.0, float("-inf")
        for start, end in sorted(self.intervals):
            if end > reach:
                total += end - max(start, reach)
                reach = end
        return total

    @property
    def busy_seconds(self) -> float:
        return sum(end - start for start, end in self.intervals)

    @property
    def programs(self) -> int:
        return self.backend_runs - self.loaded

    def as_attrs(self, wall: float | None = None) -> dict:
        """File attributes: compile_time_s (:attr:`seconds`), programs_compiled, programs_loaded, and with ``wall``
        (the block's wall time) stepping_time_s = wall - compile time (the rest: running the programs, I/O)."""
        seconds = self.seconds
        attrs = {"compile_time_s": round(seconds, 2), "programs_compiled": self.programs,
                 "programs_loaded": self.loaded}
        if wall is not None:
            attrs["stepping_time_s"] = round(max(wall - seconds, 0.0), 2)
        return attrs


@contextlib.contextmanager
def compile_time():
    """``with compile_time() as tally:`` counts the compilation the block does in this process (listeners on
    jax.monitoring's compile events, removed on exit; a child process counts its own)."""
    import jax.monitoring as monitoring

    tally = CompileTally()

    def on_duration(name, seconds, **_):
        if name in _COMPILE_EVENTS:
            end = time.perf_counter()
            tally.intervals.append((end - seconds, end))
            tally.backend_runs += name == _COMPILE_EVENTS[2]

    def on_event(name, **_):
        tally.loaded += name == "/jax/compilation_cache/cache_hits"

    monitoring.register_event_duration_secs_listener(on_duration)
    monitoring.register_event_listener(on_event)
    try:
        yield tally
    finally:
        monitoring.unregister_event_duration_listener(on_duration)
        monitoring.unregister_event_listener(on_event)
