"""Derivatives of the time-averaged kinetic energy (issue 6, items 1 and 4), the window remedy, the CLI.

Float64 (conftest).  The independent references are central finite differences of the same simulation and
the other AD mode; the event census checks that the "no NaN" run really crosses every kink of the law.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from sphere_md.forces import contact_pair_terms
from sphere_md.integrators import get_integrator
from sphere_md.params import Params
from sphere_md.sensitivity import ensemble_states, finite_difference, sensitivity
from sphere_md.simulation import advance, initial_carry, simulate
from sphere_md.space import pair_geometry, to_embedded

# Item 1: N = 20, R = 5, 2 time units.  One program (shapes and wrt fixed) serves items 1 and 4.
N, RADIUS, DT, STEPS, EVERY = 20, 5.0, 1e-3, 2000, 100
WRT_ALL = ("gamma_n", "gamma_s", "k_n", "mu", "wall_restitution")
WRT_FD = ("gamma_n", "gamma_s", "k_n")
RUN = dict(steps=STEPS, dt=DT, record_every=EVERY, average_from=1.0)


@pytest.fixture(scope="module")
def short():
    params = Params(radius=RADIUS)
    states = ensemble_states(params, N, 1, seed=0, dtype=jnp.float64)
    reverse = sensitivity(params, states, WRT_ALL, mode="reverse", **RUN)
    return params, states, reverse


def test_reverse_mode_matches_central_differences(short):
    params, states, reverse = short
    assert reverse.status == "complete"
    run = {k: v for k, v in RUN.items()}
    for name in WRT_FD:
        value = float(getattr(params, name))
        fd, _, _ = finite_difference(params, states, name, 1e-4 * value, **run)
        ad = reverse.gradient[name]
        assert abs(fd) > 1e-8, f"d objective / d {name} is ~0: the check would be vacuous"
        assert abs(ad / fd - 1) < 1e-4, f"{name}: reverse {ad:.12g} vs central difference {fd:.12g}"


def test_forward_mode_matches_reverse_mode(short):
    params, states, reverse = short
    forward = sensitivity(params, states, WRT_FD, mode="forward", **RUN)
    # reverse mode differentiates the all-pairs loop with the blocked custom VJP (sphere_md.pair_gradient)
    assert reverse.options["pair_backward"] == "blocked" and forward.options["pair_backward"] == "autodiff"
    assert forward.objective == pytest.approx(reverse.objective, rel=1e-12)
    for name in WRT_FD:
        assert forward.gradient[name] == pytest.approx(reverse.gradient[name], rel=1e-10, abs=0), name


def test_neighbor_list_gives_the_all_pairs_derivative_and_regrows_after_an_overflow(short, monkeypatch):
    """pairs="neighbor" (what "auto" takes from 64 disks on): the list's integer indices carry no derivative and
    its rebuilds only select the pairs evaluated, so objective and gradient equal the all-pairs ones to round-off.
    A skin about one step's motion (1e-3 d) rebuilds the list at almost every step; a list allocated with far too
    few slots overflows: it is regrown and the run redone, never dropping pairs."""
    import importlib

    from sphere_md import neighbors

    sensitivity_module = importlib.import_module("sphere_md.sensitivity")     # the package exports the function

    params, states, reverse = short
    assert reverse.options["pairs"] == "all"                          # "auto" below 64 disks

    def starved(params, states, pairs, skin):
        pos, _ = to_embedded(states.theta, states.phi, states.v_theta, states.v_phi, params.radius, params.flat)
        return neighbors.allocate(pos, states.active, states.diameter, params, skin=skin, max_neighbors=1,
                                  max_pairs=2, max_contacts=1)

    regrown = []
    reallocate = neighbors.reallocate
    monkeypatch.setattr(sensitivity_module, "neighbor_list_for", starved)
    monkeypatch.setattr(neighbors, "reallocate", lambda *a, **k: regrown.append(1) or reallocate(*a, **k))
    # forward mode (reverse mode through the list is tests/test_sensitivity_spin.py's: spin runs on the list), at a
    # third of reverse mode's compilation; forward and reverse agree to 1e-10 (test_forward_mode_matches_reverse_mode)
    listed = sensitivity(params, states, WRT_ALL, mode="forward", pairs="neighbor", skin=1e-3, **RUN)
    assert listed.status == "complete" and listed.options["pairs"] == "neighbor"
    assert len(regrown) >= 1                                          # regrown after the overflow
    assert listed.objective == pytest.approx(reverse.objective, rel=1e-12)
    for name in WRT_ALL:
        assert listed.gradient[name] == pytest.approx(reverse.gradient[name], rel=1e-9), name


def test_objective_is_the_mean_of_a_run_file_kinetic_energy(short):
    """contract.md: J = mean of run's kinetic_energy over time >= average_from (same state, options)."""
    params, states, reverse = short
    state = jax.tree_util.tree_map(lambda x: x[0], states)
    series = simulate(params, state, steps=STEPS, dt=DT, record_every=EVERY).series
    keep = series["time"] >= RUN["average_from"] - 1e-9
    assert keep.sum() == 11
    np.testing.assert_allclose(reverse.kinetic_energy[0], series["kinetic_energy"], rtol=1e-12)
    assert reverse.objective == pytest.approx(series["kinetic_energy"][keep].mean(), rel=1e-12)


