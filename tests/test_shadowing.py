"""Non-intrusive least-squares shadowing (sphere_md.shadowing), float64, on maps whose answers are known.

* The cat map translated by s c on the torus: the shadowing direction is the constant -(A - I)^-1 c (the bounded
  solution of v' = A v + c), and the translation leaves Lebesgue measure invariant, so dJ_bar/ds = 0 for any J.
* A nonlinear perturbation of the cat map: NILSS (segments, QR, the KKT solve) gives the same derivative as the
  least-squares problem written out directly over the whole trajectory (min sum |v_k|^2 subject to every
  v_{k+1} = Df v_k + df/dp, one dense solve): an independent second method for the machinery.  (That derivative,
  0.139, is not the derivative of the map's long-time average, which is ~0 by finite differences: shadowing
  orbits of dissipative perturbations of the cat map are not typical of the perturbed SRB measure, Chandramoorthy &
  Wang, J. Comput. Phys. 440 (2021) 110389; experiments/shadowing_validation.py measures it.  The test checks
  the algebra, not that shadowing applies.)
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sphere_md.shadowing import flat_state, nilss

jax.config.update("jax_enable_x64", True)

TWO_PI = 2.0 * np.pi
CAT = jnp.array([[2.0, 1.0], [1.0, 1.0]])


def _observable(u, p):
    return jnp.cos(TWO_PI * u[0]) + 0.5 * jnp.sin(TWO_PI * u[1])


def test_the_translated_cat_map_has_the_constant_shadow_and_a_zero_derivative():
    shift = jnp.array([1.0, 0.3])

    def step(u, p):
        return jnp.mod(CAT @ u + p["s"] * shift, 1.0)

    exact = -np.linalg.solve(np.asarray(CAT) - np.eye(2), np.asarray(shift))
    result = nilss(step, _observable, jnp.array([0.3, 0.71]), {"s": 0.0}, segments=400, segment_steps=10,
                   unstable=1)
    np.testing.assert_allclose(result.shadow_norm, [exact @ exact], rtol=0.03)
    assert abs(float(result.gradient[0])) < 0.02
    np.testing.assert_allclose(result.exponents, [np.log((3 + np.sqrt(5)) / 2)], rtol=1e-9)   # log lambda_u


def _perturbed(u, p):
    x, y = u
    return jnp.stack([jnp.mod(2 * x + y + p["a"] * jnp.sin(TWO_PI * x) / TWO_PI, 1.0),
                      jnp.mod(x + y + p["b"] * jnp.sin(TWO_PI * y) / TWO_PI, 1.0)])


def _direct_least_squares(u, p, steps, name):
    """min sum_k |v_k|^2 over v_0..v_K subject to v_{k+1} = Df_k v_k + df_k/dp (dense, the whole trajectory)."""
    states = [u]
    for _ in range(steps):
        states.append(_perturbed(states[-1], p))
    states = jnp.stack(states)
    jac = np.asarray(jax.vmap(jax.jacfwd(lambda v: _perturbed(v, p)))(states[:-1]))
    forcing = np.asarray(jax.vmap(lambda v: jax.jacfwd(lambda q: _perturbed(v, {**p, name: q}))(p[name]))(
        states[:-1]))
    b = np.zeros((2 * steps, 2 * (steps + 1)))
    for k in range(steps):
        b[2 * k:2 * k + 2, 2 * k:2 * k + 2] = -jac[k]
        b[2 * k:2 * k + 2, 2 * k + 2:2 * k + 4] = np.eye(2)
    v = (b.T @ np.linalg.solve(b @ b.T, forcing.reshape(-1))).reshape(steps + 1, 2)
    grad_j = np.asarray(jax.vmap(jax.grad(lambda s: _observable(s, p)))(states))
    return float(np.mean(np.sum(grad_j * v, axis=1)[:-1]))


def test_nilss_solves_the_least_squares_shadowing_problem():
    p = {"a": 0.1, "b": 0.05}
    u = jnp.array([0.3, 0.7])
    for _ in range(100):
        u = _perturbed(u, p)
    steps = 1200
    result = nilss(_perturbed, _observable, u, p, segments=steps // 20, segment_steps=20, unstable=1)
    for k, name in enumerate(("a", "b")):
        direct = _direct_least_squares(u, p, steps, name)
        # they differ by the start only (O(1 / K)): NILSS starts v in the span of its first, random, tangent, the
        # direct problem anywhere
        np.testing.assert_allclose(result.gradient[k], direct, rtol=0.05, atol=0.02)
    assert abs(result.gradient[0]) > 0.1          # the shadowing derivative of a, not zero (module docstring)


def test_the_state_may_be_any_pytree_with_integer_leaves_carried_along():
    tree = {"x": jnp.arange(3.0), "count": jnp.int32(4), "m": jnp.ones((2, 2))}
    x, rest, join = flat_state(tree)
    assert x.shape == (7,) and len(rest) == 1
    back = join(x * 2, rest)
    assert int(back["count"]) == 4 and np.array_equal(back["m"], 2 * np.ones((2, 2)))

    def step(state, p):
        return {"u": _perturbed(state["u"], p), "k": state["k"] + 1}

    result = nilss(step, lambda s, p: _observable(s["u"], p), {"u": jnp.array([0.3, 0.7]), "k": jnp.int32(0)},
                   {"a": 0.1, "b": 0.05}, segments=5, segment_steps=4, unstable=1)
    assert np.all(np.isfinite(result.gradient)) and result.coefficients.shape == (5, 1, 2)


def test_sensitivity_by_shadowing_says_so_and_refuses_what_it_cannot_do(tmp_path):
    """sm.sensitivity(method="shadowing") and sphere-md sensitivity --method shadowing: the per-replica NILSS of
    the window after average_from, the result and the file naming the method and the exponents found; a window
    with shadowing, and the neighbor list, refused with one line each; the window method says its name too."""
    import xarray as xr

    import sphere_md as sm
    from sphere_md.cli import main
    from sphere_md.inputs import InputError

    p = sm.Params(radius=4.0, drive_amplitude=0.15, drive_frequency=2.0)
    run = dict(steps=400, dt=2e-3, record_every=50, average_from=0.2, n=10, replicas=2, pairs="all")
    r = sm.sensitivity(p, None, ("gamma_n", "k_n"), method="shadowing", unstable=3, segment_steps=100, **run)
    assert r.options["method"] == "shadowing" and r.options["unstable"] == 3 and r.status == "complete"
    assert r.options["positive_exponents"] <= 3 and np.isfinite(r.options["largest_exponent"])
    assert all(np.isfinite(v) for v in (*r.gradient.values(), *r.gradient_stderr.values()))
    assert r.objective_replicas.shape == (2,) and r.kinetic_energy.shape == (2, 9)
    with pytest.raises(InputError, match="window"):
        sm.sensitivity(p, None, ("gamma_n",), method="shadowing", window=0.1, **run)
    with pytest.raises(InputError, match="all pairs"):
        sm.sensitivity(p, None, ("gamma_n",), method="shadowing", **{**run, "pairs": "neighbor"})
    assert sm.sensitivity(p, None, ("gamma_n",), **{**run, "replicas": 1}).options["method"] == "window"
    out = tmp_path / "s.nc"
    assert main(["sensitivity", "--out", str(out), "--n", "8", "--radius", "4", "--steps", "300", "--dt", "2e-3",
                 "--record-every", "50", "--average-from", "0.1", "--wrt", "gamma_n", "--method", "shadowing",
                 "--unstable", "2", "--pairs", "all", "--drive-amplitude", "0.15", "--drive-frequency", "2"]) == 0
    with xr.open_dataset(out) as ds:
        assert ds.attrs["method"] == "shadowing" and int(ds.attrs["unstable"]) == 2
        assert np.isfinite(float(ds["d_objective_d_gamma_n"]))
