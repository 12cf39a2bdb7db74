"""When a run records, and how a time average weights its records (pure numpy, no JAX).

A run of ``steps`` steps with interval ``record_every`` records at step 0 (t0) and after every ``record_every``
steps, and always at its last step, as LAMMPS's ``run 250`` with ``thermo 100`` prints steps 0, 100, 200, 250:

    record steps  s_0 = 0,  s_k = min(k * record_every, steps),  k = 1 .. ceil(steps / record_every)
    record times  t_k = t0 + s_k * dt

so ``steps`` need not be a multiple of ``record_every`` (the last interval is shorter) and ``steps = 0`` records
the initial state only.  A time average over records weights record k by the interval it closes,

    w_k = t_k - t_{k-1}  (k >= 1),   w_0 = t_1 - t_0  (the initial record stands for a nominal interval),
    <x> = sum_k w_k x_k / sum_k w_k      over the records k of the window,

which is the plain mean of the records when every interval is equal (every run whose ``steps`` is a multiple of
``record_every``), and gives the shorter last interval its share of the time otherwise.
"""

from __future__ import annotations

import numpy as np


def n_records(steps: int, record_every: int) -> int:
    """How many records a run of ``steps`` steps adds after its initial one: ceil(steps / record_every)."""
    return -(-int(steps) // int(record_every))


def record_steps(steps: int, record_every: int) -> np.ndarray:
    """The step of every record after the initial one: min(k record_every, steps), k = 1 .. n_records (int64)."""
    k = np.arange(1, n_records(steps, record_every) + 1, dtype=np.int64)
    return np.minimum(k * int(record_every), int(steps))


def records_done(step: int, record_every: int) -> int:
    """How many records after the initial one a run has written once it stands at ``step`` (its checkpoints
    fall on whole intervals; its last step closes a record whether or not it is one)."""
    return n_records(step, record_every)


def record_weights(times) -> np.ndarray:
    """The weight w_k of each record in a time average (module docstring): the interval it closes, the first
    record's the one after it.  One record alone weighs 1."""
    times = np.asarray(times, np.float64)
    if times.size < 2:
        return np.ones(times.shape)
    gaps = np.diff(times)
    return np.concatenate([gaps[:1], gaps])


def time_average(values, times, select=None, axis: int = -1):
    """sum_k w_k x_k / sum_k w_k over the records ``select`` (a boolean mask over time; all when None), with
    the weights of :func:`record_weights` of the whole series (so a window's first record keeps the interval it
    closes).  ``values`` has its time axis at ``axis``."""
    weights = record_weights(times)
    if select is not None:
        weights = np.where(np.asarray(select, bool), weights, 0.0)
    values = np.moveaxis(np.asarray(values, np.float64), axis, -1)
    # a record outside the window may be NaN (a member stopped by a guard): it must not reach the sum
    return np.sum(np.where(weights > 0, values, 0.0) * weights, axis=-1) / np.sum(weights)
