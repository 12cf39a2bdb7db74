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

from collections.abc import Callable
from typing import Any

import numpy as np

from sphere_md.run_config import RunConfig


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
               keep: Callable[[Any, Any, Any, int], bool], checkpoint: Callable[[Any, int], None] | None = None):
    """Advance ``carry`` from record ``done_records`` to the end of the run, one chunk at a time (host side).

    advance_chunk(start) -> (carry, recorded)   one compiled chunk of ``config.chunk_records`` records
    regrow(start, outputs) -> start             the chunk's start with a list large enough (:func:`until_fits`)
    keep(before, carry, recorded, first) -> go_on
                                                the caller keeps the chunk's records (records ``first`` ..
                                                ``first + chunk_records - 1`` of the run after its start) and says
                                                whether the run goes on (False: a fault stopped it)
    checkpoint(carry, done_records)             after every chunk but the last of a run that goes on (progress,
                                                checkpoints)

    Returns (the final carry, the chunks redone after an overflow).
    """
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