# --- item 4: no NaN through every kink -----------------------------------------------------------------------

def event_census(params: Params, state, steps: int, dt: float):
    """Per step: touching pairs (steps, N, N), Coulomb-capped contacts (steps, N, N), disks on a wall (steps,)."""
    integ = get_integrator("verlet")
    carry = integ.init(state, params, jnp.asarray(0.0))

    def body(c, k):
        c, info = integ.step(c, params, k * dt, dt)
        s = integ.to_state(c, params)
        pos, vel = to_embedded(s.theta, s.phi, s.v_theta, s.v_phi, params.radius, params.flat)
        n = pos.shape[0]
        mask = ~jnp.eye(n, dtype=bool)
        ones = jnp.ones(n)
        force, _, _, touching, _ = contact_pair_terms(pos[:, None], pos[None], vel[:, None], vel[None],
                                                      ones[:, None], ones[None], ones[:, None], ones[None], mask,
                                                      params)
        _, t_ij, _, b = pair_geometry(pos[:, None], pos[None], params.radius, params.flat)
        normal = -jnp.sum(force * t_ij, -1)
        shear = jnp.abs(jnp.sum(force * b, -1))
        v_s = jnp.abs(jnp.sum((vel[:, None] - vel[None]) * b, -1))
        capped = touching & (shear < params.gamma_s * v_s * (1 - 1e-9)) & (normal != 0)
        on_wall = jnp.sum(info.interactions.min_wall_gap < 0.5)
        return c, (touching, capped, on_wall)

    _, out = jax.lax.scan(body, carry, jnp.arange(steps))
    return [np.asarray(x) for x in out]


def test_no_nan_in_gradients_through_contacts_walls_and_the_coulomb_switch(short):
    # Driven (the moving wall's dashpot and the drive's sin/cos are on the path), a small mu so the cap acts.
    params = Params(radius=RADIUS, mu=0.2, drive_amplitude=0.15, drive_frequency=2.0)
    states = ensemble_states(params, N, 1, seed=1, dtype=jnp.float64)
    touching, capped, on_wall = event_census(params.astype(jnp.float64),
                                             jax.tree_util.tree_map(lambda x: x[0], states), STEPS, DT)
    starts = np.sum(~touching[:-1] & touching[1:])
    ends = np.sum(touching[:-1] & ~touching[1:])
    both = touching[:-1] & touching[1:]
    switches = np.sum(both & (capped[:-1] != capped[1:]))
    assert starts >= 4 and ends >= 4, (starts, ends)
    assert on_wall.max() >= 1 and (on_wall[:-1] != on_wall[1:]).sum() >= 2, "no wall contact starts/ends"
    assert switches >= 2 and capped.sum() > 0 and (touching & ~capped).sum() > 0, switches

    reverse = sensitivity(params, states, WRT_ALL, mode="reverse", **RUN)
    forward = sensitivity(params, states, WRT_FD, mode="forward", **RUN)
    # reverse mode differentiates the all-pairs loop with the blocked custom VJP (sphere_md.pair_gradient)
    assert reverse.options["pair_backward"] == "blocked" and forward.options["pair_backward"] == "autodiff"
    assert reverse.status == "complete"
    for name in WRT_ALL:
        assert np.isfinite(reverse.gradient[name]), name
        assert reverse.gradient[name] != 0.0, name
    for name in WRT_FD:
        # Both modes agree here too: the kinks get the same (one-sided) derivative in either mode.
        assert forward.gradient[name] == pytest.approx(reverse.gradient[name], rel=1e-9), name


# --- the truncated-backpropagation remedy --------------------------------------------------------------------

