"""The analysis plan of ``sphere-md reproduce``, fixed before any grid is run: grids, studies, windows, margins, rows.

Nothing here looks at data.  :mod:`sphere_md.studies.claims` turns the simulated members into a per-replica
table, :mod:`sphere_md.studies.judge` applies this plan to that table, and :mod:`sphere_md.studies.report`
writes REPORT.md from the verdicts.  Changing a number here changes the plan: say so in the report's header.

Windows (every one fixed in time units or in multiples of a settling time, never chosen after looking):
* peak KE: max over all records of the total KE, and its time t_peak;
* PE released by the peak: PE(0) - PE(t_peak) (gravity + elastic), so peak / released compares the KE reached
  with the fall that produced it;
* late KE: the mean total KE over the last ``LATE_FRACTION`` of the run;
* settling time t_s: the first record after t_peak at which KE - late KE is below ``SETTLE_FRACTION`` x
  (peak - late KE): the claims issue's "KE below 1e-2 of its peak" when the late KE is far below the peak, and
  still defined when a true plateau holds more than that fraction of the peak;
* tail window: [``TAIL_START`` x t_s, end] for the fits of the interacting KE (``A exp(-t/tau) + c`` and the
  Haff-like ``A (1 + t/tau)^-2 + c``); a member with no t_s or fewer than ``MIN_TAIL_RECORDS`` records in the
  window is "not settled" and enters no fit;
* free over a window: a disk is free at a record when, over the records within +-``FREE_WINDOW`` / 2, it has no
  disk or wall contact and its own energy m v^2 / 2 + m g R cos(theta) changes by less than ``FREE_TOLERANCE``
  (relative to max(1, |e_i|)); the energy test sees collisions that fall between two records.

Transforms and tests: trends regress log(quantity) on log(R) (or log N) over every replica of every value
(OLS, 95 % t interval, df = n - 2, a stratified bootstrap beside it); late values at or below the noise floor
are censored (left out, counted), never logged.  The noise floor of a KE in a window is the energy the numerics
moved there: the largest change of the energy audit KE + PE + W - E_inj within the window (integration error
and float32 bookkeeping), at least ``FLOAT32_FLOOR`` x the member's peak KE.  ``RERUN_REPLICAS`` replicas of
each sweep's slowest member (the largest R, or the largest N) rerun at dt / 2 in float64 check the float32
ensemble: each rerun's late KE must lie in the 95 % prediction interval of the float32 replicas (beyond the chaos
horizon a rerun is a new draw, not the same trajectory).  A plateau is *supported* when the CI of c over
replicas lies above the noise floor and above ``PLATEAU_MARGIN`` x peak KE, *contradicted* when its upper bound
lies below that margin, else inconclusive.
Multiple rows: Holm's adjustment within each model column, and the number of verdicts chance alone could flip.
"""

from __future__ import annotations

import dataclasses
import math

CONFIDENCE = 0.95
LATE_FRACTION = 0.2
SETTLE_FRACTION = 1e-2
TAIL_START = 3.0
MIN_TAIL_RECORDS = 8
FREE_WINDOW = 2.0
FREE_TOLERANCE = 1e-4
PLATEAU_MARGIN = 1e-4
FLOAT32_FLOOR = 1e-7
RERUN_REPLICAS = 2
ENERGY_RISE_MARGIN = 1e-3      # E_mech(t) - E_mech(0) above this x max(KE) counts as created energy
KE_GROWTH_MARGIN = 1e-3        # gravity off: max KE / KE(0) - 1 above this counts as growth
CHECK_FALL_KE = 1e-6           # check 1: final KE below this (the tests' threshold for disks at rest)
CHECK_FALL_OFFSET = 1e-3       # check 1: resting angle within this many d of the wall balance
CHECK_HEAD_ON_TOLERANCE = 0.03  # check 2: each meeting's KE ratio within 3 % of e^2 (dt = 2e-4, unclamped law)
CHECK_FLAT_RATIO = 1e-3        # check 3: zero-momentum strip, KE(end) / max KE below this
COLLISION_TOLERANCE = 5e-3     # Fig. 4: (KE_after - KE_cm) / KE_rel within this of e^2 at the smallest dt
# The mechanism grid (the issue "Find the mistake behind the paper"): two runs "give the same results" when the
# 95 % CI of their late-KE ratio lies inside [1 / EQUIVALENCE_RATIO, EQUIVALENCE_RATIO] (and differ when it lies
# wholly outside); the same rule says whether a plateau changes at dt / 2.
EQUIVALENCE_RATIO = 1.25
# Stationarity at the end of a horizon: the last of STATIONARY_BLOCKS blocks of the run's second half against its
# first, over the peak KE; "stationary" when the CI over replicas lies in +-STATIONARY_MARGIN.
STATIONARY_BLOCKS = 4
STATIONARY_MARGIN = 0.02
SWITCH_ON_MARGIN = 1e-3        # switch-on: rise of KE - KE_rot per disk above this [m g d] counts as growth


