"""``sphere-md reproduce``: every experiment of the paper, its checks, the claims judged, REPORT.md.

The grid (:mod:`sphere_md.studies.plan`: ``quick``, ``standard``, ``tiny``) lists the studies
(:mod:`sphere_md.studies.specs`); :mod:`sphere_md.studies.runner` runs each into the folder (continuing an
interrupted reproduction); the paper's three checks and the Fig. 4 collision are written beside them; the
figures are drawn from the tables; :func:`sphere_md.studies.report.report_from_dir` judges the folder's files
and writes metrics.json and REPORT.md.  ``--report DIR`` does only that last step.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import xarray as xr

from sphere_md import plots
from sphere_md._version import __version__
from sphere_md.compile_cache import compile_time
from sphere_md.io import write_netcdf
from sphere_md.studies import ablation_checks, checks, plan, pool, runner, specs
from sphere_md.studies.collision import collision_table
from sphere_md.studies.mechanism import collision_data
from sphere_md.studies.report import report_from_dir
from sphere_md.validation import InputError

_log = runner.log


def _check_builders(grid) -> dict:
    """The paper's checks and the Fig. 4 collision by file name (each takes seconds to a minute)."""
    tiny = grid.name == "tiny"
    return {
        "check_fall.nc": lambda: checks.check_fall(duration=max(grid.check_duration, 1.0) * (1 if tiny else 3)),
        "check_head_on.nc": lambda: checks.check_head_on(meetings=1 if tiny else 2),
        "check_flat.nc": lambda: checks.check_flat(n=grid.n_fixed, duration=grid.check_duration, dt=grid.dt),
        "fig4_collision.nc": lambda: collision_table(dts=(1e-3, 5e-4) if tiny else (1e-4, 5e-5)),
    }


def _checks_signature(grid) -> str:
    return json.dumps({"grid": grid.signature(), "version": __version__}, sort_keys=True)


def pending_checks(grid, out_dir) -> list:
    """The names of the checks whose file is missing or from another grid or version."""
    signature = _checks_signature(grid)
    out = []
    for name in _check_builders(grid):
        path = os.path.join(out_dir, name)
        if os.path.exists(path):
            with xr.open_dataset(path) as ds:
                if ds.attrs.get("reproduce_signature") == signature:
                    continue
        out.append(name)
    return out


def run_check(name: str, grid_name: str, out_dir: str, progress: bool = False) -> None:
    """Compute one check of the grid and write it into ``out_dir`` (a job of :mod:`sphere_md.studies.pool`)."""
    grid = plan.GRIDS[grid_name]
    _log(progress, f"check {name}")
    ds = _check_builders(grid)[name]()
    ds.attrs["reproduce_signature"] = _checks_signature(grid)
    ds.attrs.setdefault("format", "sphere_md")
    write_netcdf(ds, os.path.join(out_dir, name))


def _checks(grid, out_dir, progress) -> None:
    """The checks still to compute, in this process."""
    for name in pending_checks(grid, out_dir):
        run_check(name, grid.name, out_dir, progress)


def _model_checks(grid, out_dir, progress) -> None:
    """The mechanism grid's per-model checks, collision, audit and switch-on (:mod:`sphere_md.studies.ablation_checks`)."""

    for column in _pending_model_checks(grid, out_dir):
        _model_check_job(column, grid.name, out_dir, progress)


def _switch_on_sweep(out_dir) -> str:
    """The raw sweep the switch-on experiments start from: the correct model's fixed-latitude radius sweep."""
    return os.path.join(out_dir, "raw", f"{plan.radius_study_name('latitude')}__0.nc")


