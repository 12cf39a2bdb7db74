"""The ablations of physics.md section 3 (sphere_md.ablations): each law against an independent construction, and
the energy audit KE + PE + W - E_inj = const closing for every ablation through the integrators that carry it.

The full-size audit the mechanism issue names (N = 100, R = 6, t = 10, dt = 5e-4 and 2.5e-4) is
experiments/paper_mechanism.py's table (docs/results/mechanism.md); here the same audit runs small.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sphere_md.ablations import CHORD, chord_kick
from sphere_md.forces import all_pairs, interactions
from sphere_md.initial import pad_state, random_state
from sphere_md.params import ABLATIONS, Params
from sphere_md.simulation import simulate
from sphere_md.space import frame_of, pair_geometry, spherical_frame
from sphere_md.state import make_state
from sphere_md.validation import InputError, check_ablation_integrator, validate_params

jax.config.update("jax_enable_x64", True)


def _pair(theta, phi, v_theta, v_phi, radius=4.0):
    n, e_theta, e_phi = spherical_frame(jnp.asarray(theta), jnp.asarray(phi))
    vel = jnp.asarray(v_theta)[:, None] * e_theta + jnp.asarray(v_phi)[:, None] * e_phi
    return n, vel, radius


def test_chord_family_force_is_the_chord_decomposed():
    """radial-to-tangential: the force on i is the tangent part of -F_n c_ij with c_ij = (x_j - x_i) / |x_j - x_i|
    built in 3D here, and the radial load its radial part F_n sin(s / 2R) (the correct F_n at the same state)."""
    n, vel, radius = _pair([1.0, 1.0 + 0.9 / 4.0], [0.3, 0.32], [0.4, -0.5], [0.2, 0.1])
    active = jnp.ones(2, bool)
    ones = jnp.ones(2)
    correct = Params(radius=radius, mu=0.0, gamma_s=0.0, gravity=0.0)
    chord = correct.replace(ablation="radial-to-tangential")
    f_correct = interactions(n, vel, active, ones, ones, correct, 0.0)
    f_chord = interactions(n, vel, active, ones, ones, chord, 0.0)
    s = pair_geometry(n[0], n[1], radius, False)[0]
    f_n = float(jnp.linalg.norm(f_correct.force[0]))      # the correct force is -F_n t_ij on i
    assert f_n > 1.0
    c = (n[1] - n[0]) / jnp.linalg.norm(n[1] - n[0])
    for k, sign in ((0, -1.0), (1, 1.0)):
        chord_3d = sign * f_n * c
        np.testing.assert_allclose(f_chord.force[k], chord_3d - jnp.dot(chord_3d, n[k]) * n[k], rtol=1e-10,
                                   atol=1e-12)
        np.testing.assert_allclose(f_chord.radial_load[k], jnp.dot(chord_3d, n[k]), rtol=1e-10)
    assert float(f_chord.radial_load[0]) == pytest.approx(f_n * float(jnp.sin(s / (2 * radius))), rel=1e-10)
    # the audit's terms stay the correct model's
    assert float(f_chord.dissipated_power) == pytest.approx(float(f_correct.dissipated_power), rel=1e-12)
    assert float(f_chord.potential_energy) == pytest.approx(float(f_correct.potential_energy), rel=1e-12)
    power = float(jnp.sum((f_chord.force - f_correct.force) * vel))
    assert float(f_chord.ablation_power) == pytest.approx(power, rel=1e-10)


def test_coordinate_normal_is_exact_along_the_equator_and_wrong_off_it():
    """On the equator along the parallel the paper's (d theta, d phi) normal is the geodesic one: the ablation
    equals the correct law.  On a pair along a parallel at 45 deg latitude the two forces are not opposite
    (their sum, once transported, is not zero): that is what injects energy."""
    for ablation in ("coordinate-normal", "coordinate-normal-transported"):
        p = Params(radius=5.0, ablation=ablation, gravity=0.0)
        equator = _pair([np.pi / 2, np.pi / 2], [0.0, 0.18], [0.1, -0.2], [0.5, -0.4], 5.0)
        pos, vel, _ = equator
        args = (jnp.ones(2, bool), jnp.ones(2), jnp.ones(2))
        out_ablation = all_pairs(pos, vel, *args, p, frame_of(pos))
        out_correct = all_pairs(pos, vel, *args, p.replace(ablation="none"))
        np.testing.assert_allclose(out_ablation[0], out_correct[0], rtol=1e-9, atol=1e-12)
        assert abs(float(out_ablation[6][0])) < 1e-9
        theta = np.pi / 4
        pos, vel, _ = _pair([theta, theta], [0.0, 0.9 / (5.0 * np.sin(theta))], [0.0, 0.0], [0.3, -0.3], 5.0)
        out = all_pairs(pos, vel, *args, p, frame_of(pos))
        force = np.asarray(out[0])
        correct = np.asarray(all_pairs(pos, vel, *args, p.replace(ablation="none"))[0])
        assert np.linalg.norm(force - correct) > 1e-3 * np.linalg.norm(correct)
        assert np.linalg.norm(force[0] + force[1]) > 1e-3 * np.linalg.norm(force[0])


def test_chord_kick_adds_the_stated_energy():
    """v <- w + |rho| w/|w| and v <- sqrt(|w|^2 + rho^2) w/|w|; the KE it reports is the KE it adds; w = 0 and
    inactive disks are left alone."""
    vel = jnp.array([[0.3, -0.4, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    load = jnp.array([2.0, 5.0, -3.0])
    mass = jnp.array([1.0, 1.0, 2.0])
    active = jnp.array([True, True, False])
    for ablation in CHORD:
        new, gained = chord_kick(vel, load, mass, active, 0.01, ablation)
        speed = np.linalg.norm(np.asarray(new), axis=-1)
        expect = 0.5 + 0.02 if ablation == "radial-to-tangential" else np.hypot(0.5, 0.02)
        assert speed[0] == pytest.approx(expect, rel=1e-12)
        np.testing.assert_array_equal(np.asarray(new[1:]), np.asarray(vel[1:]))
        ke = 0.5 * np.sum(np.asarray(mass)[:, None] * (np.asarray(new) ** 2 - np.asarray(vel) ** 2))
        assert float(gained) == pytest.approx(ke, rel=1e-12)


def test_refusals():
    """norm-kept-projection has no continuous-time form: Gear refuses it (one line); no ablation with spin."""
    with pytest.raises(InputError, match="verlet"):
        check_ablation_integrator("norm-kept-projection", "gear")
    check_ablation_integrator("norm-kept-projection", "verlet")
    check_ablation_integrator("radial-to-tangential", "gear")
    with pytest.raises(InputError, match="spin"):
        validate_params(Params(ablation="radial-to-tangential", spin=True))
    p = Params(radius=5.0, ablation="norm-kept-projection")
    with pytest.raises(ValueError, match="Gear cannot carry"):
        simulate(p, random_state(p, 4, seed=0, dtype=np.float64), steps=10, dt=1e-3, record_every=10,
                 integrator="gear")


# Every run of this file with N_SLOTS disk slots records every RECORD_EVERY steps in chunks of CHUNK_STEPS, so the
# audit at dt and at dt / 2 and the head-on pair (padded to N_SLOTS) run one compiled program per ablation and
# integrator (dt, the radius and gravity are traced; a test's time here is its compilation).
N_SLOTS, RECORD_EVERY, CHUNK_STEPS = 24, 100, 2000


def _audit(params, integrator, dt, n=N_SLOTS, duration=2.0):
    state = random_state(params, n, seed=1, dtype=np.float64)
    steps = int(round(duration / dt))
    result = simulate(params, state, steps=steps, dt=dt, record_every=RECORD_EVERY, chunk_steps=CHUNK_STEPS,
                      integrator=integrator)
    s = result.series
    audit = s["total_energy"] + s["dissipated_energy"] - s["injected_energy"]
    scale = np.max(s["kinetic_energy"]) + s["dissipated_energy"][-1] + np.max(np.abs(s["injected_energy"]))
    assert result.status == "complete"
    np.testing.assert_allclose(s["injected_energy"], s["ablation_energy"], rtol=1e-12, atol=1e-12)   # no drive
    return np.max(np.abs(audit - audit[0])), scale, s["ablation_energy"]


# Gear: the two ablations with a Gear-specific term (the no-connection power, the chord thrust); its pair-law
# ablations go through the same forces as Verlet's.
CASES = [(a, "verlet") for a in ABLATIONS] + [(a, "gear") for a in ("no-connection", "radial-to-tangential")]


@pytest.mark.parametrize("ablation,integrator", CASES)
def test_energy_audit_closes_with_the_injected_energy(ablation, integrator):
    """KE + PE + W - E_inj stays constant to 1e-3 of (max KE + W + |E_inj|) and its residual falls about 4x when
    dt halves (a missing term would leave a residual that does not shrink); E_inj is zero exactly when the
    ablation is off.  R = 4 (the ablations grow with d / R), 24 disks falling under gravity, float64."""
    params = Params(radius=4.0, latitude=np.radians(45.0), ablation=ablation)
    residuals = []
    for dt in (1e-3, 5e-4):
        residual, scale, injected = _audit(params, integrator, dt)
        assert residual <= 1e-3 * scale
        residuals.append(residual)
        if ablation == "none":
            assert np.all(injected == 0.0)
        else:
            assert np.max(np.abs(injected)) > 1e-6 * scale
    assert residuals[0] / residuals[1] > (2.8 if integrator == "verlet" else 2.0)


def test_every_per_end_ablation_runs_on_the_neighbor_list_like_all_pairs():
    """The same run (60 disks, float64) with the all-pairs loop and with the neighbor list gives the same series,
    ablation energy included, for the coordinate-normal family, whose overlap test needs the list's wider reach
    (every per-end law's pair loop, the chord family's too, is compared with all pairs in tests/test_neighbors.py;
    the chord family's energy audit runs in test_energy_audit_closes_with_the_injected_energy)."""
    for ablation in ("coordinate-normal-transported",):
        params = Params(radius=5.0, ablation=ablation)
        state = random_state(params, 60, seed=2, dtype=np.float64)
        runs = [simulate(params, state, steps=400, dt=1e-3, record_every=100, pairs=pairs).series
                for pairs in ("all", "neighbor")]
        for name in ("kinetic_energy", "dissipated_energy", "ablation_energy"):
            np.testing.assert_allclose(runs[0][name], runs[1][name], rtol=1e-8, atol=1e-10)


def test_head_on_state_on_the_equator_stays_there_under_every_ablation():
    """Equal speeds head-on on the equator (the paper's check 2): every ablation keeps the pair on the equator
    (the symmetry forbids anything else); the chord family changes the rebound (it pushes at equal speeds)."""
    radius = 3.0
    half = 1.10037 / (2 * radius)      # the contact starts inside a step, not on one (round-off would decide)
    state = pad_state(make_state(np.full(2, np.pi / 2), np.array([-half, half]), np.zeros(2),
                                 np.array([1.0, -1.0]), dtype=np.float64), N_SLOTS)
    finals = {}
    for ablation in ABLATIONS:
        p = Params(radius=radius, gravity=0.0, ablation=ablation)
        r = simulate(p, state, steps=2000, dt=5e-5, record_every=RECORD_EVERY, chunk_steps=CHUNK_STEPS)
        assert np.max(np.abs(np.asarray(r.final_state.theta)[:2] - np.pi / 2)) < 1e-9
        finals[ablation] = float(r.series["kinetic_energy"][-1])
    assert finals["radial-to-tangential"] > finals["none"] * 1.01
    for ablation in ("frame-difference", "coordinate-normal", "coordinate-normal-transported", "no-connection"):
        assert finals[ablation] == pytest.approx(finals["none"], rel=1e-6)


def test_cli_runs_every_ablation_and_info_prints_its_energy(tmp_path):
    """`sphere-md run --ablation NAME` and `sweep` accept the ablations (their choices are params.ABLATIONS: the
    ones not run here are in the parser's list), the file's ablation_energy is non-zero exactly with one, `info`
    prints it (the variable is zero without one); Gear with norm-kept-projection exits 2 with one line and writes nothing."""
    import contextlib
    import io

    import xarray as xr
    from cli_helpers import invoke

    from sphere_md.cli import main
    from sphere_md.cli.options import ABLATIONS as CLI_ABLATIONS

    assert CLI_ABLATIONS == ABLATIONS
    for ablation in ("none", "radial-to-tangential"):
        out = tmp_path / f"{ablation}.nc"
        code, err = invoke(["run", "--out", str(out), "--ablation", ablation, "--n", "12", "--radius", "4",
                            "--steps", "100", "--record-every", "50", "--no-progress"])
        assert code == 0, err
        with xr.open_dataset(out) as ds:
            assert (float(np.abs(ds.ablation_energy).max()) > 0) == (ablation != "none")
            assert ds.attrs["ablation"] == ablation
        text = io.StringIO()
        with contextlib.redirect_stdout(text):
            assert main(["info", str(out)]) == 0
        assert ("ablation_energy:" in text.getvalue()) == (ablation != "none")
    sweep_out = tmp_path / "sweep.nc"
    code, err = invoke(["sweep", "--out", str(sweep_out), "--radii", "4", "--n", "8", "--replicas", "2",
                        "--ablation", "coordinate-normal", "--steps", "100", "--record-every", "50", "--no-progress"])
    assert code == 0, err
    with xr.open_dataset(sweep_out) as ds:
        assert ds.ablation_energy.shape[:3] == (1, 1, 2)
    refused = tmp_path / "refused.nc"
    code, err = invoke(["run", "--out", str(refused), "--ablation", "norm-kept-projection", "--integrator", "gear",
                        "--steps", "100", "--no-progress"])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "verlet" in err and not refused.exists()


def test_every_ablation_is_a_strategy():
    """The strategies (sphere_md.ablations.ABLATION_RULES) are the options Params accepts, and the parts each
    replaces are those the module docstring names."""
    from sphere_md.ablations import ABLATION_RULES, ablation_of

    assert tuple(ABLATION_RULES) == ABLATIONS
    assert [n for n, a in ABLATION_RULES.items() if a.per_end] == [
        "frame-difference", "radial-to-tangential", "norm-kept-projection", "coordinate-normal",
        "coordinate-normal-transported"]
    assert [n for n, a in ABLATION_RULES.items() if a.chord] == ["radial-to-tangential", "norm-kept-projection"]
    assert [n for n, a in ABLATION_RULES.items() if a.coordinate_drift] == ["no-connection"]
    assert ablation_of(Params(ablation="frame-difference", flat=True)).name == "none"   # no curvature, no mistake
