"""The analysis's shared geometry: the active disks of a State on its surface (numpy), their candidate pairs and
the exact pair geometry of those (jitted on the surface object, in buckets of sizes), and the xarray helpers."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from sphere_md.forces import contact_pair_terms
from sphere_md.params import Params, theta_bounds
from sphere_md.state import State

# one program per surface type and bucket size: the surface is a pytree argument (its radius a traced leaf)
_pair_geometry = jax.jit(lambda surface, pos_i, pos_j: surface.pair_geometry(pos_i, pos_j))


_embed = jax.jit(lambda surface, theta, phi, v_theta, v_phi: surface.embed(theta, phi, v_theta, v_phi))


_frame = jax.jit(lambda surface, pos: surface.frame(pos))


_contact_pair_terms = jax.jit(contact_pair_terms)


def _bucketed(fn, *arrays, **static):
    """fn(*arrays) on arrays padded along axis 0 to a bucket size (rows repeated), outputs cut back.

    One compilation serves every size in a bucket; the padding rows are copies of real rows, so they are
    finite and are dropped from every output.
    """
    n = arrays[0].shape[0]
    size = 4096  # buckets 4096 * 8^k: few compilations (each ~0.3 s), the padding costs microseconds
    while size < n:
        size *= 8
    padded = [np.concatenate([x, np.repeat(x[-1:], size - n, axis=0)]) if n else np.zeros((size,) + x.shape[1:], x.dtype)
              for x in (np.asarray(x) for x in arrays)]
    out = fn(*(jnp.asarray(x) for x in padded), **static)
    return jax.tree_util.tree_map(lambda y: np.asarray(y)[:n], out)


class _Active:
    """The active disks of a State as float64 numpy arrays, their embedding, and their slots in the State."""

    def __init__(self, state: State, params: Params):
        active = np.asarray(state.active, bool).reshape(-1)
        self.n_slots = active.shape[0]
        self.index = np.flatnonzero(active)
        pick = lambda x: np.asarray(x, np.float64).reshape(-1)[self.index]  # noqa: E731
        self.theta, self.phi = pick(state.theta), pick(state.phi)
        self.v_theta, self.v_phi = pick(state.v_theta), pick(state.v_phi)
        self.diameter, self.mass = pick(state.diameter), pick(state.mass)
        self.n = self.index.size
        self.radius = float(params.radius)
        self.surface = type(params.surface)(self.radius)
        self.pos, self.vel = _bucketed(lambda t, p, u, w: _embed(self.surface, t, p, u, w),
                                       self.theta, self.phi, self.v_theta, self.v_phi)
        # the band between the parallels (a closed surface: pole to pole)
        theta_top, theta_bot = (float(x) for x in theta_bounds(params)) if self.surface.walls else (0.0, math.pi)
        self.theta_top, self.theta_bot = theta_top, theta_bot
        # Distance of each centre from the top and bottom parallels, along the meridian [d] (infinite on a
        # surface without walls: no disk is in a wall layer)
        walls = self.surface.walls
        self.gap_top = self.radius * (self.theta - theta_top) if walls else np.full(self.n, np.inf)
        self.gap_bottom = self.radius * (theta_bot - self.theta) if walls else np.full(self.n, np.inf)

    def scatter(self, values, fill=np.nan):
        """Per-active-disk values -> per-slot array (inactive slots get ``fill``)."""
        values = np.asarray(values)
        out = np.full((self.n_slots,) + values.shape[1:], fill, dtype=np.result_type(values, type(fill)))
        out[self.index] = values
        return out

    def tangent_frame(self):
        """(e_theta, e_phi) at each active disk, (n, 3) each (strip: -y_hat and x_hat)."""
        return self.frame_at(self.pos)

    def frame_at(self, pos):
        """(e_theta, e_phi) at embedded positions ``pos`` (n, 3), numpy."""
        return _bucketed(lambda x: _frame(self.surface, x), pos)


def _candidate_pairs(a: _Active, cutoff: float):
    """Unordered pairs (i < j, indices into the active disks) whose geodesic distance may be <= cutoff."""
    if a.n < 2:
        return np.zeros((0, 2), np.int64)
    return a.surface.host_close_pairs(a.pos, cutoff).astype(np.int64).reshape(-1, 2)


def _pairs(a: _Active, cutoff: float):
    """Pairs within geodesic distance ``cutoff``: (i, j, s, t_ij, t_ji, b) as numpy arrays (i < j)."""
    ij = _candidate_pairs(a, cutoff)
    i, j = ij[:, 0], ij[:, 1]
    if i.size == 0:
        empty = np.zeros((0, 3))
        return i, j, np.zeros(0), empty, empty, empty
    s, t_ij, t_ji, b = _bucketed(lambda x, y: _pair_geometry(a.surface, x, y), a.pos[i], a.pos[j])
    keep = s <= cutoff
    return i[keep], j[keep], s[keep], t_ij[keep], t_ji[keep], b[keep]


def _da(values, dims, units, long_name, coords=None):
    return xr.DataArray(values, dims=dims, coords=coords, attrs={"units": units, "long_name": long_name})


def _particle(a: _Active, values, units, long_name, fill=np.nan):
    return _da(a.scatter(values, fill), ("particle",), units, long_name)
