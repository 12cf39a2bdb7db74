"""Long-run statistical agreement of Verlet and Gear (issue 3, item 2; too slow for CI).

    python experiments/validation/integrator_agreement.py [--out FILE.nc] [--seeds 16] [--duration 50] [--dt 1e-3]

For each of 16 seeds, both integrators start from the same random state (N = 50, R = 10, all forces on, the
model defaults) and run to t = 50.  The kinetic energy is averaged over 5 equal time blocks (0-10, ..., 40-50).
Per block, the paired differences d_s = <KE>_verlet,s - <KE>_gear,s over the seeds are tested for zero mean with
a two-sided paired t-test (15 degrees of freedom; the seeds are independent, the pairing removes the shared
initial state).  Five blocks are five tests: Bonferroni-corrected, a block disagrees when p < 0.05 / 5 = 0.01,
equivalently when 0 lies outside the 99 % confidence interval of the mean difference.  Exit status 1 when any
block disagrees.  (Over t = 50 the trajectories of the two schemes decorrelate, since the dynamics is chaotic,
so only ensemble statistics can agree: that is what this tests.)  The unpaired Welch test of the two ensemble
means (same Bonferroni threshold) is printed beside it: it compares the means against the seed-to-seed spread,
while the paired test also resolves any difference of the two schemes' discretisation errors that is the same
for every seed (the first block, before the trajectories decorrelate).

The 16 seeds of one integrator run together as one vmapped program (:func:`sphere_md.sweep`; replica r starts
from ``random_state(seed = first_seed + r)``, the state ``sphere-md run --seed r`` draws).  The time step
defaults to 1e-3 (t_c / 54, the advised dt), not the 1e-4 of the short-time CI comparison; pass --dt 1e-4 for
the stricter (10x slower) run.
"""

from __future__ import annotations

import argparse
import sys
import time


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=None, help="optional netCDF with the per-seed block means")
    p.add_argument("--seeds", type=int, default=16)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=50.0)
    p.add_argument("--blocks", type=int, default=5)
    p.add_argument("--dt", type=float, default=1e-3)
    p.add_argument("--n", type=int, default=50)
    p.add_argument("--radius", type=float, default=10.0)
    p.add_argument("--alpha", type=float, default=0.05, help="family-wise level (default 0.05)")
    return p.parse_args(argv)


def main(argv=None):
    args = parse(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    from scipy import stats

    import sphere_md as sm

    params = sm.Params(radius=args.radius)
    record_every = max(1, int(round(0.1 / args.dt)))
    steps = int(round(args.duration / args.dt / record_every)) * record_every
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    integrators = ("verlet", "gear")
    block_means = np.zeros((len(integrators), len(seeds), args.blocks))
    started = time.perf_counter()
    for i_index, name in enumerate(integrators):
        ds = sm.sweep(params, [args.radius], [args.n], replicas=args.seeds, seed=args.first_seed, steps=steps,
                      dt=args.dt, record_every=record_every, integrator=name, dtype=jnp.float64, pairs="all")
        if ds.attrs["status"] != "complete":
            raise SystemExit(f"{name}: {ds.attrs['status']}")
        t = ds.time.values
        ke = ds.kinetic_energy.values[0, 0]  # (replica, time)
        edges = np.linspace(0.0, t[-1], args.blocks + 1)
        for b in range(args.blocks):
            inside = (t > edges[b]) & (t <= edges[b + 1])
            block_means[i_index, :, b] = ke[:, inside].mean(axis=1)
        print(f"{name}: {len(seeds)} seeds x {steps} steps in {time.perf_counter() - started:.0f} s", flush=True)
    for s_index, seed in enumerate(seeds):
        print(f"seed {seed}: verlet {np.round(block_means[0, s_index], 3)}  gear {np.round(block_means[1, s_index], 3)}")

    threshold = args.alpha / args.blocks
    difference = block_means[0] - block_means[1]
    worst = 1.0
    print(f"\nBonferroni: {args.blocks} paired t-tests, each at p < {threshold:g} "
          f"({100 * (1 - threshold):g} % intervals)")
    print(f"{'block':>12s} {'<KE> verlet':>12s} {'<KE> gear':>12s} {'diff':>9s} {'CI low':>9s} {'CI high':>9s} "
          f"{'rel diff':>9s} {'p paired':>9s} {'p Welch':>8s} {'seed sd':>8s}")
    welch_worst = 1.0
    failed = False
    for b in range(args.blocks):
        d = difference[:, b]
        mean, sem = d.mean(), d.std(ddof=1) / np.sqrt(len(d))
        p_value = stats.ttest_rel(block_means[0, :, b], block_means[1, :, b]).pvalue
        half = stats.t.ppf(1 - threshold / 2, len(d) - 1) * sem
        welch = stats.ttest_ind(block_means[0, :, b], block_means[1, :, b], equal_var=False).pvalue
        worst = min(worst, p_value)
        welch_worst = min(welch_worst, welch)
        failed |= p_value < threshold
        lo, hi = b * args.duration / args.blocks, (b + 1) * args.duration / args.blocks
        print(f"{f'{lo:g}-{hi:g}':>12s} {block_means[0, :, b].mean():12.4f} {block_means[1, :, b].mean():12.4f} "
              f"{mean:9.4f} {mean - half:9.4f} {mean + half:9.4f} {mean / block_means[0, :, b].mean():9.2e} "
              f"{p_value:9.3f} {welch:8.3f} {block_means[0, :, b].std(ddof=1):8.4f}")
    print(f"smallest p, paired = {worst:.3f}, Welch = {welch_worst:.3f} (threshold {threshold:g}): "
          f"{'DISAGREE' if failed else 'agree'} (paired)")
    if args.out:
        import xarray as xr

        ds = xr.Dataset({"block_mean_kinetic_energy": (("integrator", "seed", "block"), block_means)},
                        coords={"integrator": list(integrators), "seed": seeds, "block": np.arange(args.blocks)},
                        attrs=dict(n=args.n, radius=args.radius, dt=args.dt, duration=args.duration,
                                   alpha=args.alpha, bonferroni_threshold=threshold, smallest_p=worst))
        ds.to_netcdf(args.out)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
