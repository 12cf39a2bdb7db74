"""The elastic part of the disk-disk law, one small object per law: its force and energy, its contact time and
restitution, so that the time-step rule and Gear's start ask the law instead of assuming the linear spring.

  linear  F = K_n delta, U = K_n delta^2 / 2 (the paper's "simplified Hertz"); with the dashpot m_e gamma_n ds/dt
          the head-on impact is a damped oscillator: t_c = pi / sqrt(omega0^2 - beta^2), omega0^2 = K_n / m_eff,
          beta = m gamma_n / (2 m_eff), e = exp(-beta t_c), whatever the impact speed
  hertz   F = K_n delta^(3/2), U = (2/5) K_n delta^(5/2): the undamped impact at speed v lasts
          t_H = 2.9432 (5 m_eff / (4 K_n))^(2/5) v^(-1/5) (the integral 2 int_0^1 (1 - x^(5/2))^(-1/2) dx = 2.9432,
          delta_max = (5 m_eff v^2 / (4 K_n))^(2/5)), shorter at higher speed; with the linear dashpot it is the
          oscillator estimate with omega0 = pi / t_H, and e depends on v (integrated numerically, host side)

Units: K_n in m g / d (linear) or m g / d^(3/2) (hertz), gamma_n in sqrt(g / d), masses in m, speeds in sqrt(g d),
times in sqrt(d / g).  The pair's m_eff is m / 2 for equal disks (m_e = m, the dashpot's mass).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

#: 2 int_0^1 (1 - x^(5/2))^(-1/2) dx = (4/5) B(2/5, 1/2): the undamped Hertz contact lasts this many delta_max / v
HERTZ_DURATION = 2.9432751843247047


def damped_oscillator_time(omega0_sq, beta):
    """Contact duration of delta'' + 2 beta delta' + omega0^2 delta = 0: pi / sqrt(omega0^2 - beta^2).

    Overdamped (beta >= omega0): the time-step rule uses min(pi / omega0, 1 / beta) (physics.md section 4).
    """
    under = omega0_sq > beta**2
    omega = jnp.sqrt(jnp.where(under, omega0_sq - beta**2, 1.0))
    return jnp.where(under, jnp.pi / omega, jnp.minimum(jnp.pi / jnp.sqrt(omega0_sq), 1.0 / jnp.maximum(beta, 1e-30)))


class LinearLaw:
    """F = K_n delta: the paper's law."""

    name = "linear"
    energy_exponent = 2.0       # U = K_n delta^alpha / alpha (the jax-md soft_sphere form, sphere_md.energy)

    @staticmethod
    def elastic(k_n, overlap, touching):
        """(K_n delta, K_n delta^2 / 2) of touching pairs (0 elsewhere) [m g, m g d]."""
        delta = jnp.where(touching, overlap, 0.0)
        return k_n * delta, 0.5 * k_n * delta * delta

    @staticmethod
    def contact_time(k_n, gamma_n, mass=1.0, speed=None):
        """t_c of a head-on impact of two disks of mass ``mass`` (m_eff = m / 2), any speed [sqrt(d / g)]."""
        m_eff = mass / 2.0
        return damped_oscillator_time(k_n / m_eff, mass * gamma_n / (2 * m_eff))

    @staticmethod
    def restitution(k_n, gamma_n, mass=1.0, speed=None):
        """e = exp(-beta t_c) of the unclamped law (0.26 for the paper's numbers), any speed."""
        m_eff = mass / 2.0
        beta = mass * gamma_n / (2 * m_eff)
        return jnp.exp(-beta * LinearLaw.contact_time(k_n, gamma_n, mass))


