"""Options shared by the subcommands (contract.md), and their translation into Params and run settings."""

from __future__ import annotations

import argparse
import math

from sphere_md.initial import bidisperse_diameters_for  # noqa: F401  (the CLI's name for it)
from sphere_md.params import ABLATIONS, CONTACT_LAWS, Params
from sphere_md.surfaces import SURFACES
from sphere_md.validation import InputError, check_ablation_integrator, check_range, check_surface_integrator

# Geometry options default to None so that an explicit value can be told from the default (for --init).
MODEL_DEFAULTS = dict(radius=10.0, n=100, latitude=45.0, k_n=2000.0, gamma_n=25.0, gamma_s=25.0, mu=0.45,
                      wall_restitution=0.75, gravity=1.0, drive_amplitude=0.0, drive_frequency=0.0)
RUN_DEFAULTS = dict(steps=10000, dt=1e-3, record_every=100, seed=0, speed=1.0)


def _float(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def _int(text):
    try:
        value = float(text)
        if not math.isfinite(value) or value != int(value):
            raise ValueError
        return int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def add_model_options(parser: argparse.ArgumentParser, geometry: bool = True, n: bool = True,
                      bidisperse: bool = False):
    g = parser.add_argument_group("model options (defaults = the paper, physics.md)")
    if geometry:
        g.add_argument("--radius", type=_float, default=None, help="sphere radius R in d (default 10)")
        g.add_argument("--latitude", type=_float, default=None,
                       help="the parallels sit at latitudes +DEG and -DEG (default 45)")
        g.add_argument("--band-width", type=_float, default=None,
                       help="instead of --latitude: arc length W between the parallels in d (latitude = W / 2R)")
    if n:
        g.add_argument("--n", type=_int, default=None, help="number of disks (default 100)")
    g.add_argument("--k-n", type=_float, default=MODEL_DEFAULTS["k_n"], help="normal spring K_n in m g / d (2000)")
    g.add_argument("--gamma-n", type=_float, default=MODEL_DEFAULTS["gamma_n"], help="normal damping (25)")
    g.add_argument("--gamma-s", type=_float, default=MODEL_DEFAULTS["gamma_s"], help="shear damping (25)")
    g.add_argument("--mu", type=_float, default=MODEL_DEFAULTS["mu"], help="Coulomb cap of the shear force (0.45)")
    g.add_argument("--wall-restitution", type=_float, default=MODEL_DEFAULTS["wall_restitution"],
                   help="restitution of a head-on impact on a parallel (0.75)")
    g.add_argument("--gravity", type=_float, default=MODEL_DEFAULTS["gravity"], help="g along -z (1)")
    g.add_argument("--flat", action="store_true", help="the R -> infinity limit: a periodic flat strip, same width "
                                                       "(= --surface strip)")
    g.add_argument("--surface", choices=tuple(SURFACES), default="band",
                   help="the surface: " + ", ".join(f"{name} ({cls.description})" for name, cls in SURFACES.items())
                        + "; default band")
    g.add_argument("--integrator", default="verlet",
                   help="verlet (geodesic velocity Verlet, default), verlet-half (dashpots at the half-step "
                        "velocity, as LAMMPS fix nve) or gear")
    g.add_argument("--clamp-normal", action="store_true", help="clamp the normal force at zero (no dashpot pull)")
    g.add_argument("--contact-law", choices=CONTACT_LAWS, default="linear",
                   help="linear spring (the paper's simplified Hertz, default) or hertz (K_n delta^1.5)")
    g.add_argument("--ablation", choices=[a for a in ABLATIONS], default="none",
                   help="reproduce a classic mistake (physics.md section 3), for science only")
    g.add_argument("--zero-momentum", action="store_true",
                   help="draw initial velocities with zero net L_z (sphere) or P_x (strip)")
    g.add_argument("--drive-amplitude", type=_float, default=MODEL_DEFAULTS["drive_amplitude"],
                   help="the bottom parallel vibrates in latitude with this amplitude in d (0 = off)")
    g.add_argument("--drive-frequency", type=_float, default=MODEL_DEFAULTS["drive_frequency"],
                   help="frequency of the vibration in sqrt(g/d)")
    if bidisperse:
        g.add_argument("--spin", action="store_true",
                       help="disk spin and Cundall-Strack tangential springs (sphere_md.rotation; off = the paper's "
                            "model; needs the neighbor list and --integrator verlet)")
        g.add_argument("--k-t", type=_float, default=0.0,
                       help="tangential spring constant k_t in m g / d, with --spin (0 = viscous shear only)")
        g.add_argument("--wall-friction", type=_float, default=0.0,
                       help="Coulomb cap mu_w of the parallels' tangential force, with --spin (0 = frictionless)")
        g.add_argument("--bidisperse", default=None, metavar="D1:D2:FRAC",
                       help="a two-size mixture instead of equal disks: diameters D1 and D2 in d (> 0) and the number "
                            "fraction FRAC in [0, 1] of D1 disks (round(FRAC N) of them, randomly placed), e.g. "
                            "1.0:1.4:0.5; each disk's mass is its diameter squared (m = 1 at d = 1); the diameters "
                            "are drawn from the seed (a stream of their own) and stored in diameter(particle); the "
                            "dt check uses the lightest disks' contact time (default: all disks d = 1, m = 1)")


def add_run_options(parser: argparse.ArgumentParser):
    g = parser.add_argument_group("run options")
    g.add_argument("--steps", type=_int, default=RUN_DEFAULTS["steps"],
                   help="number of steps (10000), any integer >= 0: 0 writes the initial state (placement and "
                        "energies) alone")
    g.add_argument("--dt", type=_float, default=RUN_DEFAULTS["dt"], help="time step in sqrt(d/g) (1e-3)")
    g.add_argument("--record-every", type=_int, default=RUN_DEFAULTS["record_every"],
                   help="record the series every this many steps (100), and always at the last step: "
                        "--steps 250 --record-every 100 records steps 0, 100, 200, 250 (the time axis says when)")
    g.add_argument("--seed", type=_int, default=RUN_DEFAULTS["seed"], help="random seed of the initial state (0)")
    g.add_argument("--speed", type=_float, default=RUN_DEFAULTS["speed"],
                   help="initial speed of every disk, random directions (1)")
    g.add_argument("--force", action="store_true",
                   help="run past the accuracy checks (dt > t_c/10, dense packing) with a warning")
    g.add_argument("--x64", action="store_true", help="double precision (default float32)")
    g.add_argument("--pairs", choices=("auto", "all", "neighbor"), default="auto",
                   help="contact pair loop: all N^2 pairs, an O(N) neighbor list, or auto (default: the list from "
                        "64 disks on, where it is faster; docs/performance.md); results agree to round-off")
    g.add_argument("--progress", dest="progress", action="store_true", default=None,
                   help="show a progress bar (default: when stderr is a terminal)")
    g.add_argument("--no-progress", dest="progress", action="store_false")


def parse_bidisperse(text) -> tuple[float, float, float]:
    """(d1, d2, fraction of d1 disks) from ``--bidisperse D1:D2:FRAC``; InputError naming the bad part."""
    example = "give D1:D2:FRAC such as 1.0:1.4:0.5 (diameters in d, number fraction of D1 disks)"
    parts = str(text).split(":")
    if len(parts) != 3:
        raise InputError(f"--bidisperse {text!r} must have three parts D1:D2:FRAC; {example}")
    values = []
    for name, part in zip(("D1", "D2", "FRAC"), parts, strict=True):
        try:
            values.append(float(part))
        except ValueError:
            raise InputError(f"--bidisperse {text!r}: {name} = {part.strip()!r} is not a number; {example}") from None
    checked = []
    for (name, low, high, low_open), value in zip((("the diameter D1", 0.0, None, True),
                                                   ("the diameter D2", 0.0, None, True),
                                                   ("the number fraction FRAC of D1 disks", 0.0, 1.0, False)),
                                                  values, strict=True):
        label = f"--bidisperse {text!r}: {name}"
        if not math.isfinite(value):  # check_range would say only "must be finite"
            interval = "(0, inf)" if high is None else "[0, 1]"
            raise InputError(f"{label} must be a finite number in {interval}, got {value}")
        checked.append(check_range(label, value, low, high, low_open=low_open))
    return tuple(checked)


def format_bidisperse(values) -> str:
    """The file attribute of ``--bidisperse``: "D1:D2:FRAC" (numbers as %.12g), or "none" without it."""
    return "none" if values is None else ":".join(f"{float(v):.12g}" for v in values)



def resolve_latitude(args, radius: float) -> float:
    """Latitude in degrees from --latitude or --band-width (not both)."""
    if args.latitude is not None and args.band_width is not None:
        raise InputError("give either --latitude or --band-width, not both")
    if args.band_width is not None:
        width = check_range("--band-width", args.band_width, 0.0, None, low_open=True)
        return math.degrees(width / (2 * radius))
    return MODEL_DEFAULTS["latitude"] if args.latitude is None else args.latitude


def params_from_args(args, radius: float, latitude_deg: float) -> Params:
    """Params for the parsed options with the given geometry (latitude in degrees, checked to be in (0, 90))."""
    check_range("--radius", radius, 0.0, None, low_open=True)
    check_range("--latitude", latitude_deg, 0.0, 90.0, low_open=True, high_open=True)
    if getattr(args, "spin", False):
        check_range("--k-t", args.k_t, 0.0, None)
        check_range("--wall-friction", args.wall_friction, 0.0, None)
        if args.integrator != "verlet":
            raise InputError(f"--spin runs with --integrator verlet only, got {args.integrator!r}")
        if args.pairs == "all":
            raise InputError("--spin keeps its tangential springs on the neighbor list's pairs: use --pairs auto or "
                             "neighbor, not all")
    elif getattr(args, "k_t", 0.0) or getattr(args, "wall_friction", 0.0):
        raise InputError("--k-t and --wall-friction act only with --spin; add --spin or drop them")
    check_ablation_integrator(args.ablation, args.integrator)
    params = Params(radius=radius, latitude=math.radians(latitude_deg), k_n=args.k_n, gamma_n=args.gamma_n,
                    gamma_s=args.gamma_s, mu=args.mu, wall_restitution=args.wall_restitution, gravity=args.gravity,
                    drive_amplitude=args.drive_amplitude, drive_frequency=args.drive_frequency,
                    surface_name=surface_of_args(args),
                    clamp_normal=args.clamp_normal, contact_law=args.contact_law, ablation=args.ablation,
                    spin=bool(getattr(args, "spin", False)), k_t=getattr(args, "k_t", 0.0),
                    wall_friction=getattr(args, "wall_friction", 0.0))
    check_surface_integrator(params, args.integrator)
    return params


def surface_of_args(args) -> str:
    """The surface the options name: --surface, with --flat the strip (refused beside another surface)."""
    surface = getattr(args, "surface", "band")
    if getattr(args, "flat", False):
        if surface not in ("band", "strip"):
            raise InputError(f"--flat is --surface strip; it contradicts --surface {surface}")
        return "strip"
    return surface


def run_attrs(args) -> dict:
    """Run options stored as file attributes (contract.md names)."""
    return dict(integrator=args.integrator, dt=args.dt, steps=args.steps, record_every=args.record_every,
                seed=args.seed, speed=args.speed, x64=int(args.x64), zero_momentum=int(args.zero_momentum),
                force=int(args.force))
