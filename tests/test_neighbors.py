"""The O(N) neighbor list (sphere_md.neighbors) changes nothing: same pairs, same forces, same trajectory.

float64 (conftest enables x64).  Dense states come from random_state at area fraction ~0.8 with the
diameters then enlarged by up to 15 %, so that many pairs overlap.  The list against brute force (every pair
closer than the cutoff, across the phi seam and along the parallels), the pair loop and the whole force
evaluation against all pairs (1e-12), overflow flags, the skin rules, vmap over members; then the run loop:
``simulate(pairs="neighbor")`` against ``pairs="all"`` over 200 steps (1e-9), a forced overflow redone, a
resumed run bitwise, and a sweep over two radii.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sphere_md import forces, neighbors
from sphere_md.initial import area_fraction, random_state
from sphere_md.params import Params, theta_bounds
from sphere_md.simulation import AUTO_NEIGHBOR_MIN_N, initial_carry, resolve_pairs, simulate
from sphere_md.space import frame_of, pair_geometry, to_embedded
from sphere_md.state import State, make_state
from sphere_md.sweeps import sweep

# jitted once for the module (op-by-op dispatch of an N^2 pair loop costs seconds per call)
all_pairs = jax.jit(forces.all_pairs)
neighbor_pairs = jax.jit(neighbors.neighbor_pairs)
interactions = jax.jit(forces.interactions)
update = jax.jit(neighbors.update)
check_step = jax.jit(neighbors.check_step)


def dense_state(params: Params, fraction=0.8, seed=0, grow=0.15, inactive=0):
    """random_state at ``fraction`` with diameters drawn in [1, 1 + grow] (overlaps), last ``inactive`` masked."""
    n = int(fraction / area_fraction(params, 1))
    state = random_state(params, n, seed=seed, speed=1.0)
    rng = np.random.default_rng(seed + 100)
    diameter = state.diameter * jnp.asarray(rng.uniform(1.0, 1.0 + grow, n))
    active = np.ones(n, bool)
    if inactive:
        active[-inactive:] = False
    return dataclasses.replace(state, diameter=diameter, active=jnp.asarray(active))


def embedded(state: State, params: Params):
    return to_embedded(state.theta, state.phi, state.v_theta, state.v_phi, params.radius, params.flat)


def assert_same_outputs(a, b, rtol=1e-12):
    names = ("force", "dissipated power", "elastic energy", "n_contacts", "max overlap ratio", "max pair power",
             "ablation power and radial load")
    for name, x, y in zip(names, a, b, strict=True):
        x, y = (np.concatenate([np.ravel(np.asarray(v, np.float64)) for v in jax.tree_util.tree_leaves(z)])
                for z in (x, y))
        scale = max(float(np.max(np.abs(x), initial=0.0)), 1e-300)
        assert np.max(np.abs(x - y), initial=0.0) <= rtol * scale, name


def brute_force_pairs(pos, active, params: Params, cutoff):
    """Every ordered pair (i != j, both active) with geodesic distance < cutoff, from all N^2 distances."""
    s = np.asarray(pair_geometry(pos[:, None, :], pos[None, :, :], params.radius, params.flat)[0])
    act = np.asarray(active)
    close = (s < cutoff) & act[:, None] & act[None, :] & ~np.eye(len(act), dtype=bool)
    return {(int(i), int(j)) for i, j in zip(*np.nonzero(close), strict=True)}, s


def list_pairs(nbrs):
    idx = np.asarray(nbrs.idx)
    n = idx.shape[0]
    return {(i, int(j)) for i in range(n) for j in idx[i] if j < n}


def check_list(nbrs, pos, active, params: Params):
    """The list holds exactly the pairs closer than its cutoff (up to round-off at the cutoff), is symmetric,
    has no duplicates, and its half list holds each of its pairs exactly once (i < j, rows in order)."""
    cutoff = float(nbrs.cutoff)
    expected, s = brute_force_pairs(pos, active, params, cutoff)
    got = list_pairs(nbrs)
    assert not bool(nbrs.overflow)
    assert expected <= got, f"missing pairs: {sorted(expected - got)[:5]}"
    extra = got - expected
    assert all(abs(s[i, j] - cutoff) < 1e-9 for i, j in extra), f"pairs beyond the cutoff: {sorted(extra)[:5]}"
    idx = np.asarray(nbrs.idx)
    n = idx.shape[0]
    for i in range(n):
        row = idx[i][idx[i] < n]
        assert len(set(row.tolist())) == len(row), f"duplicate neighbours in row {i}"
        assert all(i in idx[j] for j in row), f"row {i} is not symmetric"
    pair_i, pair_j = np.asarray(nbrs.pair_i), np.asarray(nbrs.pair_j)
    used = pair_i < n
    half = list(zip(pair_i[used].tolist(), pair_j[used].tolist(), strict=True))
    assert [i for i, _ in half] == sorted(i for i, _ in half) and len(set(half)) == len(half)    # rows in order
    assert set(half) == {(i, j) for i, j in got if i < j}
    assert np.all(pair_j[~used] == n) and len(half) <= int(nbrs.max_pair_count) and len(half) <= nbrs.max_pairs
    return expected


@pytest.fixture(scope="module", params=[False, True], ids=["sphere", "strip"])
def dense(request):
    """A dense packing (many overlaps, 40 inactive disks), its embedding and its list: shared by the tests below."""
    params = Params(radius=8.0, flat=request.param)
    state = dense_state(params, inactive=40)
    pos, vel = embedded(state, params)
    nbrs = neighbors.allocate(pos, state.active, state.diameter, params)
    return params, state, pos, vel, nbrs


def test_pair_loop_and_forces_equal_all_pairs_on_a_dense_packing(dense):
    """Issue item 3: forces, dissipated power, energy, contacts of the list equal all pairs to 1e-12 (float64)."""
    params, state, pos, vel, nbrs = dense
    check_list(nbrs, pos, state.active, params)
    args = (pos, vel, state.active, state.diameter, state.mass, params)
    expected = all_pairs(*args)
    assert int(expected[3]) > state.n // 2                       # a dense packing: many contacts
    assert_same_outputs(expected, neighbor_pairs(*args, nbrs))
    assert_same_outputs(expected, neighbor_pairs(*args, nbrs.idx))    # half list made from the rows
    # The run loop's list carries its pair table (made at the rebuild).  The half list's gives the same outputs bit
    # for bit; the contact list's (the pairs closer than d_ij + skin / 4, compacted) the all-pairs ones to 1e-12.
    rebuild = jax.jit(neighbors.rebuild)
    with_table = rebuild(dataclasses.replace(nbrs, contact_capacity=0), pos, state.active, params,
                         (state.diameter, state.mass))
    assert with_table.table is not None and with_table.table.reference is None and nbrs.table is None
    for x, y in zip(jax.tree_util.tree_leaves(neighbor_pairs(*args, nbrs)),
                    jax.tree_util.tree_leaves(neighbor_pairs(*args, with_table)), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with_contacts = rebuild(nbrs, pos, state.active, params, (state.diameter, state.mass))
    assert with_contacts.table.reference is not None and not bool(with_contacts.overflow)
    assert int(with_contacts.max_contact_count) <= nbrs.contact_capacity < nbrs.max_pairs
    assert_same_outputs(expected, neighbor_pairs(*args, with_contacts))
    # The whole force evaluation (walls, gravity, potential energy, dissipated power) of the package, switched:
    # with the half list, and with the run loop's contact and wall lists, the bottom wall driven and at its
    # deepest (t = 1.5: A sin(2 pi f t) = -A, the parallel 0.2 d into the band).
    driven = params.replace(drive_amplitude=0.2, drive_frequency=0.5)
    listed = rebuild(nbrs, pos, state.active, driven, (state.diameter, state.mass))
    assert listed.table.wall_disks is not None and not bool(listed.overflow)
    assert 0 < int(listed.max_wall_count) <= listed.wall_capacity < state.n
    for p, t, lists in ((params, 0.3, nbrs), (driven, 1.5, nbrs), (driven, 1.5, listed)):
        full = interactions(pos, vel, state.active, state.diameter, state.mass, p, t)
        mine = interactions(pos, vel, state.active, state.diameter, state.mass, p, t, neighbors=lists)
        assert float(full.dissipated_power) > 0
        assert np.sum(np.asarray(full.min_wall_gap) < 0.5 * np.asarray(state.diameter)) > 10   # disks on the walls
        for name, x, y in zip(full._fields, full, mine, strict=True):
            if x is None:                                        # the spin model's fields
                assert y is None, name
                continue
            x, y = np.asarray(x), np.asarray(y)
            finite = np.isfinite(x)                              # min_wall_gap is inf for inactive disks
            np.testing.assert_array_equal(np.isfinite(y), finite, err_msg=name)
            scale = float(np.max(np.abs(x[finite]), initial=0.0))
            np.testing.assert_allclose(y[finite], x[finite], rtol=1e-12, atol=1e-12 * scale, err_msg=name)


def test_inactive_disks_are_nobodys_neighbour(dense):
    params, state, pos, vel, nbrs = dense
    idx = np.asarray(nbrs.idx)
    n = state.n
    assert np.all(idx[-40:] == n)
    assert not np.any(np.isin(idx, np.arange(n - 40, n)))


def test_max_pair_power_is_exact_for_a_law_that_is_not_dissipative():
    """max_pair_power (a pair's power from both of its ends, one half-list slot) matches all pairs where it
    is positive (a negative dashpot gamma_n, a law that pumps energy in), and every ablation's pair loop evaluated
    from each end (frames passed to both rows; sphere_md.ablations) matches too, its extra power and radial load
    included."""
    from sphere_md.ablations import PER_END

    for params in (Params(radius=3.0, gamma_n=-5.0),) + tuple(Params(radius=3.0, ablation=a) for a in PER_END):
        state = dense_state(params, seed=3)
        pos, vel = embedded(state, params)
        frames = frame_of(pos) if params.ablation != "none" else None
        nbrs = neighbors.allocate(pos, state.active, state.diameter, params)
        args = (pos, vel, state.active, state.diameter, state.mass, params)
        expected = all_pairs(*args, frames)
        if frames is None:
            assert float(expected[5]) > 0
        assert_same_outputs(expected, neighbor_pairs(*args, nbrs, frames))


def seam_and_parallel_state(params: Params):
    """Random disks plus pairs straddling phi = 0 / 2 pi, pairs hugging both parallels (and slightly beyond)."""
    rng = np.random.default_rng(7)
    theta_top, theta_bot = (float(x) for x in theta_bounds(params))
    r = float(params.radius)
    theta, phi = [], []
    # straddling the seam at several heights, closer than the cutoff
    for th in np.linspace(theta_top + 0.5 / r, theta_bot - 0.5 / r, 5):
        theta += [th, th + 0.3 / r]
        phi += [0.2 / r, 2 * np.pi - 0.5 / r]
    # along the parallels (their own centres within a quarter diameter of the wall, or past it)
    for th in (theta_top + 0.05 / r, theta_top - 0.3 / r, theta_bot - 0.05 / r, theta_bot + 0.3 / r):
        p0 = rng.uniform(0, 2 * np.pi)
        sin_t = 1.0 if params.flat else np.sin(th)
        for k in range(4):
            theta.append(th + rng.uniform(-0.1, 0.1) / r)
            phi.append(np.mod(p0 + k * 1.1 / (r * sin_t), 2 * np.pi))
    # a cloud of random disks
    n_rand = 200
    z0, z1 = np.cos(theta_bot), np.cos(theta_top)
    theta += list(np.arccos(rng.uniform(z0, z1, n_rand)) if not params.flat else
                  rng.uniform(theta_top, theta_bot, n_rand))
    phi += list(rng.uniform(0, 2 * np.pi, n_rand))
    n = len(theta)
    return make_state(np.array(theta), np.array(phi), np.zeros(n), np.zeros(n))


@pytest.mark.parametrize("params", [Params(radius=10.0), Params(radius=4.0, latitude=math.radians(70)),
                                    Params(radius=10.0, latitude=0.06), Params(radius=10.0, flat=True),
                                    Params(radius=10.0, latitude=0.06, flat=True)],
                         ids=["default-band", "wide-band", "one-row", "strip", "strip-one-row"])
def test_candidates_hold_every_close_pair(params):
    """Across the phi seam, along (and just beyond) both parallels, on one-row bands: no close pair missed."""
    state = seam_and_parallel_state(params)
    pos, _ = embedded(state, params)
    nbrs = neighbors.allocate(pos, state.active, state.diameter, params, skin=0.4)
    expected = check_list(nbrs, pos, state.active, params)
    # the seam pairs really are there (the test would be vacuous otherwise)
    assert any(abs(float(state.phi[i]) - float(state.phi[j])) > np.pi for i, j in expected)
    if float(params.latitude) == 0.06:
        assert nbrs.grid[0] == 1


def test_tiny_bands():
    for params in (Params(radius=0.6, latitude=1.2, flat=True), Params(radius=1.2, latitude=1.0)):
        state = seam_and_parallel_state(params)
        pos, _ = embedded(state, params)
        nbrs = neighbors.allocate(pos, state.active, state.diameter, params)
        check_list(nbrs, pos, state.active, params)


def test_overflow_is_flagged_and_reallocation_recovers_the_all_pairs_result(dense):
    params, state, pos, vel, _ = dense
    if params.flat:
        pytest.skip("one geometry is enough here")
    args = (pos, vel, state.active, state.diameter, state.mass, params)
    expected = all_pairs(*args)
    for capacities in (dict(cell_capacity=1), dict(max_neighbors=2), dict(max_pairs=10)):
        small = neighbors.allocate(pos, state.active, state.diameter, params, **capacities)
        assert bool(small.overflow)
        big = neighbors.reallocate(small, pos, state.active, state.diameter, params)
        assert not bool(big.overflow)
        assert (big.cell_capacity > small.cell_capacity or big.max_neighbors > small.max_neighbors
                or big.max_pairs > small.max_pairs)
        assert_same_outputs(expected, neighbor_pairs(*args, big))
    # An overflow met later, at a rebuild inside a compiled update, is flagged and stays flagged.
    nbrs = neighbors.allocate(pos, state.active, state.diameter, params, capacity_multiplier=1.0)
    assert not bool(nbrs.overflow)
    crowd = pos.at[:40].set(pos[0] + 1e-3 * jnp.arange(40.0)[:, None] * jnp.array([0.0, 0.0, 1.0]))
    crowd = crowd / jnp.linalg.norm(crowd, axis=-1, keepdims=True)
    crowd_active = state.active.at[:40].set(True)
    later = update(nbrs, crowd, crowd_active, params)
    assert bool(later.overflow) and int(later.max_occupancy) > nbrs.cell_capacity
    later = update(later, pos, state.active, params)
    assert bool(later.overflow)
    fixed = neighbors.reallocate(later, crowd, crowd_active, state.diameter, params)
    assert not bool(fixed.overflow)
    assert_same_outputs(all_pairs(crowd, vel, crowd_active, *args[3:]),
                        neighbor_pairs(crowd, vel, crowd_active, *args[3:], fixed))
    # a band too small for the grid (a member with a smaller radius than the one allocated for)
    assert bool(jax.jit(neighbors.rebuild)(nbrs, pos, state.active, params.replace(radius=jnp.asarray(6.5))).overflow)


def _moved(pos, params, distance, which=None, seed=5):
    """Every disk (or disk ``which``) moved by ``distance`` [d] in a random tangent direction."""
    rng = np.random.default_rng(seed)
    direction = rng.normal(size=pos.shape)
    if params.flat:
        direction[:, 2] = 0.0
    else:
        direction -= np.sum(direction * np.asarray(pos), -1, keepdims=True) * np.asarray(pos)
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    if which is not None:
        direction[np.arange(len(direction)) != which] = 0.0
    scale = 1.0 if params.flat else 1.0 / float(params.radius)
    p = pos + distance * scale * jnp.asarray(direction)
    return p if params.flat else p / jnp.linalg.norm(p, axis=-1, keepdims=True)


def test_skin_rules_rebuild_when_needed_flag_fast_steps_and_keep_every_contact(dense):
    """update() rebuilds from skin / 2 (1 - 1e-2) since the last build on, so the list it returns holds every
    contact at the positions it was given, however far a step went; check_step() flags a disk further than that
    from its reference position; up to that distance the list still holds every contact."""
    params, state, pos, vel, nbrs = dense
    skin = float(nbrs.skin)
    rebuild_at = neighbors.REBUILD_FRACTION * skin
    assert neighbors.REBUILD_FRACTION == pytest.approx(0.5 * (1 - 1e-2))
    args = (vel, state.active, state.diameter, state.mass, params)
    near = _moved(pos, params, 0.9 * rebuild_at)
    kept = update(nbrs, near, state.active, params)
    assert int(kept.n_builds) == int(nbrs.n_builds)
    assert not bool(check_step(kept, pos, near, state.active, params).overflow)
    assert_same_outputs(all_pairs(near, *args), neighbor_pairs(near, *args, kept))
    # the invariant itself: every disk 0.49 skin from its reference, the list is still complete
    edge = _moved(pos, params, 0.49 * skin, seed=7)
    assert not bool(check_step(nbrs, pos, edge, state.active, params).overflow)
    assert_same_outputs(all_pairs(edge, *args), neighbor_pairs(edge, *args, nbrs))
    rebuilt = update(nbrs, _moved(pos, params, 1.1 * rebuild_at), state.active, params)
    assert int(rebuilt.n_builds) == int(nbrs.n_builds) + 1
    # one disk taken further than skin / 2 in one step: the old list is flagged there, update() rebuilds it
    far = _moved(pos, params, 0.6 * skin, which=5)
    fast = check_step(nbrs, pos, far, state.active, params)
    assert bool(fast.overflow) and float(fast.max_step) == pytest.approx(0.6 * skin, rel=1e-3)
    assert not bool(check_step(nbrs, pos, far, state.active.at[5].set(False), params).overflow)
    refreshed = update(nbrs, far, state.active, params)
    assert int(refreshed.n_builds) == int(nbrs.n_builds) + 1
    assert not bool(check_step(refreshed, pos, far, state.active, params).overflow)
    # a change of the active mask forces a rebuild too
    masked = update(nbrs, pos, state.active.at[3].set(False), params)
    assert int(masked.n_builds) == int(nbrs.n_builds) + 1
    assert not np.any(np.asarray(masked.idx) == 3)



def test_contact_list_rules_keep_every_contact_and_rebuild_the_list_only_when_needed(dense):
    """The run loop's contact list (the half-list pairs closer than d_ij + CONTACT_FRACTION skin): complete with
    every disk 0.49 contact skin from its build; update() remakes it alone from contact skin / 2 (1 - 1e-2) on and
    the whole list only past (skin - contact skin) / 2; check_step() flags a disk further than contact skin / 2
    from the contact list's build, and update() there makes a list that holds every contact."""
    params, state, pos, vel, nbrs = dense
    statics = (state.diameter, state.mass)
    listed = jax.jit(neighbors.rebuild)(nbrs, pos, state.active, params, statics)
    skin, contact_skin = float(nbrs.skin), float(listed.contact_skin)
    assert listed.in_contact_mode and contact_skin == pytest.approx(neighbors.CONTACT_FRACTION * skin)
    assert 0 < neighbors.CONTACT_FRACTION < 1
    n_contacts = int(listed.max_contact_count)
    real_pairs = int(np.sum(np.asarray(listed.pair_i) < state.n))
    assert 0 < n_contacts < real_pairs                       # a strict subset of the half list
    args = (vel, state.active, state.diameter, state.mass, params)
    edge = _moved(pos, params, 0.49 * contact_skin, seed=7)
    assert not bool(check_step(listed, pos, edge, state.active, params).overflow)
    assert_same_outputs(all_pairs(edge, *args), neighbor_pairs(edge, *args, listed))
    # the guard's search for the deepest pair at a fault: the same pair from the contact list as from all pairs
    deepest = forces.deepest_contact(edge, state.active, state.diameter, params)
    assert float(deepest[0]) > 0.1 and int(deepest[1]) == int(forces.interactions(
        edge, vel, state.active, state.diameter, state.mass, params, 0.0).max_overlap_disk)
    np.testing.assert_allclose(np.asarray(forces.deepest_contact(edge, state.active, state.diameter, params, listed)),
                               np.asarray(deepest), rtol=1e-12)
    too_far = _moved(pos, params, 0.6 * contact_skin, which=5)
    assert bool(check_step(listed, pos, too_far, state.active, params).overflow)
    step = jax.jit(lambda nb, x: neighbors.update(nb, x, state.active, params, statics=statics))
    remade = step(listed, too_far)          # update() at the positions of the evaluation: valid there
    assert int(remade.n_contact_builds) == int(listed.n_contact_builds) + 1
    assert not bool(check_step(remade, pos, too_far, state.active, params).overflow)
    assert_same_outputs(all_pairs(too_far, *args), neighbor_pairs(too_far, *args, remade))
    kept = step(listed, _moved(pos, params, 0.9 * neighbors.REBUILD_FRACTION * contact_skin))
    assert (int(kept.n_builds), int(kept.n_contact_builds)) == (int(listed.n_builds), int(listed.n_contact_builds))
    moved = _moved(pos, params, 1.1 * neighbors.REBUILD_FRACTION * contact_skin)
    contacts_only = step(listed, moved)
    assert int(contacts_only.n_builds) == int(listed.n_builds)
    assert int(contacts_only.n_contact_builds) == int(listed.n_contact_builds) + 1
    np.testing.assert_array_equal(np.asarray(contacts_only.table.reference), np.asarray(moved))
    assert_same_outputs(all_pairs(moved, *args), neighbor_pairs(moved, *args, contacts_only))
    # the whole list is remade with the contact list once a disk is beyond (skin - contact skin) / 2 of its build
    assert neighbors.CONTACT_BUILD_FRACTION == pytest.approx(0.5 * (1 - neighbors.CONTACT_FRACTION))
    below = step(listed, _moved(pos, params, 0.9 * neighbors.CONTACT_BUILD_FRACTION * skin))
    assert int(below.n_builds) == int(listed.n_builds) and int(below.n_contact_builds) > int(listed.n_contact_builds)
    whole = step(listed, _moved(pos, params, 1.1 * neighbors.CONTACT_BUILD_FRACTION * skin))
    assert int(whole.n_builds) == int(listed.n_builds) + 1 and whole.in_contact_mode
    # too few contact slots: flagged at the build, never silently short
    short = jax.jit(neighbors.rebuild)(dataclasses.replace(nbrs, contact_capacity=n_contacts - 1), pos, state.active,
                                       params, statics)
    assert bool(short.overflow) and int(short.max_contact_count) == n_contacts
    kept_pairs = list(zip(np.asarray(short.table.i)[np.asarray(short.table.mask)].tolist(),
                          np.asarray(short.table.j)[np.asarray(short.table.mask)].tolist(), strict=True))
    assert len(kept_pairs) == len(set(kept_pairs)) == n_contacts - 1     # the excess dropped, no slot written twice
    # the contact slots: every near pair once, and neighbouring slots of different first disks (interleaved)
    table_i = np.asarray(listed.table.i)
    real = np.asarray(listed.table.mask)
    assert len(set(zip(table_i[real].tolist(), np.asarray(listed.table.j)[real].tolist(), strict=True))) == n_contacts
    assert not np.any(real[1:] & real[:-1] & (table_i[1:] == table_i[:-1]))
    # The wall list (the disks within d_i / 2 + contact skin (+ |A|) of a parallel): every disk that touches a wall
    # with every disk 0.49 contact skin from the build, at every phase of the drive, is in it.
    driven = params.replace(drive_amplitude=0.15, drive_frequency=0.5)
    walls = jax.jit(neighbors.rebuild)(nbrs, pos, state.active, driven, statics)
    listed_disks = set(np.asarray(walls.table.wall_disks)[np.asarray(walls.table.wall_mask)].tolist())
    assert 0 < len(listed_disks) == int(walls.max_wall_count) < state.n // 2
    for seed in range(4):
        moved = _moved(pos, params, 0.49 * contact_skin, seed=seed)
        for t in (0.5, 1.5):                                   # the bottom parallel at -A and +A of its rest
            gaps = np.asarray(interactions(moved, vel, state.active, state.diameter, state.mass, driven, t).min_wall_gap)
            touching = set(np.nonzero(gaps < 0.5 * np.asarray(state.diameter))[0].tolist())
            assert touching and touching <= listed_disks, sorted(touching - listed_disks)
    full = interactions(edge, vel, state.active, state.diameter, state.mass, driven, 1.5)
    mine = interactions(edge, vel, state.active, state.diameter, state.mass, driven, 1.5, neighbors=walls)
    for name in ("force", "dissipated_power", "injected_power", "potential_energy"):
        x, y = np.asarray(getattr(full, name)), np.asarray(getattr(mine, name))
        np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12 * float(np.max(np.abs(x))), err_msg=name)
    assert float(full.injected_power) != 0.0
    # too few wall slots: flagged, and reallocate makes room
    n_walls = int(walls.max_wall_count)
    starved = jax.jit(neighbors.rebuild)(dataclasses.replace(nbrs, wall_capacity=n_walls - 1), pos, state.active,
                                         driven, statics)
    assert bool(starved.overflow) and int(starved.max_wall_count) == n_walls
    assert neighbors.reallocate(starved, pos, state.active, state.diameter, driven).wall_capacity > n_walls
    # the model with spin keeps its springs per half-list slot: no contact list
    spin = jax.jit(neighbors.rebuild)(nbrs, pos, state.active, params.replace(spin=True), statics)
    assert not spin.in_contact_mode and spin.table.i.shape == spin.pair_i.shape


