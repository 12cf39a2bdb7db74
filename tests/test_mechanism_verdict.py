"""The mechanism grid's plan and verdicts (sphere_md.studies.mechanism_verdict, ablation_checks) on synthetic data:
each verdict must be able to come out every way."""

from __future__ import annotations

import numpy as np
import pytest

from sphere_md.studies import mechanism_verdict as mv
from sphere_md.studies import plan, specs


def _metrics(values, late, peak=None, ok=None):
    values = np.asarray(values, np.float64)
    late = np.asarray(late, np.float64)
    return {"value": values, "ke_late": late, "ke_peak": late * 10 if peak is None else np.asarray(peak, np.float64),
            "ok": np.ones(values.size, bool) if ok is None else np.asarray(ok)}


def test_equivalence_verdict_three_ways():
    assert mv.equivalence_verdict({"ratio_low": 0.9, "ratio_high": 1.1}) == "same"
    assert mv.equivalence_verdict({"ratio_low": 1.5, "ratio_high": 2.0}) == "different"
    assert mv.equivalence_verdict({"ratio_low": 0.5, "ratio_high": 0.7}) == "different"
    assert mv.equivalence_verdict({"ratio_low": 0.9, "ratio_high": 1.6}) == "inconclusive"
    assert mv.equivalence_verdict({"ratio_low": None, "ratio_high": 1.0}) == "inconclusive"


def test_compare_runs_tells_a_plateau_that_scales_with_dt():
    """A plateau that halves at dt / 2 is "different"; one that stays (within noise) is "same"."""
    rng = np.random.default_rng(0)
    values = np.repeat([5.0, 40.0], 6)
    main = _metrics(values, np.exp(rng.normal(0, 0.02, values.size)))
    halved = _metrics(np.repeat([5.0, 40.0], 4), 0.5 * np.exp(rng.normal(0, 0.02, 8)))
    kept = _metrics(np.repeat([5.0, 40.0], 4), np.exp(rng.normal(0, 0.02, 8)))
    assert {p["verdict"] for p in mv.compare_runs(main, halved)} == {"different"}
    assert {p["verdict"] for p in mv.compare_runs(main, kept)} == {"same"}
    noisy = _metrics(np.repeat([5.0, 40.0], 2), np.exp(rng.normal(0, 1.0, 4)))
    assert "inconclusive" in {p["verdict"] for p in mv.compare_runs(main, noisy)}


def test_variant_rows_and_the_fourth_check():
    rng = np.random.default_rng(1)
    values = np.repeat([5.0, 40.0], 6)
    metrics = {}
    for base in mv.BASES:
        for column in ("none", "norm-kept-projection", "radial-to-tangential"):
            name = base if column == "none" else f"{base}__{column}"
            metrics[name] = _metrics(values, np.exp(rng.normal(0, 0.02, 12)))
            metrics[f"{name}__halfdt"] = _metrics(np.repeat([5.0, 40.0], 2), np.exp(rng.normal(0, 0.01, 4)))
            if column != "norm-kept-projection":
                factor = 3.0 if column == "radial-to-tangential" else 1.0
                metrics[f"{name}__gear"] = _metrics(np.repeat([5.0, 40.0], 2), factor * np.exp(rng.normal(0, 0.01, 4)))
    correct = mv.variant_rows(metrics, "none")
    assert correct["verlet_vs_gear"]["verdict"] == "same"
    assert mv.variant_rows(metrics, "radial-to-tangential")["verlet_vs_gear"]["verdict"] == "different"
    refused = mv.variant_rows(metrics, "norm-kept-projection")["verlet_vs_gear"]
    assert refused["verdict"] == "different" and "Gear cannot" in refused["per_base"]["number"]["reason"]
    assert mv.variant_rows(metrics, "coordinate-normal")["plateau_vs_dt"]["verdict"] == "not run"


def _rows(verdict_of):
    return {row.key: {"verdict": verdict_of(row.key)} for row in plan.ROWS}


