"""The mechanism grid's per-model experiments beside its sweeps (the issue "Find the mistake behind the paper"):
the paper's checks 1 and 2 and the Fig. 4 unequal-speed collision under each ablation, the energy audit at the
issue's size, and the switch-on (the ablation turned on in the correct model's settled state).

Each writes one netCDF file per model into the reproduction folder (``<kind>__<model>.nc``, the correct model
``none``), skipped when present: :mod:`sphere_md.studies.evaluate` reads them back.
"""

from __future__ import annotations

import os

import numpy as np
import xarray as xr

from sphere_md.ensembles import member_params, simulate_members
from sphere_md.initial import random_state
from sphere_md.io import write_netcdf
from sphere_md.params import Params
from sphere_md.simulation import simulate
from sphere_md.state import State
from sphere_md.studies import checks
from sphere_md.studies.collision import collision_table

#: The audit of the mechanism issue: float64, N = 100, R = 6, t = 10, dt = 5e-4 and 2.5e-4.
AUDIT = dict(n=100, radius=6.0, duration=10.0, dts=(5e-4, 2.5e-4), seed=0)
#: The files each model writes (the correct model has no switch-on).
MODEL_CHECK_KINDS = ("check_fall", "check_head_on", "fig4_collision", "audit", "switch_on")
#: Switch-on: members of the correct model's fixed-latitude sweep continued with the ablation on.
SWITCH_ON_DURATION = 40.0


def check_path(out_dir: str, kind: str, column: str) -> str:
    return os.path.join(out_dir, f"{kind}__{column}.nc")


def audit_table(ablation: str, *, n=AUDIT["n"], radius=AUDIT["radius"], duration=AUDIT["duration"],
                dts=AUDIT["dts"], seed=AUDIT["seed"], integrator: str = "verlet") -> xr.Dataset:
    """KE + PE + W - E_inj over a run from random_state(seed), float64, at each dt: its max change (the
    residual), the scale max KE + W + |E_inj|, and E_inj (ablation_energy) at the end."""
    import jax

    rows = {k: [] for k in ("residual", "scale", "ablation_energy_final", "dissipated_final", "max_kinetic_energy")}
    with jax.enable_x64(True):
        params = Params(radius=radius, ablation=ablation)
        state = random_state(params, n, seed=seed, dtype=np.float64)
        for dt in dts:
            steps = int(round(duration / dt))
            result = simulate(params, state, steps=steps, dt=dt, record_every=steps // 100, integrator=integrator)
            s = result.series
            audit = s["total_energy"] + s["dissipated_energy"] - s["injected_energy"]
            rows["residual"].append(float(np.max(np.abs(audit - audit[0]))))
            rows["scale"].append(float(np.max(s["kinetic_energy"]) + s["dissipated_energy"][-1]
                                       + np.max(np.abs(s["injected_energy"]))))
            rows["ablation_energy_final"].append(float(s["ablation_energy"][-1]))
            rows["dissipated_final"].append(float(s["dissipated_energy"][-1]))
            rows["max_kinetic_energy"].append(float(np.max(s["kinetic_energy"])))
    ds = xr.Dataset({k: ("dt", np.asarray(v)) for k, v in rows.items()}, coords={"dt": np.asarray(dts)})
    ds.attrs.update(check="audit", ablation=ablation, integrator=integrator, n=n, radius=radius, duration=duration,
                    seed=seed, residual_ratio=float(rows["residual"][0] / rows["residual"][-1]))
    return ds


def switch_on_table(raw_sweep: xr.Dataset, ablation: str, *, duration: float = SWITCH_ON_DURATION,
                    dt: float | None = None) -> xr.Dataset:
    """Every complete member of a correct-model sweep file (final states after its run) continued for
    ``duration`` with ``ablation`` on, gravity and walls as before; per member the rise of KE - KE_rot per disk,
    max_t [(KE - KE_rot)(t)] - (KE - KE_rot)(0), over N (the rigid rotation about z cannot be what the
    ablation creates: the correct model's settled state may hold one)."""
    import jax.numpy as jnp

    a = raw_sweep.attrs
    dt = float(dt or a["dt"])
    record_every = int(a["record_every"])
    steps = int(round(duration / dt / record_every)) * record_every
    base = Params().replace(ablation=ablation)
    radii = [float(r) for r in raw_sweep.radius.values]
    band_width = a.get("band_width")
    band_width = None if band_width in (None, "none") else float(band_width)
    per_radius = member_params(base, radii, band_width)
    members, params_rows, meta = [], [], []
    for k, radius in enumerate(radii):
        for n_index, n in enumerate(raw_sweep["n"].values):
            for replica in raw_sweep.replica.values:
                member = raw_sweep.isel(radius=k, n=n_index).sel(replica=replica)
                if str(member.member_status.values) != "complete":
                    continue
                members.append(member)
                params_rows.append(per_radius[k])
                meta.append((radius, int(n), int(replica)))
    dtype = np.float32
    fields = {name: np.stack([m[name].values for m in members]).astype(dtype) for name in
              ("theta", "phi", "v_theta", "v_phi", "diameter", "mass")}
    active = np.stack([raw_sweep.active.sel(n=m["n"].values).values.astype(bool) for m in members])
    states = State(jnp.asarray(fields["theta"]), jnp.asarray(fields["phi"]), jnp.asarray(fields["v_theta"]),
                   jnp.asarray(fields["v_phi"]), jnp.asarray(active), jnp.asarray(fields["diameter"]),
                   jnp.asarray(fields["mass"]))
    import jax

    params = jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v, dtype) for v in x]), *params_rows)
    result = simulate_members(params, states, steps=steps, dt=dt, record_every=record_every, dtype=dtype)
    ke = np.asarray(result.series["kinetic_energy"], np.float64)
    rot = np.asarray(result.series["kinetic_energy_rotation"], np.float64)
    excess = ke - rot
    n_disks = np.array([m[1] for m in meta], np.float64)
    rise = (np.nanmax(excess, axis=1) - excess[:, 0]) / n_disks
    ds = xr.Dataset({"rise_per_disk": ("member", rise),
                     "radius": ("member", np.array([m[0] for m in meta])),
                     "n_disks": ("member", n_disks),
                     "replica": ("member", np.array([m[2] for m in meta])),
                     "kinetic_energy": (("member", "time"), ke.astype(np.float32)),
                     "kinetic_energy_rotation": (("member", "time"), rot.astype(np.float32)),
                     "ablation_energy": (("member", "time"),
                                         np.asarray(result.series["ablation_energy"], np.float32))},
                    coords={"time": np.asarray(result.series["time"], np.float64)})
    ds.attrs.update(check="switch_on", ablation=ablation, duration=duration, dt=dt,
                    start_time=float(raw_sweep.time.values[-1]))
    return ds