def mechanism_figure(out_dir, tables, grid) -> None:
    """KE(t) of every model at the smallest and largest R (fixed latitude) and N: mechanism_ke.png."""

    columns = []
    for title, name_of, values in (("R", lambda c: plan.radius_study_name("latitude", c), grid.radii),
                                   ("N", plan.number_study_name, grid.ns)):
        for value in (min(values), max(values)):
            curves, time = {}, np.zeros(0)
            for column in ("none", *grid.ablations):
                table = tables.get(name_of(column))
                if table is None:
                    continue
                sel = table.value.values == value
                if sel.any():
                    curves["correct" if column == "none" else column] = {
                        "kinetic_energy": table.kinetic_energy.values[sel].astype(np.float64)}
                    time = table.time.values if table.time.size > time.size else time
            if curves:
                # a sweep whose members all stopped early has fewer records: NaN after its end
                for curve in curves.values():
                    ke = curve["kinetic_energy"]
                    curve["kinetic_energy"] = np.pad(ke, ((0, 0), (0, time.size - ke.shape[1])),
                                                     constant_values=np.nan)
                columns.append(dict(title=f"{title} = {value:g}", legend_title="model", time=time, curves=curves))
    if columns:
        plots.figure_ke_curves(columns, os.path.join(out_dir, "mechanism_ke.png"),
                               rows=(("kinetic_energy", "total kinetic energy [m g d]"),),
                               suptitle="Each ablation against the correct model (mean ± s.e. over replicas)")


def _curves(table, value_label, rows):
    curves = {}
    for value in np.unique(table.value.values):
        sel = table.value.values == value
        n = int(table.n_disks.values[sel][0])
        label = f"{value:g}" + (f" (N = {n})" if value_label == "R" and table.attrs["study"].endswith("area_fraction")
                                else "")
        data = {name: table[name].values[sel].astype(np.float64) for name in ("kinetic_energy", "interacting", "free",
                                                                               "dissipated_energy")}
        data["mechanical_energy"] = (table.kinetic_energy.values[sel] + table.potential_energy.values[sel]).astype(
            np.float64)
        curves[label] = {name: data[name] for name, _ in rows}
    return dict(time=table.time.values, curves=curves)


ROWS = (("kinetic_energy", "total kinetic energy [m g d]"), ("interacting", "interacting KE [m g d]"),
        ("mechanical_energy", "KE + PE [m g d]"))


def figures(out_dir, tables, grid, progress, raw_dir=None) -> None:
    """Figs. 1-4 into ``out_dir`` (Fig. 1 needs the raw fixed-latitude sweep, in ``raw_dir`` or ``out_dir/raw``;
    Fig. 4 simulates one oblique collision)."""

    _log(progress, "figures")
    radius_cols = [dict(title=text, legend_title="R [d]", **_curves(tables[f"radius_{p}"], "R", ROWS))
                   for p, text in plan.RADIUS_PROTOCOLS.items() if f"radius_{p}" in tables]
    if radius_cols:
        plots.figure_ke_curves(radius_cols, os.path.join(out_dir, "fig2_radius.png"), rows=ROWS,
                               suptitle="Fig. 2: kinetic energy for several sphere radii (mean ± s.e. over replicas)")
    number_cols = [dict(title="correct model" if c == "none" else f"ablation {c}", legend_title="N",
                        **_curves(tables[plan.number_study_name(c)], "N", ROWS))
                   for c in ("none", *grid.ablations) if plan.number_study_name(c) in tables]
    if number_cols:
        plots.figure_ke_curves(number_cols, os.path.join(out_dir, "fig3_number.png"), rows=ROWS,
                               suptitle=f"Fig. 3: kinetic energy for several N at R = {grid.radius_fixed:g}")
    off = [name for name in ("gravity_off_sphere", "gravity_off_strip") if name in tables]
    if off:
        cols = [dict(title=name.replace("_", " "), legend_title="R [d]",
                     **_curves(tables[name], "R", (("kinetic_energy", "total kinetic energy [m g d]"),)))
                for name in off]
        plots.figure_ke_curves(cols, os.path.join(out_dir, "fig_gravity_off.png"),
                               rows=(("kinetic_energy", "total kinetic energy [m g d]"),),
                               suptitle="Gravity off: the sphere against the strip of the same area")
    raw = os.path.join(raw_dir or os.path.join(out_dir, "raw"), "radius_latitude__0.nc")
    if os.path.exists(raw):
        with xr.open_dataset(raw) as ds:
            member = ds.sel(radius=grid.radius_fixed if grid.radius_fixed in ds.radius.values else ds.radius.values[0]
                            ).isel(n=0, replica=0)
            radius = float(member.radius)
            panels = [dict(theta=member.trajectory_theta.values[k], phi=member.trajectory_phi.values[k],
                           title=f"t = {float(ds.time.values[k]):g}") for k in (0, -1)]
            speed = np.hypot(member.trajectory_v_theta.values[-1], member.trajectory_v_phi.values[-1])
            panels[1].update(color=speed, color_label="speed [sqrt(g d)]")
            plots.figure_sphere(panels, radius, 45.0, os.path.join(out_dir, "fig1_sphere.png"),
                                suptitle=f"Fig. 1: {grid.n_fixed} disks on a sphere of radius {radius:g} between "
                                         "latitudes ±45°")
    plots.figure_mechanism(collision_data(), os.path.join(out_dir, "fig4_mechanism.png"))


