"""Every verdict of REPORT.md computed from the files of a reproduction folder (tables and checks).

:func:`evaluate` is a pure function of the tables (``table_<study>.nc``, :mod:`sphere_md.studies.claims`) and
the checks' Datasets; it returns a JSON-serialisable dict (metrics.json) from which
:mod:`sphere_md.studies.report` renders the text.  :func:`load_folder` reads what a folder holds, so
``sphere-md reproduce --report DIR`` re-judges without simulating.
"""

from __future__ import annotations

import glob
import json
import math
import os

import numpy as np

from sphere_md.io import open_sphere_md
from sphere_md.studies import judge, plan, statistics
from sphere_md.studies import mechanism_verdict as mv
from sphere_md.studies.ablation_checks import MODEL_CHECK_KINDS  # the per-model files: <kind>__<model>.nc
from sphere_md.studies.mechanism_verdict import switch_on_row
from sphere_md.studies.specs import reading_slug

CHECK_FILES = ("check_fall.nc", "check_head_on.nc", "check_flat.nc", "fig4_collision.nc")


def load_folder(out_dir: str) -> tuple[dict, dict]:
    """(tables by study name, check Datasets by file name) of a reproduction folder."""

    tables = {}
    for path in sorted(glob.glob(os.path.join(out_dir, "table_*.nc"))):
        table = open_sphere_md(path)
        tables[table.attrs["study"]] = table
    checks = {name: open_sphere_md(os.path.join(out_dir, name)) for name in CHECK_FILES
              if os.path.exists(os.path.join(out_dir, name))}
    for kind in MODEL_CHECK_KINDS:
        for path in sorted(glob.glob(os.path.join(out_dir, f"{kind}__*.nc"))):
            checks[os.path.basename(path)] = open_sphere_md(path)
    return tables, checks


def grid_from_tables(tables: dict) -> dict | None:
    """The grid a reproduction ran (every table carries it in its signature)."""
    for table in tables.values():
        return json.loads(table.attrs["reproduce_signature"])["grid"]
    return None


def _column_study(name: str, column: str) -> str:
    return name if column == "none" else f"{name}__{column}"


def _not_run(studies) -> dict:
    return {"verdict": "not run", "reason": "missing table(s): " + ", ".join(studies)}


def _row(row: plan.Row, column: str, metrics: dict, floors: dict, partial: bool = False) -> dict:
    names = [_column_study(s, column) for s in row.studies]
    if row.key == "grows_sphere_vs_strip":
        names = [_column_study("gravity_off_sphere", column), "gravity_off_strip"]
    if (column != "none" or partial) and row.kind in ("mean", "plateau"):
        # the ablations (and every model of a grid that runs only some protocols) pool the sweeps they ran
        names = [n for n in names if n in metrics] or names
    missing = [n for n in names if n not in metrics]
    if missing:
        return _not_run(missing)
    if row.kind == "trend":
        (name,) = names
        return judge.trend_row(metrics[name], row)
    if row.kind == "mean":
        key = "ke_growth" if row.key == "grows_gravity_off" else "mech_rise"
        margin = plan.KE_GROWTH_MARGIN if row.key == "grows_gravity_off" else plan.ENERGY_RISE_MARGIN
        values = np.concatenate([metrics[n][key][metrics[n]["ok"]] for n in names])
        out = judge.mean_row(values, margin)
        out["max"] = None if values.size == 0 else float(np.nanmax(values))
        out["n_failed_members"] = int(sum((~metrics[n]["ok"]).sum() for n in names))
        return out
    if row.kind == "ratio":
        sphere, strip = (metrics[n] for n in names)
        per_value = []
        for k, value in enumerate(np.unique(sphere["value"])):
            strip_value = np.unique(strip["value"])[k]
            a = sphere["ke_late"][(sphere["value"] == value) & sphere["ok"]]
            b = strip["ke_late"][(strip["value"] == strip_value) & strip["ok"]]
            result = statistics.ratio_test(a, b, expected_sign=row.expected, confidence=plan.CONFIDENCE)
            growth = {"sphere": _mean_ci(sphere["ke_growth"][sphere["value"] == value] + 1),
                      "strip": _mean_ci(strip["ke_growth"][strip["value"] == strip_value] + 1)}
            per_value.append(dict(value=float(value), strip_radius=float(strip_value), max_over_initial=growth,
                                  **result))
        return _all_agree(per_value)
    if row.kind == "plateau":
        per_study = {n: judge.plateau_row(metrics[n], floors[n]) for n in names}
        out = _all_agree(list(per_study.values()))
        out["per_study"] = per_study
        return out
    raise ValueError(f"unknown row kind {row.kind!r}")


