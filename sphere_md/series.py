"""The one table of what a run records: each series' name in the run loop's records, its variable in a file, its
units and its long name (contract.md names).  The run loop (:mod:`sphere_md.run_loop`), the files
(:mod:`sphere_md.io`, :mod:`sphere_md.sweeps`), the resumes (:mod:`sphere_md.cli.run`, :mod:`sphere_md.sweeps`) and
``sphere-md info`` read it, so a new series is one row here plus the line of the run loop that computes it.
"""

from __future__ import annotations

from typing import NamedTuple


class Series(NamedTuple):
    """One recorded series: ``name`` (the run loop's record key), ``variable`` (the file's), units, long name."""

    name: str
    variable: str
    units: str
    long_name: str


#: Recorded by every run, in this order (per record: one value per run or member).
ALWAYS = (
    Series("kinetic_energy", "kinetic_energy", "m g d", "sum of m v^2 / 2 over the disks (translation)"),
    Series("potential_energy", "potential_energy", "m g d", "gravity + elastic contact + elastic wall energy"),
    Series("total_energy", "total_energy", "m g d", "kinetic + potential"),
    Series("dissipated_energy", "dissipated_energy", "m g d", "work removed by all dissipative forces since t = 0"),
    Series("n_contacts", "n_contacts", "1", "number of disk-disk contacts"),
    Series("angular_momentum_z", "angular_momentum_z", "m d sqrt(g d)", "L_z = sum m (x v)_z (on the strip: P_x)"),
    Series("kinetic_energy_rotation", "kinetic_energy_rotation", "m g d",
           "L_z^2 / (2 sum m rho^2): KE of the rigid rotation about z"),
    Series("injected_energy", "injected_energy", "m g d",
           "work done by the driven wall and energy put in by an ablation since t = 0"),
    Series("ablation_energy", "ablation_energy", "m g d",
           "the ablation's part of injected_energy: its extra force work and the KE of its velocity rewrites "
           "(sphere_md.ablations)"),
)

#: The pair-power monitor, recorded by every run after ALWAYS.
PAIR_POWER = Series("max_pair_power", "max_pair_dissipative_power", "m g sqrt(g d)",
                    "max over pairs of the power of the pair's dissipative forces at the record (> 0: a law that is "
                    "not purely dissipative)")

#: With spin (``Params(spin=True)``): total_energy includes it.
SPIN = Series("kinetic_energy_spin", "kinetic_energy_spin", "m g d", "spin kinetic energy sum I omega^2 / 2")

#: With ``trajectory=True``: per disk, over (time, particle).
TRAJECTORY = (
    Series("trajectory_theta", "trajectory_theta", "rad", "polar angle of every disk at each record"),
    Series("trajectory_phi", "trajectory_phi", "rad", "longitude of every disk at each record"),
    Series("trajectory_v_theta", "trajectory_v_theta", "sqrt(g d)", "velocity along e_theta at each record"),
    Series("trajectory_v_phi", "trajectory_v_phi", "sqrt(g d)", "velocity along e_phi at each record"),
)

_BY_NAME = {s.name: s for s in (*ALWAYS, PAIR_POWER, SPIN, *TRAJECTORY)}


def variable_of(name: str) -> str:
    """The file variable of the record ``name`` (a surface's own series keep their name)."""
    series = _BY_NAME.get(name)
    return name if series is None else series.variable


def labels() -> dict:
    """{file variable: (units, long name)} of every series of the table."""
    return {s.variable: (s.units, s.long_name) for s in _BY_NAME.values()}
