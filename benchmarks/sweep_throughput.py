"""Sweep throughput: one vmapped M-member sweep against M sequential ``simulate`` runs, in one process.

    python benchmarks/sweep_throughput.py [--members 16] [--n 64] [--steps 2000] [--x64] [--json FILE]

The members are a (radius, replica) grid at one n (``--radii``, default 8,10,12,14, with M / len(radii)
replicas each), drawn exactly as ``sphere_md.sweep`` draws them.  Both sides run the same steps in one chunk
each, host work included (initial carry, first record, copying the records back); the initial placement
is done once, outside the timings.  Each side is called once to warm up (compile + run: "first call"),
then the two sides are timed ``--repeats`` times, interleaved (so both see the same background load); the
table gives the median and the fastest run.  "compile" is first call minus median run.
Throughput is member-steps per second: members x steps / wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=int, default=16, help="ensemble size M (a multiple of --radii's count)")
    parser.add_argument("--radii", default="8,10,12,14", help="comma-separated radii; replicas = M / len(radii)")
    parser.add_argument("--n", type=int, default=64, help="disks per member")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--record-every", type=int, default=100)
    parser.add_argument("--dt", type=float, default=1e-3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--x64", action="store_true", help="double precision (default float32)")
    parser.add_argument("--json", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                       "sweep_throughput.json"), help="where to write the numbers")
    args = parser.parse_args(argv)

    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import sphere_md as sm
    from sphere_md import ensembles

    radii = [float(r) for r in args.radii.split(",")]
    if args.members % len(radii):
        parser.error(f"--members {args.members} is not a multiple of the {len(radii)} radii")
    replicas = args.members // len(radii)
    dtype = jnp.float64 if args.x64 else jnp.float32
    params, states = ensembles.initial_states(sm.Params(), radii, [args.n], replicas, seed=0, dtype=dtype)
    singles = [(sm.Params(radius=float(params.radius[m])), sm.State(*(np.asarray(getattr(states, f)[m]) for f in
                                                                      ("theta", "phi", "v_theta", "v_phi", "active",
                                                                       "diameter", "mass"))))
               for m in range(args.members)]
    run = dict(steps=args.steps, dt=args.dt, record_every=args.record_every, chunk_steps=args.steps)

    def vmapped():
        result = ensembles.simulate_members(params, states, **run)
        assert not result.fault[:, 0].any(), "a member faulted"
        return result

    def sequential():
        for p, s in singles:
            result = sm.simulate(p, s, **run)
            assert result.fault is None, "a run faulted"
        return result

    sides = (("vmapped sweep", vmapped), ("sequential simulate", sequential))
    first, times = {}, {name: [] for name, _ in sides}
    for name, fn in sides:
        start = time.perf_counter()
        fn()
        first[name] = time.perf_counter() - start
    for _ in range(args.repeats):  # interleaved, so that both sides see the same background load
        for name, fn in sides:
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    rows = {}
    for name, _ in sides:
        median = statistics.median(times[name])
        rows[name] = dict(first_call_s=first[name], compile_s=max(0.0, first[name] - median), median_s=median,
                          min_s=min(times[name]), times_s=times[name],
                          member_steps_per_s=args.members * args.steps / median)
    speedup = rows["vmapped sweep"]["member_steps_per_s"] / rows["sequential simulate"]["member_steps_per_s"]

    device = jax.devices()[0]
    info = dict(members=args.members, radii=radii, replicas=replicas, n=args.n, steps=args.steps,
                record_every=args.record_every, dt=args.dt, repeats=args.repeats, x64=args.x64,
                device=f"{device.platform}:{getattr(device, 'device_kind', '')}", device_count=jax.device_count(),
                cpu_count=os.cpu_count(), machine=platform.machine(), python=sys.version.split()[0],
                jax=jax.__version__, load_average=os.getloadavg() if hasattr(os, "getloadavg") else None)
    load = f", load average {info['load_average'][0]:.1f}" if info["load_average"] else ""
    print(f"sweep throughput: {args.members} members x {args.n} disks x {args.steps} steps, "
          f"{'float64' if args.x64 else 'float32'}, {info['device']} x {info['device_count']}, "
          f"{info['cpu_count']} CPUs{load}")
    header = (f"{'':22s}{'first call [s]':>16s}{'compile [s]':>14s}{'median run [s]':>16s}{'fastest [s]':>13s}"
              f"{'member-steps/s':>16s}")
    print(header)
    print("-" * len(header))
    for name, row in rows.items():
        print(f"{name:22s}{row['first_call_s']:16.2f}{row['compile_s']:14.2f}{row['median_s']:16.3f}"
              f"{row['min_s']:13.3f}{row['member_steps_per_s']:16.4g}")
    print(f"vmapped / sequential throughput (medians): {speedup:.2f}x")
    with open(args.json, "w") as handle:
        json.dump(dict(config=info, results=rows, speedup=speedup), handle, indent=2)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
