"""Memory and time of the gradient of the time-averaged KE against the forward run (issue 6, item 3).

    python benchmarks/gradient_memory.py [--n 100] [--steps 20000] [--record-every 100] [--dtype float64]
                                          [--no-naive] [--repeats 1] [--json OUT.json]

Three programs on the same run (N disks, R = 10, the paper's parameters, geodesic Verlet, dt = 1e-3):
  forward   the objective J (time average of KE over the records) only;
  gradient  J and dJ/d(gamma_n, gamma_s, k_n) by reverse mode with nested remat (sphere_md.sensitivity:
            jax.checkpoint around every step and every record);
  naive     the same gradient without remat (compiled only, never run: it would store every step's
            intermediates), to show what the remat saves.
Memory is XLA's own account of each compiled program (``compiled.memory_analysis()``: arguments + outputs +
temporaries - aliased), which is the peak buffer allocation of the program on that backend.  Time: wall and
process CPU time of one call after a warm-up call (compilation excluded, reported separately).  A benchmark,
not a test: the numbers depend on the machine and its load.  Issue 6 asks for memory ratio < 4 and time
ratio < 5.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from sphere_md.params import Params  # noqa: E402
from sphere_md.sensitivity import _objective_batch, _prepare, average_mask, ensemble_states, record_times  # noqa: E402


def total_bytes(compiled) -> dict:
    m = compiled.memory_analysis()
    out = {k: int(getattr(m, f"{k}_size_in_bytes")) for k in ("argument", "output", "temp", "alias", "generated_code")}
    out["total"] = out["argument"] + out["output"] + out["temp"] - out["alias"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--record-every", type=int, default=100)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float64")
    ap.add_argument("--no-naive", action="store_true", help="skip compiling the no-remat gradient")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--memory-only", action="store_true", help="compile and report memory, do not run")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    dtype = jnp.float64 if args.dtype == "float64" else jnp.float32
    params = Params(radius=10.0)
    states = ensemble_states(params, args.n, 1, seed=0, dtype=dtype)
    wrt = ("gamma_n", "gamma_s", "k_n")
    mask = jnp.asarray(average_mask(record_times(args.steps, args.dt, args.record_every), 0.0, args.dt), dtype)

    def program(with_gradient, remat):
        x, p, static, dt, t0 = _prepare(params, states, wrt, args.steps, args.dt, args.record_every, None, "verlet",
                                        True, remat, 0.0)
        call = (x, p, states, dt, t0, mask)
        kw = dict(mode="reverse", with_gradient=with_gradient, **static)
        started = time.perf_counter()
        compiled = _objective_batch.lower(*call, **kw).compile()
        return compiled, call, time.perf_counter() - started

    results = {}
    for name, with_gradient, remat in (("forward", False, True), ("gradient", True, True), ("naive", True, False)):
        if name == "naive" and args.no_naive:
            continue
        compiled, call, compile_s = program(with_gradient, remat)
        entry = dict(memory=total_bytes(compiled), compile_s=compile_s)
        if name != "naive" and not args.memory_only:
            jax.block_until_ready(compiled(*call))  # warm-up
            walls, cpus = [], []
            for _ in range(args.repeats):
                w0, c0 = time.perf_counter(), time.process_time()
                value = jax.block_until_ready(compiled(*call))
                walls.append(time.perf_counter() - w0)
                cpus.append(time.process_time() - c0)
            entry.update(wall_s=float(np.min(walls)), cpu_s=float(np.min(cpus)), objective=float(value[0][0]),
                         gradient=[float(g) for g in np.asarray(value[1][0])])
        results[name] = entry
        mem = entry["memory"]
        print(f"{name:>9}: memory {mem['total'] / 2**20:10.2f} MiB (temp {mem['temp'] / 2**20:.2f}, arguments "
              f"{mem['argument'] / 2**20:.2f}, outputs {mem['output'] / 2**20:.2f})"
              + (f", wall {entry['wall_s']:.2f} s, cpu {entry['cpu_s']:.2f} s" if "wall_s" in entry else "")
              + f", compile {compile_s:.1f} s", flush=True)
    fwd, grad = results["forward"], results["gradient"]
    ratios = dict(memory=grad["memory"]["total"] / fwd["memory"]["total"])
    if not args.memory_only:
        ratios.update(wall=grad["wall_s"] / fwd["wall_s"], cpu=grad["cpu_s"] / fwd["cpu_s"])
    if "naive" in results:
        ratios["naive_memory"] = results["naive"]["memory"]["total"] / fwd["memory"]["total"]
    print(f"gradient / forward: memory {ratios['memory']:.2f}x (issue: < 4)"
          + (f", wall time {ratios['wall']:.2f}x, cpu time {ratios['cpu']:.2f}x (issue: < 5)" if "wall" in ratios else "")
          + (f"; without remat the gradient would need {ratios['naive_memory']:.0f}x" if "naive_memory" in ratios
             else ""))
    out = dict(n=args.n, steps=args.steps, record_every=args.record_every, dt=args.dt, dtype=args.dtype,
               backend=jax.default_backend(), jax_version=jax.__version__, results=results, ratios=ratios)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