@pytest.mark.parametrize("capacity", [1, 7, 64, 96, 22656, 22657])
def test_interleaved_slots_are_a_permutation_that_spreads_row_order(capacity):
    rank = np.arange(capacity)
    slot = np.asarray(neighbors.interleaved_slot(jnp.asarray(rank), capacity))
    assert sorted(slot.tolist()) == rank.tolist()
    lanes = neighbors.interleave_lanes(capacity)
    assert capacity % lanes == 0 and (capacity % 64 != 0 or lanes == 64)
    order = np.argsort(slot)                    # the ranks held by slots 0, 1, ...
    spread = np.diff(order)[np.arange(1, capacity) % lanes != 0]
    assert np.all(spread == capacity // lanes)  # neighbouring slots within a lane group: capacity / lanes apart


def test_vmap_over_two_members_with_different_radii():
    members = [Params(radius=6.0), Params(radius=7.0)]
    states = [random_state(p, 250, seed=s) for p, s in zip(members, (0, 1), strict=True)]
    states = [dataclasses.replace(s, diameter=s.diameter * 1.1) for s in states]
    stack = lambda *x: jnp.stack(x)  # noqa: E731
    params = jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *members)
    state = jax.tree_util.tree_map(stack, *states)
    pos, vel = jax.vmap(lambda s, p: to_embedded(s.theta, s.phi, s.v_theta, s.v_phi, p.radius, p.flat))(state, params)
    nbrs = neighbors.allocate(pos, state.active, state.diameter, params, skin=0.3)   # the move below: > skin / 2
    assert nbrs.idx.shape[0] == 2 and not bool(jnp.any(nbrs.overflow))
    pairs = jax.jit(jax.vmap(neighbors.neighbor_pairs))(pos, vel, state.active, state.diameter, state.mass, params, nbrs)
    for m, p in enumerate(members):
        expected = all_pairs(pos[m], vel[m], state.active[m], state.diameter[m], state.mass[m], p)
        assert_same_outputs(expected, jax.tree_util.tree_map(lambda x, m=m: x[m], pairs))
        single = jax.tree_util.tree_map(lambda x, m=m: x[m], nbrs)
        check_list(single, pos[m], state.active[m], p)
    # update under vmap, the members agreeing through axis_name: a real cond, and member 0's move rebuilds both
    new = jnp.stack([_moved(pos[0], members[0], 0.15), pos[1]])
    upd = jax.vmap(lambda nb, x, a, p: neighbors.update(nb, x, a, p, axis_name="m"), axis_name="m")
    assert "cond" in str(jax.make_jaxpr(upd)(nbrs, new, state.active, params))
    out = jax.jit(upd)(nbrs, new, state.active, params)
    assert np.all(np.asarray(out.n_builds) == np.asarray(nbrs.n_builds) + 1)
    for m, p in enumerate(members):
        single = jax.tree_util.tree_map(lambda x, m=m: x[m], out)
        check_list(single, new[m], state.active[m], p)


