"""Integrator cross-validation and the two ablations (issue 3), float64 (conftest enables x64).

Every run below goes through one jitted driver, :func:`_drive`, over states of ``SLOTS`` disk slots (smaller
systems are padded with inactive disks), a fixed number of records and a traced time step and record
interval: so each (integrator, ablation) pair compiles once for the whole file.  The driver records, besides the
energies, the running maximum over *every step* of the largest per-pair dissipative power
(``Interactions.max_pair_power`` of the step's force evaluation), which is how the frame-difference check
looks inside the steps rather than at the records.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sphere_md as sm
from sphere_md.forces import interactions
from sphere_md.integrators import available, get_integrator
from sphere_md.space import to_embedded

SLOTS = 50
RECORDS = 50  # every run length below is a multiple of 50 steps
INTEGRATORS = ("verlet", "gear")


@functools.partial(jax.jit, static_argnames=("integrator",))
def _drive(params, state, dt, record_every, *, integrator):
    """RECORDS records, ``record_every`` steps of ``dt`` apart; returns (final state, records, E(0), KE(0))."""
    integ = get_integrator(integrator)
    dtype = state.theta.dtype
    dt = jnp.asarray(dt, dtype)

    def energies(c, t):
        st = integ.to_state(c, params)
        pos, vel = to_embedded(st.theta, st.phi, st.v_theta, st.v_phi, params.radius, params.flat)
        inter = interactions(pos, vel, st.active, st.diameter, st.mass, params, t)
        return sm.kinetic_energy(st), inter.potential_energy, inter.n_contacts

    def body(_, loop):
        c, work, pmax, pscale, k = loop
        c, info = integ.step(c, params, k * dt, dt)
        inter = info.interactions
        return (c, work + info.dissipated_work - info.injected_work, jnp.maximum(pmax, inter.max_pair_power),
                jnp.maximum(pscale, jnp.abs(inter.dissipated_power)), k + 1)

    def one_record(loop, _):
        loop = jax.lax.fori_loop(0, record_every, body, loop)
        ke, pe, contacts = energies(loop[0], loop[4] * dt)
        return loop, dict(ke=ke, pe=pe, work=loop[1], pmax=loop[2], pscale=loop[3], contacts=contacts)

    zero = jnp.zeros((), dtype)
    carry = integ.init(state, params, zero)
    ke0, pe0, _ = energies(carry, zero)
    loop, records = jax.lax.scan(one_record, (carry, zero, zero, zero, zero), None, length=RECORDS)
    return integ.to_state(loop[0], params), records, ke0 + pe0, ke0


def run(params, state, dt, t_end, integrator):
    """Run to ``t_end`` (a multiple of RECORDS * dt); numpy records plus 'e0', 'ke0', 'final' (a State)."""
    steps = round(t_end / dt)
    assert steps % RECORDS == 0, (t_end, dt)
    final, records, e0, ke0 = _drive(params.astype(jnp.float64), state, dt, steps // RECORDS, integrator=integrator)
    out = {k: np.asarray(v) for k, v in records.items()}
    out.update(e0=float(e0), ke0=float(ke0), final=jax.device_get(final))
    out["residual"] = out["ke"] + out["pe"] + out["work"] - out["e0"]
    return out


def padded(theta, phi, v_theta, v_phi):
    return sm.pad_state(sm.make_state(theta, phi, v_theta, v_phi, dtype=jnp.float64), SLOTS)


def slope(dts, errors):
    return float(np.polyfit(np.log(dts), np.log(errors), 1)[0])


# --- 1 and 3: convergence order on a smooth case, and the energy audit's order there ----------------------

SMOOTH = sm.Params(radius=10.0)  # gravity on; the two disks never touch each other or a wall before T = 2


def smooth_state():
    return padded([math.pi / 2 - 0.5, math.pi / 2 - 0.3], [0.0, 2.0], [0.3, -0.5], [0.8, 0.6])


@pytest.mark.parametrize("integrator,min_order", [("verlet", 1.8), ("gear", 3.0)])
def test_convergence_order_smooth(integrator, min_order):
    """Error at T = 2 vs a reference at dt/16: slope ~2 for Verlet, >= 3 for Gear (measured 2.00 and 3.97)."""
    state, t_end = smooth_state(), 2.0
    dts = np.array([1 / 25, 1 / 50, 1 / 100, 1 / 200])
    ref = run(SMOOTH, state, dts[-1] / 16, t_end, integrator)
    assert np.all(ref["contacts"] == 0)
    theta = np.asarray(ref["final"].theta[:2])
    assert np.all(np.abs(theta - math.pi / 2) < math.pi / 4 - 0.1)  # well inside the band: no wall contact

    def embedded(s):
        n, v = to_embedded(s.theta[:2], s.phi[:2], s.v_theta[:2], s.v_phi[:2], 10.0, False)
        return np.asarray(n) * 10.0, np.asarray(v)

    x_ref, v_ref = embedded(ref["final"])
    errors, audit = [], []
    for dt in dts:
        out = run(SMOOTH, state, dt, t_end, integrator)
        x, v = embedded(out["final"])
        errors.append(np.max(np.linalg.norm(x - x_ref, axis=-1) + np.linalg.norm(v - v_ref, axis=-1)))
        audit.append(np.max(np.abs(out["residual"])))
    order, audit_order = slope(dts, errors), slope(dts, audit)
    print(f"{integrator}: errors {np.array(errors)} order {order:.2f}; audit {np.array(audit)} order {audit_order:.2f}")
    assert order >= min_order
    assert audit_order >= min_order
    if integrator == "verlet":
        assert order < 2.5


# --- 4a: a single free disk off the equator keeps its kinetic energy (not with no-connection) -------------

@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_free_disk_keeps_kinetic_energy(integrator):
    """Gravity off, one disk leaving the equator at 30 degrees: KE constant to 1e-10 unless the connection is dropped.

    Without the connection terms theta' and phi' stay constant, so KE = m R^2 (theta'^2 + sin^2 theta phi'^2) / 2
    changes as soon as theta leaves pi/2 (by ~ 2 % after the disk has climbed 0.1 rad).
    """
    params = sm.Params(radius=10.0, gravity=0.0)
    angle = math.radians(30.0)
    state = padded([math.pi / 2], [1.0], [math.sin(angle)], [math.cos(angle)])
    changes = {}
    for ablation in ("none", "no-connection"):
        out = run(params.replace(ablation=ablation), state, 1e-3, 2.0, integrator)
        changes[ablation] = np.max(np.abs(out["ke"] / out["ke0"] - 1.0))
    print(f"{integrator}: relative KE change, correct {changes['none']:.2e}, no-connection {changes['no-connection']:.2e}")
    assert changes["none"] < 1e-10
    assert changes["no-connection"] > 1e-3


# --- 4b and 3: conservative run, energy error vs dt, for the correct schemes and the no-connection ablation --

CONSERVATIVE = sm.Params(radius=10.0, gamma_n=0.0, gamma_s=0.0, mu=0.0, wall_restitution=1.0)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_no_connection_is_a_model_error(integrator):
    """N = 40, R = 10, T = 5, quartering dt: the correct scheme's energy error falls >= 8x, the ablation's < 2x.

    The energy error is the RMS over the 50 records of E(t) - E(0) (dissipation off, elastic walls).  Each
    contact onset (a kink of the linear spring) leaves an O(dt^2) error whose size depends on where in a step
    the onset falls, so the error wanders from collision to collision; the RMS over the run is steadier than
    the maximum over 50 instants.  Measured ratios (2e-3 -> 5e-4), seeds 0-3: Verlet 26, 12, 19, 41; Gear 33,
    10, 18, 33 (seed 0 is tested).  The ablation's error is ~ 10 (out of E ~ 700) and independent of dt.
    """
    state = sm.pad_state(sm.random_state(CONSERVATIVE, 40, seed=0, dtype=jnp.float64), SLOTS)
    t_end, dts = 5.0, (2e-3, 5e-4)
    errors, max_errors, max_ke = {}, {}, {}
    for ablation in ("none", "no-connection"):
        params = CONSERVATIVE.replace(ablation=ablation)
        outs = [run(params, state, dt, t_end, integrator) for dt in dts]
        errors[ablation] = [float(np.sqrt(np.mean(o["residual"] ** 2))) for o in outs]
        max_errors[ablation] = [float(np.max(np.abs(o["residual"]))) for o in outs]
        max_ke[ablation] = np.max(outs[-1]["ke"])
        assert all(np.all(o["work"] == 0.0) for o in outs)
    correct, ablated = errors["none"], errors["no-connection"]
    print(f"{integrator}: RMS(E-E0) correct {correct} (ratio {correct[0] / correct[1]:.1f}), "
          f"no-connection {ablated} (ratio {ablated[0] / ablated[1]:.2f}), max KE {max_ke['none']:.1f}, "
          f"max|E-E0| correct {max_errors['none']}")
    assert max_ke["none"] > 5 * outs[0]["ke0"]  # the disks fall: the run is not trivially quiet
    assert correct[0] / correct[1] >= 8.0
    assert 0.5 < ablated[0] / ablated[1] < 2.0
    assert ablated[1] > 100 * correct[1]
    # The core issue's conservative audit: max |E - E0| <= 1e-3 max KE (at the finer step).
    assert max_errors["none"][1] <= 1e-3 * max_ke["none"]


# --- 3: the energy audit with contacts and all dissipation on -------------------------------------------

DEFAULTS = sm.Params(radius=10.0)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_energy_audit_dissipative(integrator):
    """N = 50, R = 10, paper defaults, T = 2: |E + W - E0| <= 1e-3 (KE0 + W_end), W non-decreasing, order >= 0.9.

    The bound is the core issue's (there N = 100, T = 10: see experiments/integrators_and_ablations.py for the
    full-size audit of both integrators).  The order is the slope of max |E + W - E0| over dt = 1e-3, 5e-4,
    2.5e-4; the dashpot force jumps at contact onset (unclamped law), which limits any multistep method:
    measured 1.99 (Verlet) and 2.40 (Gear; Gear's residual is 5-10x smaller).
    """
    state = sm.random_state(DEFAULTS, SLOTS, seed=1, dtype=jnp.float64)
    dts = np.array([1e-3, 5e-4, 2.5e-4])
    audit = []
    for dt in dts:
        out = run(DEFAULTS, state, dt, 2.0, integrator)
        assert out["contacts"].max() > 0
        residual = np.max(np.abs(out["residual"]))
        bound = 1e-3 * (out["ke0"] + out["work"][-1])
        print(f"{integrator} dt = {dt:g}: max |E + W - E0| = {residual:.2e} (bound {bound:.2e}), "
              f"W_end = {out['work'][-1]:.2f}")
        assert residual <= bound
        assert out["work"][-1] > 0.1 * out["ke0"]  # dissipation is really on
        assert np.all(np.diff(np.concatenate([[0.0], out["work"]])) >= 0.0)
        audit.append(residual)
    order = slope(dts, audit)
    print(f"{integrator}: audit residual with contacts {np.array(audit)}, order {order:.2f}")
    assert order >= 0.9


# --- 2: agreement of the two integrators --------------------------------------------------------------------

def test_integrators_agree_on_kinetic_energy():
    """N = 50, R = 10, all forces on, dt = 1e-4: KE(t) of Verlet and Gear agree to 1e-3 (relative) up to t = 2."""
    state = sm.random_state(DEFAULTS, SLOTS, seed=2, dtype=jnp.float64)
    ke = {name: run(DEFAULTS, state, 1e-4, 2.0, name)["ke"] for name in INTEGRATORS}
    difference = np.max(np.abs(ke["gear"] - ke["verlet"]) / ke["verlet"])
    print(f"max relative KE difference over t <= 2: {difference:.2e}")
    assert difference < 1e-3


# --- 4c: frame-difference: some pair's dissipative force does positive work ------------------------------

@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_frame_difference_does_positive_work(integrator):
    """Dense dissipative run (R = 3): max per-pair dissipative power > 0 in some step; never with the correct law."""
    params = sm.Params(radius=3.0)
    state = sm.random_state(params, SLOTS, seed=3, dtype=jnp.float64)
    result = {}
    for ablation in ("none", "frame-difference"):
        out = run(params.replace(ablation=ablation), state, 1e-3, 1.0, integrator)
        result[ablation] = (out["pmax"][-1], out["pscale"][-1])
    (correct, scale), (ablated, _) = result["none"], result["frame-difference"]
    print(f"{integrator}: max pair power / max dissipated power: correct {correct / scale:.1e}, "
          f"frame-difference {ablated / scale:.1e}")
    assert correct <= 1e-12 * scale
    assert ablated > 1e-6 * scale


# --- the public entry points ---------------------------------------------------------------------------------

def test_simulate_runs_gear():
    """``simulate(..., integrator='gear')`` works and agrees with the driver's bookkeeping."""
    assert {"gear", "verlet"} <= set(available())
    state = smooth_state()
    result = sm.simulate(SMOOTH.astype(jnp.float64), state, steps=50, dt=1e-2, record_every=1, integrator="gear")
    assert result.status == "complete"
    out = run(SMOOTH, state, 1e-2, 0.5, "gear")
    np.testing.assert_allclose(result.series["kinetic_energy"][1:], out["ke"], rtol=1e-12)
    np.testing.assert_allclose(result.final_state.theta, out["final"].theta, rtol=1e-12)
