"""In-process A/B: the model with spin with its pair table interleaved (sphere_md.neighbors.spin_table) against
the same table in the half list's row order (issue 22, item 4).

    python benchmarks/spin_interleave.py [--n 16000] [--steps 200] [--repeats 5] [--out benchmarks/spin_interleave.json]

Both programs are the run loop of ``sphere-md run --spin`` (simulation.scan_records: Verlet with spin, guards on,
the neighbor list), compiled side by side in one process from the same state (N disks at area fraction 0.6 on the
benchmark band of benchmarks/throughput.py, the springs loaded by a first chunk); their timed chunks alternate
(a, b, a, b, ...) so that the machine's load changes alike for both.  "row order" is the table before the change:
it is made by replacing spin_table with pair_table while that program is traced (a benchmark-only swap).
Prints ms per step, particle-steps per second and the ratio; writes the numbers as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

import throughput  # noqa: E402  (the benchmark band and the alternating timer)


def program(params, carry, steps, interleaved: bool):
    """A fresh jit of the run loop, traced with the spin table interleaved or in row order."""
    import jax
    import jax.numpy as jnp

    from sphere_md import neighbors, simulation

    compiled = jax.jit(simulation.scan_records, static_argnames=("integrator", "n_records", "record_every",
                                                                "trajectory", "guards", "remat", "axis_name"))
    dt, t0 = jnp.asarray(throughput.DT, params.radius.dtype), jnp.asarray(0.0, params.radius.dtype)
    original = neighbors.spin_table

    def run(c):
        if not interleaved:
            neighbors.spin_table = neighbors.pair_table     # row order: the table before the change
        try:
            out, _ = compiled(c, params, dt, t0, integrator="verlet", n_records=1, record_every=steps)
        finally:
            neighbors.spin_table = original
        if simulation.overflowed(out):
            raise RuntimeError("the neighbor list overflowed: raise its capacity for the benchmark")
        return out

    return run


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=16000)
    ap.add_argument("--steps", type=int, default=200, help="steps per timed chunk")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--area-fraction", type=float, default=0.6)
    ap.add_argument("--out", default=os.path.join(HERE, "spin_interleave.json"))
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    from sphere_md import neighbors, simulation

    params, state = throughput.sphere_system(args.n, args.area_fraction, jnp.float32)
    params = params.replace(spin=True, k_t=jnp.asarray(1000.0, jnp.float32), wall_friction=jnp.asarray(0.3, jnp.float32))
    pos, _ = params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)
    nbrs = neighbors.allocate(pos, state.active, state.diameter, params, skin=throughput.SKIN, capacity_multiplier=1.5)
    carry = simulation._initial_carry_jit(state, params, "verlet", 0.0, neighbors=nbrs)
    warm = program(params, carry, args.steps, True)
    carry = jax.block_until_ready(warm(carry))           # springs loaded, the pile settling
    loaded = int(jnp.sum(carry.springs.xi != 0))
    programs = [(program(params, carry, args.steps, True), carry), (program(params, carry, args.steps, False), carry)]
    (first_a, times_a, _), (first_b, times_b, _) = throughput.timed_interleaved(programs, args.repeats)
    per_step = {name: statistics.median(times) / args.steps for name, times in (("interleaved", times_a),
                                                                                 ("row_order", times_b))}
    result = dict(n=args.n, steps_per_chunk=args.steps, repeats=args.repeats, area_fraction=args.area_fraction,
                  springs_loaded=loaded, chunk_times_s=dict(interleaved=times_a, row_order=times_b),
                  ms_per_step={k: 1e3 * v for k, v in per_step.items()},
                  particle_steps_per_s={k: args.n / v for k, v in per_step.items()},
                  speedup=per_step["row_order"] / per_step["interleaved"],
                  compile_and_first_chunk_s=dict(interleaved=first_a, row_order=first_b),
                  machine=f"{os.cpu_count()} cores, jax {jax.__version__}, {jax.default_backend()}",
                  date=time.strftime("%Y-%m-%d"))
    with open(args.out, "w") as handle:
        json.dump(result, handle, indent=1)
    print(f"N = {args.n}, spin, {loaded} springs loaded: interleaved {result['ms_per_step']['interleaved']:.3f} "
          f"ms/step, row order {result['ms_per_step']['row_order']:.3f} ms/step: {result['speedup']:.3f}x "
          f"({args.repeats} alternating chunks of {args.steps} steps each)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
