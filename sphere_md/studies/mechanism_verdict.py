"""The mechanism grid's verdicts (the issue "Find the mistake behind the paper"): per model column, whether its
plateau changes at dt / 2, whether Verlet and Gear give the same results (the paper's fourth check), the paper's
checks 1-2 and the Fig. 4 collision under each ablation, KE growth after switching the ablation on in the
correct model's settled state, and the closing paragraph: which mistake, if any, reproduces the paper's four
claims per protocol while passing the checks its authors said they ran.

Pure functions of the member metrics (:func:`sphere_md.studies.judge.table_metrics`) and of the per-model check
summaries written by :mod:`sphere_md.studies.ablation_checks`; tests feed them synthetic data.
"""

from __future__ import annotations

import numpy as np

from sphere_md.ablations import VERLET_ONLY
from sphere_md.studies import plan, statistics

#: The paper's four claims as rows of plan.ROWS, per radius protocol: each claim holds when all its rows are
#: supported.  Growth: gravity on (E_mech rises) or off (KE rises).
CLAIMS = {
    "grows": ("mech_grows",),
    "plateau": ("plateau",),
    "smaller_R_higher": ("peak_vs_radius_{p}", "late_vs_radius_{p}"),
    "more_N_higher": ("peak_vs_n_total", "late_vs_n_total"),
}
CLAIM_TEXT = {"grows": "KE grows", "plateau": "it saturates at a nonzero value",
              "smaller_R_higher": "higher for smaller R", "more_N_higher": "higher for more disks"}
PROTOCOLS = ("latitude", "band_width")
BASES = ("radius_latitude", "number")


def equivalence_verdict(result: dict, margin: float = plan.EQUIVALENCE_RATIO) -> str:
    """"same" when the ratio's CI lies inside [1 / margin, margin], "different" when it lies wholly outside,
    else "inconclusive" (also without a CI)."""
    low, high = result.get("ratio_low"), result.get("ratio_high")
    if low is None or high is None:
        return "inconclusive"
    if low >= 1.0 / margin and high <= margin:
        return "same"
    if high < 1.0 / margin or low > margin:
        return "different"
    return "inconclusive"


def _column_name(base: str, column: str) -> str:
    return base if column == "none" else f"{base}__{column}"


def compare_runs(reference: dict, other: dict, quantity: str = "ke_late") -> list:
    """Per value that ``other`` ran: Welch CI of log(other / reference) of ``quantity`` over their complete
    members (:func:`sphere_md.studies.statistics.ratio_test`), with :func:`equivalence_verdict`."""
    out = []
    for value in np.unique(other["value"]):
        a = other[quantity][(other["value"] == value) & other["ok"]]
        b = reference[quantity][(reference["value"] == value) & reference["ok"]]
        result = statistics.ratio_test(a, b, expected_sign=1, confidence=plan.CONFIDENCE)
        result = {k: result.get(k) for k in ("ratio", "ratio_low", "ratio_high", "n_a", "n_b")}
        out.append(dict(value=float(value), verdict=equivalence_verdict(result), **result))
    return out


def _combine(parts: list) -> str:
    verdicts = [p["verdict"] for p in parts]
    if not verdicts:
        return "not run"
    if all(v == "same" for v in verdicts):
        return "same"
    if any(v == "different" for v in verdicts):
        return "different"
    return "inconclusive"


def variant_rows(metrics: dict, column: str) -> dict:
    """``plateau_vs_dt`` (late KE at dt / 2 against dt on the same values) and ``verlet_vs_gear`` (the paper's
    fourth check: late and peak KE, Gear against Verlet), each per base sweep and combined."""

    out = {}
    for key, variant, quantities in (("plateau_vs_dt", "halfdt", ("ke_late",)),
                                     ("verlet_vs_gear", "gear", ("ke_late", "ke_peak"))):
        per_base, parts = {}, []
        for base in BASES:
            main, name = _column_name(base, column), _column_name(base, column) + f"__{variant}"
            if variant == "gear" and column in VERLET_ONLY:
                per_base[base] = {"verdict": "different", "reason": "Gear cannot carry this ablation"}
                parts.append({"verdict": "different"})
                continue
            if main not in metrics or name not in metrics:
                per_base[base] = {"verdict": "not run"}
                continue
            compared = {q: compare_runs(metrics[main], metrics[name], q) for q in quantities}
            flat = [p for q in quantities for p in compared[q]]
            per_base[base] = dict(verdict=_combine(flat), **compared)
            parts += flat
        out[key] = dict(verdict=_combine(parts), per_base=per_base)
    # the paper's words: a plateau "different from zero" that halves with dt is an artefact of the step
    return out


