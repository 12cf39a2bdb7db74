"""Fingerprints of a fixed set of float64 runs, to compare two checkouts bit for bit (issue 20: a refactor must
not change a number).

    PYTHONPATH=OLD_TREE python experiments/validation/bitwise_fingerprint.py > old.txt
    PYTHONPATH=NEW_TREE python experiments/validation/bitwise_fingerprint.py > new.txt
    diff old.txt new.txt          # empty: the final states and series are identical

The runs: the band and the strip, all pairs and the neighbor list, two ablations (the chord family and the
coordinate-normal family), spin, the driven wall, Gear, a sweep and a sensitivity; each printed as an md5 of its
final positions, velocities and series, and the simulate runs also as an md5 of their carry (the embedded positions
and velocities the integrator holds) and series, so that a change of the final State's conversion alone shows as
such.  About 2 minutes on 2 cores.  Run it from outside the trees (``python -m`` and ``-c`` put the working folder
first on sys.path).
"""

import hashlib

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import sphere_md as sm  # noqa: E402

MODELS = [dict(), dict(flat=True), dict(ablation="radial-to-tangential"), dict(spin=True, k_t=500.0),
          dict(ablation="coordinate-normal"), dict(drive_amplitude=0.5, drive_frequency=2.0)]


def digest(*arrays) -> str:
    return hashlib.md5(b"".join(np.asarray(x).tobytes() for x in arrays)).hexdigest()


def main() -> None:
    for kw in MODELS:
        for pairs in ("all", "neighbor"):
            if kw.get("spin") and pairs == "all":
                continue
            params = sm.Params(radius=6.0, **kw)
            state = sm.random_state(params, n=60, seed=1)
            result = sm.simulate(params, state, steps=600, dt=1e-3, record_every=100, pairs=pairs)
            f, c = result.final_state, result.carry.integrator
            # the carry (what the run computed) apart from the final State (its conversion to the chart), so that a
            # change of the conversion alone shows as such
            print(kw, pairs, digest(f.theta, f.phi, f.v_theta, f.v_phi, result.series["kinetic_energy"],
                                    result.series["dissipated_energy"]),
                  "carry", digest(c.pos, c.vel, result.series["kinetic_energy"], result.series["dissipated_energy"]))
    params = sm.Params(radius=6.0)
    state = sm.random_state(params, n=40, seed=2)
    result = sm.simulate(params, state, steps=400, dt=1e-3, record_every=100, integrator="gear")
    print("gear", digest(result.final_state.theta, result.final_state.v_phi))
    params = sm.Params(radius=5.0)
    ds = sm.sweep(params, radii=[4.0, 5.0], ns=[20, 30], replicas=2, steps=300, dt=1e-3, record_every=100)
    print("sweep", digest(ds["kinetic_energy"].values))
    state = sm.random_state(params, n=20, seed=3)
    out = sm.sensitivity(params, state, wrt=("gamma_n", "k_n"), steps=200, dt=1e-3, record_every=50)
    print("sensitivity", repr(out.objective), {k: repr(v) for k, v in out.gradient.items()})


if __name__ == "__main__":
    main()