@dataclasses.dataclass(frozen=True)
class Grid:
    """The sizes of one reproduction: radii and disk counts, replicas, horizon, time step, readings."""

    name: str
    duration: float
    dt: float
    record_every: int
    replicas: int
    radii: tuple
    n_fixed: int
    radius_fixed: float
    ns: tuple
    area_fraction: float
    band_width: float
    ablations: tuple
    ablation_replicas: int
    gravity_off_radii: tuple
    gravity_off_duration: float
    readings: tuple
    reading_radii: tuple
    reading_ns: tuple
    reading_replicas: int
    reading_duration: float
    check_duration: float
    # The radius protocols of the correct model's sweeps and of the ablations' (RADIUS_PROTOCOLS' keys).
    main_protocols: tuple = ("latitude", "band_width", "area_fraction")
    ablation_protocols: tuple = ("latitude",)
    # Replicas of the dt / 2 and Gear reruns of each model's smallest and largest members (0: none; the
    # mechanism grid's plateau-vs-dt row and the paper's fourth check).
    variant_replicas: int = 0

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt / self.record_every)) * self.record_every

    def signature(self) -> dict:
        """What a study file must match to be reused by a continued run (with the model and the version)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}


# The readings of the paper's ambiguous words (item 7 of the claims issue): name, Params changes, initial speed.
# gamma_w = 0.75 as the wall's dashpot in the contact law: beta = 0.375, omega0 = sqrt(2000), restitution
# exp(-beta pi / sqrt(omega0^2 - beta^2)) = 0.974.
_GAMMA_W_RESTITUTION = math.exp(-0.375 * math.pi / math.sqrt(2000.0 - 0.375**2))
READINGS = {
    "ours": ({}, 1.0),
    "wall dashpot gamma_w = 0.75": ({"wall_restitution": _GAMMA_W_RESTITUTION}, 1.0),
    "wall restitution 0.25": ({"wall_restitution": 0.25}, 1.0),
    "m_e = m / 2": ({"gamma_n": 12.5, "gamma_s": 12.5}, 1.0),
    "clamped normal force": ({"clamp_normal": True}, 1.0),
    "initial speed 0": ({}, 0.0),
    "initial speed 3": ({}, 3.0),
    "latitude 30 deg": ({"latitude": math.radians(30.0)}, 1.0),
    "latitude 60 deg": ({"latitude": math.radians(60.0)}, 1.0),
}

# Quick: what `make reproduce` runs (minutes on 2 cores).  dt = 2e-3 is t_c / 27 (the rule is dt <= t_c / 10).
# Four replicas decide only large effects; the report lists the rows it leaves inconclusive.
# The ablations are left to the standard grid (their fast, unstable members cost twice a correct member).
QUICK = Grid(name="quick", duration=70.0, dt=2e-3, record_every=100, replicas=4, radii=(5.0, 10.0, 20.0),
             n_fixed=100, radius_fixed=10.0, ns=(50, 100, 200), area_fraction=0.1, band_width=2 * 5.0 * math.pi / 4,
             ablations=(), ablation_replicas=0, gravity_off_radii=(5.0, 20.0), gravity_off_duration=20.0,
             readings=("ours", "m_e = m / 2"), reading_radii=(5.0, 20.0), reading_ns=(50, 200), reading_replicas=3,
             reading_duration=60.0, check_duration=20.0)
# Standard: what `sphere-md reproduce` runs (about two hours on 2 cores; resumable across sessions).
# The horizon 200 is about 4.5 settling times of the slowest member (R = 40, N = 100: t_s ~ 40-44, measured
# on 8 replicas at dt = 2e-3 before the grid was fixed).  dt = 2e-3 (t_c / 27) as in the quick grid: the
# dt / 2 float64 reruns of item 3 measure what it changes.
STANDARD = Grid(name="standard", duration=200.0, dt=2e-3, record_every=125, replicas=8,
                radii=(5.0, 10.0, 20.0, 40.0), n_fixed=100, radius_fixed=10.0, ns=(50, 100, 200, 400),
                area_fraction=0.1, band_width=2 * 5.0 * math.pi / 4, ablations=("no-connection", "frame-difference"),
                ablation_replicas=8, gravity_off_radii=(5.0, 10.0, 20.0), gravity_off_duration=40.0,
                readings=tuple(READINGS), reading_radii=(5.0, 20.0), reading_ns=(50, 200), reading_replicas=8,
                reading_duration=100.0, check_duration=40.0)
TINY = Grid(name="tiny", duration=1.0, dt=2e-3, record_every=25, replicas=2, radii=(5.0, 7.0), n_fixed=12,
            radius_fixed=6.0, ns=(6, 12), area_fraction=0.0212, band_width=2 * 5.0 * math.pi / 4,
            ablations=("no-connection",), ablation_replicas=2, gravity_off_radii=(5.0,), gravity_off_duration=1.0,
            readings=("ours",), reading_radii=(5.0, 7.0), reading_ns=(6, 12), reading_replicas=2,
            reading_duration=1.0, check_duration=1.0)
# (the tiny grid's readings and gravity-off runs last as long as its main sweeps, and its area fraction gives the
# area-fraction sweep the N sweep's 6 and 12 disks: members of the same shapes then share one compiled program,
# five fewer to compile in the tests' end-to-end run)
# Mechanism: every ablation of sphere_md.ablations beside the correct model, claim by claim, on the paper's two
# radius protocols and its N sweep (the issue "Find the mistake behind the paper").  6 replicas (the same seeds
# for every model), T = 200 as in the standard grid (4.5 settling times of its slowest correct member; the
# report gives each ablation's own t_s), dt / 2 and Gear reruns of 2 replicas of the smallest and largest members.
MECHANISM = Grid(name="mechanism", duration=200.0, dt=2e-3, record_every=125, replicas=6,
                 radii=(5.0, 10.0, 20.0, 40.0), n_fixed=100, radius_fixed=10.0, ns=(50, 100, 200, 400),
                 area_fraction=0.1, band_width=2 * 5.0 * math.pi / 4,
                 ablations=("radial-to-tangential", "norm-kept-projection", "coordinate-normal",
                            "coordinate-normal-transported", "frame-difference", "no-connection"),
                 ablation_replicas=6, gravity_off_radii=(5.0, 10.0, 20.0), gravity_off_duration=40.0, readings=(),
                 reading_radii=(), reading_ns=(), reading_replicas=0, reading_duration=0.0, check_duration=40.0,
                 main_protocols=("latitude", "band_width"), ablation_protocols=("latitude", "band_width"),
                 variant_replicas=2)
# The horizon study of the three models whose KE still trended (or whose stationarity was undecided) at T = 200
# (docs/results/mechanism.md): the mechanism grid at twice the horizon, with only those ablations beside the
# correct model (same seeds, same members, so a T = 200 member is the first half of its T = 400 twin).
MECHANISM_LONG = dataclasses.replace(
    MECHANISM, name="mechanism-long", duration=400.0,
    ablations=("radial-to-tangential", "coordinate-normal", "coordinate-normal-transported"))
TINY_MECHANISM = Grid(name="tiny-mechanism", duration=1.0, dt=2e-3, record_every=25, replicas=2, radii=(5.0, 8.0),
                      n_fixed=12, radius_fixed=6.0, ns=(6, 12), area_fraction=0.02, band_width=2 * 5.0 * math.pi / 4,
                      ablations=("radial-to-tangential", "norm-kept-projection"), ablation_replicas=2,
                      gravity_off_radii=(5.0,), gravity_off_duration=0.5, readings=(), reading_radii=(),
                      reading_ns=(), reading_replicas=0, reading_duration=0.0, check_duration=1.0,
                      main_protocols=("latitude",), ablation_protocols=("latitude",), variant_replicas=2)
GRIDS = {"quick": QUICK, "standard": STANDARD, "tiny": TINY, "mechanism": MECHANISM,
         "mechanism-long": MECHANISM_LONG, "tiny-mechanism": TINY_MECHANISM}
# The studies whose noise floor is measured (dt / 2 float64 reruns), where a grid does not rerun every main and
# ablation sweep: the quick grid reruns the two sweeps of the paper's own protocols.
# The mechanism grids measure dt with their own dt / 2 variants (float32, the same members), not with these.
# The tiny grid (the tests' end-to-end run) reruns one of them: every path of the rerun code (a float64 child
# process, its noise floor in the report), at the cost of one child (the second cost CI ~20 s for the same code).
RERUN_STUDIES = {"quick": ("radius_latitude", "number"), "tiny": ("radius_latitude",), "mechanism": (),
                 "mechanism-long": (), "tiny-mechanism": ()}


@dataclasses.dataclass(frozen=True)
class Row:
    """One claim row of the report: what the paper says, the quantity that tests it, and the paper's side.

    ``kind``: "trend" (slope of log quantity on log R or log N), "mean" (CI of a mean against a threshold),
    "ratio" (Welch CI of a log ratio), "plateau" (tail fits of the interacting KE).  ``expected``: the sign the
    paper predicts (+1 / -1).  ``trivial`` says which part of the trend the protocol alone makes.
    """

    key: str
    claim: str
    paper: str
    kind: str
    quantity: str
    expected: int
    studies: tuple
    trivial: str = ""
    protocol: str = ""


RADIUS_PROTOCOLS = {
    "latitude": "fixed latitude 45 deg, N fixed (the paper's protocol: N constant)",
    "band_width": "fixed band width, N fixed (ours)",
    "area_fraction": "fixed area fraction, N grows with the band (ours)",
}
NUMBER_PROTOCOL = "fixed R, N varies (the paper's protocol)"
_FALL = "the band widens with R at fixed latitude, so the fall height and the PE released grow with R"

ROWS = (
    Row("grows_gravity_off", "KE grows (gravity off)", "contrarily to flat spaces, this kinetic energy increases",
        "mean", "max KE / KE(0) - 1 on the sphere, gravity off, zero L_z", +1, ("gravity_off_sphere",),
        "none: with gravity off nothing but the contacts can change the KE, and KE <= KE(0) is a theorem of the "
        "correct model", "gravity off (ours: the experiment the paper's words imply)"),
    Row("grows_sphere_vs_strip", "late KE higher on the sphere than on the strip (gravity off)",
        "unlike plane spaces", "ratio", "late KE, sphere / strip of the same area and N", +1,
        ("gravity_off_sphere", "gravity_off_strip"), "", "gravity off, same area and N (ours)"),
    Row("mech_grows", "E_mech grows (gravity on)", "the total kinetic energy ... increases", "mean",
        "max_t [E_mech(t) - E_mech(0)] / max KE, every member of every sweep", +1,
        ("radius_latitude", "radius_band_width", "radius_area_fraction", "number"),
        "KE itself rises while the disks fall (PE -> KE); only a rise of E_mech = KE + PE needs energy creation",
        "all four sweeps"),
    Row("plateau", "stabilises at a nonzero value", "stabilize at a value ... different from zero", "plateau",
        "c of the interacting KE's tail fits (exponential and Haff + c), per member", +1,
        ("radius_latitude", "radius_band_width", "radius_area_fraction", "number"), "", "all four sweeps"),
) + tuple(
    Row(f"peak_vs_radius_{p}", f"maximum KE lower for larger R [{p}]", "for increasing radius ... the maximum of "
        "the kinetic energy is lower", "trend", "peak KE", -1, (f"radius_{p}",),
        _FALL if p == "latitude" else ("N grows with R here, so the total KE grows with R" if p == "area_fraction"
                                       else ""), RADIUS_PROTOCOLS[p])
    for p in RADIUS_PROTOCOLS
) + tuple(
    Row(f"peak_per_release_vs_radius_{p}", f"peak KE / PE released by then, vs R [{p}]", "(ours: the fall removed)",
        "trend", "peak KE / (PE(0) - PE(t_peak))", -1, (f"radius_{p}",), "", RADIUS_PROTOCOLS[p])
    for p in RADIUS_PROTOCOLS
) + (
    Row("peak_vs_n_total", "maximum KE larger for more disks (total)", "for an increasing number of disks the "
        "resulting maximum kinetic energy is larger", "trend", "peak KE", +1, ("number",),
        "the total KE is extensive: it grows like N at equal KE per disk", NUMBER_PROTOCOL),
    Row("peak_vs_n_per_disk", "maximum KE larger for more disks (per disk)", "(the non-trivial reading)", "trend",
        "peak KE / N", +1, ("number",), "", NUMBER_PROTOCOL),
) + tuple(
    Row(f"late_vs_radius_{p}", f"late KE higher for smaller R [{p}]", "this value ... is higher for ... smaller "
        "sphere radii", "trend", "late KE", -1, (f"radius_{p}",), "", RADIUS_PROTOCOLS[p])
    for p in RADIUS_PROTOCOLS
) + (
    Row("late_vs_n_total", "late KE higher for more disks (total)", "higher for larger numbers of disks", "trend",
        "late KE", +1, ("number",), "the total KE is extensive", NUMBER_PROTOCOL),
    Row("late_vs_n_per_disk", "late KE higher for more disks (per disk)", "(the non-trivial reading)", "trend",
        "late KE / N", +1, ("number",), "", NUMBER_PROTOCOL),
)
ROW_KEYS = tuple(row.key for row in ROWS)


def radius_study_name(protocol: str, ablation: str = "none") -> str:
    return f"radius_{protocol}" + ("" if ablation == "none" else f"__{ablation}")


def number_study_name(ablation: str = "none") -> str:
    return "number" + ("" if ablation == "none" else f"__{ablation}")
