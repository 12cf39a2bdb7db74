"""``sphere-md reproduce``: the paper's Figs. 1-4, its checks and the claim-by-claim REPORT.md."""

from __future__ import annotations

import os

from sphere_md.validation import InputError


def add_parser(sub):
    p = sub.add_parser("reproduce", help="reproduce the paper's figures and test its claims (data + PNG + report)",
                       description="Run every study of the paper (Figs. 1-4, its three checks, the ablations) and "
                                   "write netCDF files, PNG figures and REPORT.md into a folder. Without --quick "
                                   "the full grid runs (hours on 2 cores); --quick takes a few minutes.")
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument("--quick", action="store_true", help="the small grid (minutes, what `make reproduce` runs)")
    p.add_argument("--grid", choices=("quick", "full", "tiny"), default=None,
                   help="choose the grid by name (tiny: seconds, for tests); overrides --quick")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress messages")
    p.set_defaults(func=reproduce_command)
    return p


def reproduce_command(args) -> int:
    from sphere_md.studies.reproduce import reproduce

    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise InputError(f"--out {args.out!r} exists and is not a folder")
    parent = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(parent):
        raise InputError(f"--out {args.out!r}: its parent folder {parent!r} does not exist")
    grid = args.grid or ("quick" if args.quick else "full")
    reproduce(args.out, grid, progress=args.progress)
    print(f"wrote {os.path.join(args.out, 'REPORT.md')} and the figures and data beside it")
    return 0