def reproduce(out_dir, grid_name: str = "quick", progress: bool = True, jobs: int = 1) -> str:
    """Run (or continue) every study of the grid into ``out_dir``, then judge it; return REPORT.md's text.

    ``jobs``: worker processes for the studies' parts and the checks (:mod:`sphere_md.studies.pool`); 1 (the
    default here) runs everything in this process.  ``sphere-md reproduce`` asks for
    :func:`sphere_md.studies.pool.default_jobs`; a script that asks for more than one must guard its own start with
    ``if __name__ == "__main__":`` (the workers are spawned and import the script's main module).  The mechanism
    grids, whose models compile too many programs for one process, run each part in a process of its own: with
    ``jobs`` = 1 one at a time, else each shape group in a new worker, then the per-model checks likewise."""
    grid = plan.GRIDS[grid_name]
    jobs = int(jobs)
    if jobs < 1:
        raise InputError(f"--jobs {jobs} is not allowed: give at least 1 (worker processes)")
    os.makedirs(out_dir, exist_ok=True)
    started = time.perf_counter()
    with compile_time() as compiled:
        text, tables = _reproduce(out_dir, grid, progress, jobs)
    parts = runner.study_timing(tables.values())
    _log(progress, f"done in {time.perf_counter() - started:.0f} s: {os.path.join(out_dir, 'REPORT.md')}; this "
                   f"process compiled {compiled.programs} programs in {compiled.seconds:.0f} s (loaded "
                   f"{compiled.loaded} from the cache)" + (
                       f"; the studies' parts (workers and child processes included): {parts['compile_time_s']:.0f} "
                       f"s compiling {parts['programs_compiled']} programs, {parts['stepping_time_s']:.0f} s stepping"
                       if parts else ""))
    return text


#: a check's cost in pool.part_cost's unit (member particle-steps): each takes ~3-6 s of the quick grid
CHECK_COST = 1.5e7


def _part_jobs(grid, all_studies, out_dir, progress) -> list:
    """The pool's jobs of every part still to run."""
    return [pool.Job(runner.run_part_job, (part.to_dict(), path, sig, message if progress else ""),
                     pool.part_cost(part), pool.part_shape_key(part))
            for study in all_studies for part, path, sig, message in runner.pending_parts(grid, study, out_dir)]


def _check_jobs(grid, out_dir, progress) -> list:
    """The pool's jobs of every paper's check still to compute."""
    return [pool.Job(run_check, (name, grid.name, out_dir, progress), CHECK_COST, ("check", name))
            for name in pending_checks(grid, out_dir)]


def _parallel_jobs(grid, all_studies, out_dir, progress) -> list:
    """The pool's jobs: every part still to run, then every check still to compute."""
    return _part_jobs(grid, all_studies, out_dir, progress) + _check_jobs(grid, out_dir, progress)


#: one model's checks, collision, audit and switch-on (:func:`_model_checks`) in pool.part_cost's unit: ~15 min
#: of one core on the mechanism grid, against ~10 min for a 24-member radius sweep of T = 200
MODEL_CHECKS_COST = 7e8