def stationarity_row(metrics: dict, column: str) -> dict:
    """Per sweep of the model and per value: did the block means stop trending by the end of the horizon?  The
    CI over replicas of late_drift (judge.member_metrics) inside +-STATIONARY_MARGIN: "stationary"; wholly
    outside: "trending"; else inconclusive; with the slowest member's settling time t_s (when the plateau
    formed)."""
    out, verdicts = {}, []
    for base in ("radius_latitude", "radius_band_width", "number"):
        name = _column_name(base, column)
        if name not in metrics:
            continue
        m, per_value = metrics[name], []
        for value in np.unique(m["value"]):
            sel = (m["value"] == value) & m["ok"]
            drift = m["late_drift"][sel]
            drift = drift[np.isfinite(drift)]
            result = statistics.mean_test(drift, threshold=0.0, confidence=plan.CONFIDENCE) if drift.size else {}
            low, high = result.get("ci_low"), result.get("ci_high")
            margin = plan.STATIONARY_MARGIN
            verdict = ("inconclusive" if low is None or high is None else "stationary" if -margin <= low and
                       high <= margin else "trending" if high < -margin or low > margin else "inconclusive")
            settle = m["t_settle"][sel]
            per_value.append(dict(value=float(value), mean=result.get("mean"), ci_low=low, ci_high=high,
                                  verdict=verdict, t_settle_max=float(np.nanmax(settle)) if np.isfinite(settle).any()
                                  else None))
            verdicts.append(verdict)
        out[base] = per_value
    combined = ("not run" if not verdicts else "stationary" if all(v == "stationary" for v in verdicts)
                else "trending" if "trending" in verdicts else "inconclusive")
    return dict(verdict=combined, per_base=out)


def switch_on_row(rise_per_disk, radius=None) -> dict:
    """Growth from the correct model's settled state with the ablation switched on: per radius, the CI of the
    mean rise of KE - KE_rot per disk (max over the run minus its start) against SWITCH_ON_MARGIN; the verdict
    is decided when every radius agrees (a pile at rest cannot be pushed by a thrust along its velocity, so the
    radii can differ: each is printed)."""
    values = np.asarray(rise_per_disk, np.float64)
    radius = np.zeros(values.size) if radius is None else np.asarray(radius, np.float64)
    keys = ("mean", "ci_low", "ci_high", "n", "df", "verdict", "p_value")
    per_radius = []
    for r in np.unique(radius):
        result = statistics.mean_test(values[radius == r], threshold=plan.SWITCH_ON_MARGIN, confidence=plan.CONFIDENCE)
        per_radius.append(dict(radius=float(r), **{k: result.get(k) for k in keys}))
    pooled = statistics.mean_test(values, threshold=plan.SWITCH_ON_MARGIN, confidence=plan.CONFIDENCE)
    out = {k: pooled.get(k) for k in keys}
    out["verdict"] = statistics.combined_verdict(p["verdict"] for p in per_radius)
    out["per_radius"] = per_radius
    return out


def passes_checks(checks: dict) -> dict:
    """Whether a model passes the checks its authors said they ran, as they worded them: 1 disks that never meet
    come to rest on the bottom parallel; 2 the equal-speed head-on pair's KE falls toward zero (each meeting
    loses KE); 3 the plane's KE tends to zero; 4 Verlet and Gear give the same results."""
    out = {}
    fall = checks.get("fall")
    out["check_1"] = None if fall is None else bool(fall["final_kinetic_energy"] < plan.CHECK_FALL_KE)
    head_on = checks.get("head_on")
    out["check_2"] = None if head_on is None else bool(head_on["ratios"] and max(head_on["ratios"]) < 1.0)
    out["check_3"] = checks.get("check_3", True)      # on the strip every ablation is the correct model
    gear = checks.get("verlet_vs_gear")
    out["check_4"] = None if gear in (None, "not run", "inconclusive") else gear == "same"
    return out


def reproduces(rows: dict, protocol: str) -> dict:
    """Per claim of the paper, whether every row that states it is supported under ``protocol``; the first
    row that is not (and its verdict)."""
    out = {}
    for claim, keys in CLAIMS.items():
        names = [k.format(p=protocol) for k in keys]
        verdicts = {n: rows.get(n, {}).get("verdict", "not run") for n in names}
        # the strongest reason first: a contradicted row, then an undecided one, then one not run yet
        failing = sorted(((n, v) for n, v in verdicts.items() if v != "supported"),
                         key=lambda item: ("contradicted", "inconclusive", "not run").index(item[1])
                         if item[1] in ("contradicted", "inconclusive", "not run") else 3)
        out[claim] = dict(holds=not failing, failing=failing[0] if failing else None)
    return out