def column_checks_subprocess(column: str, out_dir: str, *, tiny: bool = False, raw_sweep_path=None) -> None:
    """:func:`column_checks` in a fresh Python process (each model compiles about ten programs: jaxlib's JIT
    memory ran out after ~60 in one process)."""
    import subprocess
    import sys

    command = [sys.executable, "-m", "sphere_md.studies.ablation_checks", column, out_dir, str(int(tiny)),
               raw_sweep_path or ""]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"the checks of {column} failed: {done.stderr.strip().splitlines()[-1:]}")


def column_checks(column: str, out_dir: str, *, tiny: bool = False, progress=None, raw_sweep_path=None) -> dict:
    """Write (once) every per-model experiment of ``column`` into ``out_dir``; return {kind: path}."""

    params = Params(ablation=column)
    jobs = {
        "check_fall": lambda: checks.check_fall(params=params, duration=3.0 if tiny else 120.0),
        "check_head_on": lambda: checks.check_head_on(params=params, meetings=1 if tiny else 2),
        "fig4_collision": lambda: collision_table(params=params, dts=(1e-3, 5e-4) if tiny else (1e-4, 5e-5)),
        "audit": lambda: audit_table(column, **(dict(n=12, duration=0.5, dts=(1e-3, 5e-4)) if tiny else {})),
    }
    if column != "none" and raw_sweep_path and os.path.exists(raw_sweep_path):
        def switch_on():
            with xr.open_dataset(raw_sweep_path) as raw:
                return switch_on_table(raw.load(), column, duration=0.5 if tiny else SWITCH_ON_DURATION)

        jobs["switch_on"] = switch_on
    written = {}
    for kind, job in jobs.items():
        path = check_path(out_dir, kind, column)
        if not os.path.exists(path):
            if progress:
                progress(f"{kind} for {column}")
            ds = job()
            ds.attrs.update(column=column, format="sphere_md")
            write_netcdf(ds, path)
        written[kind] = path
    return written


def main(argv=None) -> int:
    import sys

    column, out_dir, tiny, raw = sys.argv[1:] if argv is None else argv
    column_checks(column, out_dir, tiny=bool(int(tiny)), raw_sweep_path=raw or None)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
