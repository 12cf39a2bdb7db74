"""Issue 2, item 2 at full size: the energy audit with all dissipation on, and its order (too slow for CI).

    python experiments/validation/energy_audit.py [--seeds 8] [--horizon 2] [--steps 20000]

The paper's model (every default: gamma_n = gamma_s = 25, mu = 0.45, walls 0.75), N = 100, R = 10, float64:
1. dt = 5e-4, 20 000 steps: max_t |E(t) + W(t) - E(0)| / (KE(0) + W(end)) <= 1e-3, W non-decreasing, and no
   pair's dissipative forces ever do positive work (max_pair_dissipative_power <= 0, up to round-off);
2. order: for each seed, max_{t <= T} |E + W - E0| at dt, dt/2, dt/4 (1e-3, 5e-4, 2.5e-4) over T = 2, the
   least-squares slope of log(residual) vs log(dt); the median over the seeds must be >= 1.8 (a first-order
   residual means the dashpots see a first-order velocity, physics.md section 4).
Exit status 1 when a criterion fails.  The CI-sized version is tests/test_energy.py.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
from energy_conservation import RADIUS, N, order_passes, residual, run  # noqa: E402

import sphere_md as sm  # noqa: E402

PAPER = sm.Params(radius=RADIUS)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--horizon", type=float, default=2.0)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--dt", type=float, default=5e-4)
    p.add_argument("--order-dt", type=float, default=1e-3, help="largest dt of the order runs (then /2, /4)")
    args = p.parse_args(argv)
    started = time.perf_counter()
    s = run(PAPER, args.dt, args.steps, 0)
    w = s["dissipated_energy"]
    budget = float(s["kinetic_energy"][0] + w[-1])
    res = residual(s)
    monotone = bool(np.all(np.diff(w) >= 0))
    pair_power = float(np.max(s["max_pair_power"]))
    ok = res <= 1e-3 * budget and monotone and pair_power <= 1e-12
    print(f"item 2, N = {N}, R = {RADIUS:g}, dt = {args.dt:g}, {args.steps} steps: max|E + W - E0| = {res:.4g}, "
          f"KE(0) = {s['kinetic_energy'][0]:.4g}, W(end) = {w[-1]:.4g}; residual / (KE0 + W_end) = "
          f"{res / budget:.3e} (limit 1e-3); W non-decreasing: {monotone}; max pair dissipative power "
          f"{pair_power:.2e} (<= 0 expected): {'pass' if ok else 'FAIL'}", flush=True)
    ok_order = order_passes(PAPER, args.order_dt, args.horizon, args.seeds)
    print(f"wall time {time.perf_counter() - started:.0f} s")
    return 0 if ok and ok_order else 1


if __name__ == "__main__":
    sys.exit(main())
