"""Memory and time of the gradient of the time-averaged KE against the forward run (issue 6, item 3).

    python benchmarks/gradient_memory.py [--n 100] [--steps 20000] [--record-every 100] [--dtype float64]
                                          [--pairs all,neighbor] [--no-naive] [--repeats 1] [--memory-only]
                                          [--json OUT.json]

For each pair loop (``all``: the N^2 loop of sphere_md.forces.all_pairs; ``neighbor``: the O(N) neighbor list
with its per-step update, what ``sensitivity(pairs="auto")`` takes from N = 64 on), three programs on the same
run (N disks, R = 10, the paper's parameters, geodesic Verlet, dt = 1e-3):
  forward   the objective J (time average of KE over the records) only, with that pair loop;
  gradient  J and dJ/d(gamma_n, gamma_s, k_n) by reverse mode with nested remat (sphere_md.sensitivity:
            jax.checkpoint around every step and every record), with the same pair loop;
  naive     (all pairs only) the same gradient without remat (compiled only, never run: it would store every
            step's intermediates), to show what the remat saves.
The neighbor list is sized as sensitivity() sizes it (a forward run, redone with a larger list after an
overflow) before anything is compiled or timed, so both of its programs run with the same list.
Memory is XLA's own account of each compiled program (``compiled.memory_analysis()``: arguments + outputs +
temporaries - aliased), which is the peak buffer allocation of the program on that backend.  Time: wall and
process CPU time of one call after a warm-up call (compilation excluded, reported separately).  A benchmark,
not a test: the numbers depend on the machine and its load.  Issue 6 asks for memory ratio < 4 and time
ratio < 5 (gradient over forward of the same pair loop; the cross ratios against the all-pairs forward run
are printed too).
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

from sphere_md.objectives import (  # noqa: E402
    _objective_batch,
    _prepare,
    _until_fits,
    average_mask,
    ensemble_states,
    neighbor_list_for,
    record_times,
)
from sphere_md.params import Params  # noqa: E402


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
    ap.add_argument("--pairs", default="all,neighbor", help="comma-separated pair loops to measure: all, neighbor")
    ap.add_argument("--no-naive", action="store_true", help="skip compiling the no-remat gradient")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--memory-only", action="store_true", help="compile and report memory, do not run")
    ap.add_argument("--mode", choices=("reverse", "forward"), default="reverse",
                    help="derivative mode of the gradient program (forward: jax.jacfwd, one tangent per parameter)")
    ap.add_argument("--pair-backward", choices=("autodiff", "blocked"), default="blocked",
                    help="the all-pairs source's backward (AllPairs(backward=...)): blocked (sphere_md.pair_gradient, what "
                         "sensitivity() uses in reverse mode) or autodiff (JAX's own transpose)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    loops = [p.strip() for p in args.pairs.split(",") if p.strip()]
    if not loops or any(p not in ("all", "neighbor") for p in loops):
        ap.error("--pairs takes all and/or neighbor")

    dtype = jnp.float64 if args.dtype == "float64" else jnp.float32
    params = Params(radius=10.0)
    states = ensemble_states(params, args.n, 1, seed=0, dtype=dtype)
    wrt = ("gamma_n", "gamma_s", "k_n")
    mask = jnp.asarray(average_mask(record_times(args.steps, args.dt, args.record_every), 0.0, args.dt), dtype)

    def prepared(remat):
        return _prepare(params, states, wrt, args.steps, args.dt, args.record_every, None, "verlet", True, remat, 0.0,
                        args.pair_backward)

    def sized_list(pairs):
        if pairs == "all":
            return None, 0.0
        started = time.perf_counter()
        x, p, static, dt, t0 = prepared(True)
        nbrs = neighbor_list_for(p, states, "neighbor")
        _, nbrs = _until_fits(lambda nb: _objective_batch(x, p, states, nb, dt, t0, mask, mode="reverse",
                                                          with_gradient=False, **static), nbrs, p, states)
        return nbrs, time.perf_counter() - started

    def program(nbrs, with_gradient, remat):
        x, p, static, dt, t0 = prepared(remat)
        call = (x, p, states, nbrs, dt, t0, mask)
        kw = dict(mode=args.mode, with_gradient=with_gradient, **static)
        started = time.perf_counter()
        compiled = _objective_batch.lower(*call, **kw).compile()
        return compiled, call, time.perf_counter() - started

    results, ratios = {}, {}
    for pairs in loops:
        nbrs, sizing_s = sized_list(pairs)
        if nbrs is not None:
            print(f"[{pairs}] list sized by forward runs in {sizing_s:.1f} s: cell capacity {nbrs.cell_capacity}, "
                  f"K = {nbrs.max_neighbors}, P = {nbrs.max_pairs} pair slots, skin {float(nbrs.skin[0]):g}",
                  flush=True)
        variant = {}
        for name, with_gradient, remat in (("forward", False, True), ("gradient", True, True), ("naive", True, False)):
            if name == "naive" and (args.no_naive or pairs != "all"):
                continue
            compiled, call, compile_s = program(nbrs, with_gradient, remat)
            entry = dict(memory=total_bytes(compiled), compile_s=compile_s)
            if name != "naive" and not args.memory_only:
                jax.block_until_ready(compiled(*call))  # warm-up
                walls, cpus = [], []
                for _ in range(args.repeats):
                    w0, c0 = time.perf_counter(), time.process_time()
                    value = jax.block_until_ready(compiled(*call))
                    walls.append(time.perf_counter() - w0)
                    cpus.append(time.process_time() - c0)
                final = value[-1]
                entry.update(wall_s=float(np.min(walls)), cpu_s=float(np.min(cpus)), objective=float(value[0][0]),
                             gradient=[float(g) for g in np.asarray(value[1][0])],
                             list_overflowed=bool(final is not None and np.any(np.asarray(final.overflow))))
            variant[name] = entry
            mem = entry["memory"]
            print(f"[{pairs}] {name:>8}: memory {mem['total'] / 2**20:10.2f} MiB (temp {mem['temp'] / 2**20:.2f}, "
                  f"arguments {mem['argument'] / 2**20:.2f}, outputs {mem['output'] / 2**20:.2f})"
                  + (f", wall {entry['wall_s']:.2f} s, cpu {entry['cpu_s']:.2f} s" if "wall_s" in entry else "")
                  + f", compile {compile_s:.1f} s"
                  + (" -- LIST OVERFLOWED: numbers invalid" if entry.get("list_overflowed") else ""), flush=True)
        if nbrs is not None:
            variant["list"] = dict(cell_capacity=nbrs.cell_capacity, max_neighbors=nbrs.max_neighbors,
                                   max_pairs=nbrs.max_pairs, skin=float(nbrs.skin[0]), sizing_s=sizing_s)
        results[pairs] = variant
        fwd, grad = variant["forward"], variant["gradient"]
        r = dict(memory=grad["memory"]["total"] / fwd["memory"]["total"])
        if not args.memory_only:
            r.update(wall=grad["wall_s"] / fwd["wall_s"], cpu=grad["cpu_s"] / fwd["cpu_s"])
        if "naive" in variant:
            r["naive_memory"] = variant["naive"]["memory"]["total"] / fwd["memory"]["total"]
        ratios[pairs] = r
        print(f"[{pairs}] gradient / forward: memory {r['memory']:.2f}x (issue: < 4)"
              + (f", wall time {r['wall']:.2f}x, cpu time {r['cpu']:.2f}x (issue: < 5)" if "wall" in r else "")
              + (f"; without remat the gradient would need {r['naive_memory']:.0f}x" if "naive_memory" in r
                 else ""), flush=True)
    if "all" in results and "neighbor" in results:
        fwd, grad = results["all"]["forward"], results["neighbor"]["gradient"]
        cross = dict(memory=grad["memory"]["total"] / fwd["memory"]["total"])
        if not args.memory_only:
            cross.update(wall=grad["wall_s"] / fwd["wall_s"], cpu=grad["cpu_s"] / fwd["cpu_s"])
            cross["gradient_speedup_wall"] = results["all"]["gradient"]["wall_s"] / grad["wall_s"]
        cross["gradient_memory_saving"] = results["all"]["gradient"]["memory"]["total"] / grad["memory"]["total"]
        ratios["neighbor_gradient_over_all_pairs_forward"] = cross
        print(f"neighbor-list gradient / all-pairs forward: memory {cross['memory']:.2f}x"
              + (f", wall {cross['wall']:.2f}x, cpu {cross['cpu']:.2f}x" if "wall" in cross else "")
              + f"; the list's gradient needs {cross['gradient_memory_saving']:.1f}x less memory"
              + (f" and {cross['gradient_speedup_wall']:.1f}x less wall time" if "wall" in cross else "")
              + " than the all-pairs gradient")
    out = dict(n=args.n, steps=args.steps, record_every=args.record_every, dt=args.dt, dtype=args.dtype,
               backend=jax.default_backend(), jax_version=jax.__version__, results=results, ratios=ratios)
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