def test_closing_names_the_model_that_reproduces_the_paper_and_why_the_others_are_out():
    supported = _rows(lambda key: "supported")
    correct = _rows(lambda key: "contradicted" if key == "mech_grows" else "supported")
    all_checks = {"check_1": True, "check_2": True, "check_3": True, "check_4": True}
    facts = mv.closing({"none": {"rows": correct, "checks": all_checks},
                        "radial-to-tangential": {"rows": supported, "checks": all_checks},
                        "norm-kept-projection": {"rows": supported, "checks": dict(all_checks, check_4=False)}})
    assert facts["reproducing"] == ["radial-to-tangential"]
    assert facts["models"]["none"]["status"] == "ruled out"
    assert facts["models"]["none"]["reasons"][0]["row"] == "mech_grows"
    assert facts["models"]["norm-kept-projection"]["status"] == "reproduces the claims but fails a check"
    text = mv.closing_text(facts)
    assert "**radial-to-tangential**" in text and "mech_grows" in text and "check_4" in text
    unstable = mv.closing({"x": {"rows": correct, "checks": all_checks, "stopped": (6, 24), "trending": (3, 8)}})
    assert "6 of its 24 members were stopped by a guard" in mv.closing_text(unstable)
    assert "still trends at the end of the horizon at 3 of its 8 sweep values" in mv.closing_text(unstable)
    nobody = mv.closing({"none": {"rows": correct, "checks": all_checks}})
    assert nobody["reproducing"] == [] and mv.closing_text(nobody).startswith("No model")
    # a protocol-specific row decides per protocol
    latitude_only = _rows(lambda key: "inconclusive" if key.endswith("band_width") else "supported")
    one = mv.closing({"x": {"rows": latitude_only, "checks": all_checks}})["models"]["x"]
    assert one["protocols"] == ["latitude"] and one["status"] == "reproduces the paper"
    # a protocol whose only missing rows are not run yet leaves the model undecided, not ruled out
    pending = _rows(lambda key: "not run" if key.endswith("band_width") else
                    ("inconclusive" if key == "late_vs_radius_latitude" else "supported"))
    undecided = mv.closing({"y": {"rows": pending, "checks": all_checks}})
    assert undecided["models"]["y"]["status"] == "undecided: studies not run yet"
    assert "not decided yet" in mv.closing_text(undecided) and "late_vs_radius_latitude" in mv.closing_text(undecided)
    # a protocol-independent row (the pooled plateau) decides both protocols
    pooled = _rows(lambda key: "not run" if key.endswith("band_width") else
                   ("inconclusive" if key == "plateau" else "supported"))
    assert mv.closing({"z": {"rows": pooled, "checks": all_checks}})["models"]["z"]["status"] == \
        "not shown to reproduce the paper"
    pooled_against = _rows(lambda key: "not run" if key.endswith("band_width") else
                           ("contradicted" if key == "plateau" else "supported"))
    assert mv.closing({"z": {"rows": pooled_against, "checks": all_checks}})["models"]["z"]["status"] == "ruled out"
    # the strongest reason is named: a contradicted row before an inconclusive one
    mixed = _rows(lambda key: {"peak_vs_radius_latitude": "inconclusive", "late_vs_radius_latitude": "contradicted"}
                  .get(key, "supported"))
    reason = mv.reproduces(mixed, "latitude")["smaller_R_higher"]["failing"]
    assert reason == ("late_vs_radius_latitude", "contradicted")


def test_passes_checks_reads_the_papers_words():
    checks = {"fall": {"final_kinetic_energy": 1e-9}, "head_on": {"ratios": [0.2, 0.3]}, "verlet_vs_gear": "same"}
    assert mv.passes_checks(checks) == {"check_1": True, "check_2": True, "check_3": True, "check_4": True}
    gaining = dict(checks, head_on={"ratios": [1.3]}, verlet_vs_gear="different")
    assert mv.passes_checks(gaining)["check_2"] is False and mv.passes_checks(gaining)["check_4"] is False
    assert mv.passes_checks({})["check_1"] is None


