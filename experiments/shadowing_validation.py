"""Shadowing (sphere_md.shadowing.nilss) against finite differences of long-time averages on a perturbed cat map.

    python experiments/shadowing_validation.py [--results docs/results/shadowing_validation.md]

The map (x, y) -> (2x + y + a sin(2 pi x) / 2 pi, x + y + b sin(2 pi y) / 2 pi) mod 1 at (a, b) = (0.1, 0.05), a
uniformly hyperbolic, dissipative perturbation of the cat map; J = cos(2 pi x) + sin(2 pi y) / 2.  The reference:
central differences of the long-time average (ensembles of 20 000 orbits, 1 000 steps after 50, h = 0.02, common
random numbers), repeated over 8 seeds for a Student-t interval; NILSS: one orbit of 20 000 steps, segments of 20.
The least-squares shadowing derivative need not be the derivative of the average: shadowing orbits of such maps
can be atypical of the perturbed SRB measure (Chandramoorthy & Wang, J. Comput. Phys. 440 (2021) 110389).  The
table says, per parameter, whether NILSS lies in the reference's 95 % interval.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from batch_files import publish  # noqa: E402  (experiments/, the script's own folder)

from sphere_md.shadowing import nilss  # noqa: E402

TWO_PI = 2.0 * np.pi
POINT = {"a": 0.1, "b": 0.05}


def step(u, p):
    x, y = u
    return jnp.stack([jnp.mod(2 * x + y + p["a"] * jnp.sin(TWO_PI * x) / TWO_PI, 1.0),
                      jnp.mod(x + y + p["b"] * jnp.sin(TWO_PI * y) / TWO_PI, 1.0)])


def observable(u, p):
    return jnp.cos(TWO_PI * u[0]) + 0.5 * jnp.sin(TWO_PI * u[1])


def long_average(a, b, seed, orbits=20_000, steps=1_000, burn=50):
    rng = np.random.default_rng(seed)
    x, y = rng.random(orbits), rng.random(orbits)
    total = 0.0
    for k in range(steps + burn):
        x, y = (np.mod(2 * x + y + a * np.sin(TWO_PI * x) / TWO_PI, 1.0),
                np.mod(x + y + b * np.sin(TWO_PI * y) / TWO_PI, 1.0))
        if k >= burn:
            total += float(np.mean(np.cos(TWO_PI * x) + 0.5 * np.sin(TWO_PI * y)))
    return total / steps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--h", type=float, default=0.02)
    ap.add_argument("--results", help="write the markdown table here")
    args = ap.parse_args(argv)
    started = time.perf_counter()
    u = jnp.array([0.3, 0.7])
    for _ in range(100):
        u = step(u, POINT)
    shadow = nilss(step, observable, u, POINT, segments=1000, segment_steps=20, unstable=1)
    rows = []
    for k, name in enumerate(("a", "b")):
        differences = []
        for seed in range(args.seeds):
            plus, minus = dict(POINT), dict(POINT)
            plus[name] += args.h
            minus[name] -= args.h
            differences.append((long_average(plus["a"], plus["b"], seed) - long_average(minus["a"], minus["b"], seed))
                               / (2 * args.h))
        d = np.asarray(differences)
        mean, se = float(d.mean()), float(d.std(ddof=1) / np.sqrt(d.size))
        low, high = stats.t.interval(0.95, d.size - 1, loc=mean, scale=se)
        value = float(shadow.gradient[k])
        rows.append((name, value, mean, se, low, high, "inside" if low <= value <= high else "outside"))
    lines = ["# Shadowing against finite differences: the perturbed cat map", "",
             f"`python experiments/shadowing_validation.py` ({time.perf_counter() - started:.0f} s): the map of the "
             "script's docstring at (a, b) = (0.1, 0.05); NILSS on one orbit of 20 000 steps (segments of 20, "
             "m = 1); the reference: central differences (h = "
             f"{args.h:g}) of 2e7-sample long-time averages, {args.seeds} seeds, 95 % Student-t interval.", "",
             f"Lyapunov exponent of the orbit (per step): {float(shadow.exponents[0]):.4f} "
             f"(cat map: {np.log((3 + np.sqrt(5)) / 2):.4f})", "",
             "| parameter | NILSS | finite differences | SE | 95 % CI | NILSS is |", "|---|---:|---:|---:|---|---|"]
    lines += [f"| {n} | {v:.4g} | {m:.4g} | {s:.2g} | [{lo:.3g}, {hi:.3g}] | {w} the interval |"
              for n, v, m, s, lo, hi, w in rows]
    return publish("\n".join(lines) + "\n", args.results)


if __name__ == "__main__":
    sys.exit(main())
