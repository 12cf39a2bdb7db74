"""``sphere-md reproduce``: the paper's experiments, its checks, every claim judged, REPORT.md.

The studies (:mod:`sphere_md.studies.reproduce`, :mod:`sphere_md.studies.report`) are loaded when the command runs,
not when the parser is built: they bring scipy.stats and matplotlib, 1.5 s of every other command's start
(``sphere-md run`` measured 6.1 -> 4.6 s warm).  :data:`STUDIES` names them; tests/test_layers.py checks these
dynamic imports' layers like the static ones, and that building the parser loads neither.
"""

from __future__ import annotations

import importlib
import os

from sphere_md.studies import plan
from sphere_md.validation import InputError

STUDIES = ("sphere_md.studies.reproduce", "sphere_md.studies.report", "sphere_md.studies.pool")


def add_parser(sub):
    p = sub.add_parser("reproduce", help="reproduce the paper's experiments and judge its claims (data + PNG + report)",
                       description="Run every study of the paper (Figs. 1-4, its three checks, the gravity-off "
                                   "sphere against the strip, the ablations, the readings of its ambiguous words, "
                                   "the dt / 2 float64 noise-floor reruns), write per-replica tables, netCDF files, "
                                   "PNG figures, metrics.json and REPORT.md into a folder. Without --quick the "
                                   "standard grid runs (about two hours on 2 cores); a folder that already holds "
                                   "finished studies of the same grid, model and version is continued, not redone. "
                                   "--report DIR re-judges a folder from its files without simulating.")
    p.add_argument("--out", help="output folder (created if missing; continued if it holds this grid's studies)")
    p.add_argument("--quick", action="store_true", help="the quick grid (minutes: what `make reproduce` runs)")
    p.add_argument("--grid", choices=tuple(plan.GRIDS), default=None,
                   help="choose the grid by name (tiny: seconds, for tests; mechanism: every ablation of "
                        "sphere_md.ablations claim by claim beside the correct model, with its checks, the dt / 2 "
                        "and Gear reruns and the closing verdict, many hours on 2 cores, resumable; "
                        "mechanism-long: the same at T = 400 for the three ablations whose KE still trended at "
                        "T = 200; tiny-mechanism: its test-size form); overrides --quick")
    p.add_argument("--report", metavar="DIR", default=None,
                   help="only re-render DIR/REPORT.md and DIR/metrics.json from the tables and checks in DIR")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes for the studies' parts and the checks (default: the cores this process "
                        "may use, at most 4; 1 runs everything in this process; the mechanism grids run each part "
                        "in a process of its own, each shape group in a new worker); the files written do not "
                        "depend on it")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress messages")
    p.set_defaults(func=reproduce_command)
    return p


def reproduce_command(args) -> int:
    if args.report is not None:
        if not os.path.isdir(args.report):
            raise InputError(f"--report {args.report!r} is not a folder (give a folder that `sphere-md reproduce` wrote)")
        importlib.import_module("sphere_md.studies.report").report_from_dir(args.report)
        print(f"wrote {os.path.join(args.report, 'REPORT.md')} and metrics.json from the files in {args.report}")
        return 0
    if not args.out:
        raise InputError("--out is required (the folder to write), unless --report DIR is given")

    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise InputError(f"--out {args.out!r} exists and is not a folder")
    parent = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(parent):
        raise InputError(f"--out {args.out!r}: its parent folder {parent!r} does not exist")
    grid = args.grid or ("quick" if args.quick else "standard")
    jobs = importlib.import_module("sphere_md.studies.pool").default_jobs() if args.jobs is None else args.jobs
    importlib.import_module("sphere_md.studies.reproduce").reproduce(args.out, grid, progress=args.progress,
                                                                    jobs=jobs)
    print(f"wrote {os.path.join(args.out, 'REPORT.md')} and the figures and data beside it")
    return 0