def _padded_ensemble(members):
    """seam_and_parallel_state of each member, padded with inactive disks to one N, stacked with the params."""
    states = [seam_and_parallel_state(p) for p in members]
    n = max(int(s.theta.shape[0]) for s in states)

    def pad(s):
        extra = n - int(s.theta.shape[0])
        grown = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], extra, axis=0)]), s)
        return dataclasses.replace(grown, active=jnp.arange(n) < n - extra)

    state = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[pad(s) for s in states])
    params = jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v) for v in x]), *members)
    return params, state


@pytest.mark.parametrize("members", [
    [Params(radius=1.2, latitude=1.0), Params(radius=5.0), Params(radius=20.0)],
    [Params(radius=0.6, latitude=1.2, flat=True), Params(radius=10.0, flat=True)]], ids=["sphere", "strip"])
def test_each_member_builds_on_its_own_grid(members):
    """A sweep over radius: each member's cells are as many as its own band allows (a member with 1 or 2 cells
    around a periodic axis beside one with many), so a member's cells hold what they hold when it runs alone, and
    its list is complete and exact."""
    params, state = _padded_ensemble(members)
    pos, _ = jax.vmap(lambda s, p: embedded(s, p))(state, params)
    skin = 0.4
    nbrs = neighbors.allocate(pos, state.active, state.diameter, params, skin=skin)
    cutoff = float(nbrs.cutoff[0])
    own = [tuple(int(c) for c in neighbors.member_grid(p, jnp.asarray(cutoff, pos.dtype), nbrs.grid))
           for p in members]
    assert nbrs.grid == tuple(max(g[k] for g in own) for k in range(len(nbrs.grid)))
    assert min(g[1] for g in own) <= 2 < max(g[1] for g in own)      # a periodic axis of 1 or 2 cells beside many
    alone = [neighbors.allocate(pos[m], state.active[m], state.diameter[m], p, skin=skin)
             for m, p in enumerate(members)]
    assert [a.grid for a in alone] == own
    assert nbrs.cell_capacity == max(a.cell_capacity for a in alone)
    for m, p in enumerate(members):
        check_list(jax.tree_util.tree_map(lambda x, m=m: x[m], nbrs), pos[m], state.active[m], p)
    counts = [neighbors.member_grid_for(p, cutoff) for p in members]
    assert [tuple(int(c) for c in g) for g in counts] == own


