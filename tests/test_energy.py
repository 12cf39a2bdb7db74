"""Energy conservation, the energy audit and L_z conservation (issue 2, items 1, 2 and 4), CI-sized.

R = 10, float64, dt as the issue states, but N = 50 instead of 100 and T = 5 (conservative, dt = 1e-3) or
T = 4 (audit, dt = 5e-4) instead of 20 000 steps: by then the disks have fallen (KE several times KE(0))
and collided, which is what a wrong integrator or a non-dissipative law gets wrong.  The full-size runs
(N = 100, 20 000 steps; orders over 8 seeds) are experiments/validation/energy_conservation.py and
energy_audit.py, their numbers in docs/results/core.md.  Every run here has N = 50, records every 20 steps
and goes in chunks of 50 records, so they all share one compiled program (Params leaves are traced).

Order of convergence: the error at dt = 2e-3, 1e-3, 5e-4 over T = 2 (short enough that the runs stay
together: the disks collide, and the trajectories of different dt part after T ~ 3.5), as the least-squares
slope of log(error) vs log(dt).  The records are every 20 steps at every dt, so smaller dt is sampled more
finely: that can only raise its measured maximum, never flatter the slope.  The dt = 1e-3 member is the
first 2 time units of the conservative T = 5 run, the dt = 5e-4 member those of the audit's T = 4 run.
"""

import jax.numpy as jnp
import numpy as np
import pytest

import sphere_md as sm

N, RADIUS, RECORD_EVERY, CHUNK_STEPS = 50, 10.0, 20, 1000
HORIZON, DURATION, AUDIT_DURATION, AUDIT_DT = 2.0, 5.0, 4.0, 5e-4
DTS = np.array([2e-3, 1e-3, 5e-4])

CONSERVATIVE = sm.Params(radius=RADIUS, gamma_n=0.0, gamma_s=0.0, mu=0.0, wall_restitution=1.0)
PAPER = sm.Params(radius=RADIUS)
NO_SHEAR = sm.Params(radius=RADIUS, gamma_s=0.0, mu=0.0)  # gamma_n = 25, walls 0.75: L_z must be conserved


def _run(params, dt, steps, seed=0):
    state = sm.random_state(params, N, seed=seed, dtype=jnp.float64)
    result = sm.simulate(params, state, steps=steps, dt=dt, record_every=RECORD_EVERY, chunk_steps=CHUNK_STEPS)
    assert result.status == "complete", result.status
    return result.series


def _audit_residual(series, horizon=None):
    """max_t |E(t) + W(t) - E(0)| over t <= horizon (W = 0 for a conservative run)."""
    keep = slice(None) if horizon is None else series["time"] <= horizon + 1e-9
    e = series["total_energy"][keep] + series["dissipated_energy"][keep]
    return np.max(np.abs(e - e[0]))


def _slope(dts, errors):
    return np.polyfit(np.log(dts), np.log(errors), 1)[0]


@pytest.fixture(scope="module")
def conservative_run():
    return _run(CONSERVATIVE, 1e-3, int(round(DURATION / 1e-3)))


@pytest.fixture(scope="module")
def paper_run():
    return _run(PAPER, AUDIT_DT, int(round(AUDIT_DURATION / AUDIT_DT)))


def _order(params, known: dict):
    """Residuals over t <= HORIZON at DTS (``known``: {dt: series} of runs already made) and their slope."""
    errors = [_audit_residual(known[dt], HORIZON) if dt in known else
              _audit_residual(_run(params, dt, int(round(HORIZON / dt))), HORIZON) for dt in DTS]
    return errors, _slope(DTS, errors)


def test_energy_conservation(conservative_run):
    """Issue item 1: max |E(t) - E(0)| <= 1e-3 max KE(t), R = 10, dt = 1e-3 (N = 50, T = 5 here)."""
    s = conservative_run
    ke_max = s["kinetic_energy"].max()
    error = _audit_residual(s)
    print(f"conservative: max|E - E0| = {error:.4g}, max KE = {ke_max:.4g}, ratio = {error / ke_max:.3g}")
    assert ke_max > 3 * s["kinetic_energy"][0]  # the disks fell: the check is not a trivial one
    assert np.count_nonzero(s["n_contacts"]) >= 10  # collisions happened (in at least 10 records)
    assert np.all(s["dissipated_energy"] == 0.0)
    assert error <= 1e-3 * ke_max


def test_energy_conservation_is_second_order(conservative_run):
    errors, slope = _order(CONSERVATIVE, {1e-3: conservative_run})
    print(f"conservative errors over T = {HORIZON}: {errors}, slope {slope:.3f}")
    assert slope >= 1.8


def test_energy_audit(paper_run):
    """Issue item 2: |E + W - E0| <= 1e-3 (KE0 + W_end), W non-decreasing, every pair's dissipation <= 0.

    The issue's 20 000 steps at N = 100 are the full-size script; here N = 50, T = 4."""
    s = paper_run
    w = s["dissipated_energy"]
    budget = s["kinetic_energy"][0] + w[-1]
    residual = _audit_residual(s)
    print(f"audit: max|E + W - E0| = {residual:.4g}, KE0 + W_end = {budget:.4g}, ratio = {residual / budget:.3g}")
    assert w[-1] > 0.5 * s["kinetic_energy"][0]  # much was dissipated: the audit is not trivial
    assert residual <= 1e-3 * budget
    assert np.all(np.diff(w) >= 0.0)
    assert np.all(s["max_pair_power"] <= 1e-12)
    # and mechanical energy never rises (beyond the integration error of the audit)
    assert np.all(np.diff(s["total_energy"]) <= 1e-3 * budget / 100)


def test_energy_audit_is_second_order(paper_run):
    """A first-order residual would mean the dashpots see a first-order velocity (physics.md section 4)."""
    errors, slope = _order(PAPER, {AUDIT_DT: paper_run})
    print(f"audit residuals over T = {HORIZON}: {errors}, slope {slope:.3f}")
    assert slope >= 1.8


def test_angular_momentum_conserved_without_shear():
    """Issue item 4: L_z conserved to 1e-9 relative with mu = gamma_s = 0 (gamma_n = 25, walls 0.75)."""
    s = _run(NO_SHEAR, 1e-3, 3000)
    lz = s["angular_momentum_z"]
    drift = np.max(np.abs(lz - lz[0])) / abs(lz[0])
    print(f"L_z(0) = {lz[0]:.6g}, max relative change {drift:.3g}, W_end = {s['dissipated_energy'][-1]:.4g}")
    assert abs(lz[0]) > 10
    assert np.count_nonzero(s["n_contacts"]) >= 10 and s["dissipated_energy"][-1] > 10  # collisions, wall impacts
    assert drift <= 1e-9


def test_angular_momentum_changes_with_shear(paper_run):
    """Negative control for the test above: with shear (and no disk spin) L_z is not conserved."""
    lz = paper_run["angular_momentum_z"]
    assert np.max(np.abs(lz - lz[0])) / abs(lz[0]) > 1e-4
