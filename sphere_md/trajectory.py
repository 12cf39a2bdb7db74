"""Trajectories: snapshots of a run every k steps, and their export to GSD for OVITO, freud or HOOMD tools.

A run file (``sphere_md.io``) stores the series and the final state, and with ``--trajectory`` the positions at
every record.  :func:`simulate_trajectory` runs :func:`sphere_md.simulation.simulate` in segments of ``every``
steps, continuing each from the previous segment's exact checkpoint (``carry``), so its frames hold positions
*and* velocities and the run is the same as one uninterrupted ``simulate`` call with ``record_every=every``.
:func:`frames_from_result` and :func:`frames_from_dataset` take the positions of a run made with
``trajectory=True`` / ``--trajectory`` instead (no velocities).

:func:`write_gsd` writes the frames in 3D embedding coordinates (HOOMD schema, the ``gsd`` package):
  sphere  position R n = R (sin t cos p, sin t sin p, cos t), velocity v_theta e_theta + v_phi e_phi,
          orientation the unit quaternion turning z onto n (so a flat disk drawn in its body xy-plane lies in the
          tangent plane), cubic box of side 2 R + 2 max(d) (the sphere fits; the box's periodicity never acts)
  strip   position (x, y, 0) with x = R phi wrapped into [-pi R, pi R), y = R (pi/2 - theta), a 2D box of
          Lx = 2 pi R (the band's real period) and Ly = band width + 2 max(d)
Only active disks are written.  Particle types group equal diameters ("A", "B", ...; ``type_shapes`` give
the diameters), and ``diameter`` and ``mass`` are per particle.  ``log/sphere_md/time`` holds each frame's time.
The file appears atomically (written to a temporary name in the target folder, then renamed).
"""

from __future__ import annotations

import dataclasses
import os
import string

import numpy as np

from sphere_md.io import atomic_output, open_sphere_md
from sphere_md.params import Params, band_width
from sphere_md.simulation import simulate
from sphere_md.state import State

__all__ = ["Frames", "frames_from_dataset", "frames_from_result", "simulate_trajectory", "write_gsd"]


@dataclasses.dataclass
class Frames:
    """Snapshots of one run: F frames of N disk slots (numpy).

    time, step            (F,) simulation time [sqrt(d/g)] and step number of each frame
    theta, phi            (F, N) positions [rad]
    v_theta, v_phi        (F, N) velocities [sqrt(g d)], or None when only positions were stored
    active, diameter, mass (N,) as in :class:`sphere_md.state.State` (constant along a run)
    status                the run's status ("complete", "failed: ...")
    """

    time: np.ndarray
    step: np.ndarray
    theta: np.ndarray
    phi: np.ndarray
    v_theta: np.ndarray | None
    v_phi: np.ndarray | None
    active: np.ndarray
    diameter: np.ndarray
    mass: np.ndarray
    status: str = "complete"

    def __len__(self) -> int:
        return int(self.time.shape[0])


def _state_arrays(state: State):
    return {k: np.asarray(getattr(state, k)) for k in ("theta", "phi", "v_theta", "v_phi", "active", "diameter", "mass")}


def simulate_trajectory(params: Params, state: State, *, steps: int, every: int, dt: float = 1e-3,
                        integrator: str = "verlet", t0: float = 0.0, guards: bool = True):
    """Run ``steps`` steps of ``dt`` and keep a snapshot (positions and velocities) every ``every`` steps.

    Returns ``(frames, result)``: ``frames`` holds F = steps / every + 1 snapshots (the initial state first),
    fewer if a guard stopped the run; ``result`` is the :class:`sphere_md.simulation.SimulationResult` of the
    whole run (series every ``every`` steps, with the recorded positions ``trajectory_theta``/``trajectory_phi``,
    final state, status).  Each segment is one call of
    :func:`sphere_md.simulation.simulate` continuing from the previous checkpoint (one compilation for all).
    """

    if every <= 0 or steps % every:
        raise ValueError(f"steps ({steps}) must be a positive multiple of every ({every})")
    first = _state_arrays(state)
    snaps = [first]
    steps_done = [0]
    # trajectory=True: the series then also hold the positions, which the frames must (and do) equal.
    result = simulate(params, state, steps=every, dt=dt, record_every=every, integrator=integrator, t0=t0,
                      guards=guards, chunk_steps=every, trajectory=True)
    series = {k: list(v) for k, v in result.series.items()}
    while True:
        if result.fault is not None:
            break
        snaps.append(_state_arrays(result.final_state))
        steps_done.append(int(result.carry.step))
        if steps_done[-1] >= steps:
            break
        # Only the last record is passed on: simulate continues from the carry's global step counter.
        last = {k: np.asarray(v)[-1:] for k, v in result.series.items()}
        result = simulate(params, state, steps=steps_done[-1] + every, dt=dt, record_every=every,
                          integrator=integrator, t0=t0, guards=guards, chunk_steps=every, carry=result.carry,
                          previous=last, trajectory=True)
        for k, v in result.series.items():
            series[k].extend(list(v[1:]))
    result.series = {k: np.asarray(v) for k, v in series.items()}
    result.options["steps"] = steps
    stack = lambda key: np.stack([s[key] for s in snaps])  # noqa: E731
    step = np.asarray(steps_done)
    # Positions as recorded by the run (frame 0 is the integrator's view of ``state``: equal to it up to the last
    # bit of the embedding round trip); velocities from the same checkpoints.
    k = len(snaps)
    frames = Frames(time=t0 + step * dt, step=step, theta=result.series["trajectory_theta"][:k],
                    phi=result.series["trajectory_phi"][:k],
                    v_theta=stack("v_theta"), v_phi=stack("v_phi"), active=first["active"].astype(bool),
                    diameter=first["diameter"], mass=first["mass"], status=result.status)
    return frames, result


