"""REPORT.md rendered from :func:`sphere_md.studies.evaluate.evaluate`'s dict: no number or verdict is typed here.

:func:`render` is a pure function of that dict (tests doctor the data and see the text change);
:func:`report_from_dir` re-judges a reproduction folder from its files (``sphere-md reproduce --report DIR``).
"""

from __future__ import annotations

import os

import numpy as np

from sphere_md.io import atomic_output
from sphere_md.studies import evaluate as ev
from sphere_md.studies import plan
from sphere_md.validation import InputError


def _g(x, digits=3) -> str:
    return "–" if x is None else f"{x:.{digits}g}"


def _compiling(study: dict) -> str:
    """" (C compiling)" where the study's files measured their compilation (sphere_md.compile_cache), else ""."""
    return f" ({_g(study['compile_time_s'], 3)} compiling)" if "compile_time_s" in study else ""


def _ci(d: dict, key="mean", low="ci_low", high="ci_high") -> str:
    if not d or d.get(key) is None:
        return "–"
    return f"{_g(d[key])} [{_g(d.get(low))}, {_g(d.get(high))}]"


def _trend_text(r: dict) -> str:
    if r.get("slope") is None:
        return f"no fit ({r.get('reason', '')})"
    text = f"slope {r['slope']:+.3f} [{r['ci_low']:+.3f}, {r['ci_high']:+.3f}]"
    flags = []
    if r.get("n_censored"):
        flags.append(f"{r['n_censored']} censored")
    if not r.get("bootstrap_agrees", True):
        flags.append(f"bootstrap [{_g(r.get('bootstrap_low'))}, {_g(r.get('bootstrap_high'))}] disagrees")
    means = [p["mean"] for p in r.get("per_value", []) if p.get("mean") is not None]
    if len(means) > 2 and not (all(np.diff(means) > 0) or all(np.diff(means) < 0)):
        flags.append("per-value means not monotone")
    if r["verdict"] == "inconclusive" and r.get("detectable_slope") is not None:
        flags.append(f"detectable abs(slope) >= {r['detectable_slope']:.2g}")
    return text + (f" ({'; '.join(flags)})" if flags else "")


def _estimate(row: plan.Row, r: dict) -> str:
    if r.get("verdict") == "not run":
        return "not run"
    if row.kind == "trend":
        return _trend_text(r)
    if row.kind == "mean":
        return f"mean {_ci(r)}; max {_g(r.get('max'))} (margin {_g(r.get('threshold'))})"
    if row.kind == "ratio":
        return "; ".join(f"R = {p['value']:g}: {_g(p.get('ratio'))} [{_g(p.get('ratio_low'))}, {_g(p.get('ratio_high'))}]"
                         for p in r["per_value"])
    c = r["counts"]
    parts = "studies" if row.kind == "plateau" else "values"
    return f"{c['supported']} supported / {c['contradicted']} contradicted / {c['inconclusive']} inconclusive {parts}"


def _n_df(row: plan.Row, r: dict) -> str:
    if r.get("verdict") == "not run":
        return "–"
    if row.kind in ("trend", "mean"):
        return f"{r.get('n')}, {r.get('df')}"
    return f"{sum(r['counts'].values())} {'studies' if row.kind == 'plateau' else 'values'}"


def _verdict(r: dict) -> str:
    v = r.get("verdict", "–")
    if v in ("supported", "contradicted") and r.get("p_holm") is not None and r["p_holm"] > 1 - plan.CONFIDENCE:
        v += " (not after Holm)"
    return f"**{v}**"


