"""XLA options for the programs a run calls once: its start, the neighbor list's allocation, the final state.

A run compiles a handful of programs that it then runs once (or once per chunk, on a few values) beside the chunk
program it runs for every step.  XLA's legacy CPU kernels (``xla_cpu_use_fusion_emitters=False``, the pipeline
the tests compile with: tests/conftest.py) compile those faster than the default pipeline (the default run's
start: docs/results/performance.md, "Session 19"), and their speed does not matter; the chunk programs
(:mod:`sphere_md.run_loop`, :mod:`sphere_md.ensembles`) keep XLA's default, which steps N = 100-16 000 faster
(sessions 14 and 15 there).  The option is
a field of XLA's debug options: other backends ignore it.
"""

from __future__ import annotations

#: ``jax.jit(..., compiler_options=RUN_ONCE)`` for a program that a run calls once
RUN_ONCE = {"xla_cpu_use_fusion_emitters": False}
