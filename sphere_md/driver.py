"""The one chunked host driver: a run advanced chunk by chunk, each chunk redone until its neighbor list fits.

:func:`run_chunks` is the loop :func:`sphere_md.simulate` and the ensembles' :func:`sphere_md.ensembles.simulate_members`
(behind :func:`sphere_md.sweep`) share: it calls a compiled chunk of ``config.chunk_records`` records until the
run's ``config.n_records`` are done, redoes a chunk whose list overflowed from the chunk's start with a larger
list (:func:`until_fits`, also used by :mod:`sphere_md.sensitivity` and the benchmarks), and hands each chunk's
records to the caller, who keeps them, checks the guards' faults and writes checkpoints.  What differs between a
single run and a batch of members (how records come back to the host, when a fault stops the run) stays with the
caller; the order of chunks, redos, stops and callbacks is this module's.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from sphere_md.run_config import RunConfig


class CompileAhead:
    """``jitted.lower(*args, **kwargs).compile()`` on a thread of its own, started at once.

    A run's chunk program is its largest (scan_records: ~3.5 s of XLA's time for the default run, against ~1 s each
    for the start and the list's build): compiled from the shapes its carry will have (``jax.eval_shape`` of the
    start) while this thread compiles and runs the start, it is ready sooner (XLA compiles without the GIL, on the
    second core).  JAX keeps the executable with the traced function, so the call with arrays of those shapes that
    follows :meth:`join` compiles nothing.  :meth:`join` before that call (two compilations of one program at once
    would both run: :func:`run_chunks` joins the one it is given); an error on the thread is dropped there (the
    call then compiles, and raises, as it would have).
    """

    def __init__(self, jitted, *args, **kwargs):
        self._thread = threading.Thread(target=self._compile, args=(jitted, args, kwargs), daemon=True,
                                        name="sphere_md-compile-ahead")
        self._thread.start()

    @staticmethod
    def _compile(jitted, args, kwargs):
        try:
            jitted.lower(*args, **kwargs).compile()
        except Exception:      # noqa: BLE001  (the call that follows redoes it and raises if it must)
            pass

    def join(self) -> None:
        self._thread.join()


def overflowed(carry) -> bool:
    """Whether a run carry's neighbor list (any member's) overflowed during the last chunk (host sync)."""
    return carry.neighbors is not None and bool(np.any(np.asarray(carry.neighbors.overflow)))


def until_fits(run, start, regrow, did_overflow=lambda outputs: overflowed(outputs[0])):
    """Host: ``outputs = run(start)``, redone from ``start = regrow(start, outputs)`` while
    ``did_overflow(outputs)``: a chunk whose neighbor list overflowed is redone from its beginning with a larger
    list, so a pair is never dropped.  The one redo loop of the package (run, sweep, sensitivity, benchmarks).

    By default ``outputs`` is ``(carry, recorded)`` of :func:`sphere_md.run_loop.advance` and the overflow flag is
    the carry's list's.  Returns (the start that fitted, its outputs, how many times the chunk was redone).
    """
    outputs = run(start)
    redone = 0
    while did_overflow(outputs):
        start = regrow(start, outputs)
        redone += 1
        outputs = run(start)
    return start, outputs, redone


def run_chunks(config: RunConfig, carry, done_records: int, advance_chunk: Callable, regrow: Callable,
               keep: Callable[[Any, Any, Any, int], bool], checkpoint: Callable[[Any, int], None] | None = None,
               ahead: CompileAhead | None = None):
    """Advance ``carry`` from record ``done_records`` to the end of the run, one chunk at a time (host side).

    advance_chunk(start) -> (carry, recorded)   one compiled chunk of ``config.chunk_records`` records
    regrow(start, outputs) -> start             the chunk's start with a list large enough (:func:`until_fits`)
    keep(before, carry, recorded, first) -> go_on
                                                the caller keeps the chunk's records (records ``first`` ..
                                                ``first + chunk_records - 1`` of the run after its start) and says
                                                whether the run goes on (False: a fault stopped it)
    checkpoint(carry, done_records)             after every chunk but the last of a run that goes on (progress,
                                                checkpoints)
    ahead                                       the chunk program compiling on its thread, joined before the
                                                first chunk

    Returns (the final carry, the chunks redone after an overflow).
    """
    if ahead is not None:
        ahead.join()
    chunk = config.chunk_records
    redone_chunks = 0
    while done_records < config.n_records:
        before, (carry, recorded), redone = until_fits(advance_chunk, carry, regrow)
        redone_chunks += redone
        first, done_records = done_records, done_records + chunk
        if not keep(before, carry, recorded, first):
            break
        if checkpoint is not None and done_records < config.n_records:
            checkpoint(carry, done_records)
    return carry, redone_chunks
