"""Find the mistake behind the paper: every ablation of sphere_md.ablations judged claim by claim beside the
correct model (the mechanism grid of sphere_md/studies/plan.py), with the paper's checks under each, the dt / 2
and Gear reruns, the switch-on and the closing verdict.

    python experiments/paper_mechanism.py --out /path/to/mechanism_run          # run or continue, then publish
    python experiments/paper_mechanism.py --out /path/to/mechanism_run --judge-only   # publish what is there

The run is `sphere-md reproduce --out DIR --grid mechanism` (resumable: a second call continues from the
finished studies and the interrupted part's checkpoint; many hours on 2 cores).  Publishing copies what
`sphere-md reproduce --report` needs (the per-replica tables, the per-model checks, the figures, metrics.json,
REPORT.md) into docs/results/mechanism/ and writes docs/results/mechanism.md from metrics.json: the command,
the wall times, the claim-by-claim table of every model and the closing paragraph.  Nothing in that file is
typed by hand.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

RESULTS = os.path.join(ROOT, "docs", "results", "mechanism")
SUMMARY = os.path.join(ROOT, "docs", "results", "mechanism.md")
PUBLISHED = ("table_*.nc", "check_*.nc", "fig4_collision*.nc", "audit__*.nc", "switch_on__*.nc", "*.png",
             "metrics.json", "REPORT.md")


#: the shorter grid a longer one continues (its published metrics.json): the long summary judges each model at
#: the longest horizon that ran it (sphere_md.studies.mechanism_verdict.across_horizons)
SHORTER = {"mechanism-long": ("mechanism", RESULTS)}
HORIZON_LABEL = "T = {duration:g}"


def publish(out_dir: str, results: str = RESULTS, summary: str = SUMMARY, grid_name: str = "mechanism",
            shorter_results: str | None = None) -> str:
    """Judge ``out_dir`` (whatever it holds), copy its published files into ``results`` and write ``summary``
    (for a grid that continues a shorter one, with the verdict across both: ``shorter_results`` the shorter
    grid's published folder, by default SHORTER's)."""
    from sphere_md.studies import plan, specs
    from sphere_md.studies.evaluate import load_folder
    from sphere_md.studies.report import report_from_dir
    from sphere_md.studies.reproduce import assemble_finished, mechanism_figure

    # a run stopped while its parts ran has no tables yet: those of the studies whose parts all finished
    assemble_finished(plan.GRIDS[grid_name], out_dir)
    report_from_dir(out_dir)
    # the figure of KE(t) of every model at the smallest and largest R and N, from the tables there so far
    mechanism_figure(out_dir, load_folder(out_dir)[0], plan.GRIDS[grid_name])
    os.makedirs(results, exist_ok=True)
    for pattern in PUBLISHED:
        for path in glob.glob(os.path.join(out_dir, pattern)):
            shutil.copy2(path, os.path.join(results, os.path.basename(path)))
    report_from_dir(results)          # re-judged from the published copies alone (what --report DIR does)
    with open(os.path.join(results, "metrics.json")) as handle:
        metrics = json.load(handle)
    planned = [s.name for s in specs.studies(plan.GRIDS[grid_name])]
    shorter = None
    if grid_name in SHORTER:
        shorter_name, default_folder = SHORTER[grid_name]
        folder = shorter_results or default_folder
        path = os.path.join(folder, "metrics.json")
        if os.path.exists(path):
            with open(path) as handle:
                shorter = (shorter_name, json.load(handle), os.path.relpath(folder, os.path.dirname(summary)))
    text = summary_text(metrics, planned, grid_name, os.path.relpath(results, os.path.dirname(summary)),
                        shorter=shorter)
    with open(summary, "w") as handle:
        handle.write(text)
    return text


def summary_text(metrics: dict, planned: list, grid_name: str = "mechanism", results_name: str = "mechanism",
                 shorter: tuple | None = None) -> str:
    """docs/results/mechanism.md from metrics.json (a pure function: every number and verdict comes from it);
    ``shorter``: (grid name, its metrics.json, its folder relative to the summary) of the shorter grid this one
    continues, for the verdict across both."""
    from sphere_md.studies import mechanism_verdict, plan

    studies = metrics["studies"]
    done = [name for name in planned if name in studies]
    missing = [name for name in planned if name not in studies]
    wall = sum(studies[name]["wall_time_s"] or 0.0 for name in done)
    columns = list(metrics["rows"])
    lines = [
        "# Which mistake reproduces the paper: every ablation claim by claim",
        "",
        f"Command: `python experiments/paper_mechanism.py --out DIR --grid {grid_name}` (= `sphere-md reproduce "
        f"--out DIR --grid {grid_name}`, then this file from its metrics.json); the full report with every "
        f"estimate and CI is [{results_name}/REPORT.md]({results_name}/REPORT.md), re-rendered by `sphere-md "
        f"reproduce --report docs/results/{results_name}`.",
        "",
        f"Studies finished: {len(done)} of {len(planned)} planned; simulation wall time of those {wall:.0f} s "
        f"({wall / 3600:.2f} h, 2-core machine, float32)."
        + (" Not yet run (the grid continues with the same command; from a fresh checkout, `cp -r "
           f"docs/results/{results_name} DIR` first: a finished table is reused by its signature): "
           + ", ".join(f"`{m}`" for m in missing) + "." if missing else ""),
        "",
        "## Claim by claim (verdicts; the estimates are in REPORT.md)",
        "",
        "| claim | " + " | ".join("correct model" if c == "none" else f"`{c}`" for c in columns) + " |",
        "|---|" + "---|" * len(columns),
    ]
    for row in plan.ROWS:
        cells = [metrics["rows"][c][row.key].get("verdict", "–") for c in columns]
        lines.append(f"| {row.claim} | " + " | ".join(cells) + " |")
    mech = metrics.get("mechanism")
    if mech:
        lines += ["", "## The checks the authors said they ran, per model", "",
                  "| model | check 1 | check 2 | check 3 | check 4 (Verlet = Gear) | switch-on growth | plateau at dt / 2 "
                  "| status |", "|---|---|---|---|---|---|---|---|"]
        for column, data in mech["models"].items():
            passes = data["passes"]
            switch = data["checks"].get("switch_on", {}).get("verdict", "–")
            status = mech["closing"]["models"][column]["status"]
            lines.append(f"| {'correct model' if column == 'none' else column} | "
                         + " | ".join("–" if passes[k] is None else ("passes" if passes[k] else "fails")
                                      for k in ("check_1", "check_2", "check_3", "check_4"))
                         + f" | {switch} | {data['variants']['plateau_vs_dt']['verdict']} | {status} |")
        lines += ["", "## Verdict", "", mech["closing_text"], ""]
        if missing:
            lines += ["The verdict above is computed from the studies finished so far: a claim whose study has not "
                      "run is “not run”, which rules no model in.", ""]
        if shorter is not None and shorter[1].get("mechanism"):
            short_name, short_metrics, short_folder = shorter
            labels = {name: HORIZON_LABEL.format(duration=plan.GRIDS[name].duration) for name in (short_name, grid_name)}
            facts = mechanism_verdict.across_horizons([(labels[short_name], short_metrics["mechanism"]["closing"]),
                                                       (labels[grid_name], mech["closing"])])
            lines += [f"## Across both horizons (the `{short_name}` grid and this one)", "",
                      f"Each model judged by the longest grid that ran all its studies (the `{short_name}` grid's "
                      f"verdicts from its [metrics.json]({short_folder}/metrics.json)):", "",
                      "| model | judged at | status |", "|---|---|---|"]
            for column, verdict in facts["models"].items():
                lines.append(f"| {'correct model' if column == 'none' else column} | {facts['horizon'][column]} | "
                             f"{verdict['status']} |")
            lines += ["", mechanism_verdict.closing_text(facts), ""]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="the mechanism grid's folder (run or continued there)")
    parser.add_argument("--grid", default="mechanism", choices=("mechanism", "mechanism-long", "tiny-mechanism"))
    parser.add_argument("--judge-only", action="store_true", help="do not simulate: publish what the folder holds")
    parser.add_argument("--jobs", type=int, default=None, metavar="N",
                        help="worker processes (as sphere-md reproduce --jobs; default: the usable cores, at most 4)")
    parser.add_argument("--results", default=RESULTS)
    parser.add_argument("--summary", default=SUMMARY)
    args = parser.parse_args(argv)
    if not args.judge_only:
        from sphere_md.studies.pool import default_jobs
        from sphere_md.studies.reproduce import reproduce

        started = time.perf_counter()
        reproduce(args.out, args.grid, jobs=default_jobs() if args.jobs is None else args.jobs)
        print(f"mechanism grid done in {time.perf_counter() - started:.0f} s")
    print(publish(args.out, args.results, args.summary, args.grid))
    return 0


if __name__ == "__main__":
    sys.exit(main())
