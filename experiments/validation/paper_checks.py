"""The paper's checks (issue 2, item 3; physics.md section 5) with the numbers the tests only bound.

    python experiments/validation/paper_checks.py [--quick]

(a) fall: 8 non-interacting disks (R = 10, paper defaults) released at rest, and released with v_phi = 1:
    final KE (meridional KE), distance to the resting angle [d], L_z change;
(b) head-on pair on the equator (gravity off, R = 3): first rebound / impact speed vs the analytic
    e = exp(-beta t_c) at dt = 1e-3, 2e-4, 1e-4, 5e-5 (the unclamped dashpot's step error at contact onset
    and end falls with dt), then three meetings at dt = 1e-4 (KE falls by ~e^2 at each);
(c) flat limit: one disk at 30 degrees to the parallel, band width 10 d, R = 20, 80, 320 (and 1280), error
    over the first 20 time units, at dt = 1e-3 and 1e-4, and the fitted slope of log(error) vs log(R).
Exit status 1 when one of the issue's criteria fails.  The CI versions are in tests/test_paper_checks.py.
"""

from __future__ import annotations

import argparse
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from sphere_md.params import Params, pair_restitution  # noqa: E402
from sphere_md.studies import checks  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="skip the slowest runs (dt = 5e-5, R = 1280, 3 meetings)")
    args = p.parse_args(argv)
    started = time.perf_counter()
    ok = True

    print("(a) fall, 8 disks, R = 10, dt = 1e-3, t = 120", flush=True)
    rest = checks.check_fall(duration=120.0, dt=1e-3)
    a1 = rest.attrs["final_kinetic_energy"] < 1e-8 and rest.attrs["max_theta_offset_d"] < 1e-3
    print(f"  at rest: final KE {rest.attrs['final_kinetic_energy']:.3g} (< 1e-8), max R |theta - theta_rest| "
          f"{rest.attrs['max_theta_offset_d']:.3g} d (< 1e-3), contacts {int(rest.n_contacts.values.max())}: "
          f"{'pass' if a1 else 'FAIL'}", flush=True)
    moving = checks.check_fall(duration=120.0, dt=1e-3, speed_phi=1.0)
    a2 = (moving.attrs["final_meridional_kinetic_energy"] < 1e-8 and moving.attrs["max_theta_offset_d"] < 1e-3
          and moving.attrs["max_angular_momentum_z_change"] < 1e-9)
    print(f"  v_phi = 1: final meridional KE {moving.attrs['final_meridional_kinetic_energy']:.3g}, final KE "
          f"{moving.attrs['final_kinetic_energy']:.4g} (the rotation along the parallel), L_z(0) "
          f"{moving.attrs['angular_momentum_z_initial']:.4g}, max |dL_z| / |L_z(0)| "
          f"{moving.attrs['max_angular_momentum_z_change']:.3g}, max R |theta - theta_rest(L_z)| "
          f"{moving.attrs['max_theta_offset_d']:.3g} d: {'pass' if a2 else 'FAIL'}", flush=True)
    ok &= a1 and a2

    e = float(pair_restitution(Params()))
    print(f"(b) head-on pair, R = 3, gravity off; analytic e = exp(-beta t_c) = {e:.5f}", flush=True)
    for dt in (1e-3, 2e-4, 1e-4) + (() if args.quick else (5e-5,)):
        ds = checks.check_head_on(dt=dt, meetings=1)
        ratio = float(ds.attrs["speed_ratio_first"])
        line_ok = abs(ratio / e - 1) < 0.01 and ds.attrs["max_theta_deviation"] < 1e-9
        if dt == 1e-4:
            ok &= line_ok and ds.attrs["max_angular_momentum_z_change"] < 1e-12
        print(f"  dt = {dt:g}: rebound / impact speed {ratio:.5f}, relative to e {ratio / e - 1:+.3%}, max "
              f"|theta - pi/2| {ds.attrs['max_theta_deviation']:.2g}, max |L_z| / (2 R v) "
              f"{ds.attrs['max_angular_momentum_z_change']:.2g}" + ("  (the issue: within 1 %)" if dt == 1e-4 else ""),
              flush=True)
    meetings = 2 if args.quick else 3
    ds = checks.check_head_on(dt=1e-4, meetings=meetings)
    after = np.atleast_1d(ds.attrs["kinetic_energy_after_meetings"]).astype(float)
    ke0 = float(ds.attrs["kinetic_energy_initial"])
    ratios = after / np.concatenate([[ke0], after[:-1]])
    print(f"  {meetings} meetings at dt = 1e-4: KE {ke0:.4g} -> {', '.join(f'{x:.4g}' for x in after)}; KE ratio per "
          f"meeting {', '.join(f'{x:.5f}' for x in ratios)} vs e^2 = {e * e:.5f}; max |theta - pi/2| "
          f"{ds.attrs['max_theta_deviation']:.2g}", flush=True)

    radii = (20.0, 80.0, 320.0) + (() if args.quick else (1280.0,))
    print(f"(c) flat limit, band width 10 d, one disk at 30 deg, t = 20, R = {', '.join(f'{r:g}' for r in radii)}",
          flush=True)
    for dt in (1e-3, 1e-4):
        ds = checks.check_flat_limit(radii=radii, dt=dt)
        errors = ds.error.values
        slope3 = float(np.polyfit(np.log(radii[:3]), np.log(errors[:3]), 1)[0])
        if dt == 1e-3:
            ok &= slope3 <= -1.0
        print(f"  dt = {dt:g}: errors {', '.join(f'{x:.4g}' for x in errors)} d; slope over R = 20-320 {slope3:.3f}"
              f" (<= -1 required), over all {ds.attrs['slope']:.3f}", flush=True)
    print(f"{'all pass' if ok else 'FAIL'}; wall time {time.perf_counter() - started:.0f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
