"""Issue 20, item 6 at full size: the whole sphere (--surface sphere-full) across its poles (too slow for CI).

    python experiments/validation/whole_sphere.py [--out docs/results/whole_sphere.json]

Float64, a conservative run (gravity 0, gamma_n = gamma_s = mu = 0), N = 200 disks on R = 6 at speed 2, 20 000
steps of dt = 1e-3 and the same 20 time units at dt / 2, 400 records each:
1. energy: max_t |E(t) - E(0)| <= 1e-3 max KE; the RMS deviation over the records falls about 4x at dt / 2;
2. angular momentum: each of the three components of sum m R n x v stays within 1e-10 of sum_i m R |v_i|;
3. the poles: at least 5 disks pass within 0.2 rad of a pole (over the records);
4. the pair source: the neighbor list's n_contacts equals a brute-force count of touching pairs at every record
   (a pair the cells miss conserves energy and L: only this catches a cell bug at a pole);
5. a disk launched along a meridian (gravity off, alone) is back at its start after 2 pi R / v to 1e-9 R.
Writes the measured numbers as JSON; exit status 1 when a criterion fails.  The CI-sized version is
tests/test_full_sphere.py.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import sphere_md as sm  # noqa: E402

RADIUS, N, SPEED = 6.0, 200, 2.0
CONSERVATIVE = dict(surface_name="sphere-full", radius=RADIUS, gravity=0.0, gamma_n=0.0, gamma_s=0.0, mu=0.0)


def _embedded(theta, phi):
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)


def conservative(dt: float, steps: int, records: int, seed: int) -> dict:
    params = sm.Params(**CONSERVATIVE)
    state = sm.random_state(params, n=N, seed=seed, speed=SPEED)
    started = time.perf_counter()
    result = sm.simulate(params, state, steps=steps, dt=dt, record_every=steps // records, pairs="neighbor",
                         trajectory=True)
    wall = time.perf_counter() - started
    s = result.series
    energy = s["kinetic_energy"] + s["potential_energy"]
    deviation = np.abs(energy - energy[0]) / np.max(s["kinetic_energy"])
    final = result.final_state
    scale = float(np.sum(np.asarray(final.mass) * RADIUS * np.hypot(final.v_theta, final.v_phi)))
    momentum = np.asarray(s["angular_momentum"])
    theta, phi = np.asarray(s["trajectory_theta"]), np.asarray(s["trajectory_phi"])
    polar = int(np.sum(np.any(np.minimum(theta, math.pi - theta) < 0.2, axis=0)))
    brute = []
    for k in range(theta.shape[0]):
        n = _embedded(theta[k], phi[k])
        arc = RADIUS * np.arccos(np.clip(n @ n.T, -1.0, 1.0))
        brute.append(int(np.sum(np.triu(arc < 1.0, 1))))
    listed = [int(c) for c in s["n_contacts"]]
    return dict(dt=dt, steps=steps, records=len(listed), status=result.status, wall_time_s=wall,
                max_energy_deviation=float(deviation.max()), rms_energy_deviation=float(np.sqrt(np.mean(deviation**2))),
                max_angular_momentum_change=float(np.max(np.abs(momentum - momentum[0]))), momentum_scale=scale,
                disks_near_a_pole=polar, max_contacts=max(listed), contact_records_equal=listed == brute,
                contact_records_differing=int(np.sum(np.asarray(listed) != np.asarray(brute))))


def meridian(steps: int = 40000) -> dict:
    dt = 2 * math.pi * RADIUS / (SPEED * steps)
    params = sm.Params(surface_name="sphere-full", radius=RADIUS, gravity=0.0)
    state = sm.make_state([1.1], [0.4], [-SPEED], [0.0], dtype=np.float64)
    result = sm.simulate(params, state, steps=steps, dt=dt, record_every=steps // 40, pairs="all", trajectory=True)
    end = _embedded(float(result.final_state.theta[0]), float(result.final_state.phi[0]))
    theta = np.asarray(result.series["trajectory_theta"])[:, 0]
    return dict(steps=steps, dt=dt, return_error_over_radius=float(np.linalg.norm(end - _embedded(1.1, 0.4))),
                min_theta=float(theta.min()), max_theta=float(theta.max()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=os.path.join("docs", "results", "whole_sphere.json"))
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--records", type=int, default=400)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    started = time.perf_counter()
    coarse = conservative(1e-3, args.steps, args.records, args.seed)
    fine = conservative(5e-4, 2 * args.steps, args.records, args.seed)
    line = meridian()
    ratio = coarse["rms_energy_deviation"] / fine["rms_energy_deviation"]
    checks = {
        "energy within 1e-3 of max KE": coarse["max_energy_deviation"] <= 1e-3,
        "energy deviation about 4x smaller at dt / 2 (2.8 to 7)": 2.8 < ratio < 7.0,
        "all three components of L within 1e-10 of sum m R |v|": all(
            r["max_angular_momentum_change"] <= 1e-10 * r["momentum_scale"] for r in (coarse, fine)),
        ">= 5 disks within 0.2 rad of a pole": coarse["disks_near_a_pole"] >= 5,
        "listed contacts = all contacts at every record": coarse["contact_records_equal"] and fine["contact_records_equal"],
        "meridian return within 1e-9 R": line["return_error_over_radius"] <= 1e-9,
    }
    out = dict(command="python experiments/validation/whole_sphere.py", machine=os.uname().nodename, n=N,
               radius=RADIUS, speed=SPEED, coarse=coarse, fine=fine, rms_ratio_at_half_dt=ratio, meridian=line,
               checks=checks, passed=all(checks.values()), wall_time_s=time.perf_counter() - started)
    folder = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(folder, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=folder, suffix=".json", delete=False) as handle:
        json.dump(out, handle, indent=1)
    os.replace(handle.name, args.out)
    for name, ok in checks.items():
        print(("PASS " if ok else "FAIL ") + name)
    print(json.dumps({k: out[k] for k in ("rms_ratio_at_half_dt", "wall_time_s")}))
    return 0 if out["passed"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