def frames_from_result(result) -> Frames:
    """The positions and velocities stored by ``simulate(..., trajectory=True)`` as Frames."""
    series = result.series
    if "trajectory_theta" not in series:
        raise ValueError("this result holds no trajectory: run simulate(..., trajectory=True)")
    state = _state_arrays(result.final_state)
    time = np.asarray(series["time"], np.float64)
    dt, t0 = float(result.options.get("dt", 1.0)), float(result.options.get("t0", 0.0))
    velocity = lambda name: np.asarray(series[name]) if name in series else None  # noqa: E731
    return Frames(time=time, step=np.rint((time - t0) / dt).astype(np.int64),
                  theta=np.asarray(series["trajectory_theta"]), phi=np.asarray(series["trajectory_phi"]),
                  v_theta=velocity("trajectory_v_theta"), v_phi=velocity("trajectory_v_phi"),
                  active=state["active"].astype(bool), diameter=state["diameter"],
                  mass=state["mass"], status=result.status)


def frames_from_dataset(ds) -> Frames:
    """The positions (and velocities) of a run file written with ``--trajectory`` (a Dataset or a path) as Frames."""

    if not hasattr(ds, "data_vars"):
        ds = open_sphere_md(os.fspath(ds))
    if "trajectory_theta" not in ds:
        raise ValueError("this file holds no trajectory (run with --trajectory)")
    n = ds.sizes["particle"]
    time = np.asarray(ds["time"].values, np.float64)
    dt, t0 = float(ds.attrs.get("dt", 1.0)), float(ds.attrs.get("t0", 0.0))
    get = lambda name, fill: ds[name].values if name in ds else np.full(n, fill)  # noqa: E731
    return Frames(time=time, step=np.rint((time - t0) / dt).astype(np.int64),
                  theta=ds["trajectory_theta"].values, phi=ds["trajectory_phi"].values,
                  # files written before the velocities were recorded hold positions only
                  v_theta=ds["trajectory_v_theta"].values if "trajectory_v_theta" in ds else None,
                  v_phi=ds["trajectory_v_phi"].values if "trajectory_v_phi" in ds else None,
                  active=get("active", 1).astype(bool), diameter=get("diameter", 1.0).astype(np.float64),
                  mass=get("mass", 1.0).astype(np.float64), status=str(ds.attrs.get("status", "unknown")))


def _types(diameter):
    """Type id per disk (one type per distinct diameter, to 1e-6) and the type names."""
    keys = np.round(np.asarray(diameter, np.float64), 6)
    unique, typeid = np.unique(keys, return_inverse=True)
    letters = string.ascii_uppercase
    names = [letters[k] if k < 26 else f"T{k}" for k in range(unique.size)]
    return typeid.astype(np.uint32), names, unique


def write_gsd(path, frames: Frames, params: Params):
    """Write ``frames`` to the GSD file ``path`` (HOOMD schema, 3D embedding; see the module docstring).

    Needs the ``gsd`` package.  Written to a temporary file in the same folder and renamed over ``path``, so a
    reader never sees a partial file and a failed write leaves any old file intact.
    """
    import gsd.hoomd

    path = os.fspath(path)
    surface = type(params.surface)(float(params.radius))
    keep = np.asarray(frames.active, bool)
    diameter = np.asarray(frames.diameter, np.float64)[keep]
    mass = np.asarray(frames.mass, np.float64)[keep]
    typeid, names, unique = _types(diameter)
    dmax = float(diameter.max()) if diameter.size else 1.0
    box, dimensions = surface.host_box(band_width(params), dmax)

    with atomic_output(path, ".gsd") as tmp:
        with gsd.hoomd.open(tmp, mode="w") as handle:
            for f in range(len(frames)):
                vt = None if frames.v_theta is None else np.asarray(frames.v_theta[f], np.float64)[keep]
                vp = None if frames.v_phi is None else np.asarray(frames.v_phi[f], np.float64)[keep]
                pos, vel, orient = surface.host_embedding(np.asarray(frames.theta[f], np.float64)[keep],
                                                          np.asarray(frames.phi[f], np.float64)[keep], vt, vp)
                frame = gsd.hoomd.Frame()
                frame.configuration.step = int(frames.step[f])
                frame.configuration.box = box
                frame.configuration.dimensions = dimensions
                frame.particles.N = int(pos.shape[0])
                frame.particles.types = names
                frame.particles.typeid = typeid
                frame.particles.type_shapes = [{"type": "Sphere", "diameter": float(d)} for d in unique]
                frame.particles.position = pos.astype(np.float32)
                frame.particles.diameter = diameter.astype(np.float32)
                frame.particles.mass = mass.astype(np.float32)
                frame.particles.orientation = orient.astype(np.float32)
                if vel is not None:
                    frame.particles.velocity = vel.astype(np.float32)
                frame.log["sphere_md/time"] = np.array([frames.time[f]], np.float64)
                handle.append(frame)
    return path
