"""The frame-difference ablation at R = 10 and R = 2: positive pair work inside the steps, and its effect on KE(t).

    python experiments/validation/integrator_frame_difference.py [--radii 10,2] [--seeds 8] [--duration 10]
        [--integrators verlet,gear] [--area-fraction F] [--out FILE.nc]

The ablation (physics.md section 3) takes a pair's relative velocity as the difference of its (v_theta, v_phi)
components, each in its own local frame, without parallel transport.  The angle between the frames of two
touching disks is ~ d / R, so the error is small at R = 10 and large at R = 2.  For each radius the disk count
is chosen at the same area fraction (default: that of the paper's setup, N = 200 at R = 10, i.e. 0.177; at
R = 2 that is N = 8, which nearly fills the bottom parallel, so contacts last).  For every seed, integrator and
law (correct / frame-difference), all with the model defaults, the script records

  * per step, inside the step: the largest power of any single pair's dissipative forces
    (``Interactions.max_pair_power``; > 0 means that pair's dashpot + shear force did positive work), counted
    as the fraction of steps in which it is positive, and its maximum; beside it the mean over the steps of the
    summed dissipated power -sum F_diss . v (negative: the "dissipative" forces inject energy on balance);
  * per step, whether the summed dissipated work of the step is negative (W decreased);
  * per record: KE, PE, W, KE_rot = L_z^2 / (2 sum m rho^2).

It prints, per radius and integrator, the ensemble-mean KE of both laws over the first, middle and last fifth of
the run, their paired relative difference (mean +- standard error over the seeds), E(end) - E(0) and the
positive-work statistics.  Float64.  The seeds of one (radius, integrator, law) run as one vmapped program.
Units: m = g = d = 1, time in sqrt(d/g), energies in m g d, powers in m g^(3/2) d^(1/2).
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--radii", default="10,2")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--dt", type=float, default=1e-3)
    p.add_argument("--records", type=int, default=100)
    p.add_argument("--integrators", default="verlet,gear")
    p.add_argument("--area-fraction", type=float, default=None,
                   help="N pi d^2 / 4 over the band's area (default: that of N = 200 at R = 10)")
    p.add_argument("--out", default=None, help="optional netCDF with the ensemble-mean series")
    args = p.parse_args(argv)
    args.radii = [float(r) for r in args.radii.split(",")]
    args.integrators = [s.strip() for s in args.integrators.split(",")]
    return args


def build_driver():
    import jax
    import jax.numpy as jnp

    import sphere_md as sm
    from sphere_md.integrators import get_integrator
    from sphere_md.space import to_embedded

    @functools.partial(jax.jit, static_argnames=("integrator", "records", "record_every"))
    def drive(params, states, dt, *, integrator, records, record_every):
        """Every member (leading axis of ``states``) for records * record_every steps; per-record series."""
        integ = get_integrator(integrator)
        dtype = states.theta.dtype

        def member(state):
            def measure(c, t):
                st = integ.to_state(c, params)
                pos, vel = to_embedded(st.theta, st.phi, st.v_theta, st.v_phi, params.radius, params.flat)
                inter = sm.interactions(pos, vel, st.active, st.diameter, st.mass, params, t)
                return sm.kinetic_energy(st), inter.potential_energy, sm.kinetic_energy_rotation(st, params)

            def body(_, loop):
                c, k, work, pmax, positive, w_down, psum = loop
                c, info = integ.step(c, params, k * dt, dt)
                pair = info.interactions.max_pair_power
                return (c, k + 1, work + info.dissipated_work, jnp.maximum(pmax, pair), positive + (pair > 0),
                        w_down + (info.dissipated_work < 0), psum + info.interactions.dissipated_power)

            def one_record(loop, _):
                loop = jax.lax.fori_loop(0, record_every, body, loop)
                ke, pe, krot = measure(loop[0], loop[1] * dt)
                c, k, work, pmax, positive, w_down, psum = loop
                return loop, dict(ke=ke, pe=pe, krot=krot, work=work, pmax=pmax, positive=positive, w_down=w_down,
                                  mean_power=psum / jnp.maximum(k, 1))

            zero = jnp.zeros((), dtype)
            carry = integ.init(state, params, zero)
            ke0, pe0, krot0 = measure(carry, zero)
            start = (carry, zero, zero, zero, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32), zero)
            _, rec = jax.lax.scan(one_record, start, None, length=records)
            return rec, ke0, pe0, krot0

        return jax.vmap(member)(states)

    return drive


def main(argv=None):
    args = parse(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import sphere_md as sm
    from sphere_md.params import band_area

    drive = build_driver()
    fraction = args.area_fraction
    if fraction is None:
        fraction = 200 * math.pi / 4 / float(band_area(sm.Params(radius=10.0)))
    record_every = int(round(args.duration / args.dt / args.records))
    steps = record_every * args.records
    t = np.arange(1, args.records + 1) * record_every * args.dt
    laws = ("none", "frame-difference")
    results = {}
    print(f"area fraction {fraction:.3f}, {args.seeds} seeds, T = {steps * args.dt:g}, dt = {args.dt:g}, float64")
    for radius in args.radii:
        base = sm.Params(radius=radius)
        n = max(2, int(round(fraction * float(band_area(base)) / (math.pi / 4))))
        states = [sm.random_state(base, n, seed=s, dtype=jnp.float64) for s in range(args.seeds)]
        stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
        for integrator in args.integrators:
            for law in laws:
                started = time.perf_counter()
                params = base.replace(ablation=law).astype(jnp.float64)
                rec, ke0, pe0, _ = jax.device_get(drive(params, stacked, jnp.asarray(args.dt), integrator=integrator,
                                                        records=args.records, record_every=record_every))
                rec = {k: np.asarray(v) for k, v in rec.items()}
                rec["e0"] = np.asarray(ke0) + np.asarray(pe0)
                rec["n"] = n
                results[(radius, integrator, law)] = rec
                print(f"R = {radius:g}, N = {n}, {integrator}, {law}: {time.perf_counter() - started:.0f} s", flush=True)

    fifth = max(1, args.records // 5)
    windows = {"first 1/5": slice(0, fifth), "middle 1/5": slice(2 * fifth, 3 * fifth),
               "last 1/5": slice(args.records - fifth, args.records)}
    lines = []
    for radius in args.radii:
        for integrator in args.integrators:
            ok, bad = results[(radius, integrator, "none")], results[(radius, integrator, "frame-difference")]
            lines.append(f"\nR = {radius:g} (d / R = {1 / radius:.2f} rad), N = {ok['n']}, {integrator}:")
            for name, w in windows.items():
                a, b = ok["ke"][:, w].mean(axis=1), bad["ke"][:, w].mean(axis=1)
                rel = (b - a) / a
                lines.append(f"  <KE> {name:10s}: correct {a.mean():9.4f}  frame-difference {b.mean():9.4f}  "
                             f"relative change {rel.mean():+.3e} +- {rel.std(ddof=1) / math.sqrt(len(rel)):.1e}")
            for label, r in (("correct", ok), ("frame-difference", bad)):
                e_end = (r["ke"][:, -1] + r["pe"][:, -1] - r["e0"]).mean()
                audit = np.max(np.abs(r["ke"] + r["pe"] + r["work"] - r["e0"][:, None]))
                frac = r["positive"][:, -1].sum() / (steps * args.seeds)
                w_frac = r["w_down"][:, -1].sum() / (steps * args.seeds)
                lines.append(f"  {label:16s}: steps with a pair doing positive dissipative work {frac:.3e}, "
                             f"max pair power {np.max(r['pmax'][:, -1]):.2e}, mean dissipated power "
                             f"{r['mean_power'][:, -1].mean():+.2e}, steps with dW < 0 {w_frac:.2e}, "
                             f"E(end) - E(0) {e_end:+.4f}, KE_rot(end) {r['krot'][:, -1].mean():.4f}, "
                             f"max|E + W - E0| {audit:.2e}")
    report = "\n".join(lines)
    print(report)
    if args.out:
        import xarray as xr

        keys = [(r, i, law) for r in args.radii for i in args.integrators for law in laws]
        ds = xr.Dataset(
            {name: (("radius", "integrator", "law", "time"),
                    np.array([results[k][name].mean(axis=0) for k in keys]).reshape(
                        len(args.radii), len(args.integrators), len(laws), -1))
             for name in ("ke", "pe", "krot", "work")},
            coords={"radius": args.radii, "integrator": args.integrators, "law": list(laws), "time": t},
            attrs=dict(area_fraction=fraction, seeds=args.seeds, dt=args.dt, duration=steps * args.dt,
                       report=report))
        ds.to_netcdf(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