def _claims_table(m: dict) -> list:
    columns = list(m["rows"])
    head = ["claim", "the paper says", "quantity", "protocol", "n, df", "correct model: estimate [95 % CI]", "verdict",
            "Holm p"] + [f"ablation {c}" for c in columns[1:]] + ["what the protocol makes trivial"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in plan.ROWS:
        r = m["rows"]["none"][row.key]
        cells = [row.claim, f"“{row.paper}”", row.quantity, row.protocol or "–", _n_df(row, r), _estimate(row, r),
                 _verdict(r),
                 _g(r.get("p_holm"), 2)]
        for c in columns[1:]:
            a = m["rows"][c][row.key]
            cells.append(f"{_verdict(a)}: {_estimate(row, a)}" if a.get("verdict") != "not run" else "not run")
        cells.append(row.trivial or "–")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _saturation(m: dict) -> list:
    row = m["rows"]["none"]["plateau"]
    lines = ["| study | value | settled | late KE | rigid rotation | free KE (disks) | interacting KE | "
             "c exponential [CI] | c Haff [CI] | floor | margin | verdict |", "|" + "---|" * 12]
    for study, result in row.get("per_study", {}).items():
        summary = {s["value"]: s for s in m["studies"][study]["summary"]}
        for p in result["per_value"]:
            s = summary.get(p["value"], {})
            lines.append(
                f"| {study} | {p['value']:g} | {p['settled']}/{p['n']} | {_ci(s.get('ke_late'))} | "
                f"{_g((s.get('late_rotation') or {}).get('mean'))} | {_g((s.get('late_free') or {}).get('mean'))} "
                f"({_g((s.get('late_n_free') or {}).get('mean'))}) | {_g((s.get('late_interacting') or {}).get('mean'))} | "
                f"{_ci(p['exponential'])} | {_ci(p['haff'])} | {_g(p['floor'])} | {_g(p['margin'])} | "
                f"**{p['verdict']}** |")
    return lines


def _gravity_off(m: dict) -> list:
    r = m["rows"]["none"]["grows_sphere_vs_strip"]
    if r.get("verdict") == "not run":
        return ["not run"]
    lines = ["| R (strip R') | max KE / KE(0), sphere | max KE / KE(0), strip | late KE sphere / strip [CI] | verdict |",
             "|---|---|---|---|---|"]
    for p in r["per_value"]:
        g = p["max_over_initial"]
        lines.append(f"| {p['value']:g} ({p['strip_radius']:.3g}) | {_ci(g['sphere'])} | {_ci(g['strip'])} | "
                     f"{_g(p.get('ratio'))} [{_g(p.get('ratio_low'))}, {_g(p.get('ratio_high'))}] | **{p['verdict']}** |")
    return lines


def _checks(m: dict) -> list:
    c = m["checks"]
    lines = ["| check | the paper says | measured | threshold | verdict |", "|---|---|---|---|---|"]
    if "fall" in c:
        f = c["fall"]
        lines.append(f"| 1: disks that never meet | they fall to the bottom parallel (and rest) | final KE "
                     f"{_g(f['final_kinetic_energy'])}, resting angle within {_g(f['max_theta_offset_d'])} d | KE < "
                     f"{_g(f['threshold_ke'])}, offset < {_g(f['threshold_offset'])} d | **{f['verdict']}** |")
    if "head_on" in c:
        h = c["head_on"]
        lines.append(f"| 2: equal-speed head-on pair on the equator | acceleration and KE fall to zero | KE ratio per "
                     f"meeting {', '.join(_g(x, 4) for x in h['ratios'])} vs e^2 = {_g(h['e_squared'], 4)}; off the "
                     f"equator by {_g(h['max_theta_deviation'], 2)} rad | each within {h['tolerance']:.0%} of e^2 | "
                     f"**{h['verdict']}** |")
    if "flat" in c:
        f = c["flat"]
        lines.append(f"| 3: flat plane | KE tends to zero | zero P_x: KE(end) / max KE = {_g(f['final_over_max'])}; "
                     f"net P_x: KE(end) {_g(f['nonzero_final'])}, of which P_x^2 / 2M {_g(f['nonzero_px_share'])} | "
                     f"< {_g(f['threshold'])} | **{f['verdict']}** |")
    if "collision" in c:
        k = c["collision"]
        ratios = ", ".join(f"{r:.6f} (dt {dt:g})" for r, dt in zip(k["relative_ratio"], k["dt"], strict=True))
        lines.append(f"| Fig. 4: unequal-speed head-on pair | the interaction adds “an additional term to the total "
                     f"kinetic energy” | (KE_after - KE_cm) / KE_rel = {ratios} vs e^2 = {k['e_squared']:.6f}; KE "
                     f"gained {_g(k['gained'])}; sphere vs strip {_g(k['sphere_minus_strip'], 2)}; "
                     f"norm(dL) / (R sum m norm(v)) "
                     f"{_g(k['angular_momentum_change'], 2)}; off the equator {_g(k['max_theta_deviation'], 2)} rad | "
                     f"within {_g(k['tolerance'])} of e^2 | **{k['verdict']}** |")
    return lines


def _variant_text(v: dict) -> str:
    if v["verdict"] == "not run":
        return "not run"
    parts = []
    for base, r in v["per_base"].items():
        if "reason" in r:
            parts.append(f"{base}: {r['reason']}")
            continue
        for quantity in ("ke_late", "ke_peak"):
            for p in r.get(quantity, []):
                parts.append(f"{base} {quantity} {p['value']:g}: {_g(p.get('ratio'))} [{_g(p.get('ratio_low'))}, "
                             f"{_g(p.get('ratio_high'))}]")
    return f"**{v['verdict']}**" + (f" ({'; '.join(parts)})" if parts else "")


def _mechanism(m: dict) -> list:
    mech = m.get("mechanism")
    if not mech:
        return []
    lines = ["## The paper's mechanism: each ablation against the checks its authors ran", "",
             "Per model: the paper's check 1 (disks that never meet rest on the bottom parallel) and check 2 (the "
             "equal-speed head-on pair's KE falls to zero: each meeting's KE ratio against e^2 and below 1), check 3 "
             "(the plane's KE tends to zero: it holds for every model by construction, since on the strip every "
             "ablation is the correct model; the correct model's is in the checks section below), the "
             "Fig. 4 unequal-speed collision ((KE_after - KE_cm) / KE_rel against e^2), the energy audit KE + PE + W "
             "- E_inj (max change / (max KE + W + |E_inj|) at the two dt, and how much it falls), the switch-on "
             "(the ablation turned on in the correct model's settled states: the rise of KE - KE_rot per disk), "
             f"the plateau at dt / 2 and the paper's check 4 (Verlet against Gear): “same” when the 95 % CI of the "
             f"ratio lies in [1/{plan.EQUIVALENCE_RATIO:g}, {plan.EQUIVALENCE_RATIO:g}], “different” when wholly "
             "outside.", "",
             "| model | check 1: final KE | check 2: KE ratio per meeting (e^2) | Fig. 4: ratio (e^2), gain | audit "
             "(relative; fall) | switch-on: rise per disk [CI] | plateau at dt / 2 | check 4: Verlet vs Gear | "
             "passes checks 1-4 |", "|" + "---|" * 9]
    for column, data in mech["models"].items():
        c = data["checks"]
        fall = f"{_g(c['fall']['final_kinetic_energy'])}" if "fall" in c else "not run"
        head = (f"{', '.join(_g(x, 4) for x in c['head_on']['ratios'])} ({_g(c['head_on']['e_squared'], 4)})"
                if "head_on" in c else "not run")
        fine = int(np.argmin(c["collision"]["dt"])) if "collision" in c else 0
        fig4 = (f"{_g(c['collision']['relative_ratio'][fine], 5)} ({_g(c['collision']['e_squared'], 5)}); KE after "
                f"- (KE_cm + e^2 KE_rel) = {_g(c['collision'].get('gain_over_correct'), 3)}"
                if "collision" in c else "not run")
        audit = (f"{', '.join(_g(x, 2) for x in c['audit']['relative'])}; {c['audit']['ratio']:.2f}x"
                 if "audit" in c else "not run")
        switch = ("; ".join(f"R {p['radius']:g}: {_ci(p)} {p['verdict']}" for p in c["switch_on"]["per_radius"])
                  + f" → **{c['switch_on']['verdict']}**" if "switch_on" in c
                  else ("–" if column == "none" else "not run"))
        passes = ", ".join(f"{k[-1]}: {'–' if v is None else ('yes' if v else '**no**')}"
                           for k, v in data["passes"].items())
        lines.append(f"| {'correct model' if column == 'none' else column} | {fall} | {head} | {fig4} | {audit} | "
                     f"{switch} | {_variant_text(data['variants']['plateau_vs_dt'])} | "
                     f"{_variant_text(data['variants']['verlet_vs_gear'])} | {passes} |")
    unseen = []
    for column, data in mech["models"].items():
        head = data["checks"].get("head_on")
        if column != "none" and head and head["ratios"] and data["passes"].get("check_2"):
            deviation = max(abs(r / head["e_squared"] - 1) for r in head["ratios"])
            if deviation > plan.CHECK_HEAD_ON_TOLERANCE:
                unseen.append(f"`{column}` ({deviation:.0%} off e^2)")
    if unseen:
        lines += ["", "The paper's check 2 as worded (the equal-speed pair's KE falls to zero) passes for "
                  + ", ".join(unseen) + " although each meeting's KE ratio is not e^2: that check could not have "
                  "seen these ablations; a comparison with e^2 = exp(-2 beta t_c) could."]
    lines += ["", f"Stationarity at the end of the horizon (mean KE of the last of {plan.STATIONARY_BLOCKS} blocks of "
              f"the second half minus its first, over the peak KE; “stationary” when the CI lies in "
              f"±{plan.STATIONARY_MARGIN:g}) and when the plateau formed (the slowest member's t_s):", "",
              "| model | sweep: value drift [CI] verdict (slowest t_s) | verdict |", "|---|---|---|"]
    for column, data in mech["models"].items():
        st = data.get("stationarity", {"verdict": "not run", "per_base": {}})
        cells = "; ".join(f"{base} {p['value']:g}: {_ci(p)} {p['verdict']} ({_g(p['t_settle_max'])})"
                          for base, values in st["per_base"].items() for p in values)
        lines.append(f"| {'correct model' if column == 'none' else column} | {cells or 'not run'} | "
                     f"**{st['verdict']}** |")
    lines += ["", "**Which mistake reproduces the paper.** " + mech["closing_text"], ""]
    return lines


_READING_ROWS = (("growth", "E_mech grows"), ("plateau", "nonzero plateau"), ("peak_vs_radius", "peak vs R"),
                 ("peak_vs_n_total", "peak vs N (total)"), ("peak_vs_n_per_disk", "peak vs N (per disk)"))


def _readings(m: dict) -> list:
    readings = m["readings"]
    if not readings:
        return ["not run"]
    lines = ["| reading | peak KE (smallest R) | late KE (smallest R) | " + " | ".join(t for _, t in _READING_ROWS) + " |",
             "|" + "---|" * (3 + len(_READING_ROWS))]
    for name, r in readings.items():
        if r.get("verdict") == "not run":
            lines.append(f"| {name} | not run |" + " |" * (1 + len(_READING_ROWS)))
            continue
        first = r["radius_summary"][0]
        cells = [name, _ci(first["ke_peak"]), _ci(first["ke_late"])]
        for key, _ in _READING_ROWS:
            cells.append(r[key]["verdict"] + (f" ({r[key]['slope']:+.2f})" if r[key].get("slope") is not None else ""))
        lines.append("| " + " | ".join(cells) + " |")
    decided = [n for n, r in readings.items() if r.get("verdict") != "not run"]
    changed = [t for key, t in _READING_ROWS if len({readings[n][key]["verdict"] for n in decided}) > 1]
    lines += ["", ("Verdicts that depend on the reading: " + ", ".join(changed) + ".") if changed
              else "No verdict of these rows depends on the reading." if decided else ""]
    return lines


def _late_nonrotational(v: dict) -> str:
    late, rotation = v["ke_late"].get("mean"), v["late_rotation"].get("mean")
    return "–" if late is None or rotation is None else _g(late - rotation)


def _per_value(m: dict) -> list:
    lines = ["| study | value | N | members (failed) | peak KE [CI] | peak KE / N | t_peak | PE released | late KE [CI] "
             "| late KE - rigid rotation | E_mech(0) -> E_mech(T) | W(T) | slowest t_s |", "|" + "---|" * 13]
    for study, s in m["studies"].items():
        if study.startswith("reading__"):
            continue
        for v in s["summary"]:
            lines.append(f"| {study} | {v['value']:g} | {_g(v['n_disks'])} | {v['n']} ({v['failed']}) | "
                         f"{_ci(v['ke_peak'])} | {_ci(v['ke_peak_per_disk'])} | {_g(v['t_peak']['mean'])} | "
                         f"{_g(v['pe_released']['mean'])} | {_ci(v['ke_late'])} | {_late_nonrotational(v)} | "
                         f"{_g(v['mech_initial']['mean'], 5)} -> {_g(v['mech_final']['mean'], 5)} | "
                         f"{_g(v['dissipated_final']['mean'], 5)} | {_g(v['t_settle_max'])} |")
    return lines


def render(m: dict) -> str:
    """REPORT.md text from metrics (a pure function)."""
    g = m["grid"]
    by_verdict = {v: [row.claim for row in plan.ROWS if m["rows"]["none"][row.key].get("verdict") == v]
                  for v in ("supported", "contradicted", "inconclusive", "not run")}
    inconclusive, not_run = by_verdict["inconclusive"], by_verdict["not run"]
    short = [f"{s} (slowest t_s {_g(h['t_settle_max'])}, T = {_g(h['time_end'])}, {h['n_unsettled']} unsettled)"
             for s, h in m["horizon"].items() if not h["enough"]]
    lines = [
        "# sphere_md tests Darias & Olivi-Tran, claim by claim",
        "",
        f"Grid `{g.get('name')}`: float32, dt = {g.get('dt')}, {g.get('replicas')} replicas per value "
        f"({g.get('ablation_replicas')} for the ablations, {g.get('reading_replicas')} for the readings), horizon "
        f"T = {g.get('duration')} ({g.get('reading_duration')} for the readings, {g.get('gravity_off_duration')} "
        f"gravity off); radii {g.get('radii')} at N = {g.get('n_fixed')}; N {g.get('ns')} at R = "
        f"{g.get('radius_fixed')}; fixed band width {_g(g.get('band_width'))} d; fixed area fraction "
        f"{g.get('area_fraction')}. Zero net L_z at t = 0, initial speed 1. Noise floors from the energy audit of "
        + (f"every member; {plan.RERUN_REPLICAS} replicas of each sweep's slowest member rerun at dt / 2 in float64 "
           "check the float32 ensemble." if not g.get("variant_replicas") else
           f"every member; radius protocols {', '.join(g.get('main_protocols', []))}; {g.get('variant_replicas')} "
           "replicas of each model's smallest and largest members rerun at dt / 2 and with Gear (the same seeds)."),
        "",
        "The paper's figures are not in its source (empty includegraphics), so no curve can be compared point by "
        "point: each claim is tested as worded. Verdicts: **supported** (the 95 % interval lies on the paper's "
        "side), **contradicted** (on the other side), **inconclusive** (it straddles; the smallest detectable "
        "effect is printed). Trends regress log(quantity) on log(R) or log(N) over every replica (t interval, "
        "df = n - 2; a stratified bootstrap beside it); late values at or below the noise floor are censored. "
        f"Windows: late = last {plan.LATE_FRACTION:.0%} of the run; t_s = first time after the peak with KE - late KE "
        f"< {plan.SETTLE_FRACTION:g} (peak - late KE); tail fits on [{plan.TAIL_START:g} t_s, T]. Plan: "
        "`sphere_md/studies/plan.py`.",
        "",
        "## The claims",
        "",
        *_claims_table(m),
        "",
        f"{m['multiplicity']['decided_rows']} decided cells; at 95 % confidence chance alone could flip about "
        f"{m['multiplicity']['expected_by_chance']:.1f} of them. Holm's adjustment is applied within each column "
        "(a verdict marked “not after Holm” loses its significance there).",
        "",
        "Correct model, in short: " + "; ".join(f"**{v}**: " + ", ".join(claims) for v, claims in by_verdict.items()
                                                 if claims and v != "not run") + ".",
        "",
        ("Rows this grid cannot decide: " + "; ".join(inconclusive) + ".") if inconclusive else
        "Every row run here is decided.",
        ("Rows not run: " + "; ".join(not_run) + ".") if not_run else "",
        "",
        "## Saturation: what the energy audit implies",
        "",
        "KE + PE + W = E(0) with every dissipative term non-positive, so E_mech never rises and the correct model "
        "approaches motions that dissipate nothing: no approach and no sliding at any disk or wall contact. In the "
        "band under gravity these are rest, a common rotation of bottom-parallel disks that do not touch, and "
        "contact-free disks orbiting south of the equator (spherical-pendulum orbits, each at its own rate). The "
        "KE of every record is split into the rigid rotation L_z^2 / 2I, the *free* KE (disks with no disk or "
        f"wall contact and constant own energy within +-{plan.FREE_WINDOW / 2:g} time units) and the "
        "*interacting* rest. The paper's plateau needs interactions, so it is judged on the interacting part: "
        f"supported if the CI of c lies above the noise floor and above {plan.PLATEAU_MARGIN:g} x peak KE, "
        "contradicted if it lies below that margin, and a value's verdict is decided only when the exponential and "
        "the Haff fit agree.",
        "",
        *_saturation(m),
        "",
        (f"Horizons shorter than {plan.TAIL_START:g} settling times of the slowest member: "
         + "; ".join(short) + ".") if short else
        f"Every sweep ran at least {plan.TAIL_START:g} settling times of its slowest member.",
        "",
        *_mechanism(m),
        "## The discriminating experiment: gravity off, the sphere against the strip of the same area",
        "",
        "Disks at random without overlap, speed 1, zero L_z (sphere) or P_x (strip); the strip has the band's "
        "width and length 2 pi R sin(L) / L, so the same area and N. In the correct model KE <= KE(0) (elastic "
        "PE starts at zero and E_mech never rises).",
        "",
        *_gravity_off(m),
        "",
        "## The paper's checks and its Fig. 4",
        "",
        *_checks(m),
        "",
        "## Readings that could change a verdict",
        "",
        f"Each reading on a small grid: R {g.get('reading_radii')} at N = {g.get('n_fixed')}, N "
        f"{g.get('reading_ns')} at R = {g.get('radius_fixed')}, {g.get('reading_replicas')} replicas, T = "
        f"{g.get('reading_duration')}.",
        "",
        *_readings(m),
        "",
        "## Per-value means (95 % t intervals over replicas)",
        "",
        *_per_value(m),
        "",
        "## Noise floors and cost",
        "",
        "The floor of a KE in a window is the energy the numerics moved there: the largest change of the energy "
        "audit KE + PE + W within the window (integration error and float32 bookkeeping), and at least "
        f"{plan.FLOAT32_FLOOR:g} x the member's peak KE. The dt / 2 float64 reruns check the float32 ensemble: "
        "each rerun's late KE must fall in the 95 % prediction interval of the float32 replicas of its value.",
        "",
        "| study | tail floor per value | late floor (max) | dt / 2 float64 reruns: late KE (interval) | agrees | "
        "wall time [s] |",
        "|---|---|---|---|---|---|",
        *[f"| {s} | {', '.join(f'{k}: {_g(v)}' for k, v in f['c'].items())} | {_g(f['late'])} | "
          + ("; ".join(f"R/N {e['value']:g} #{e['replica']}: {_g(e['late_float64'])} ({_g(e.get('low'))}, "
                       f"{_g(e.get('high'))})" for e in f["reruns"]) or "not rerun")
          + f" | {'–' if f['agrees'] is None else ('yes' if f['agrees'] else '**no**')} | "
          f"{_g(m['studies'][s]['wall_time_s'], 4)}{_compiling(m['studies'][s])} |" for s, f in m["floors"].items()],
    ]
    return "\n".join(lines) + "\n"


def report_from_dir(out_dir: str) -> str:
    """Re-judge a reproduction folder from its files: write metrics.json and REPORT.md; return the report."""

    tables, checks = ev.load_folder(out_dir)
    if not tables:
        raise InputError(f"{out_dir!r} holds no table_*.nc file: run `sphere-md reproduce --out {out_dir}` first")
    metrics = ev.evaluate(tables, checks)
    text = render(metrics)
    for name, content in (("metrics.json", ev.to_json(metrics)), ("REPORT.md", text)):
        with atomic_output(os.path.join(out_dir, name)) as tmp, open(tmp, "w") as handle:
            handle.write(content)
    return text
