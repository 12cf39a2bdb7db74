"""Model parameters as a pytree of traced values, and the contact time scales they imply.

Units are the paper's: disk mass m = 1, gravity g = 1, disk diameter d = 1, time in sqrt(d/g).

Every physical number a user may differentiate (k_n, gamma_n, gamma_s, mu, wall_restitution, radius, ...)
is a pytree *leaf*, so ``jax.grad`` / ``jax.vmap`` see it and one compilation serves any value.  The model
*choices* (flat strip or sphere, clamped normal force, contact law, ablation) change the program itself and
are static fields (pytree aux data): two Params that differ only in leaves share one compiled function.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from sphere_md._pytree import dataclass, static_field
from sphere_md.contact_laws import CONTACT_LAWS as CONTACT_LAW_OBJECTS
from sphere_md.contact_laws import damped_oscillator_time, reference_impact_speed
from sphere_md.surfaces import SURFACES, Surface

CONTACT_LAWS = tuple(CONTACT_LAW_OBJECTS)
ABLATIONS = ("none", "no-connection", "frame-difference", "radial-to-tangential", "norm-kept-projection",
             "coordinate-normal", "coordinate-normal-transported")


@dataclass
class Params:
    """Physical parameters of the disks-on-a-sphere model (physics.md sections 1-2).

    Leaves (traced, differentiable):
      radius            sphere radius R [d]; for ``flat`` the strip has length 2 pi R along the band
      latitude          the parallels sit at latitudes +latitude and -latitude [radians]
      k_n               normal spring constant K_n [m g / d]
      gamma_n           normal damping gamma_n [sqrt(g/d)]; dashpot force m_e gamma_n ds/dt
      gamma_s           shear damping gamma_s [sqrt(g/d)]; shear force min(m_e gamma_s |v_s|, mu |F_n|)
      mu                Coulomb cap of the shear force [-]
      wall_restitution  restitution of a head-on impact on a parallel [-], in (0, 1]
      gravity           g along -z [g]
      drive_amplitude   amplitude A of the bottom parallel's vibration [d] (0 = undriven)
      drive_frequency   its frequency f [sqrt(g/d)]
      k_t               tangential (Cundall-Strack) spring constant [m g / d], used only with ``spin``
      wall_friction     Coulomb cap mu_w of the walls' tangential force [-], used only with ``spin`` (0 = the
                        paper's frictionless parallels)

    Static (part of the compiled program):
      flat          the R -> infinity limit: a strip periodic along the band, same width 2 R latitude (the
                    same as surface_name="strip", kept for earlier versions)
      surface_name  the surface, a name of :data:`sphere_md.surfaces.SURFACES`: "band" (the paper's sphere),
                    "strip" (the flat limit); ``params.surface`` is the object
      clamp_normal  clamp the normal force at zero (no dashpot pull), as most DEM codes do
      contact_law   "linear" (the paper's simplified Hertz, force K_n delta) or "hertz" (K_n delta^(3/2))
      ablation      "none", or one of the mistakes of physics.md section 3 (science only; sphere_md.ablations)
      spin          disk spin and tangential contact history (sphere_md.rotation): off = the paper's model

    How the pair loop is differentiated is not the model's: it is the pair source's
    (:class:`sphere_md.pair_sources.AllPairs` ``backward``), chosen by :class:`sphere_md.Adjoint`.
    """

    radius: jnp.ndarray = 10.0
    latitude: jnp.ndarray = math.radians(45.0)
    k_n: jnp.ndarray = 2000.0
    gamma_n: jnp.ndarray = 25.0
    gamma_s: jnp.ndarray = 25.0
    mu: jnp.ndarray = 0.45
    wall_restitution: jnp.ndarray = 0.75
    gravity: jnp.ndarray = 1.0
    drive_amplitude: jnp.ndarray = 0.0
    drive_frequency: jnp.ndarray = 0.0
    k_t: jnp.ndarray = 0.0
    wall_friction: jnp.ndarray = 0.0
    flat: bool | None = static_field(default=None)
    surface_name: str = static_field(default="band")
    clamp_normal: bool = static_field(default=False)
    contact_law: str = static_field(default="linear")
    ablation: str = static_field(default="none")
    spin: bool = static_field(default=False)

    def __post_init__(self):
        # flat is the strip by its earlier name, and the two fields always agree: flat=None (the default) takes
        # the surface's; flat=True is the strip; flat=False is not the strip (the band where surface_name says
        # strip, as dataclasses.replace(strip, flat=False) asks)
        if self.surface_name not in SURFACES:
            raise ValueError(f"surface_name must be one of {', '.join(SURFACES)}, got {self.surface_name!r}")
        if self.flat and self.surface_name not in ("band", "strip"):
            raise ValueError(f"flat=True is the strip; it contradicts surface_name={self.surface_name!r}")
        if self.flat is not None:
            surface = "strip" if self.flat else ("band" if self.surface_name == "strip" else self.surface_name)
            object.__setattr__(self, "surface_name", surface)
        object.__setattr__(self, "flat", self.surface_name == "strip")

    @property
    def surface(self) -> Surface:
        """The surface of the run (:mod:`sphere_md.surfaces`), built on this Params' radius leaf: every
        geometric question (embedding, pair geometry, drift, cells, areas) goes to it, never to ``flat``."""
        return SURFACES[self.surface_name](self.radius)

    def replace(self, **changes) -> Params:
        import dataclasses

        if "surface_name" in changes and "flat" not in changes:
            changes["flat"] = None     # the new surface decides
        return dataclasses.replace(self, **changes)

    def astype(self, dtype) -> Params:
        """The same parameters with every leaf a scalar array of ``dtype``."""
        import dataclasses

        def cast(value):    # host numbers on the host (an eager conversion compiles a program), arrays by jnp
            if isinstance(value, (int, float, np.ndarray, np.generic)):
                return jnp.asarray(np.asarray(value, dtype))
            return jnp.asarray(value, dtype)

        leaves = {f.name: cast(getattr(self, f.name)) for f in dataclasses.fields(self) if f.name in LEAF_NAMES}
        return dataclasses.replace(self, **leaves)


LEAF_NAMES = ("radius", "latitude", "k_n", "gamma_n", "gamma_s", "mu", "wall_restitution", "gravity",
              "drive_amplitude", "drive_frequency", "k_t", "wall_friction")


def theta_bounds(params: Params):
    """Polar angles of the top and bottom parallels: theta_top = pi/2 - L, theta_bot = pi/2 + L [rad]."""
    return jnp.pi / 2 - params.latitude, jnp.pi / 2 + params.latitude


def band_width(params: Params):
    """Arc length between the two parallels, 2 R L [d]."""
    return 2.0 * params.radius * params.latitude


def band_area(params: Params):
    """Area of the band: the spherical zone 4 pi R^2 sin(L); on the strip 2 pi R * 2 R L [d^2]."""
    return params.surface.zone_area(params.latitude)


def contact_law(params: Params):
    """The law object of ``params.contact_law`` (:mod:`sphere_md.contact_laws`)."""
    return CONTACT_LAW_OBJECTS[params.contact_law]


def impact_speed(params: Params, speed=1.0):
    """The fastest head-on impact the checks assume: two disks falling through the band's height from ``speed``
    (:func:`sphere_md.contact_laws.reference_impact_speed`; the linear law's times do not depend on it)."""
    return reference_impact_speed(speed, params.gravity, params.surface.zone_height(params.latitude))


def pair_contact_time(params: Params, mass=1.0, speed=None):
    """Disk-disk contact time of the law at impact speed ``speed`` (default :func:`impact_speed`), m_eff = m/2
    [sqrt(d/g)].  Linear law: t_c = pi / sqrt(omega0^2 - beta^2) with omega0^2 = K_n / m_eff and beta =
    m gamma_n / (2 m_eff) = gamma_n (the dashpot uses m_e = m), any speed; the paper's numbers give 0.054."""
    speed = impact_speed(params) if speed is None else speed
    return contact_law(params).contact_time(params.k_n, params.gamma_n, mass, speed)


def pair_restitution(params: Params, mass=1.0, speed=None):
    """Restitution of a head-on disk-disk impact: e = exp(-beta t_c) for the linear law (0.26 for the paper);
    for Hertz at ``speed`` (default :func:`impact_speed`), integrated on the host."""
    speed = impact_speed(params) if speed is None else speed
    return contact_law(params).restitution(params.k_n, params.gamma_n, mass, speed)


def wall_damping(params: Params):
    """Wall dashpot gamma_w [sqrt(g/d)] whose head-on impact (m_eff = m) has restitution ``wall_restitution``.

    Unclamped law: e = exp(-beta t_c) with beta = gamma_w / 2, omega0 = sqrt(K_n / m), so
    beta = -ln(e) omega0 / sqrt(pi^2 + ln(e)^2).
    Clamped law (contact ends when the force, not the overlap, reaches zero; Schwager & Poeschel 2007):
    e = exp(-beta t*) with omega t* = pi - atan(2 beta omega / (omega^2 - beta^2)) (taken on the correct
    branch), solved for beta by Newton iterations on log e, differentiable through the fixed point.
    """
    omega0 = jnp.sqrt(params.k_n)
    log_e = jnp.log(params.wall_restitution)
    beta_unclamped = -log_e * omega0 / jnp.sqrt(jnp.pi**2 + log_e**2)
    if not params.clamp_normal:
        return 2.0 * beta_unclamped
    return 2.0 * _clamped_beta(omega0, log_e, beta_unclamped)


def clamped_log_restitution(beta, omega0):
    """log e of the clamped linear dashpot (m_eff = 1), underdamped: -beta t* + log(velocity ratio).

    delta(t) = (v0/omega) e^{-beta t} sin(omega t); the force omega0^2 delta + 2 beta delta' vanishes at
    omega t* = pi - atan2(2 beta omega, omega^2 - beta^2); e = -delta'(t*) / v0.
    """
    omega = jnp.sqrt(omega0**2 - beta**2)
    phase = jnp.pi - jnp.arctan2(2 * beta * omega, omega**2 - beta**2)
    t_star = phase / omega
    ratio = -(jnp.cos(phase) - beta / omega * jnp.sin(phase))
    return -beta * t_star + jnp.log(ratio)


def _clamped_beta(omega0, log_e, beta0):
    import jax

    def body(_, beta):
        f = lambda b: clamped_log_restitution(b, omega0) - log_e  # noqa: E731
        value, slope = jax.jvp(f, (beta,), (jnp.ones_like(beta),))
        return jnp.clip(beta - value / slope, 1e-12, 0.99 * omega0)

    return jax.lax.fori_loop(0, 30, body, jnp.asarray(beta0, dtype=jnp.result_type(beta0)))


def wall_contact_time(params: Params):
    """Head-on wall contact time with m_eff = m [sqrt(d/g)]."""
    return damped_oscillator_time(params.k_n, wall_damping(params) / 2.0)


def contact_time(params: Params):
    """The shortest contact time of the model, min(pair, wall): the time-step rule dt <= t_c / 10 uses it."""
    return jnp.minimum(pair_contact_time(params), wall_contact_time(params))
