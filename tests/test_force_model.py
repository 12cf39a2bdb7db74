"""The injected force model (sphere_md.forces.ForceModel over the pair sources of sphere_md.pair_sources), float64.

The integrators are factories over it; the run loop builds them over its own (the refreshed Verlet list, the
sensitivity's all-pairs backward).  These tests check that the composition does what it says: a refreshing list is
brought up to date where the forces are evaluated and a non-refreshing one is not, equal models give one static
integrator, the backward rule chosen reaches the pair loop of a run, and what cannot work is refused.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sphere_md import neighbors as nl
from sphere_md.contact_laws import LinearLaw
from sphere_md.forces import AllPairs, ForceModel, VerletList, interactions
from sphere_md.initial import random_state
from sphere_md.integrators import Integrator, get_integrator
from sphere_md.params import Params
from sphere_md.run_loop import initial_carry, run_integrator, scan_records

jax.config.update("jax_enable_x64", True)


def _packed(n=100, seed=3):
    params = Params(radius=4.0).astype(jnp.float64)
    state = random_state(params, n, seed=seed, dtype=np.float64)     # area fraction 0.55
    pos, vel = params.surface.embed(state.theta, state.phi, state.v_theta, state.v_phi)
    return params, state, pos, vel


def test_a_refreshing_list_is_rebuilt_where_the_forces_are_evaluated():
    """The list allocated at the start, evaluated after every disk moved 0.4 d (beyond skin / 2 = 0.15 d):
    VerletList() rebuilds it there and gives the all-pairs forces; VerletList(refresh=False) uses it as given
    (no build), which is what a caller that keeps its list valid asks for."""
    params, state, pos, vel = _packed()
    nbrs = ForceModel(VerletList()).init(nl.allocate(pos, state.active, state.diameter, params), pos, state.active,
                                         state.diameter, state.mass, params)
    moved = params.surface.drift(pos, vel / jnp.linalg.norm(vel, axis=-1, keepdims=True), jnp.zeros_like(vel),
                                 0.4)[0]
    args = (moved, vel, state.active, state.diameter, state.mass, params, 0.0)
    reference = jax.jit(interactions)(*args)
    inter, after = jax.jit(ForceModel(VerletList()).apply)(nbrs, *args)
    assert int(after.n_builds) == int(nbrs.n_builds) + 1 and not bool(after.overflow)
    np.testing.assert_allclose(inter.force, reference.force, rtol=1e-10, atol=1e-10)
    assert int(inter.n_contacts) == int(reference.n_contacts) > 10
    stale, same = jax.jit(ForceModel(VerletList(refresh=False)).apply)(nbrs, *args)
    assert int(same.n_builds) == int(nbrs.n_builds) and np.array_equal(same.pair_i, nbrs.pair_i)
    assert bool(nl.check_step(nbrs, pos, moved, state.active, params).overflow)      # stale there
    assert int(stale.n_contacts) != int(reference.n_contacts)
    # the default model takes its source from the state: all pairs for None, a list as given
    assert ForceModel().source(None) == AllPairs() and ForceModel().source(nbrs) == VerletList(refresh=False)


def test_integrators_over_equal_models_are_one_static_object():
    """A registered factory is cached: equal force models give the same integrator (one compiled program), a
    different model a different one; Integrator.over rebuilds a scheme over another model, keeping its name."""
    blocked = ForceModel(AllPairs("blocked"))
    a, b = get_integrator("verlet", blocked), get_integrator("verlet", ForceModel(AllPairs(backward="blocked")))
    assert a is b and hash(a) == hash(b)
    assert a != get_integrator("verlet") and get_integrator("verlet") == get_integrator("verlet", ForceModel())
    assert get_integrator("gear").over(blocked) == get_integrator("gear", blocked)
    assert get_integrator("gear").over(blocked).name == "gear" and a.step.forces == blocked


def _rollout_gradient(params, state, pairs):
    def objective(k_n):
        p = params.replace(k_n=k_n)
        carry = initial_carry(state, p, "verlet", pairs=pairs)
        carry, records = scan_records(carry, p, jnp.asarray(1e-3), jnp.asarray(0.0), integrator="verlet", n_records=2,
                                      record_every=5, pairs=pairs)
        return jnp.sum(records["kinetic_energy"])

    return objective


def test_the_chosen_backward_reaches_the_run_loops_pair_loop():
    """AllPairs("blocked") given to the run loop puts the chunked custom VJP in the rollout (its jaxpr holds a
    custom_vjp_call) and AllPairs() does not; the two give the same value and gradient (the same function)."""
    params = Params(radius=3.0).astype(jnp.float64)
    state = random_state(params, 12, seed=2, dtype=np.float64)
    k_n = jnp.asarray(2000.0)
    blocked, plain = (_rollout_gradient(params, state, AllPairs(b)) for b in ("blocked", "autodiff"))
    assert "custom_vjp_call" in str(jax.make_jaxpr(blocked)(k_n))
    assert "custom_vjp_call" not in str(jax.make_jaxpr(plain)(k_n))
    value_b, grad_b = jax.value_and_grad(blocked)(k_n)
    value_p, grad_p = jax.value_and_grad(plain)(k_n)
    assert float(value_b) == pytest.approx(float(value_p), rel=1e-12)
    assert float(grad_b) == pytest.approx(float(grad_p), rel=1e-9) and abs(float(grad_p)) > 0


def test_what_cannot_work_is_refused_with_one_line():
    params, state, pos, _ = _packed(n=70)
    nbrs = nl.allocate(pos, state.active, state.diameter, params)
    with pytest.raises(ValueError, match="pair_backward must be one of autodiff, blocked"):
        AllPairs("fused")
    with pytest.raises(ValueError, match="keeps no neighbor list"):
        ForceModel(AllPairs()).update(nbrs, pos, state.active, state.diameter, state.mass, params)
    with pytest.raises(ValueError, match="needs its list"):
        ForceModel(VerletList()).init(None)
    with pytest.raises(ValueError, match="needs its list"):
        ForceModel(VerletList()).init(None, pos, state.active, state.diameter, state.mass, params)
    with pytest.raises(ValueError, match="needs a neighbor list in the carry"):
        run_integrator("verlet", None, VerletList())
    verlet = get_integrator("verlet")
    mine = Integrator("my-verlet", verlet.init, verlet.step, verlet.to_state, verlet.positions)
    with pytest.raises(ValueError, match="has no factory over a force model"):
        run_integrator(mine, nbrs)
    assert run_integrator(mine, None) is mine


class _StiffLinear:
    """A law of one's own for the tests: F = 2 K_n delta, the linear law at twice K_n (so its times are those)."""

    name = "test-stiff-linear"
    energy_exponent = 2.0
    elastic = staticmethod(lambda k_n, overlap, touching: LinearLaw.elastic(2.0 * k_n, overlap, touching))
    contact_time = staticmethod(lambda k_n, gamma_n, mass=1.0, speed=None:
                                LinearLaw.contact_time(2.0 * k_n, gamma_n, mass, speed))
    restitution = staticmethod(lambda k_n, gamma_n, mass=1.0, speed=None:
                               LinearLaw.restitution(2.0 * k_n, gamma_n, mass, speed))