# --- the run loop: simulate / sweep with pairs="neighbor" ---------------------------------------------------

RUN = dict(steps=200, dt=1e-3, record_every=10, chunk_steps=100)


@pytest.fixture(scope="module")
def moving():
    """A dense, fast system (R = 5, area fraction 0.7, diameters 1.05, speed 1.5) and its all-pairs run."""
    params = Params(radius=5.0)
    state = random_state(params, int(0.7 / area_fraction(params, 1)), seed=4, speed=1.5)
    state = dataclasses.replace(state, diameter=state.diameter * 1.05)
    return params, state, simulate(params, state, pairs="all", **RUN)


def _assert_runs_agree(a, b, atol=1e-9):
    for name in ("kinetic_energy", "potential_energy", "dissipated_energy", "angular_momentum_z"):
        np.testing.assert_allclose(b.series[name], a.series[name], rtol=0, atol=atol, err_msg=name)
    np.testing.assert_array_equal(b.series["n_contacts"], a.series["n_contacts"])
    for name in ("theta", "phi", "v_theta", "v_phi"):
        np.testing.assert_allclose(np.asarray(getattr(b.final_state, name)), np.asarray(getattr(a.final_state, name)),
                                   rtol=0, atol=atol, err_msg=name)


def test_trajectory_with_the_list_matches_all_pairs_and_resumes_bitwise(moving):
    """Issue item 3: simulate(pairs="neighbor") against pairs="all" over 200 steps (1e-9), the list rebuilt on
    the way; and continuing from the checkpoint after the first chunk is bitwise the uninterrupted run."""
    params, state, a = moving
    partials = []
    b = simulate(params, state, pairs="neighbor", skin=0.1, callback=partials.append, **RUN)
    assert (a.options["pairs"], b.options["pairs"]) == ("all", "neighbor")
    assert b.neighbor_stats["builds"] >= 6 and b.neighbor_stats["redone_chunks"] == 0   # rebuilt inside the chunks
    assert a.series["n_contacts"][-1] > 20 and a.series["dissipated_energy"][-1] > 0
    _assert_runs_agree(a, b)
    (partial,) = partials
    assert partial.carry.neighbors is None and int(partial.carry.neighbor_capacity[1]) > 0
    resumed = simulate(params, state, pairs="neighbor", skin=0.1, carry=partial.carry, previous=partial.series, **RUN)
    for name, values in b.series.items():
        np.testing.assert_array_equal(resumed.series[name], values, err_msg=name)
    for name in ("theta", "phi", "v_theta", "v_phi"):
        np.testing.assert_array_equal(np.asarray(getattr(resumed.final_state, name)),
                                      np.asarray(getattr(b.final_state, name)), err_msg=name)


