"""The analysis plan applied to the per-replica tables: per-member metrics, every row's statistic and verdict.

Pure functions of the tables (xarray Datasets of :mod:`sphere_md.studies.claims`) and of the checks' numbers,
so the tests feed them synthetic data.  Metrics of a member (from its series alone):

  ke_initial, ke_peak, t_peak           KE(0), max_t KE, its time
  pe_released                           PE(0) - PE(t_peak)
  ke_late                               mean KE over the last LATE_FRACTION of the run
  mech_rise                             max_t [E_mech(t) - E_mech(0)] / ke_peak, E_mech = KE + PE
  ke_growth                             max_t KE / KE(0) - 1
  t_settle                              first t > t_peak with KE - ke_late < SETTLE_FRACTION (ke_peak - ke_late)
                                        (the plan's KE < SETTLE_FRACTION ke_peak when the late KE is ~0; NaN: never)
  c_exponential, c_haff                 the plateau constants of the interacting KE's tail fits on
                                        [TAIL_START t_settle, end] (NaN: not settled, or the fit failed)
  late_rotation, late_free, late_interacting, late_n_free   their means over the late window
  mech_initial, mech_final, dissipated_final                 E_mech(0), E_mech(T), the dissipated work W(T)
  late_drift                            (mean KE of the last of STATIONARY_BLOCKS equal blocks of the run's second
                                        half - mean of its first block) / ke_peak: whether the block means still
                                        trend at the end of the horizon
  audit_drift_tail, audit_drift_late    max |r(t) - r(t_w)| over the tail window (the late window when there is
                                        none) and over the late window, r = KE + PE + W - E_injected the energy
                                        audit and t_w the window's start: the energy the numerics (integration
                                        and float32 bookkeeping) moved within the window, i.e. the level below
                                        which a KE cannot be told from numerical error
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import t as stats_t

from sphere_md.records import time_average
from sphere_md.studies import plan, statistics

MEMBER_METRICS = ("ke_initial", "ke_peak", "t_peak", "pe_released", "ke_late", "mech_rise", "ke_growth", "t_settle",
                  "c_exponential", "c_haff", "late_rotation", "late_free", "late_interacting", "late_n_free",
                  "mech_initial", "mech_final", "dissipated_final", "audit_drift_tail", "audit_drift_late",
                  "late_drift")


def _finite(x):
    return None if x is None or not np.isfinite(x) else float(x)


def member_metrics(time, series: dict) -> dict:
    """The metrics of the module docstring for one member (``series``: name -> (time,) array)."""
    t = np.asarray(time, np.float64)
    ke = np.asarray(series["kinetic_energy"], np.float64)
    pe = np.asarray(series["potential_energy"], np.float64)
    mech = ke + pe
    if not np.isfinite(ke).any():
        return {name: math.nan for name in MEMBER_METRICS}
    k_peak = int(np.nanargmax(ke))
    ke_peak = float(ke[k_peak])
    late = t >= t[-1] - plan.LATE_FRACTION * (t[-1] - t[0])

    def average(values, select):
        # a time average: each record weighs the interval it closes (sphere_md.records; the plain mean when the
        # records are equally spaced, a shorter last interval weighs less)
        return float(time_average(values, t, select))

    ke_late = average(ke, late)
    # the excess over the late level: KE < SETTLE_FRACTION x peak when the late KE is far below the peak (a decay
    # to rest), and still defined when a true plateau holds more than that fraction of the peak
    excess = plan.SETTLE_FRACTION * (ke_peak - ke_late)
    below = np.flatnonzero((ke - ke_late < excess) & (np.arange(t.size) > k_peak))
    t_settle = float(t[below[0]]) if below.size and below[0] < t.size - 1 else math.nan
    out = dict(ke_initial=float(ke[0]), ke_peak=ke_peak, t_peak=float(t[k_peak]), pe_released=float(pe[0] - pe[k_peak]),
               ke_late=ke_late, mech_rise=float(np.nanmax(mech[1:] - mech[0]) / max(ke_peak, 1e-300))
               if t.size > 1 else 0.0, ke_growth=float(np.nanmax(ke) / ke[0] - 1) if ke[0] > 0 else math.nan,
               t_settle=t_settle, mech_initial=float(mech[0]), mech_final=float(mech[-1]),
               dissipated_final=float(np.asarray(series["dissipated_energy"], np.float64)[-1]))
    blocks = np.array_split(np.flatnonzero(t >= 0.5 * (t[0] + t[-1])), plan.STATIONARY_BLOCKS)

    def in_block(block):
        mask = np.zeros(t.size, bool)
        mask[block] = True
        return mask

    out["late_drift"] = ((average(ke, in_block(blocks[-1])) - average(ke, in_block(blocks[0]))) / max(ke_peak, 1e-300)
                         if all(b.size for b in blocks) else math.nan)
    interacting = np.asarray(series.get("interacting", np.full(t.size, np.nan)), np.float64)
    audit = mech + np.asarray(series["dissipated_energy"], np.float64) - np.asarray(series["injected_energy"],
                                                                                    np.float64)
    window = t >= plan.TAIL_START * t_settle if np.isfinite(t_settle) else late
    if window.sum() < plan.MIN_TAIL_RECORDS:
        window = late
    for name, mask in (("audit_drift_tail", window), ("audit_drift_late", late)):
        drift = audit[mask] - audit[mask][0]
        out[name] = float(np.max(np.abs(drift)))
    for model in ("exponential", "haff"):
        out[f"c_{model}"] = math.nan
    if np.isfinite(t_settle):
        window = t >= plan.TAIL_START * t_settle
        if window.sum() >= plan.MIN_TAIL_RECORDS and np.all(np.isfinite(interacting[window])):
            for model in ("exponential", "haff"):
                fit = statistics.tail_fit(t[window], interacting[window], model)
                out[f"c_{model}"] = float(fit["c"]) if fit["ok"] and fit["c"] is not None else math.nan
    for name in ("rotation", "free", "interacting", "n_free"):
        values = np.asarray(series.get(name, np.full(t.size, np.nan)), np.float64)
        out[f"late_{name}"] = average(values, late)
    return out


def table_metrics(table) -> dict:
    """Member metrics of every member of a table: name -> (member,) array, plus value, replica, ok."""
    t = table.time.values
    rows = [member_metrics(t, {name: table[name].values[m] for name in table.data_vars if "time" in table[name].dims})
            for m in range(table.sizes["member"])]
    out = {name: np.array([r[name] for r in rows], np.float64) for name in MEMBER_METRICS}
    out["value"] = table.value.values.astype(np.float64)
    out["replica"] = table.replica.values.astype(np.int64)
    out["n_disks"] = table.n_disks.values.astype(np.float64)
    out["ok"] = np.array([str(s) == "complete" for s in table.status.values])
    out["time_end"] = float(t[-1])
    return out


def _quantity(metrics: dict, quantity: str) -> np.ndarray:
    """The per-member values a row tests, by the plan's quantity text."""
    table = {"peak KE": metrics["ke_peak"], "peak KE / N": metrics["ke_peak"] / metrics["n_disks"],
             "late KE": metrics["ke_late"], "late KE / N": metrics["ke_late"] / metrics["n_disks"],
             "peak KE / (PE(0) - PE(t_peak))": np.where(metrics["pe_released"] > 0,
                                                         metrics["ke_peak"] / np.maximum(metrics["pe_released"],
                                                                                         1e-300), np.nan)}
    return table[quantity]