@pytest.fixture
def stiff_law():
    from sphere_md.contact_laws import CONTACT_LAWS, register

    law = register(_StiffLinear)
    yield law
    CONTACT_LAWS.pop(law.name)


def test_a_registered_law_runs_through_every_pair_loop_and_the_time_step_rule(stiff_law):
    """A law added with contact_laws.register and named in Params reaches the all-pairs loop, the list's loop,
    the blocked backward's forward pass and the time-step rule without an edit to the force code: F = 2 K delta at
    K_n = 1000 gives the linear law's forces, energy and contact time at K_n = 2000 (bit for bit: doubling is
    exact), and the same run of 40 steps.  A second law of the same name is refused."""
    from sphere_md.boundaries import near_walls
    from sphere_md.contact_laws import register
    from sphere_md.params import pair_contact_time

    params, state, pos, vel = _packed()
    pos = params.surface.drift(pos, vel / jnp.linalg.norm(vel, axis=-1, keepdims=True), jnp.zeros_like(vel), 0.3)[0]
    mine = params.replace(contact_law=stiff_law.name, k_n=1000.0).astype(jnp.float64)
    linear = params.replace(k_n=2000.0).astype(jnp.float64)
    # the walls' spring is K_n's, not the law's: only disks away from the parallels take part
    active = state.active & ~near_walls(pos, state.active, state.diameter, params, 0.5)
    state = state._replace(active=active) if hasattr(state, "_replace") else dataclasses.replace(state, active=active)
    args = (pos, vel, active, state.diameter, state.mass)
    nbrs = ForceModel(VerletList()).init(nl.allocate(pos, active, state.diameter, linear), pos, active,
                                         state.diameter, state.mass, linear)
    for model, neighbors in ((ForceModel(AllPairs()), None), (ForceModel(AllPairs("blocked")), None),
                             (ForceModel(VerletList(refresh=False)), nbrs)):
        a = jax.jit(model.evaluate)(neighbors, *args, mine, 0.0)
        b = jax.jit(model.evaluate)(neighbors, *args, linear, 0.0)
        assert int(a.n_contacts) > 5
        np.testing.assert_array_equal(a.force, b.force)
        assert float(a.potential_energy) == float(b.potential_energy)
    assert float(pair_contact_time(mine)) == float(pair_contact_time(linear))
    runs = [jax.jit(lambda c, p: scan_records(c, p, jnp.asarray(1e-3), jnp.asarray(0.0), integrator="verlet",
                                              n_records=4, record_every=10))(initial_carry(state, p, "verlet"), p)
            for p in (mine, linear)]
    for x, y in zip(jax.tree_util.tree_leaves(runs[0]), jax.tree_util.tree_leaves(runs[1]), strict=True):
        np.testing.assert_array_equal(x, y)
    assert float(jnp.max(runs[0][1]["kinetic_energy"])) > 0
    with pytest.raises(ValueError, match="registered already"):
        register(type("Other", (_StiffLinear,), {}))