def _pending_model_checks(grid, out_dir) -> list:
    """The models (``"none"`` and the grid's ablations) whose per-model check files are not all written yet."""
    out = []
    for column in ("none", *grid.ablations):
        kinds = ablation_checks.MODEL_CHECK_KINDS if column != "none" else ablation_checks.MODEL_CHECK_KINDS[:-1]
        if not all(os.path.exists(ablation_checks.check_path(out_dir, kind, column)) for kind in kinds):
            out.append(column)
    return out


def _model_check_job(column: str, grid_name: str, out_dir: str, progress: bool) -> None:
    """One model's checks (a job of :mod:`sphere_md.studies.pool`; in a process of its own as in one process)."""
    grid = plan.GRIDS[grid_name]
    _log(progress, f"checks, collision, audit and switch-on of {column}")
    ablation_checks.column_checks_subprocess(column, out_dir, tiny=grid.name.startswith("tiny"),
                                             raw_sweep_path=_switch_on_sweep(out_dir))


def assemble_finished(grid, out_dir, progress: bool = False) -> list:
    """The tables of the studies whose parts have all finished but that have no table yet (a run stopped in its
    pool of parts: the tables are built after it), built from their part files without running anything; returns
    their names.  A study with a part still to run is left as it is."""
    built = []
    for study in specs.studies(grid):
        # no table yet, and no part still to run (started or not)
        if runner._complete_table(grid, study, out_dir) is None and not runner.pending_parts(grid, study, out_dir):
            runner.run_study(grid, study, out_dir, log=lambda m: _log(progress, m), isolate=True)
            built.append(study.name)
    return built


def _parallel_isolated(grid, all_studies, out_dir, progress, jobs) -> None:
    """A mechanism grid on ``jobs`` workers: every pending part (each shape group in a new process: those grids
    compile too many programs for one), then the per-model checks, whose switch-on starts from the first study's
    settled sweep, and the paper's checks."""
    usage = []
    parts = _part_jobs(grid, all_studies, out_dir, progress)
    if parts:
        _log(progress, f"{len(parts)} parts on {min(jobs, len(parts))} worker processes")
        pool.run(parts, jobs, usage, fresh=True)
        _log(progress, f"the parts ran in {usage[-1].line()}")
    checks_to_run = [pool.Job(_model_check_job, (column, grid.name, out_dir, progress), MODEL_CHECKS_COST,
                              ("model", column)) for column in _pending_model_checks(grid, out_dir)]
    checks_to_run += _check_jobs(grid, out_dir, progress)
    if checks_to_run:
        pool.run(checks_to_run, jobs, usage, fresh=True)
        _log(progress, f"the checks ran in {usage[-1].line()}")


def _reproduce(out_dir, grid, progress, jobs=1):
    """(REPORT.md's text, the study tables by name: their attributes carry each study's timing)."""
    tables = {}
    all_studies = specs.studies(grid)
    isolate = bool(grid.variant_replicas)
    if jobs > 1 and isolate:
        _parallel_isolated(grid, all_studies, out_dir, progress, jobs)
    elif jobs > 1:
        work = _parallel_jobs(grid, all_studies, out_dir, progress)
        if work:
            _log(progress, f"{len(work)} jobs on {min(jobs, len(work))} worker processes")
            usage = []
            pool.run(work, jobs, usage)
            _log(progress, f"the jobs ran in {usage[0].line()}")
    for k, study in enumerate(all_studies):
        _log(progress, f"study {k + 1}/{len(all_studies)}: {study.name}")
        tables[study.name] = runner.run_study(grid, study, out_dir, log=lambda m: _log(progress, m),
                                              isolate=isolate)
        if isolate and k == 0:
            _model_checks(grid, out_dir, progress)     # cheap, and the switch-on needs only this first sweep
    _checks(grid, out_dir, progress)
    figures(out_dir, tables, grid, progress)
    if grid.variant_replicas:
        mechanism_figure(out_dir, tables, grid)
    return report_from_dir(out_dir), tables
