"""The LAMMPS cross-check (issue 9, experiments/lammps_crosscheck.py) and the ``verlet-half`` integrator it uses.

The LAMMPS test needs an interpreter with the ``lammps`` and ``mpich`` wheels (the ``bench`` extra; found as
in the experiment: $LAMMPS_PYTHON, else /tmp/lmpenv/bin/python, else this interpreter) and is skipped, with the
reason, without one.  The ``verlet-half`` tests need nothing beyond sphere_md.  Float64 (conftest enables x64).
"""

import functools
import importlib.util
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sphere_md.forces import interactions
from sphere_md.integrators import available, get_integrator
from sphere_md.observables import kinetic_energy
from sphere_md.simulation import simulate
from sphere_md.space import to_embedded
from sphere_md.state import make_state

_PATH = Path(__file__).resolve().parents[1] / "experiments" / "lammps_crosscheck.py"
_SPEC = importlib.util.spec_from_file_location("lammps_crosscheck", _PATH)
xc = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(xc)

RADIUS = 4.0  # strip length 8 pi, half width pi (latitude 45 degrees)


def strip_state(x, y, vx, vy):
    """A float64 State on the strip of radius RADIUS from (x, y) positions and (v_x, v_y) velocities."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    return make_state(np.pi / 2 - y / RADIUS, x / RADIUS, -np.asarray(vy, float), np.asarray(vx, float),
                      dtype=jnp.float64)


def few_disks():
    """Seven disks that all touch something within 0.1 time units: two head-on pairs (one oblique, so the shear
    force works, capped by mu |F_n|), a disk hitting the bottom wall, one hitting the top wall, and a third disk
    running into the first pair."""
    hw = RADIUS * math.pi / 4
    return strip_state([2.0, 3.1, 10.0, 11.05, 16.0, 20.0, 4.2],
                       [0.0, 0.2, -1.0, -1.1, -hw + 0.55, hw - 0.52, 0.9],
                       [1.5, -1.5, 2.0, -1.0, 0.7, -0.3, -2.0],
                       [0.0, 0.3, 0.5, 0.0, -1.5, 1.0, -1.0])


@pytest.fixture(scope="module")
def lammps_python():
    env, why = xc.lammps_env(xc.DEFAULT_LAMMPS_PYTHON)
    if env is None:
        pytest.skip(f"LAMMPS not available: {why}")
    return xc.DEFAULT_LAMMPS_PYTHON


@pytest.mark.parametrize("model", [dict(), dict(clamp_normal=True), dict(drive_amplitude=0.25, drive_frequency=2.0)],
                         ids=["paper-unclamped", "clamped-limit_damping", "driven-wiggle"])
def test_lammps_agrees_to_1e6(lammps_python, model):
    """LAMMPS gran/hooke (fix nve, m_eff-doubled gammas) and sphere_md's verlet-half on the strip: KE(t) every
    0.01 and the positions agree to 1e-6 over 0.1 time units, with contacts, friction and both walls active
    (the paper's unclamped law, the clamped one = LAMMPS's limit_damping, and a vibrating bottom wall)."""
    params = xc.strip_params(RADIUS, 45.0, **model)
    state = few_disks()
    steps, every = xc.steps_of(0.1, 1e-4, 0.01)
    lmp = xc.run_lammps(params, state, 1e-4, steps, every, lammps_python)
    smd = xc.run_sphere_md(params, state, 1e-4, steps, every, "verlet-half")
    assert np.max(smd["contacts"]) >= 2, "the case must exercise disk-disk contacts"
    assert lmp["ke"][-1] < 0.9 * lmp["ke"][0], "the case must dissipate"
    c = xc.compare(smd, lmp, 2 * math.pi * RADIUS)
    assert c["max_rel_ke"] < 1e-6, c
    assert c["max_pos"] < 1e-6, c
    # ... and the default verlet differs by O(dt) (the dashpot velocity), which is why verlet-half exists.
    c_default = xc.compare(xc.run_sphere_md(params, state, 1e-4, steps, every, "verlet"), lmp, 2 * math.pi * RADIUS)
    assert c_default["max_rel_ke"] > 10 * c["max_rel_ke"]


# --- verlet-half without LAMMPS ---------------------------------------------------------------------------

RECORDS = 100


@functools.partial(jax.jit, static_argnames=("integrator",))
def trajectory(params, state, dt, steps_per_record, *, integrator):
    """RECORDS records of ``steps_per_record`` steps (dt and the count traced: one compilation per integrator
    and model choice): (final state, KE (RECORDS + 1,), total energy (RECORDS + 1,))."""
    integ = get_integrator(integrator)
    dt = jnp.asarray(dt, state.theta.dtype)

    def energies(c, t):
        st = integ.to_state(c, params)
        pos, vel = to_embedded(st.theta, st.phi, st.v_theta, st.v_phi, params.radius, params.flat)
        pe = interactions(pos, vel, st.active, st.diameter, st.mass, params, t).potential_energy
        return jnp.stack([kinetic_energy(st), kinetic_energy(st) + pe])

    def advance(_, loop):
        c, k = loop
        return integ.step(c, params, k * dt, dt)[0], k + 1

    def record(loop, _):
        loop = jax.lax.fori_loop(0, steps_per_record, advance, loop)
        return loop, energies(loop[0], loop[1] * dt)

    start = integ.init(state, params, jnp.zeros((), dt.dtype))
    (final, _), series = jax.lax.scan(record, (start, 0), None, length=RECORDS)
    series = jnp.concatenate([energies(start, 0.0)[None], series])
    return integ.to_state(final, params), series[:, 0], series[:, 1]


def conservative():
    """The strip without any dissipation: no dashpots, no friction, elastic walls."""
    return xc.strip_params(RADIUS, 45.0, gamma_n=0.0, gamma_s=0.0, mu=0.0, wall_restitution=1.0)


def per_record(duration, dt):
    return int(round(duration / dt / RECORDS))


def test_verlet_half_is_registered_and_runs_through_simulate():
    assert "verlet-half" in available()
    r = simulate(xc.strip_params(RADIUS, 45.0), few_disks(), steps=200, dt=1e-4, record_every=100,
                 integrator="verlet-half", pairs="all")
    assert r.status == "complete" and r.options["integrator"] == "verlet-half"


def test_verlet_half_equals_verlet_without_damping():
    """With no velocity-dependent force the two schemes are the same map: same positions, same KE."""
    params, state = conservative(), few_disks()
    a = trajectory(params, state, 1e-3, per_record(0.5, 1e-3), integrator="verlet-half")
    b = trajectory(params, state, 1e-3, per_record(0.5, 1e-3), integrator="verlet")
    np.testing.assert_allclose(a[1], b[1], rtol=1e-13)
    for field in ("theta", "phi", "v_theta", "v_phi"):
        np.testing.assert_allclose(getattr(a[0], field), getattr(b[0], field), rtol=0, atol=1e-13)
    assert np.max(np.abs(a[1] - a[1][0])) > 0.1, "the disks must collide (KE changes)"


def test_verlet_half_conserves_energy_to_second_order():
    """Conservative strip (springs, walls, gravity): max |E(t) - E(0)| over the records falls by more than the
    factor 2 of a first-order scheme at every halving of dt (about 4: the contacts' kinks make it uneven)."""
    params, state = conservative(), few_disks()
    dts = (1e-3, 5e-4, 2.5e-4, 1.25e-4)
    errors = []
    for dt in dts:
        energy = trajectory(params, state, dt, per_record(0.5, dt), integrator="verlet-half")[2]
        errors.append(float(jnp.max(jnp.abs(energy - energy[0]))))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    order = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert np.all(ratios > 2.5) and order > 1.5, (errors, ratios, order)


def test_verlet_half_is_first_order_in_the_dashpots():
    """With the dashpots on, verlet-half and verlet differ, by O(dt): the KE difference halves with dt."""
    params, state = xc.strip_params(RADIUS, 45.0), few_disks()
    dts = (1e-4, 5e-5, 2.5e-5)
    diffs = []
    for dt in dts:
        a = trajectory(params, state, dt, per_record(0.1, dt), integrator="verlet-half")[1]
        b = trajectory(params, state, dt, per_record(0.1, dt), integrator="verlet")[1]
        diffs.append(float(jnp.max(jnp.abs(a - b))))
    order = np.polyfit(np.log(dts), np.log(diffs), 1)[0]
    assert diffs[-1] > 1e-6 and 0.8 < order < 1.2, (diffs, order)
