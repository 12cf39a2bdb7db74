"""Issue 2, item 1 at full size: energy conservation of the geodesic Verlet, and its order (too slow for CI).

    python experiments/validation/energy_conservation.py [--seeds 8] [--horizon 2] [--steps 20000]

Conservative model (gamma_n = gamma_s = mu = 0, wall restitution 1), N = 100, R = 10, float64:
1. dt = 1e-3, 20 000 steps (the disks fall, KE grows well above KE(0)): max_t |E(t) - E(0)| / max_t KE(t),
   which must be <= 1e-3;
2. order: for each seed, max_{t <= T} |E(t) - E(0)| at dt, dt/2, dt/4 (1e-3, 5e-4, 2.5e-4) over a horizon
   T short enough that the three runs stay together (T = 2: the trajectories of different dt part after
   T ~ 3.5, once collisions have amplified their differences), the least-squares slope of log(error) vs
   log(dt); the median over the seeds must be >= 1.8.
Records every 20 steps.  Exit status 1 when a criterion fails.  The CI-sized version is tests/test_energy.py.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import sphere_md as sm  # noqa: E402

N, RADIUS, RECORD_EVERY = 100, 10.0, 20
CONSERVATIVE = sm.Params(radius=RADIUS, gamma_n=0.0, gamma_s=0.0, mu=0.0, wall_restitution=1.0)


def run(params, dt, steps, seed):
    state = sm.random_state(params, N, seed=seed, dtype=jnp.float64)
    result = sm.simulate(params, state, steps=steps, dt=dt, record_every=RECORD_EVERY, chunk_steps=2000)
    if result.status != "complete":
        raise RuntimeError(f"seed {seed}, dt {dt}: {result.status}")
    return result.series


def residual(series, horizon=None):
    """max_t |E(t) + W(t) - E(0)| over t <= horizon (W = 0 for a conservative run)."""
    keep = slice(None) if horizon is None else series["time"] <= horizon + 1e-9
    e = series["total_energy"][keep] + series["dissipated_energy"][keep]
    return float(np.max(np.abs(e - e[0])))


def order(params, dt, horizon, seeds):
    dts = np.array([dt, dt / 2, dt / 4])
    slopes = []
    for seed in seeds:
        errors = [residual(run(params, h, int(round(horizon / h)), seed), horizon) for h in dts]
        slope = float(np.polyfit(np.log(dts), np.log(errors), 1)[0])
        slopes.append(slope)
        print(f"  seed {seed}: errors {', '.join(f'{x:.3e}' for x in errors)} at dt {', '.join(f'{x:g}' for x in dts)}"
              f" -> slope {slope:.3f}", flush=True)
    return np.array(slopes)


def order_passes(params, dt, horizon, n_seeds, limit=1.8) -> bool:
    """Print the per-seed order fits and their median; True when the median slope is at least ``limit``."""
    print(f"order over T = {horizon:g}, {n_seeds} seeds:", flush=True)
    slopes = order(params, dt, horizon, range(n_seeds))
    median = float(np.median(slopes))
    ok = median >= limit
    print(f"median slope {median:.3f} (min {slopes.min():.3f}, max {slopes.max():.3f}; limit {limit:g}: "
          f"{'pass' if ok else 'FAIL'})", flush=True)
    return ok


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--horizon", type=float, default=2.0)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--dt", type=float, default=1e-3)
    args = p.parse_args(argv)
    started = time.perf_counter()
    s = run(CONSERVATIVE, args.dt, args.steps, 0)
    ke_max = float(s["kinetic_energy"].max())
    error = residual(s)
    ok_error = error <= 1e-3 * ke_max
    print(f"item 1, N = {N}, R = {RADIUS:g}, dt = {args.dt:g}, {args.steps} steps: max|E - E0| = {error:.4g}, "
          f"KE(0) = {s['kinetic_energy'][0]:.4g}, max KE = {ke_max:.4g}, max contacts = {int(s['n_contacts'].max())}; "
          f"max|E - E0| / max KE = {error / ke_max:.3e} (limit 1e-3: {'pass' if ok_error else 'FAIL'})", flush=True)
    ok_order = order_passes(CONSERVATIVE, args.dt, args.horizon, args.seeds)
    print(f"wall time {time.perf_counter() - started:.0f} s")
    return 0 if ok_error and ok_order else 1


if __name__ == "__main__":
    sys.exit(main())