def member_floors(metrics: dict, window: str) -> np.ndarray:
    """Per member: the noise floor of a KE in the ``window`` ("tail" or "late"): max(audit drift, FLOAT32_FLOOR peak)."""
    return np.maximum(metrics[f"audit_drift_{window}"], plan.FLOAT32_FLOOR * metrics["ke_peak"])


def noise_floor(main: dict, rerun: dict | None) -> dict:
    """The study's noise floors (per value, from the energy audit of every member) and its dt / 2 float64 check.

    ``c`` maps each value to the largest tail-window floor of its members (the plateau test's floor); ``late`` is
    the largest late-window floor.  The rerun members (RERUN_REPLICAS replicas of the slowest value at dt / 2 in
    float64) are each compared with the float32 replicas of the same value: ``agrees`` when every rerun's late KE
    lies within the 95 % prediction interval of log(late KE) of those replicas (a new replica would, if the
    numerics do not matter); beyond the chaos horizon a rerun is another draw from the ensemble, not the same
    trajectory, so only this ensemble comparison is meaningful.
    """
    ok = main["ok"]
    tail = member_floors(main, "tail")
    out = {"c": {f"{v:g}": float(np.nanmax(tail[ok & (main["value"] == v)])) for v in np.unique(main["value"][ok])},
           "late": float(np.nanmax(member_floors(main, "late")[ok])) if ok.any() else None, "reruns": [],
           "agrees": None}
    if rerun is None:
        return out
    for k in range(rerun["value"].size):
        sel = ok & (main["value"] == rerun["value"][k])
        logs = np.log(main["ke_late"][sel][main["ke_late"][sel] > 0])
        entry = {"value": float(rerun["value"][k]), "replica": int(rerun["replica"][k]),
                 "late_float64": float(rerun["ke_late"][k]), "c_haff_float64": _finite(rerun["c_haff"][k]),
                 "within": None}
        if logs.size >= 2 and rerun["ke_late"][k] > 0:
            half = stats_t.ppf(0.5 + plan.CONFIDENCE / 2, logs.size - 1) * logs.std(ddof=1) * math.sqrt(1 + 1 / logs.size)
            entry.update(low=float(np.exp(logs.mean() - half)), high=float(np.exp(logs.mean() + half)),
                         within=bool(abs(math.log(rerun["ke_late"][k]) - logs.mean()) <= half))
        out["reruns"].append(entry)
    decided = [e["within"] for e in out["reruns"] if e["within"] is not None]
    out["agrees"] = all(decided) if decided else None
    return out