def test_a_model_built_from_parts_is_the_params_model_and_disagreements_are_refused():
    """force_model(surface, boundary, law, pairs, ablation) names the parts of a model; built from the parts Params
    names it is the same static object's equal as force_model_of(params) and gives the same forces as the bare
    ForceModel (which takes every part from params); a part that disagrees with the Params evaluated is refused
    with one line naming both (Params is what the files record)."""
    from sphere_md.ablations import ABLATION_RULES
    from sphere_md.boundaries import NoWalls, Parallels
    from sphere_md.contact_laws import HertzLaw
    from sphere_md.forces import force_model, force_model_of
    from sphere_md.surfaces.sphere import Sphere

    params, state, pos, vel = _packed(n=40)
    named = force_model("band", "parallels", "linear", AllPairs(), "none")
    built = force_model(Sphere, Parallels, LinearLaw, AllPairs(), ABLATION_RULES["none"])
    assert named == built == force_model_of(params, AllPairs()) and hash(named) == hash(built)
    assert get_integrator("verlet", named) is get_integrator("verlet", built)
    args = (None, pos, vel, state.active, state.diameter, state.mass, params, 0.0)
    a, b = jax.jit(named.evaluate)(*args), jax.jit(ForceModel(AllPairs()).evaluate)(*args)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    for model, what in ((force_model(surface="strip"), "surface is 'strip'"),
                        (force_model(law=HertzLaw), "contact law is 'hertz'"),
                        (force_model(boundary=NoWalls), "boundary is 'NoWalls'"),
                        (force_model(ablation="radial-to-tangential"), "ablation is 'radial-to-tangential'")):
        with pytest.raises(ValueError, match=what) as error:
            model.evaluate(*args)
        assert "\n" not in str(error.value)
    with pytest.raises(ValueError, match="law must be one of"):
        force_model(law="cubic")
