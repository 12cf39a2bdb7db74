"""What the neighbor list's capacities must hold on the falling-pile workload: the largest counts a run meets.

    python experiments/capacity_margins.py OUT.json [--sizes 100,4000,16000] [--steps 10000] [--bidisperse]

For each N (the default run's R = 10 at N = 100; R = 30, 60, 120 at number density 0.5 per d^2 for 4000, 16 000,
64 000), disks placed as ``sphere-md run`` places them (random, speed 1) fall under gravity into a pile on the
bottom parallel.  The run goes through the package's own run loop (sphere_md.simulation.advance) in chunks, with
capacities large enough never to overflow (sphere_md.capacities' bounds times 2), and after every chunk the list's
running maxima are read: the cell occupancy, the largest row, the half list's pairs, the contact-list pairs and the
wall-list disks.  Each is written per disk (over N) with the bound sphere_md.capacities gives, so the json shows the
margin the bounds keep (issue 21, item 1).  Not a test: minutes per size.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def radius_for(n: int) -> float:
    if n <= 100:
        return 10.0
    return math.sqrt(n / (0.5 * 4 * math.pi * math.sin(math.radians(45.0))))


def measure(n: int, steps: int, bidisperse: bool, seed: int = 0) -> dict:
    import jax.numpy as jnp

    from sphere_md import capacities
    from sphere_md import neighbors as nl
    from sphere_md import simulation as sim
    from sphere_md.initial import bidisperse_diameters_for, random_state
    from sphere_md.params import Params

    params = Params(radius=float(radius_for(n)))
    diameter = bidisperse_diameters_for((1.0, 1.4, 0.5), n, seed) if bidisperse else 1.0
    state = random_state(params, n, seed=seed, speed=1.0, diameter=diameter)
    params = params.astype(state.theta.dtype)
    pos, _ = sim._embedded(state, params)
    caps = capacities.run_capacities(params, state, skin=sim.DEFAULT_SKIN)
    # the JSON's names for the five capacities (docs/results/capacity/falling_pile_counts.json)
    bound = dict(zip(("cell_capacity", "max_neighbors", "max_pairs", "max_contacts", "max_walls"),
                     dataclasses.astuple(caps), strict=True))
    nbrs = nl.allocate(pos, state.active, state.diameter, params, skin=sim.DEFAULT_SKIN,
                       capacities=nl.Capacities(*(2 * v for v in dataclasses.astuple(caps))))
    carry = sim._initial_carry_jit(state, params, "verlet", 0.0, neighbors=nbrs)
    dt = jnp.asarray(1e-3, state.theta.dtype)
    chunk, every = 10, 100
    stop = jnp.asarray(steps)
    seen = dict(cell_capacity=0, max_neighbors=0, max_pairs=0, max_contacts=0, max_walls=0)
    start = time.perf_counter()
    for _ in range(steps // (chunk * every)):
        carry, _ = sim.advance(carry, params, dt, jnp.asarray(0.0, dt.dtype), integrator="verlet", n_records=chunk,
                               record_every=every, trajectory=False, guards=True, stop_step=stop)
        lst = carry.neighbors
        if bool(lst.overflow):
            raise RuntimeError(f"N = {n}: the doubled bounds overflowed")
        for key, leaf in (("cell_capacity", lst.max_occupancy), ("max_neighbors", lst.max_count),
                          ("max_pairs", lst.max_pair_count), ("max_contacts", lst.max_contact_count),
                          ("max_walls", lst.max_wall_count)):
            seen[key] = max(seen[key], int(leaf))
        if int(carry.fault):
            break
    return dict(n=n, radius=float(params.radius), steps=steps, bidisperse=bidisperse, fault=int(carry.fault),
                wall_s=time.perf_counter() - start, seen=seen, bound=bound,
                margin={k: bound[k] / max(seen[k], 1) for k in seen},
                max_overlap_bound=capacities.overlap_bound(params, state))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("--sizes", default="100,4000,16000")
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--bidisperse", action="store_true")
    args = parser.parse_args(argv)
    rows = []
    for n in [int(s) for s in args.sizes.split(",")]:
        row = measure(n, args.steps, args.bidisperse)
        print(json.dumps(row), flush=True)
        rows.append(row)
    with open(args.out + ".tmp", "w") as handle:
        json.dump(rows, handle, indent=1)
    os.replace(args.out + ".tmp", args.out)


if __name__ == "__main__":
    main()