def test_switch_on_row_three_ways():
    assert mv.switch_on_row([0.2, 0.25, 0.22, 0.3])["verdict"] == "supported"
    assert mv.switch_on_row([-0.01, -0.012, -0.011, -0.009])["verdict"] == "contradicted"
    assert mv.switch_on_row([-0.5, 0.6, 0.1, -0.2])["verdict"] == "inconclusive"
    split = mv.switch_on_row([0.2, 0.25, 0.22, -0.01, -0.012, -0.011], [5, 5, 5, 40, 40, 40])
    assert [p["verdict"] for p in split["per_radius"]] == ["supported", "contradicted"]
    assert split["verdict"] == "inconclusive"


def test_mechanism_grid_plan():
    """Every ablation runs the paper's two radius protocols and its N sweep with the correct model's seeds and
    replicas; dt / 2 and Gear variants of 2 replicas of the smallest and largest values; none for Gear where
    Gear cannot carry the ablation; the paper's own protocols first."""
    grid = plan.MECHANISM
    studies = {s.name: s for s in specs.studies(grid)}
    assert len(grid.ablations) >= 5 and grid.replicas >= 6 and len(grid.radii) >= 4 and len(grid.ns) >= 4
    for column in ("none", *grid.ablations):
        for name in (plan.radius_study_name("latitude", column), plan.radius_study_name("band_width", column),
                     plan.number_study_name(column)):
            study = studies[name]
            assert all(p.seed == 0 and p.replicas == grid.replicas for p in study.parts)
        base = studies[plan.radius_study_name("latitude", column)]
        half = studies[specs.variant_name(base.name, "halfdt")]
        (part,) = half.parts
        assert part.radii == (min(grid.radii), max(grid.radii)) and part.replicas == 2
        assert part.dt == pytest.approx(grid.dt / 2) and part.steps * part.dt == pytest.approx(grid.steps * grid.dt)
        number_gear = specs.variant_name(plan.number_study_name(column), "gear")
        if column == "norm-kept-projection":
            assert number_gear not in studies
        else:
            assert [p.ns for p in studies[number_gear].parts] == [(min(grid.ns),), (max(grid.ns),)]
            assert all(p.integrator == "gear" for p in studies[number_gear].parts)
    order = list(studies)
    assert order.index("radius_band_width") > order.index(plan.number_study_name(grid.ablations[-1]))
    assert order.index("radius_band_width") > order.index(specs.variant_name("number", "gear"))


def test_switch_on_and_audit_tables_at_test_size():
    """The switch-on continues every complete member of a correct-model sweep with the ablation on (E_inj grows
    from zero there, the correct model's continuation injects nothing); the audit table closes."""
    from sphere_md.params import Params
    from sphere_md.studies.ablation_checks import audit_table, switch_on_table
    from sphere_md.sweeps import sweep

    raw = sweep(Params(), [5.0], [8], replicas=2, steps=200, dt=2e-3, record_every=50, zero_momentum=True)
    chord = switch_on_table(raw, "radial-to-tangential", duration=0.4)
    assert chord.sizes["member"] == 2 and np.all(np.isfinite(chord.rise_per_disk.values))
    assert np.all(chord.ablation_energy.values[:, 0] == 0) and np.max(np.abs(chord.ablation_energy.values)) > 0
    correct = switch_on_table(raw, "none", duration=0.4)
    assert np.all(correct.ablation_energy.values == 0)
    np.testing.assert_allclose(correct.kinetic_energy.values[:, 0], raw.kinetic_energy.values[0, 0, :, -1],
                               rtol=1e-5)
    audit = audit_table("radial-to-tangential", n=10, duration=0.5, dts=(1e-3, 5e-4))
    assert np.all(audit.residual.values <= 1e-3 * audit.scale.values)
    assert audit.attrs["residual_ratio"] > 2.0