class HertzLaw:
    """F = K_n delta^(3/2)."""

    name = "hertz"
    energy_exponent = 2.5

    @staticmethod
    def elastic(k_n, overlap, touching):
        """(K_n delta^(3/2), (2/5) K_n delta^(5/2)) of touching pairs (0 elsewhere)."""
        delta = jnp.where(touching, overlap, 0.0)
        # sqrt of a masked argument: sqrt'(0) = inf would make the forward-mode tangent 0 * inf = NaN.
        sqrt_delta = jnp.where(touching, jnp.sqrt(jnp.where(touching, overlap, 1.0)), 0.0)
        return k_n * delta * sqrt_delta, 0.4 * k_n * delta * delta * sqrt_delta

    @staticmethod
    def undamped_time(k_n, mass, speed):
        """t_H = 2.9432 delta_max / v, delta_max = (5 m_eff v^2 / (4 K_n))^(2/5) [sqrt(d / g)]."""
        m_eff = mass / 2.0
        delta_max = (5.0 * m_eff * speed * speed / (4.0 * k_n)) ** 0.4
        return HERTZ_DURATION * delta_max / speed

    @staticmethod
    def contact_time(k_n, gamma_n, mass=1.0, speed=1.0):
        """t_c at impact speed ``speed``: the damped-oscillator estimate with omega0 = pi / t_H (the undamped
        Hertz time; overdamped: min(t_H, 1 / beta))."""
        m_eff = mass / 2.0
        omega0 = jnp.pi / HertzLaw.undamped_time(k_n, mass, speed)
        return damped_oscillator_time(omega0 * omega0, mass * gamma_n / (2 * m_eff))

    @staticmethod
    def head_on(k_n, gamma_n, mass=1.0, speed=1.0, steps_per_time: int = 2000, horizon: float = 20.0):
        """(duration, restitution) of a head-on impact at ``speed`` (host, float64, unclamped): m_eff delta'' =
        -K_n delta^(3/2) - m gamma_n delta' by RK4 (``steps_per_time`` steps per t_H) from delta = 0 until delta
        is back at 0; e = -delta'(end) / v.  (inf, 0) if the disks are still together after ``horizon`` t_H."""
        k_n, gamma_n, mass, speed = (float(x) for x in (k_n, gamma_n, mass, speed))
        m_eff = mass / 2.0
        t_h = HertzLaw.undamped_time(k_n, mass, speed)
        h = t_h / steps_per_time

        def rate(state):
            delta, velocity = state
            return np.array([velocity, (-k_n * max(delta, 0.0) ** 1.5 - mass * gamma_n * velocity) / m_eff])

        state = np.array([0.0, speed])
        for k in range(int(horizon * steps_per_time)):
            k1 = rate(state)
            k2 = rate(state + 0.5 * h * k1)
            k3 = rate(state + 0.5 * h * k2)
            k4 = rate(state + h * k3)
            new = state + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            if new[0] < 0.0:   # the contact ends within this step: interpolate linearly to delta = 0
                fraction = state[0] / (state[0] - new[0])
                return (k + fraction) * h, max(0.0, -(state[1] + fraction * (new[1] - state[1])) / speed)
            state = new
        return math.inf, 0.0

    @staticmethod
    def restitution(k_n, gamma_n, mass=1.0, speed=1.0):
        """e of a head-on impact at ``speed`` (host: :meth:`head_on`); it falls with the speed's inverse for a
        linear dashpot on a Hertz spring, and the paper's gamma_n = 25 with K_n = 2000 captures the pair (e = 0)."""
        return HertzLaw.head_on(k_n, gamma_n, mass, speed)[1]


#: the laws by their ``--contact-law`` name
CONTACT_LAWS = {LinearLaw.name: LinearLaw, HertzLaw.name: HertzLaw}


def register(law):
    """Add ``law`` to :data:`CONTACT_LAWS` under ``law.name`` (then ``Params(contact_law=law.name)`` runs it and
    files record the name) and return it, so it can decorate the class.  The law needs ``name``,
    ``elastic(k_n, overlap, touching) -> (force, energy)``, ``contact_time`` and ``restitution`` (the time-step
    rule and Gear's start ask them), and ``energy_exponent`` where it is a power law (the jax-md cross-check).
    An existing name is refused (one line): a law is not redefined behind the files that name it."""
    for attribute in ("name", "elastic", "contact_time", "restitution"):
        if not hasattr(law, attribute):
            raise ValueError(f"a contact law needs {attribute!r}; {law!r} has none")
    if law.name in CONTACT_LAWS and CONTACT_LAWS[law.name] is not law:
        raise ValueError(f"a contact law named {law.name!r} is registered already")
    CONTACT_LAWS[law.name] = law
    return law


def reference_impact_speed(speed, gravity, height):
    """The fastest head-on impact a run is checked for: two disks each at the speed of a fall through the
    height ``height`` [d] from the initial ``speed``, closing at 2 sqrt(v0^2 + 2 g H) [sqrt(g d)]: numpy for host
    numbers (the CLI's checks, which must not compile eager jax operations at start-up), jax.numpy when traced."""
    host = all(isinstance(v, (int, float, np.ndarray, np.generic)) for v in (speed, gravity, height))
    xp = np if host else jnp
    return 2.0 * xp.sqrt(xp.square(speed) + 2.0 * xp.maximum(gravity, 0.0) * height)