def test_window_gradient_is_the_derivative_with_each_window_start_held_fixed(short):
    """Independent rebuild of dJ_tau/dp by central differences of each window restarted from the fixed carry."""
    params, states, reverse = short
    state = jax.tree_util.tree_map(lambda x: x[0], states)
    per_window = 5
    window = per_window * EVERY * DT
    run = dict(steps=STEPS, dt=DT, record_every=EVERY, average_from=0.0, mode="forward")
    windowed = sensitivity(params, states, WRT_FD, window=window, **run)
    exact = sensitivity(params, states, WRT_FD, **run)
    assert windowed.objective == pytest.approx(exact.objective, rel=1e-13)     # the value is unchanged

    dtype = jnp.float64
    p = params.astype(dtype)
    opts = dict(integrator="verlet", n_records=per_window, record_every=EVERY)
    dt, zero = jnp.asarray(DT, dtype), jnp.asarray(0.0, dtype)
    carry = initial_carry(state, p, "verlet")
    starts = []
    for _ in range(STEPS // EVERY // per_window):
        starts.append(carry)
        carry, _ = advance(carry, p, dt, zero, **opts)
    h = 1e-4 * float(params.gamma_n)
    total = 0.0
    for k, start in enumerate(starts):
        sums = []
        for sign in (1, -1):
            q = params.replace(gamma_n=float(params.gamma_n) + sign * h).astype(dtype)
            c = initial_carry(state, q, "verlet") if k == 0 else start
            _, rec = advance(c, q, dt, zero, **opts)
            sums.append(float(jnp.sum(rec["kinetic_energy"])))
        total += (sums[0] - sums[1]) / (2 * h)
    expected = total / (STEPS // EVERY + 1)
    assert abs(expected) > 1e-8
    assert windowed.gradient["gamma_n"] == pytest.approx(expected, rel=1e-5)
    # ... and it is a different estimator from the exact derivative (the test would catch an ignored window).
    assert abs(windowed.gradient["gamma_n"] / exact.gradient["gamma_n"] - 1) > 1e-3
    # Reverse mode cuts the same windows (stop_gradient on the carry acts on cotangents as on tangents).
    windowed_reverse = sensitivity(params, states, WRT_FD, window=window, **{**run, "mode": "reverse"})
    for name in WRT_FD:
        assert windowed_reverse.gradient[name] == pytest.approx(windowed.gradient[name], rel=1e-10), name


def test_bad_arguments_are_refused():
    params = Params(radius=RADIUS)
    with pytest.raises(ValueError, match="allowed"):
        sensitivity(params, None, ("gamma_x",), n=4, steps=10, record_every=5)
    with pytest.raises(ValueError, match="multiple"):
        sensitivity(params, None, ("gamma_n",), n=4, steps=10, record_every=5, dt=1e-3, window=0.0072)
    with pytest.raises(ValueError, match="after the last"):
        sensitivity(params, None, ("gamma_n",), n=4, steps=10, record_every=5, dt=1e-3, average_from=1.0)


# --- the command line ----------------------------------------------------------------------------------------

def cli(argv):
    """Parse with this subcommand's own parser (the lead wires it into sphere_md.cli) and run it."""
    from sphere_md.cli import OneLineParser
    from sphere_md.cli import sensitivity as command

    parser = OneLineParser(prog="sphere-md")
    sub = parser.add_subparsers(dest="command", parser_class=OneLineParser)
    command.add_parser(sub)
    args = parser.parse_args(["sensitivity", *argv])
    return args.func(args)


def test_cli_writes_the_contract_layout(tmp_path, capsys):
    out = tmp_path / "sens.nc"
    # The item-1 shapes (N = 20, R = 5, 2000 steps), so the run programs compiled above are reused.
    argv = ["--out", str(out), "--wrt", "gamma_n,k_n", "--average-from", "1.5", "--replicas", "3", "--mode",
            "forward", "--radius", "5", "--n", "20", "--steps", "2000", "--record-every", "100", "--x64", "--seed",
            "5"]
    assert cli(argv) == 0
    printed = capsys.readouterr().out
    assert "d objective / d gamma_n" in printed and "stderr" in printed
    ds = xr.open_dataset(out)
    for var in ("objective", "objective_stderr", "d_objective_d_gamma_n", "d_objective_d_gamma_n_stderr",
                "d_objective_d_k_n", "d_objective_d_k_n_stderr"):
        assert var in ds and np.isfinite(float(ds[var])), var
    assert ds.attrs["status"] == "complete" and ds.attrs["replicas"] == 3 and ds.attrs["wrt"] == "gamma_n,k_n"
    assert float(ds.attrs["average_from"]) == pytest.approx(1.5) and ds.attrs["seed"] == 5
    # Replica r is `run --seed 5+r`: its objective is the mean of that run's kinetic_energy over t >= 0.1.
    params = Params(radius=RADIUS)
    from sphere_md.initial import random_state

    each = []
    for r in range(3):
        series = simulate(params, random_state(params, N, seed=5 + r, dtype=jnp.float64), steps=STEPS, dt=DT,
                          record_every=EVERY).series
        each.append(series["kinetic_energy"][series["time"] >= 1.5 - 1e-9].mean())
    assert float(ds["objective"]) == pytest.approx(np.mean(each), rel=1e-10)
    assert float(ds["objective_stderr"]) == pytest.approx(np.std(each, ddof=1) / math.sqrt(3), rel=1e-8)
    ds.close()


@pytest.mark.parametrize("bad, message", [
    (["--wrt", "gamma_x"], "--wrt"),
    (["--window", "0.007"], "--window"),
    (["--average-from", "5"], "--average-from"),
])
def test_cli_bad_input_is_one_message_and_no_file(tmp_path, bad, message):
    from sphere_md.validation import InputError

    out = tmp_path / "sens.nc"
    argv = ["--out", str(out), "--radius", "3", "--n", "6", "--steps", "200", "--record-every", "20", *bad]
    with pytest.raises(InputError, match=message.replace("-", r"\-")):
        cli(argv)
    assert not out.exists()