def trend_row(metrics: dict, row: plan.Row) -> dict:
    """A trend row: slope of log(quantity) on log(value) over the complete members (late values censored at their
    members' late-window floors, divided by N for a per-disk quantity)."""
    ok = metrics["ok"]
    y = _quantity(metrics, row.quantity)[ok]
    floor = None
    if row.quantity.startswith("late"):
        floor = member_floors(metrics, "late")[ok]
        if row.quantity.endswith("/ N"):
            floor = floor / metrics["n_disks"][ok]
    result = statistics.trend_test(metrics["value"][ok], y, row.expected, floor=floor, confidence=plan.CONFIDENCE)
    result["n_failed_members"] = int((~ok).sum())
    return result


def plateau_row(metrics: dict, floor: dict) -> dict:
    """Per value: the plateau test of c (both fits must agree for a decided verdict); the row over all values."""
    per_value = []
    ok = metrics["ok"]
    for value in np.unique(metrics["value"][ok]):
        sel = ok & (metrics["value"] == value)
        margin = plan.PLATEAU_MARGIN * float(np.mean(metrics["ke_peak"][sel]))
        value_floor = floor["c"][f"{value:g}"]
        fits = {model: statistics.plateau_test(metrics[f"c_{model}"][sel][np.isfinite(metrics[f"c_{model}"][sel])],
                                               floor=value_floor, margin=margin, confidence=plan.CONFIDENCE)
                for model in ("exponential", "haff")}
        verdict = statistics.combined_verdict(fit["verdict"] for fit in fits.values())
        settled = int(np.isfinite(metrics["t_settle"][sel]).sum())
        per_value.append(dict(value=float(value), n=int(sel.sum()), settled=settled, margin=margin, floor=value_floor,
                              verdict=verdict,
                              exponential=fits["exponential"], haff=fits["haff"],
                              t_settle_max=_finite(np.nanmax(metrics["t_settle"][sel])) if settled else None))
    verdicts = [p["verdict"] for p in per_value]
    return dict(verdict=statistics.combined_verdict(verdicts), per_value=per_value, floor=floor,
                counts={v: verdicts.count(v) for v in statistics.VERDICTS})


def mean_row(values: np.ndarray, threshold: float, expected: str = "above") -> dict:
    values = np.asarray(values, np.float64)
    return statistics.mean_test(values[np.isfinite(values)], threshold=threshold, expected=expected,
                                confidence=plan.CONFIDENCE)


def horizon(metrics_by_study: dict) -> dict:
    """The slowest member's settling time and whether the run lasted TAIL_START of them (per study)."""
    out = {}
    for study, m in metrics_by_study.items():
        t_s = m["t_settle"][m["ok"]]
        slowest = float(np.nanmax(t_s)) if np.isfinite(t_s).any() else math.nan
        out[study] = dict(t_settle_max=_finite(slowest), n_unsettled=int((~np.isfinite(t_s)).sum()),
                          time_end=m["time_end"],
                          enough=bool(np.isfinite(slowest) and m["time_end"] >= plan.TAIL_START * slowest
                                      and not (~np.isfinite(t_s)).any()))
    return out