def test_report_section_is_rendered_from_the_verdicts():
    """REPORT.md's mechanism section prints each model's checks and the closing paragraph, and changes with them."""
    from sphere_md.studies.report import _mechanism

    rows = _rows(lambda key: "supported")
    passes = {"check_1": True, "check_2": True, "check_3": True, "check_4": True}
    variants = {"plateau_vs_dt": {"verdict": "same", "per_base": {}}, "verlet_vs_gear": {"verdict": "same",
                                                                                         "per_base": {}}}
    checks = {"head_on": {"ratios": [0.07, 0.071], "e_squared": 0.0669},
              "switch_on": mv.switch_on_row([0.2, 0.25, 0.22, 0.3] * 2, [5] * 4 + [40] * 4)}
    facts = mv.closing({"radial-to-tangential": {"rows": rows, "checks": passes}})
    m = {"mechanism": {"models": {"radial-to-tangential": dict(checks=checks, passes=passes, variants=variants)},
                       "closing": facts, "closing_text": mv.closing_text(facts)}}
    text = "\n".join(_mechanism(m))
    assert "| radial-to-tangential |" in text and "0.07, 0.071" in text and "**supported**" in text
    assert "Reproducing all four claims" in text
    assert "could not have seen these ablations" in text and "`radial-to-tangential` (6% off e^2)" in text
    facts = mv.closing({"radial-to-tangential": {"rows": rows, "checks": dict(passes, check_2=False)}})
    m["mechanism"].update(closing=facts, closing_text=mv.closing_text(facts))
    assert "No model reproduces" in "\n".join(_mechanism(m))
    assert _mechanism({"mechanism": None}) == []


def test_stationarity_tells_a_trend_from_a_plateau():
    values = np.repeat([5.0, 40.0], 6)
    rng = np.random.default_rng(3)
    flat = {"value": values, "ok": np.ones(12, bool), "late_drift": rng.normal(0, 0.002, 12),
            "t_settle": np.full(12, 30.0)}
    rising = dict(flat, late_drift=0.2 + rng.normal(0, 0.01, 12))
    assert mv.stationarity_row({"number": flat}, "none")["verdict"] == "stationary"
    assert mv.stationarity_row({"number__x": rising}, "x")["verdict"] == "trending"
    assert mv.stationarity_row({}, "x")["verdict"] == "not run"


def test_late_drift_of_a_member():
    from sphere_md.studies.judge import member_metrics

    t = np.linspace(0, 100, 401)
    series = {"potential_energy": np.zeros_like(t), "dissipated_energy": np.zeros_like(t),
              "injected_energy": np.zeros_like(t)}
    plateau = member_metrics(t, dict(series, kinetic_energy=1.0 + 9.0 * np.exp(-t / 5)))
    ramp = member_metrics(t, dict(series, kinetic_energy=10.0 - 0.05 * t))
    assert abs(plateau["late_drift"]) < 1e-3
    assert ramp["late_drift"] == pytest.approx(-0.05 * 37.5 / 10.0, rel=0.05)