def _all_agree(parts: list) -> dict:
    verdicts = [p["verdict"] for p in parts]
    return dict(verdict=statistics.combined_verdict(verdicts), per_value=parts,
                counts={v: verdicts.count(v) for v in statistics.VERDICTS})


def _mean_ci(values) -> dict:
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    out = statistics.mean_test(values, threshold=0.0, confidence=plan.CONFIDENCE) if values.size else {}
    return {k: out.get(k) for k in ("mean", "ci_low", "ci_high", "n")}


def _summary(metrics: dict) -> list:
    """Per value of a study: n and the mean with its CI of each metric the report prints."""
    out = []
    ok = metrics["ok"]
    for value in np.unique(metrics["value"]):
        sel = ok & (metrics["value"] == value)
        n_disks = metrics["n_disks"][sel]
        row = {"value": float(value), "n": int(sel.sum()), "failed": int(((metrics["value"] == value) & ~ok).sum()),
               "n_disks": float(n_disks[0]) if n_disks.size else None}
        for key in ("ke_initial", "ke_peak", "t_peak", "pe_released", "ke_late", "t_settle", "late_rotation",
                    "late_free", "late_interacting", "late_n_free", "c_exponential", "c_haff", "mech_rise",
                    "mech_initial", "mech_final", "dissipated_final"):
            row[key] = _mean_ci(metrics[key][sel])
        row["ke_peak_per_disk"] = _mean_ci(metrics["ke_peak"][sel] / np.maximum(n_disks, 1))
        settled = metrics["t_settle"][sel][np.isfinite(metrics["t_settle"][sel])]
        row["t_settle_max"] = float(settled.max()) if settled.size else None
        out.append(row)
    return out


def evaluate_checks(checks: dict) -> dict:
    """Verdicts of the paper's three checks and of the Fig. 4 collision, each with its threshold."""
    out = {}
    if "check_fall.nc" in checks:
        a = checks["check_fall.nc"].attrs
        ke, offset = float(a["final_kinetic_energy"]), float(a["max_theta_offset_d"])
        out["fall"] = dict(final_kinetic_energy=ke, max_theta_offset_d=offset, threshold_ke=plan.CHECK_FALL_KE,
                           threshold_offset=plan.CHECK_FALL_OFFSET,
                           verdict="supported" if ke < plan.CHECK_FALL_KE and offset < plan.CHECK_FALL_OFFSET
                           else "inconclusive")
    if "check_head_on.nc" in checks:
        a = checks["check_head_on.nc"].attrs
        e2 = float(a["analytic_restitution"]) ** 2
        after = a["kinetic_energy_after_meetings"]
        after = [] if isinstance(after, str) else [float(x) for x in np.atleast_1d(after)]
        energies = [float(a["kinetic_energy_initial"])] + after
        ratios = [energies[k + 1] / energies[k] for k in range(len(after))]
        errors = [abs(r / e2 - 1) for r in ratios]
        holds = bool(ratios) and max(errors) < plan.CHECK_HEAD_ON_TOLERANCE and energies[-1] < energies[0]
        out["head_on"] = dict(e_squared=e2, ratios=ratios, relative_errors=errors,
                              tolerance=plan.CHECK_HEAD_ON_TOLERANCE, max_theta_deviation=float(a["max_theta_deviation"]),
                              verdict="supported" if holds else "contradicted")
    if "check_flat.nc" in checks:
        ds = checks["check_flat.nc"]
        ke = ds.kinetic_energy.sel(zero_momentum=1).values
        ke_p = ds.kinetic_energy.sel(zero_momentum=0).values
        rot_p = ds.kinetic_energy_rotation.sel(zero_momentum=0).values
        ratio = float(ke[-1] / ke.max())
        out["flat"] = dict(final_over_max=ratio, threshold=plan.CHECK_FLAT_RATIO, nonzero_final=float(ke_p[-1]),
                           nonzero_px_share=float(rot_p[-1] / ke_p[-1]) if ke_p[-1] > 0 else None,
                           verdict="supported" if ratio < plan.CHECK_FLAT_RATIO else "inconclusive")
    if "fig4_collision.nc" in checks:
        ds = checks["fig4_collision.nc"]
        fine = int(np.argmin(ds.dt.values))
        error = float(ds.ratio_error.values[fine])
        gained = float(ds.kinetic_energy_after.values[fine] - ds.attrs["kinetic_energy_before"])
        agrees = abs(error) < plan.COLLISION_TOLERANCE and bool(ds.attrs["converging"] or ds.attrs["converging_corrected"])
        strip = float(np.max(np.abs(ds.sphere_minus_strip.values)))
        # the paper's claim: the collision adds kinetic energy (an "additional term")
        verdict = "inconclusive" if not agrees else ("supported" if gained > 0 else "contradicted")
        listed = lambda name: [float(x) for x in ds[name].values]  # noqa: E731
        out["collision"] = dict(dt=listed("dt"), relative_ratio=listed("relative_ratio"),
                                ratio_error=listed("ratio_error"), e_squared=float(ds.attrs["e_squared"]),
                                tolerance=plan.COLLISION_TOLERANCE, gained=gained, sphere_minus_strip=strip,
                                gain_over_correct=(float((ds.relative_ratio.values[fine] - ds.attrs["e_squared"])
                                                         * ds.attrs["kinetic_energy_rel"])
                                                   if "kinetic_energy_rel" in ds.attrs else None),
                                angular_momentum_change=float(np.max(ds.angular_momentum_change.values)),
                                max_theta_deviation=float(np.max(ds.max_theta_deviation.values)), verdict=verdict)
    return out


