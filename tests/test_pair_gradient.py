"""The row-blocked reverse-mode derivative of the all-pairs loop (sphere_md.pair_gradient), float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sphere_md.forces import all_pairs
from sphere_md.initial import random_state
from sphere_md.pair_gradient import all_pairs_blocked_backward
from sphere_md.pair_sources import AllPairs
from sphere_md.params import Params
from sphere_md.space import to_embedded
from sphere_md.validation import InputError

jax.config.update("jax_enable_x64", True)


def _crowded(params, n=23, seed=1):
    """Embedded positions and velocities of ``n`` disks, with diameters grown so that many pairs overlap,
    and three inactive disk slots."""
    state = random_state(params, n, seed=seed, dtype=jnp.float64, max_area_fraction=0.8)
    pos, vel = to_embedded(state.theta, state.phi, state.v_theta, state.v_phi, params.radius, params.flat)
    active = state.active.at[jnp.array([2, 9, 17])].set(False)
    diameter = state.diameter * 1.5
    mass = state.mass * (1.0 + 0.3 * jnp.arange(n) / n)  # unequal masses exercise m_e
    return pos, vel, active, diameter, mass


def _functional(loop, weights):
    def value(pos, vel, diameter, mass, params, active):
        force, dissipated, energy, *_ = loop(pos, vel, active, diameter, mass, params)
        return jnp.sum(force * weights) + 0.3 * dissipated + 0.7 * energy

    return value


@pytest.mark.parametrize("law, blocks", [(dict(), (1, 7)), (dict(contact_law="hertz", clamp_normal=True), (4,)),
                                         (dict(flat=True), (40,))])
def test_blocked_backward_is_the_derivative_of_the_same_loop(law, blocks):
    """Chunks of pairs: one chunk, 7 chunks (253 pairs: a padded last chunk), 4 chunks, more chunks than
    disks."""
    params = Params(radius=3.0, mu=0.2, **law).astype(jnp.float64)
    pos, vel, active, diameter, mass = _crowded(params)
    weights = jax.random.normal(jax.random.PRNGKey(0), pos.shape)

    def outputs_and_derivative(pos, vel, diameter, mass, params, active, count=None):
        loop = all_pairs if count is None else (lambda *a: all_pairs_blocked_backward(*a, blocks=count))
        grad = jax.grad(_functional(loop, weights), argnums=(0, 1, 2, 3, 4))(pos, vel, diameter, mass, params, active)
        return loop(pos, vel, active, diameter, mass, params), grad

    outputs_and_derivative = jax.jit(outputs_and_derivative, static_argnames="count")
    reference, exact = outputs_and_derivative(pos, vel, diameter, mass, params, active)
    assert int(reference[3]) >= 10  # many contacts, some at the Coulomb cap (mu = 0.2)
    for count in blocks:
        out, lean = outputs_and_derivative(pos, vel, diameter, mass, params, active, count=count)
        # forward: the same function.  Two programs (each loop compiled with its own derivative) are bitwise equal
        # under XLA's default CPU pipeline; the tests' legacy kernels (tests/conftest.py) fuse them differently,
        # measured 1 ulp on one force component, so the check is to a few ulp of each output's scale
        for a, b in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(reference), strict=True):
            a, b = np.asarray(a), np.asarray(b)
            if np.issubdtype(b.dtype, np.floating):
                np.testing.assert_allclose(a, b, rtol=0, atol=4 * np.finfo(b.dtype).eps * max(np.max(np.abs(b)), 1.0))
            else:
                np.testing.assert_array_equal(a, b)
        leaves_exact, leaves_lean = jax.tree_util.tree_leaves(exact), jax.tree_util.tree_leaves(lean)
        scale = max(float(jnp.max(jnp.abs(x))) for x in leaves_exact)
        for a, b in zip(leaves_exact, leaves_lean, strict=True):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12 * scale)
    # the derivative is not trivially zero: positions, velocities and the contact constants all matter
    assert float(jnp.max(jnp.abs(exact[0]))) > 1.0 and float(jnp.max(jnp.abs(exact[1]))) > 0.1
    assert abs(float(exact[4].k_n)) > 1e-6 and abs(float(exact[4].gamma_n)) > 1e-6


def test_unknown_pair_backward_is_refused():
    """The backward rule is the pair source's, not the model's: an unknown one is refused where it is chosen."""
    with pytest.raises(InputError, match="pair_backward must be one of autodiff, blocked"):
        AllPairs(backward="fused")
    with pytest.raises(TypeError):
        Params(pair_backward="blocked")      # out of Params (the model's constants and choices only)