def test_fast_steps_need_no_redo_as_the_list_is_refreshed_at_each_force_evaluation(moving):
    """Steps of 0.006 d, longer than half the contact skin at skin 0.1 (0.004 d): a list updated at the start of a
    step could not hold its contacts through such a step; the run loop refreshes the list at the positions of each
    force evaluation, so nothing is redone, and the run equals the all-pairs one.  (The fixture's N and chunk: its
    compiled programs serve these runs too.)"""
    params, moving_state, _ = moving
    state = random_state(params, moving_state.n, seed=5, speed=6.0)
    run = dict(RUN, steps=100)
    a = simulate(params, state, pairs="all", **run)
    b = simulate(params, state, pairs="neighbor", skin=0.1, **run)
    assert b.neighbor_stats["redone_chunks"] == 0 and b.neighbor_stats["builds"] >= 10
    assert a.series["n_contacts"][-1] > 5
    _assert_runs_agree(a, b)


def test_forced_overflow_is_redone_and_equals_the_all_pairs_run(moving):
    """A list far too small (1 slot per cell, 2 neighbours, 8 pairs, 4 contact slots, 1 wall slot) overflows: the
    chunk is redone, nothing is lost."""
    params, state, a = moving
    carry = initial_carry(state, params, "verlet")
    carry = dataclasses.replace(carry, neighbor_capacity=jnp.array([1, 2, 8, 4, 1], jnp.int32),
                                neighbor_skin=jnp.asarray(0.1))
    previous = {k: v[:1] for k, v in a.series.items()}
    b = simulate(params, state, pairs="neighbor", carry=carry, previous=previous, **RUN)
    assert b.neighbor_stats["redone_chunks"] >= 1
    _assert_runs_agree(a, b)