def _model_checks(checks: dict, column: str) -> dict:
    """The paper's checks and the Fig. 4 collision of one model (the <kind>__<model>.nc files), as
    :func:`evaluate_checks` judges them, plus its audit and switch-on."""
    renamed = {f"{kind}.nc": checks[f"{kind}__{column}.nc"] for kind in ("check_fall", "check_head_on", "fig4_collision")
               if f"{kind}__{column}.nc" in checks}
    out = evaluate_checks(renamed)
    if f"audit__{column}.nc" in checks:
        ds = checks[f"audit__{column}.nc"]
        relative = ds.residual.values / ds.scale.values
        out["audit"] = dict(dt=[float(x) for x in ds.dt.values], residual=[float(x) for x in ds.residual.values],
                            relative=[float(x) for x in relative], ratio=float(ds.attrs["residual_ratio"]),
                            ablation_energy=[float(x) for x in ds.ablation_energy_final.values],
                            closes=bool(relative[0] <= 1e-3), converges=bool(ds.attrs["residual_ratio"] > 2.8))
    if f"switch_on__{column}.nc" in checks:
        ds = checks[f"switch_on__{column}.nc"]
        out["switch_on"] = switch_on_row(ds.rise_per_disk.values, ds.radius.values)
    return out


def evaluate_mechanism(metrics: dict, rows: dict, checks: dict, columns: list, study_columns: dict | None = None) -> dict:
    """The mechanism grid's section: per model the dt / 2 and Gear comparisons, its checks, how many of its
    members a guard stopped, and the closing paragraph's facts (:mod:`sphere_md.studies.mechanism_verdict`).
    ``study_columns``: the model of each study (its table's ``column``)."""

    study_columns = study_columns or {}
    per_model, closing_input = {}, {}
    for column in columns:
        own = [name for name, c in study_columns.items() if c == column and name in metrics]
        stopped = (int(sum((~metrics[n]["ok"]).sum() for n in own)), int(sum(metrics[n]["ok"].size for n in own)))
        variants = mv.variant_rows(metrics, column)
        model_checks = _model_checks(checks, column)
        passes = mv.passes_checks(dict(model_checks, verlet_vs_gear=variants["verlet_vs_gear"]["verdict"]))
        stationarity = mv.stationarity_row(metrics, column)
        per_model[column] = dict(variants=variants, checks=model_checks, passes=passes, stationarity=stationarity,
                                 stopped_members=stopped)
        values = [p["verdict"] for per_value in stationarity["per_base"].values() for p in per_value]
        closing_input[column] = dict(rows=rows[column], checks=passes, stopped=stopped,
                                     trending=(values.count("trending"), len(values)))
    facts = mv.closing(closing_input)
    return dict(models=per_model, closing=facts, closing_text=mv.closing_text(facts))


