"""``sphere-md export RUN.nc``: a run file's trajectory as GSD (OVITO, freud) and its granular observables.

``--gsd TRAJ.gsd`` needs a run made with ``--trajectory`` (positions at every record, in 3D embedding
coordinates with diameters: :func:`sphere_md.trajectory.write_gsd`).  ``--observables OBS.nc`` writes
:func:`sphere_md.analysis.analyze` of the final state (granular temperature, coordination, g(s), psi_6,
defects, contact stress) and, with a trajectory, the position-only observables over time
(:func:`sphere_md.analysis.structure_series`).  Both files are written atomically.
"""

from __future__ import annotations

import os

from sphere_md import analysis
from sphere_md.cli.run import check_output_path
from sphere_md.io import FileFormatError, open_sphere_md, write_netcdf
from sphere_md.trajectory import frames_from_dataset, write_gsd
from sphere_md.validation import InputError


def add_parser(sub):
    p = sub.add_parser("export", help="export a run's trajectory (GSD) and granular observables (netCDF)",
                       description="Export a run file: --gsd TRAJ.gsd (needs a run made with --trajectory) and/or "
                                   "--observables OBS.nc (granular temperature, coordination, g(s), psi_6, "
                                   "5/7-fold defects, contact stress of the final state).")
    p.add_argument("file", help="a run file written by sphere-md run")
    p.add_argument("--gsd", default=None, metavar="TRAJ.gsd", help="write the trajectory as GSD (HOOMD schema)")
    p.add_argument("--observables", default=None, metavar="OBS.nc", help="write the granular observables as netCDF")
    p.set_defaults(func=export_command)
    return p


def export_command(args) -> int:
    if args.gsd is None and args.observables is None:
        raise InputError("nothing to export: give --gsd TRAJ.gsd and/or --observables OBS.nc")
    for path, option, example in ((args.gsd, "--gsd", "traj.gsd"), (args.observables, "--observables", "obs.nc")):
        if path is not None:
            check_output_path(path, option, example)
    ds = open_sphere_md(args.file)
    if "particle" not in ds.dims or "theta" not in ds or ds["theta"].dims != ("particle",):
        raise FileFormatError(f"{args.file!r} is not a run file (export works on files of sphere-md run)")
    has_trajectory = "trajectory_theta" in ds
    if args.gsd is not None and not has_trajectory:
        raise InputError(f"{args.file!r} holds no trajectory: rerun with sphere-md run --trajectory")
    if args.gsd is not None:
        write_gsd(args.gsd, frames_from_dataset(ds), analysis.params_from_dataset(ds))
        print(f"wrote {args.gsd} ({ds.sizes['time']} frames)")
    if args.observables is not None:
        out = analysis.analyze(ds)
        if has_trajectory:
            series = analysis.structure_series(ds)
            out = out.merge(series.rename({name: f"{name}_series" for name in series.data_vars}))
        out.attrs.update(format="sphere_md", kind="observables", source=os.path.basename(args.file))
        write_netcdf(out, args.observables)
        print(f"wrote {args.observables}")
    return 0