def test_sweep_with_the_list_matches_all_pairs_and_resumes_bitwise(moving):
    """vmap over members with different radii (capacity shared, rebuilds agreed through the member axis): each
    member equals its single all-pairs run (1e-9), and the sweep resumed from its checkpoint is bitwise the same.

    The members have the fixture's N, so the single runs reuse its compiled all-pairs program."""
    params, state, _ = moving
    n, radii = state.n, (5.0, 5.4)
    partials = []
    ds = sweep(Params(), radii, [n], 1, seed=9, speed=1.5, pairs="neighbor", callback=partials.append, **RUN)
    assert ds.attrs["pairs"] == "neighbor"
    for radius in radii:
        p = Params(radius=radius)
        single = simulate(p, random_state(p, n, seed=9, speed=1.5), pairs="all", **RUN)
        member = ds.sel(radius=radius, n=n, replica=0)
        assert single.series["n_contacts"][-1] > 10
        for name in ("kinetic_energy", "potential_energy", "dissipated_energy", "n_contacts"):
            np.testing.assert_allclose(member[name].values, single.series[name], rtol=0, atol=1e-9, err_msg=name)
        for name in ("theta", "phi", "v_theta", "v_phi"):
            np.testing.assert_allclose(member[name].values, np.asarray(getattr(single.final_state, name)), rtol=0,
                                       atol=1e-9, err_msg=name)
    resumed = sweep(Params(), [], [], resume=partials[0])
    for name in ds.data_vars:
        if ds[name].dtype.kind in "fiu":
            np.testing.assert_array_equal(resumed[name].values, ds[name].values, err_msg=name)


def test_auto_picks_all_pairs_for_small_n_and_the_list_for_large_n():
    assert resolve_pairs("auto", AUTO_NEIGHBOR_MIN_N - 1) == "all"
    assert resolve_pairs("auto", AUTO_NEIGHBOR_MIN_N) == "neighbor"
    assert resolve_pairs("all", 10**6) == "all" and resolve_pairs("neighbor", 3) == "neighbor"
    with pytest.raises(ValueError, match="pairs must be one of"):
        resolve_pairs("cells", 10)
