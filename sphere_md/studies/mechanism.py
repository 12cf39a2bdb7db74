"""Fig. 4 of the paper: what one collision on the sphere does to the two velocities and to the KE split.

Two disks near the equator approach along the parallel with an impact parameter (offset in latitude);
gravity is off. The velocities just before and just after the contact are parallel-transported to the
tangent plane at the contact point (the midpoint of the two centres at first touch), where they can be
compared as vectors; the kinetic energy is split into the rigid rotation about z, L_z^2 / (2 I), and the rest
(physics.md section 6).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from sphere_md.params import Params
from sphere_md.simulation import simulate
from sphere_md.state import make_state


def _unit(theta, phi):
    return np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def _frame(theta, phi):
    e_theta = np.array([np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi), -np.sin(theta)])
    e_phi = np.array([-np.sin(phi), np.cos(phi), 0.0])
    return e_theta, e_phi


def transport(vector, n_from, n_to):
    """Parallel transport of a tangent vector along the great circle from n_from to n_to (Rodrigues rotation)."""
    axis = np.cross(n_from, n_to)
    s = np.linalg.norm(axis)
    if s == 0:
        return vector
    axis /= s
    angle = np.arctan2(s, np.dot(n_from, n_to))
    return (vector * np.cos(angle) + np.cross(axis, vector) * np.sin(angle)
            + axis * np.dot(axis, vector) * (1 - np.cos(angle)))


def collision_data(radius: float = 3.0, speed: float = 1.0, impact_parameter: float = 0.5, dt: float = 1e-4,
                   target_speed: float = 0.0, params: Params | None = None) -> dict:
    """Simulate one oblique collision and return what :func:`sphere_md.plots.figure_mechanism` draws.

    Disk 0 moves east along the parallel at ``speed``, disk 1 (offset by ``impact_parameter`` in latitude)
    moves west at ``target_speed``; gravity off, the paper's contact law otherwise.
    """
    params = (params or Params()).replace(radius=radius, gravity=0.0)
    gap = 0.3
    half_angle = (1.0 + gap) / (2 * radius)
    offset = impact_parameter / (2 * radius)
    theta0 = np.array([np.pi / 2 - offset, np.pi / 2 + offset])
    phi0 = np.array([-half_angle, half_angle])
    state = make_state(theta0, phi0, np.zeros(2), np.array([speed, -target_speed]))
    approach_steps = int(round(gap / (speed + target_speed) / dt / 10)) * 10
    total_steps = approach_steps + int(round(0.4 / dt / 10)) * 10
    full = simulate(params, state, steps=total_steps, dt=dt, record_every=10, trajectory=True)
    touching = np.flatnonzero(full.series["n_contacts"] > 0)
    t = full.series["time"]
    if touching.size == 0:
        raise RuntimeError("the two disks did not collide; increase the speed or reduce the impact parameter")
    first, last = touching[0], touching[-1]

    def recorded(k):
        """The state at record k (step 10 k), read from the trajectory: one run, one compiled program."""
        return SimpleNamespace(**{name: np.asarray(full.series[f"trajectory_{name}"][k])
                                  for name in ("theta", "phi", "v_theta", "v_phi")})

    before = recorded(max(1, first - 1))
    after = recorded(min(total_steps // 10, last + 2))
    n_a, n_b = (_unit(before.theta[k], before.phi[k]) for k in range(2))
    contact = (n_a + n_b) / np.linalg.norm(n_a + n_b)
    theta_c = np.arccos(contact[2])
    phi_c = np.arctan2(contact[1], contact[0])
    e_theta_c, e_phi_c = _frame(theta_c, phi_c)

    def in_contact_plane(s, k):
        n = _unit(s.theta[k], s.phi[k])
        e_theta, e_phi = _frame(s.theta[k], s.phi[k])
        v = transport(s.v_theta[k] * e_theta + s.v_phi[k] * e_phi, n, contact)
        return np.array([np.dot(v, e_phi_c), -np.dot(v, e_theta_c)])

    def centre(k):
        n = _unit(before.theta[k], before.phi[k])
        tangent = n - np.dot(n, contact) * contact
        angle = np.arctan2(np.linalg.norm(np.cross(contact, n)), np.dot(contact, n))
        direction = tangent / np.linalg.norm(tangent)
        log = radius * angle * direction
        return np.array([np.dot(log, e_phi_c), -np.dot(log, e_theta_c)])

    return {
        "radius": radius,
        "centres": np.array([centre(0), centre(1)]),
        "velocity_before": np.array([in_contact_plane(before, k) for k in range(2)]),
        "velocity_after": np.array([in_contact_plane(after, k) for k in range(2)]),
        "time": t,
        "kinetic_energy": full.series["kinetic_energy"],
        "kinetic_energy_rotation": full.series["kinetic_energy_rotation"],
        "angular_momentum_z": full.series["angular_momentum_z"],
        "contact_interval": (t[first], t[last]),
    }