def closing(columns: dict) -> dict:
    """The closing paragraph's facts: per model, per protocol, which claims it reproduces and which check it
    fails; then which models reproduce all four claims while passing every check, and why each other is out.

    ``columns``: model -> {"rows": its claim rows, "checks": passes_checks(...)}.
    """
    verdict = {}
    for column, data in columns.items():
        checks = data["checks"]
        failed_checks = [k for k, v in checks.items() if v is False]
        unknown_checks = [k for k, v in checks.items() if v is None]
        per_protocol = {p: reproduces(data["rows"], p) for p in PROTOCOLS}
        full = [p for p, claims in per_protocol.items() if all(c["holds"] for c in claims.values())]
        reasons = []
        for p, claims in per_protocol.items():
            for claim, c in claims.items():
                if not c["holds"]:
                    reasons.append(dict(protocol=p, claim=claim, row=c["failing"][0], verdict=c["failing"][1]))
        # per protocol: contradicted (a claim's row lies on the other side), undecided (an inconclusive row),
        # or open (only rows not run yet)
        outcome = {}
        for p in PROTOCOLS:
            found = {r["verdict"] for r in reasons if r["protocol"] == p}
            outcome[p] = ("reproduces" if p in full else "contradicted" if "contradicted" in found
                          else "undecided" if "inconclusive" in found else "open")
        if full and not failed_checks and not unknown_checks:
            status = "reproduces the paper"
        elif full and failed_checks:
            status = "reproduces the claims but fails a check"
        elif full:
            status = "reproduces the claims; a check undecided"
        elif all(o == "contradicted" for o in outcome.values()):
            status = "ruled out"
        elif any(o == "open" for o in outcome.values()):
            status = "undecided: studies not run yet"
        else:
            status = "not shown to reproduce the paper"
        verdict[column] = dict(status=status, protocols=full, outcome=outcome, failed_checks=failed_checks,
                               stopped=list(data.get("stopped", (0, 0))), trending=list(data.get("trending", (0, 0))),
                               unknown_checks=unknown_checks, per_protocol=per_protocol, reasons=reasons)
    return dict(models=verdict, reproducing=[c for c, v in verdict.items() if v["status"] == "reproduces the paper"])


def across_horizons(grids: list) -> dict:
    """One closing over grids of growing horizon (``[(label, closing facts), ...]``, shortest first, e.g. the
    mechanism grid at T = 200 and the mechanism-long grid at T = 400): each model is judged by the longest grid
    that ran all its studies (its status there is not "undecided: studies not run yet"), else by the longest that
    ran it at all.  ``horizon`` says which grid judged each model; :func:`closing_text` names it."""
    models, horizon = {}, {}
    for label, facts in grids:
        for column, verdict in facts["models"].items():
            if column not in models or verdict["status"] != "undecided: studies not run yet":
                models[column], horizon[column] = verdict, label
    return dict(models=models, horizon=horizon,
                reproducing=[c for c, v in models.items() if v["status"] == "reproduces the paper"])


def closing_text(facts: dict) -> str:
    """The closing paragraph, from :func:`closing` or :func:`across_horizons` (no number or name is typed here)."""
    models = facts["models"]
    horizon = facts.get("horizon", {})
    sentences = []
    if facts["reproducing"]:
        sentences.append("Reproducing all four claims of the paper while passing every check its authors ran: "
                         + ", ".join(f"**{c}** ({', '.join(models[c]['protocols'])})" for c in facts["reproducing"])
                         + ".")
    else:
        sentences.append("No model reproduces all four claims of the paper while passing the checks its authors "
                         "said they ran.")
    for column, v in models.items():
        if column in facts["reproducing"]:
            continue
        name = "the correct model" if column == "none" else f"`{column}`"
        name = name[0].upper() + name[1:] + (f" (judged at {horizon[column]})" if column in horizon else "")
        order = ("contradicted", "inconclusive", "not run")
        first = {}
        for r in sorted(v["reasons"], key=lambda r: order.index(r["verdict"]) if r["verdict"] in order else 3):
            first.setdefault(r["protocol"], r)
        why = "; ".join(f"{p}: {CLAIM_TEXT[r['claim']]} is {r['verdict']} (row `{r['row']}`)" for p, r in first.items())
        stopped, members = v.get("stopped", (0, 0))
        unstable = (f" {stopped} of its {members} members were stopped by a guard (the run went unstable)."
                    if stopped else "")
        trending, values = v.get("trending", (0, 0))
        if trending:
            unstable += (f" Its KE still trends at the end of the horizon at {trending} of its {values} sweep values "
                         "(block means of the second half).")
        if v["status"] == "ruled out":
            sentences.append(f"{name} is ruled out by its claims ({why}).{unstable}")
        elif v["status"] == "undecided: studies not run yet":
            sentences.append(f"{name} is not decided yet ({why}).{unstable}")
        elif v["status"] == "not shown to reproduce the paper":
            sentences.append(f"{name} is not shown to reproduce the paper ({why}).{unstable}")
        else:
            checks = ", ".join(v["failed_checks"] or v["unknown_checks"])
            sentences.append(f"{name} {v['status']} ({', '.join(v['protocols'])}; {checks}).{unstable}")
    return " ".join(sentences)
