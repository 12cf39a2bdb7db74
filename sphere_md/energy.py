"""The elastic contact energy as a jax-md pair energy on (theta, phi) positions, and its force on the sphere.

An independent second implementation of the elastic part of :mod:`sphere_md.forces` (physics.md sections 1-2,
issue 2): ``jax_md.smap.pair`` over ``jax_md.energy.soft_sphere`` with the geodesic metric built from
:func:`sphere_md.space.sphere_space`'s displacement (or the strip's).  soft_sphere is
U(r) = epsilon / alpha (1 - r / sigma)^alpha for r < sigma, so with sigma = d

  linear law (the paper's):  alpha = 2,   epsilon = K_n d^2    ->  U = K_n delta^2 / 2
  hertz law:                 alpha = 5/2, epsilon = K_n d^(5/2) ->  U = 2 K_n delta^(5/2) / 5

with delta = d - s the overlap, exactly the energies of :func:`sphere_md.laws.contact_pair_terms`.
The force follows from the coordinate gradient with the sphere's metric diag(R^2, R^2 sin^2 theta):
F_theta = -(1/R) dU/dtheta, F_phi = -(1/(R sin theta)) dU/dphi (on the strip, where theta = pi/2 - y/R and
phi = x/R, the same formula with sin theta replaced by 1).

jax-md is imported inside the functions: importing it costs seconds, and nothing else in the package
needs it.  Monodisperse disks only (one diameter ``d``), which is the paper's model.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sphere_md.params import Params, contact_law


def contact_energy_fn(params: Params, diameter=1.0):
    """U(R) for positions R of shape (N, 2) = (theta, phi): the elastic disk-disk energy, a jax-md pair energy.

    Uses ``params.k_n``, ``params.surface`` and ``params.contact_law``; every pair (i < j)
    counted once.  The metric is ``jax_md.space.metric`` of the sphere's (or strip's) displacement_fn, so
    distances are the geodesic ones.
    """
    from jax_md import energy, smap, space

    displacement_fn, _ = params.surface.space()
    metric = space.metric(displacement_fn)
    k_n = jnp.asarray(params.k_n)
    # alpha as an array: soft_sphere reads alpha.dtype (a Python float has none).
    alpha = jnp.asarray(contact_law(params).energy_exponent, k_n.dtype)   # U = K_n delta^alpha / alpha
    epsilon = k_n * diameter**alpha
    return smap.pair(energy.soft_sphere, metric, sigma=diameter, epsilon=epsilon, alpha=alpha)


def contact_force_fn(params: Params, diameter=1.0):
    """F(R) (N, 2): the elastic contact force on (e_theta, e_phi) from the coordinate gradient of U.

    F_theta = -(1/R) dU/dtheta, F_phi = -(1/(R sin theta)) dU/dphi (strip: sin theta -> 1).
    """
    energy_fn = contact_energy_fn(params, diameter)
    grad_fn = jax.grad(energy_fn)

    def force_fn(R):
        g = grad_fn(R)
        h_theta, h_phi = params.surface.lame_coefficients(R[:, 0])
        return -jnp.stack([g[:, 0] / h_theta, g[:, 1] / h_phi], -1)

    return force_fn