def _holm(rows: dict) -> None:
    keys = [k for k, r in rows.items() if isinstance(r, dict) and r.get("p_value") is not None]
    adjusted = statistics.holm([rows[k]["p_value"] for k in keys])
    for k, p in zip(keys, adjusted, strict=True):
        rows[k]["p_holm"] = p


def evaluate(tables: dict, checks: dict) -> dict:
    """metrics.json: per-study summaries, noise floors, horizons, every row per model column, readings, checks."""
    metrics = {name: judge.table_metrics(table) for name, table in tables.items()}
    floors = {name: judge.noise_floor(metrics[name], metrics.get(f"{name}__rerun")) for name in metrics
              if not name.endswith("__rerun")}
    grid = grid_from_tables(tables) or {}
    columns = ["none"] + list(grid.get("ablations", []))
    rows = {}
    for column in columns:
        partial = tuple(grid.get("main_protocols", plan.RADIUS_PROTOCOLS)) != tuple(plan.RADIUS_PROTOCOLS)
        rows[column] = {row.key: _row(row, column, metrics, floors, partial) for row in plan.ROWS}
        _holm(rows[column])
    readings = {}
    rows_by_key = {row.key: row for row in plan.ROWS}
    for reading in grid.get("readings", []):
        r_name, n_name = (f"reading__{reading_slug(reading)}__{k}" for k in ("radius", "number"))
        if r_name not in metrics or n_name not in metrics:
            readings[reading] = _not_run([r_name, n_name])
            continue
        floor_r, floor_n = (judge.noise_floor(metrics[name], None) for name in (r_name, n_name))
        both = {k: np.concatenate([metrics[r_name][k], metrics[n_name][k]]) for k in ("mech_rise", "ok")}
        readings[reading] = dict(
            growth=judge.mean_row(both["mech_rise"][both["ok"].astype(bool)], plan.ENERGY_RISE_MARGIN),
            plateau=_all_agree([judge.plateau_row(metrics[r_name], floor_r), judge.plateau_row(metrics[n_name], floor_n)]),
            peak_vs_radius=judge.trend_row(metrics[r_name], rows_by_key["peak_vs_radius_latitude"]),
            peak_vs_n_total=judge.trend_row(metrics[n_name], rows_by_key["peak_vs_n_total"]),
            peak_vs_n_per_disk=judge.trend_row(metrics[n_name], rows_by_key["peak_vs_n_per_disk"]),
            radius_summary=_summary(metrics[r_name]), number_summary=_summary(metrics[n_name]))
    decided = sum(1 for c in rows.values() for r in c.values() if r.get("verdict") in ("supported", "contradicted"))
    study_columns = {name: str(table.attrs.get("column", "none")) for name, table in tables.items()}
    mechanism = (evaluate_mechanism(metrics, rows, checks, columns, study_columns) if grid.get("variant_replicas")
                 else None)
    return {
        "mechanism": mechanism,
        "grid": grid,
        "studies": {name: dict(summary=_summary(m), column=str(tables[name].attrs.get("column", "none")),
                               wall_time_s=float(tables[name].attrs.get("wall_time_s", math.nan)),
                               **({"compile_time_s": float(tables[name].attrs["compile_time_s"])}
                                  if "compile_time_s" in tables[name].attrs else {}),
                               dt=float(tables[name].attrs.get("dt", math.nan)),
                               x64=int(tables[name].attrs.get("x64", 0)))
                    for name, m in metrics.items()},
        "floors": floors,
        "horizon": judge.horizon({n: m for n, m in metrics.items() if tables[n].attrs.get("reading", "") == ""
                                  and not n.startswith("gravity_off")}),
        "rows": rows,
        "readings": readings,
        "checks": evaluate_checks(checks),
        "multiplicity": {"decided_rows": decided,
                         "expected_by_chance": statistics.expected_false_verdicts(decided, plan.CONFIDENCE)},
    }


def to_json(metrics: dict) -> str:
    """metrics.json text: NaN-free (undefined numbers are null), stable order."""
    def clean(x):
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        if isinstance(x, np.ndarray):
            return clean(x.tolist())
        if isinstance(x, np.bool_ | bool):
            return bool(x)
        if isinstance(x, np.integer):
            return int(x)
        if isinstance(x, float | np.floating):
            return float(x) if math.isfinite(x) else None
        return x

    return json.dumps(clean(metrics), indent=1, allow_nan=False) + "\n"