def test_the_mechanism_summary_is_written_from_metrics(tmp_path):
    """docs/results/mechanism.md comes from metrics.json alone: the finished and missing studies, every model's
    verdict per row, the checks per model and the closing paragraph; a changed verdict changes the text."""
    import importlib.util
    import os

    path = os.path.join(os.path.dirname(__file__), "..", "experiments", "paper_mechanism.py")
    spec = importlib.util.spec_from_file_location("paper_mechanism", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rows = {"none": _rows(lambda key: "contradicted"), "radial-to-tangential": _rows(lambda key: "supported")}
    passes = {"check_1": True, "check_2": True, "check_3": True, "check_4": None}
    facts = mv.closing({c: {"rows": r, "checks": passes} for c, r in rows.items()})
    models = {c: {"passes": passes, "checks": {}, "variants": {"plateau_vs_dt": {"verdict": "not run"}}}
              for c in rows}
    metrics = {"studies": {"radius_latitude": {"wall_time_s": 100.0}, "number": {"wall_time_s": 200.0}},
               "rows": rows, "mechanism": {"models": models, "closing": facts, "closing_text": mv.closing_text(facts)}}
    text = module.summary_text(metrics, ["radius_latitude", "number", "radius_band_width"])
    assert "Studies finished: 2 of 3" in text and "`radius_band_width`" in text and "300 s" in text
    assert "| KE grows (gravity off) | contradicted | supported |" in text
    assert "a check undecided" in text
    rows["none"]["mech_grows"]["verdict"] = "supported"
    assert "| E_mech grows (gravity on) | supported | supported |" in module.summary_text(metrics, ["number"])


def test_each_model_is_judged_at_the_longest_horizon_that_ran_it(tmp_path):
    """across_horizons: a model rerun at the longer horizon takes that grid's status, one the longer grid did not
    run (or ran only in part) keeps the shorter grid's; the closing text and the long grid's summary name the
    horizon of each."""
    import importlib.util
    import os

    all_checks = {"check_1": True, "check_2": True, "check_3": True, "check_4": True}
    trending = _rows(lambda key: "inconclusive" if key == "plateau" else "supported")
    settled = _rows(lambda key: "supported")
    against = _rows(lambda key: "contradicted" if key == "mech_grows" else "supported")
    pending = _rows(lambda key: "not run" if key.endswith("band_width") else
                    ("inconclusive" if key == "late_vs_radius_latitude" else "supported"))
    short = mv.closing({"none": {"rows": against, "checks": all_checks},
                        "radial-to-tangential": {"rows": trending, "checks": all_checks},
                        "frame-difference": {"rows": against, "checks": all_checks},
                        "coordinate-normal": {"rows": trending, "checks": all_checks}})
    long = mv.closing({"none": {"rows": against, "checks": all_checks},
                       "radial-to-tangential": {"rows": settled, "checks": all_checks},
                       "coordinate-normal": {"rows": pending, "checks": all_checks}})
    facts = mv.across_horizons([("T = 200", short), ("T = 400", long)])
    assert facts["horizon"] == {"none": "T = 400", "radial-to-tangential": "T = 400", "frame-difference": "T = 200",
                                "coordinate-normal": "T = 200"}
    assert facts["reproducing"] == ["radial-to-tangential"]
    assert facts["models"]["coordinate-normal"]["status"] == "not shown to reproduce the paper"
    assert facts["models"]["frame-difference"]["status"] == "ruled out"
    text = mv.closing_text(facts)
    assert "`frame-difference` (judged at T = 200) is ruled out" in text
    assert "**radial-to-tangential**" in text
    # the long grid's summary carries the table and paragraph across both
    path = os.path.join(os.path.dirname(__file__), "..", "experiments", "paper_mechanism.py")
    spec = importlib.util.spec_from_file_location("paper_mechanism", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    passes = dict(all_checks)
    models = {c: {"passes": passes, "checks": {}, "variants": {"plateau_vs_dt": {"verdict": "not run"}}}
              for c in long["models"]}
    rows = {"none": against, "radial-to-tangential": settled, "coordinate-normal": pending}
    metrics = {"studies": {"number": {"wall_time_s": 10.0}}, "rows": rows,
               "mechanism": {"models": models, "closing": long, "closing_text": mv.closing_text(long)}}
    shorter = ("mechanism", {"mechanism": {"closing": short}}, "mechanism")
    summary = module.summary_text(metrics, ["number"], "mechanism-long", "mechanism_long", shorter=shorter)
    assert "## Across both horizons" in summary
    assert "| frame-difference | T = 200 | ruled out |" in summary
    assert "| radial-to-tangential | T = 400 | reproduces the paper |" in summary
    assert text in summary
    assert "Across both horizons" not in module.summary_text(metrics, ["number"], "mechanism-long", "mechanism_long")
