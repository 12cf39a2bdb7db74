"""Run the studies of a grid into a folder, continuing an interrupted reproduction.

Every part's sweep is written to ``DIR/raw/<study>__<k>.nc``, checkpointed while it runs; every finished study's
per-replica table to ``DIR/table_<study>.nc``.  Each file carries ``reproduce_signature``: the grid, the part,
the model and the sphere_md version.  A table whose signature matches is reused (the study is not run again);
a running raw file whose signature matches is resumed from its checkpoint; a mismatched file is refused with
one line.  Float64 parts (the noise-floor reruns) run in a subprocess with x64 enabled, so the float32 parts
of the same reproduction stay the float32 programs.

    python -m sphere_md.studies.runner PART_JSON OUT.nc    # one part (what the subprocess runs)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import xarray as xr

from sphere_md import checkpoint as ckpt
from sphere_md._version import __version__
from sphere_md.compile_cache import TIMING_ATTRS, compile_time
from sphere_md.io import open_sphere_md, write_netcdf
from sphere_md.params import Params
from sphere_md.studies import claims, specs
from sphere_md.sweeps import sweep
from sphere_md.validation import InputError


def signature(grid, study: specs.Study, part: specs.Part | None = None) -> str:
    """A raw part's signature (grid, study, part, version), or a table's (the table format instead of the part)."""
    return json.dumps({"grid": grid.signature(), "study": study.name, "parts": [p.to_dict() for p in study.parts],
                       "part": None if part is None else part.to_dict(), "version": __version__,
                       **({"table_format": claims.TABLE_FORMAT} if part is None else {})}, sort_keys=True)


def _check_signature(path: str, expected: str) -> xr.Dataset | None:
    """The file at ``path`` if it exists with the expected signature; None if absent; InputError if mismatched."""
    if not os.path.exists(path):
        return None

    ds = open_sphere_md(path)
    found = ds.attrs.get("reproduce_signature")
    if found != expected:
        raise InputError(f"{path} was written by another grid, model or sphere_md version than this reproduction "
                         "(its reproduce_signature differs): use another --out folder or delete that file")
    return ds


def _stale_table(path: str, expected: str) -> bool:
    """True when the table at ``path`` differs from ``expected`` in its table format only."""
    with xr.open_dataset(path) as ds:
        found = ds.attrs.get("reproduce_signature")
    if found is None:
        return False
    a, b = json.loads(found), json.loads(expected)
    a.pop("table_format", None)
    b.pop("table_format", None)
    return a == b and found != expected


def _params(part: specs.Part):
    return Params().replace(**dict(part.changes))


def run_part(part: specs.Part, path: str, sig: str, resume: xr.Dataset | None = None) -> xr.Dataset:
    """Run one part in this process (checkpointing to ``path``) and write the complete file; return it."""
    attrs = {"reproduce_signature": sig}

    def keep(partial):
        write_netcdf(partial, path)

    kw = dict(callback=keep, attrs=attrs)
    started = time.perf_counter()
    with compile_time() as compiled:
        # an older checkpoint marked "failed" while members ran on resumes too (sphere_md.checkpoint)
        if resume is not None and (resume.attrs.get("status") == "running" or ckpt.members_ran_on(resume)):
            ds = sweep(None, None, None, resume=resume, **kw)
        else:
            ds = sweep(_params(part), list(part.radii), list(part.ns), replicas=part.replicas, seed=part.seed,
                       steps=part.steps, dt=part.dt, record_every=part.record_every, speed=part.speed,
                       zero_momentum=part.zero_momentum, band_width=part.band_width, trajectory=part.trajectory,
                       integrator=part.integrator, dtype=np.float64 if part.x64 else np.float32, chunk_steps=50000,
                       **kw)
    # this process's compilation and the rest (stepping, I/O): a resumed part counts its last process only
    ds.attrs.update(compiled.as_attrs(time.perf_counter() - started))
    write_netcdf(ds, path)
    return ds


def _run_part_subprocess(part: specs.Part, path: str, sig: str) -> xr.Dataset:
    """The part in a fresh Python process (float64 parts, and every part of a grid run isolated: jaxlib's JIT
    memory ran out after ~60 compiled programs in one process, "LLVM ERROR: Unable to allocate section memory")."""

    env = dict(os.environ, JAX_ENABLE_X64="1" if part.x64 else "0")
    command = [sys.executable, "-m", "sphere_md.studies.runner", json.dumps(part.to_dict()), path, sig]
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"the part {path} failed: {done.stderr.strip().splitlines()[-1:]}")
    return open_sphere_md(path)


def log(progress: bool, message: str) -> None:
    """A reproduction's progress line (its workers' too), stamped with the time."""
    if progress:
        print(f"[reproduce {time.strftime('%H:%M:%S')}] {message}", flush=True)


def part_message(study: specs.Study, k: int, part: specs.Part) -> str:
    return (f"{study.name} part {k + 1}/{len(study.parts)}: R {list(part.radii)} N {list(part.ns)} x "
            f"{part.replicas}, {part.steps} steps of {part.dt:g}" + (" (float64)" if part.x64 else ""))


def _finished_part(part: specs.Part, path: str, sig: str, existing: xr.Dataset | None,
                   isolate: bool = False) -> xr.Dataset:
    """The part's finished file: ``existing`` if it ran to its end, else the part run now (continuing the checkpoint
    ``existing``; in its own process when float64 or ``isolate``)."""
    if existing is not None and _finished(existing):
        return existing
    if part.x64 or isolate:
        return _run_part_subprocess(part, path, sig)
    return run_part(part, path, sig, resume=existing)


def run_part_job(part_spec: dict, path: str, sig: str, message: str = "") -> None:
    """One part as a worker's job (:mod:`sphere_md.studies.pool`): :func:`_finished_part` of the file at ``path``;
    ``message`` is logged as it starts."""
    log(bool(message), message)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    _finished_part(specs.Part.from_dict(part_spec), path, sig, _check_signature(path, sig))


def _complete_table(grid, study: specs.Study, out_dir: str) -> xr.Dataset | None:
    """The study's complete table in ``out_dir`` (same signature), or None; a table of an older format of the same
    runs is removed (it is rebuilt from the raw sweeps), one of another grid, model or version refused."""
    sig = signature(grid, study)
    table_path = os.path.join(out_dir, f"table_{study.name}.nc")
    if os.path.exists(table_path) and _stale_table(table_path, sig):
        os.remove(table_path)
    table = _check_signature(table_path, sig)
    return table if table is not None and table.attrs.get("status") == "complete" else None


def _part_files(grid, study: specs.Study, out_dir: str):
    """(k, part, raw path, part signature, the file at that path or None) for each part of ``study``."""
    for k, part in enumerate(study.parts):
        path = os.path.join(out_dir, "raw", f"{study.name}__{k}.nc")
        sig = signature(grid, study, part)
        yield k, part, path, sig, _check_signature(path, sig)


def pending_parts(grid, study: specs.Study, out_dir: str) -> list:
    """(part, raw path, part signature, progress message) of each part of ``study`` still to run (none when its
    table is complete); a file of another grid, model or version is refused (InputError) as in :func:`run_study`."""
    if _complete_table(grid, study, out_dir) is not None:
        return []
    return [(part, path, sig, part_message(study, k, part)) for k, part, path, sig, existing
            in _part_files(grid, study, out_dir) if existing is None or not _finished(existing)]


def study_timing(parts) -> dict:
    """The compile and stepping time of a study's parts, summed over those whose files measured them (each part
    in the process that ran it: :meth:`sphere_md.compile_cache.CompileTally.as_attrs`); {} when none did."""
    measured = [p.attrs for p in parts if all(k in p.attrs for k in TIMING_ATTRS)]
    if not measured:
        return {}
    total = {k: sum(float(a[k]) for a in measured) for k in TIMING_ATTRS}
    return {k: (int(v) if k.startswith("programs") else round(v, 1)) for k, v in total.items()}


def _finished(ds: xr.Dataset) -> bool:
    """A raw part that ran to its end: complete, or failed (some members stopped by a guard: a result, kept with
    their status; running it again would stop them again) with no member still running."""
    status = str(ds.attrs.get("status", ""))
    return status == "complete" or (status.startswith("failed") and not ckpt.members_ran_on(ds))


def run_study(grid, study: specs.Study, out_dir: str, log=None, isolate: bool = False) -> xr.Dataset:
    """The study's table, from the folder if it is there (same signature), else by running its parts (each in
    its own process with ``isolate``; float64 parts always)."""
    table = _complete_table(grid, study, out_dir)
    if table is not None:
        return table
    os.makedirs(os.path.join(out_dir, "raw"), exist_ok=True)
    started = time.perf_counter()
    parts, ran = [], False
    for k, part, path, part_sig, existing in _part_files(grid, study, out_dir):
        if existing is None or not _finished(existing):
            ran = True
            if log:
                log(part_message(study, k, part))
        parts.append(_finished_part(part, path, part_sig, existing, isolate))
    wall = time.perf_counter() - started
    timing = study_timing(parts)
    if not ran and timing:
        # every part ran before (a worker of sphere_md.studies.pool, or an earlier process): their own time
        wall = timing["compile_time_s"] + timing["stepping_time_s"]
    if log and timing:
        log(f"{study.name}: {wall:.0f} s, of which {timing['compile_time_s']:.0f} s compiling "
            f"{timing['programs_compiled']} programs ({timing['programs_loaded']} loaded from the cache), "
            f"{timing['stepping_time_s']:.0f} s stepping")
    table = claims.member_table(parts, value_dim=study.value_dim, study=study.name, split=study.split,
                                attrs={"reproduce_signature": signature(grid, study), "status": "complete",
                                       "column": study.column, "reading": study.reading,
                                       "wall_time_s": round(wall, 1), **timing})
    claims.write_table(table, os.path.join(out_dir, f"table_{study.name}.nc"))
    return table


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    part_json, path, sig = argv
    import jax

    part = specs.Part.from_dict(json.loads(part_json))
    jax.config.update("jax_enable_x64", bool(part.x64))

    resume = open_sphere_md(path) if os.path.exists(path) else None
    run_part(part, path, sig, resume=resume)
    return 0


if __name__ == "__main__":
    sys.exit(main())
