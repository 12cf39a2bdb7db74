"""The contact laws as objects (issue 20 item 2): each law's contact time and restitution, checked against an
independent integration and against a sphere_md collision, and the time-step rule asking the law."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
from scipy.special import beta

import sphere_md as sm
from sphere_md.contact_laws import CONTACT_LAWS, HERTZ_DURATION, HertzLaw, LinearLaw
from sphere_md.validation import InputError, check_time_step

jax.config.update("jax_enable_x64", True)


def test_the_registry_and_the_hertz_constant():
    assert set(CONTACT_LAWS) == {"linear", "hertz"} and sm.params.CONTACT_LAWS == ("linear", "hertz")
    assert math.isclose(HERTZ_DURATION, 0.8 * beta(0.4, 0.5), rel_tol=1e-15)


@pytest.mark.parametrize("speed", [0.5, 3.0, 20.0])
def test_the_undamped_hertz_contact_time_and_restitution(speed):
    """t_H = 2.9433 delta_max / v against a direct RK4 integration of the impact, and e = 1 without a dashpot."""
    duration, e = HertzLaw.head_on(2000.0, 0.0, 1.0, speed)
    assert math.isclose(duration, float(HertzLaw.undamped_time(2000.0, 1.0, speed)), rel_tol=1e-6)
    assert abs(e - 1.0) < 1e-8
    # shorter at higher speed: t ~ v^(-1/5)
    ratio = float(HertzLaw.undamped_time(2000.0, 1.0, 2 * speed) / HertzLaw.undamped_time(2000.0, 1.0, speed))
    assert math.isclose(ratio, 2 ** -0.2, rel_tol=1e-12)


def _two_disk_restitution(params, speed, dt, duration=0.4):
    """e measured by sphere_md: two disks on the strip's centre line closing at ``speed``, gravity off (they meet
    after 0.2 d / speed and separate within ~0.1 time units)."""
    params = params.replace(flat=True, gravity=0.0, radius=10.0)
    state = sm.make_state([math.pi / 2, math.pi / 2], [1.0, 1.0 + 1.2 / 10.0], [0.0, 0.0], [speed / 2, -speed / 2],
                          dtype=np.float64)
    steps = int(round(duration / dt))
    result = sm.simulate(params, state, steps=steps, dt=dt, record_every=steps, pairs="all")
    final = result.final_state
    return float(final.v_phi[1] - final.v_phi[0]) / speed


@pytest.mark.parametrize("law, gamma_n", [("hertz", 2.0), ("hertz", 5.0), ("linear", 25.0)])
def test_a_sphere_md_collision_has_the_law_s_restitution(law, gamma_n):
    params = sm.Params(contact_law=law, gamma_n=gamma_n)
    speed = 3.0
    expected = float(sm.pair_restitution(params, speed=speed))
    measured = _two_disk_restitution(params, speed, 5e-5)     # |error| <= 3.5e-4 measured at this dt
    assert abs(measured - expected) < 2e-3, (measured, expected)
    assert 0.0 < expected < 1.0


def test_the_time_step_rule_asks_the_law():
    """Under strong gravity the checks' impact speed is high and the Hertz contact short (t ~ v^(-1/5)), shorter
    than the linear law's at the same K_n: the rule refuses for Hertz a dt it accepts for the linear law."""
    linear, hertz = sm.Params(gravity=100.0), sm.Params(gravity=100.0, contact_law="hertz", gamma_n=5.0)
    t_linear = float(sm.pair_contact_time(linear))
    assert math.isclose(t_linear, float(LinearLaw.contact_time(2000.0, 25.0)), rel_tol=1e-15)
    speed = float(sm.params.impact_speed(hertz))
    assert math.isclose(speed, 2 * math.sqrt(1 + 2 * 100.0 * 2 * 10.0 * math.sqrt(0.5)), rel_tol=1e-12)
    t_hertz = float(sm.pair_contact_time(hertz))
    assert math.isclose(t_hertz, float(HertzLaw.contact_time(2000.0, 5.0, 1.0, speed)), rel_tol=1e-15)
    assert t_hertz < float(sm.params.wall_contact_time(hertz)) and t_hertz < t_linear
    assert math.isclose(check_time_step(hertz, 1e-4), t_hertz, rel_tol=1e-12)
    dt = 0.5 * (t_hertz + min(t_linear, float(sm.params.wall_contact_time(linear)))) / 10
    check_time_step(linear, dt)
    with pytest.raises(InputError, match="t_c"):
        check_time_step(hertz, dt)


def test_the_papers_damping_all_but_captures_hertz_pairs():
    """The README's note: with gamma_n = 25 and K_n = 2000 a Hertz pair is captured (e = 0) up to v = 10 and
    barely rebounds at the checks' impact speed; the rebound grows with speed (a linear dashpot on a Hertz spring)."""
    hertz = sm.Params(contact_law="hertz")
    assert [HertzLaw.restitution(2000.0, 25.0, 1.0, v) for v in (1.0, 3.0, 10.0)] == [0.0, 0.0, 0.0]
    at_check = float(sm.pair_restitution(hertz))
    assert 0.0 < at_check < 1e-3 < float(sm.pair_restitution(hertz, speed=30.0)) < 0.1

