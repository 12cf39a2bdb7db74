"""A reproduction's independent jobs (the studies' parts, the paper's checks) on a few worker processes.

XLA compiles a program on one thread and steps a batch of 100-disk members on about 1.5 of this machine's 2 cores,
so the parts of a grid, run side by side in two processes, finish sooner than one after the other
(``sphere-md reproduce --jobs``; docs/results/performance.md gives the quick grid both ways).  Each worker is a
long-lived process (spawned, so that no JAX runtime is forked) that keeps its compiled programs in memory; the jobs
whose programs have the same shapes (:func:`part_shape_key`) form one group that runs whole on one worker, and
idle workers take the groups costliest first (list scheduling, longest first).  What a job computes does not
depend on the worker that runs it: each writes its own file, and the parent builds the tables from the files
afterwards exactly as after a run in one process.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

import jax

from sphere_md import compile_cache
from sphere_md.params import LEAF_NAMES

#: one compilation of a new shape, in the cost unit of :func:`part_cost` (member particle-steps): ~8 s of a
#: sweep's programs at ~3e6 particle-steps / s (the quick grid, docs/results/performance.md, session 17)
COMPILE_COST = 2.4e7


def default_jobs() -> int:
    """Workers for ``sphere-md reproduce``: the cores this process may use, at most 4 (each worker holds ~1.2 GB
    and the grids have ~20 jobs)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:     # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(4, cores))


@dataclasses.dataclass(frozen=True)
class Job:
    """One unit of work: ``function(*args)`` (both picklable by reference: a module-level function), its
    ``cost`` estimate (any unit shared by the jobs of one call) and the ``key`` of the programs it compiles."""

    function: Callable
    args: tuple
    cost: float
    key: tuple


def part_shape_key(part) -> tuple:
    """What decides the programs a part's sweep compiles: the member count and disk slots, the run's static
    options and the Params' static choices (its traced leaves, radius, latitude, gamma ..., do not count, nor does
    a fixed band width: it only sets each member's latitude)."""
    static = tuple(sorted((k, str(v)) for k, v in part.changes if k not in LEAF_NAMES))
    return ("part", len(part.radii) * len(part.ns) * part.replicas, max(part.ns), part.record_every,
            part.trajectory, part.x64, part.integrator, static)


def part_cost(part) -> float:
    """Member particle-steps of a part (float64 counted twice)."""
    members = len(part.radii) * len(part.ns) * part.replicas
    return float(members * max(part.ns) * part.steps * (2 if part.x64 else 1))


def groups(jobs: Sequence[Job]) -> list[list[int]]:
    """The job indices grouped by key (each group runs whole on one worker, in the jobs' order), the costliest
    group first (its cost plus one COMPILE_COST): the order in which idle workers take them (list scheduling
    with the longest first)."""
    by_key: dict[tuple, list[int]] = {}
    for k, job in enumerate(jobs):
        by_key.setdefault(job.key, []).append(k)
    return sorted(by_key.values(), key=lambda ks: -(sum(jobs[k].cost for k in ks) + COMPILE_COST))


def _run_group(calls: Sequence[tuple]) -> list:
    """[(function(*args), start, end [s since the epoch], worker pid)] for each (function, args) in turn."""
    out = []
    for function, args in calls:
        started = time.time()
        result = function(*args)
        out.append((result, started, time.time(), os.getpid()))
    return out


def _init_worker(cache_folder: str | None, x64: bool) -> None:
    """A worker's JAX as its parent's: the same persistent-cache folder (or none) and float width."""
    jax.config.update("jax_enable_x64", x64)
    if cache_folder:
        compile_cache.enable(cache_folder, force=True)
    else:
        compile_cache.disable()


@dataclasses.dataclass(frozen=True)
class Usage:
    """How the workers spent a :func:`run`: each worker process's busy time [s], the span of the whole pool [s] and
    the number of workers at a time (fewer than the processes when each group had a fresh one)."""

    busy: tuple
    span: float
    workers: int = 0

    def line(self) -> str:
        if self.workers and len(self.busy) > self.workers:
            return (f"{len(self.busy)} processes, {self.workers} at a time, busy {sum(self.busy):.0f} s of "
                    f"{self.workers} x {self.span:.0f} s")
        busy = ", ".join(f"{b:.0f}" for b in self.busy)
        return f"{len(self.busy)} workers busy {busy} s of {self.span:.0f} s"


def run(jobs: Sequence[Job], workers: int, usage: list | None = None, fresh: bool = False) -> list:
    """Run ``jobs`` on ``workers`` processes (in this process when one is asked or there is at most one job), the
    groups of :func:`groups` in their order, each taken by the next idle worker; return their results in the jobs'
    order, and append a :class:`Usage` to ``usage`` if one is given.  The first job that raises cancels the
    groups not yet started (those running finish; their files are complete or checkpointed) and its error is
    raised.  ``fresh``: each group in a new worker process (``max_tasks_per_child=1``), for grids whose programs
    are too many for one process (jaxlib's JIT memory ran out after ~60 compiled programs in one)."""
    workers = max(1, min(int(workers), len(jobs)))
    started = time.time()
    order = groups(jobs)
    if workers == 1:
        ran = [_run_group([(jobs[k].function, jobs[k].args) for k in ks]) for ks in order]
    else:
        init = (jax.config.jax_compilation_cache_dir or None, bool(jax.config.jax_enable_x64))
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker, initargs=init,
                                 max_tasks_per_child=1 if fresh else None) as executor:
            futures = [executor.submit(_run_group, [(jobs[k].function, jobs[k].args) for k in ks]) for ks in order]
            wait(futures, return_when=FIRST_EXCEPTION)
            failed = [f for f in futures if f.done() and f.exception() is not None]
            if failed:
                for f in futures:
                    f.cancel()
                raise failed[0].exception()
            ran = [f.result() for f in futures]
    timed = {k: t for ks, group in zip(order, ran, strict=True) for k, t in zip(ks, group, strict=True)}
    if usage is not None:
        busy: dict[int, float] = {}
        for _, start, end, pid in timed.values():
            busy[pid] = busy.get(pid, 0.0) + end - start
        usage.append(Usage(tuple(sorted(busy.values(), reverse=True)), time.time() - started, workers))
    return [timed[k][0] for k in range(len(jobs))]
