"""All forces of the model in one fused pass: contacts, walls, gravity (physics.md section 2).

Everything works on the embedding of :mod:`sphere_md.space` (unit normals n and tangent velocities in R^3, or
(x, y, 0) on the strip) and returns tangent forces in R^3, so the same code serves the sphere, the strip, and
every integrator.  One call gives the force, the dissipated and injected power, the potential energy and
the contact statistics, so an integrator never evaluates the pairs twice; XLA drops what a caller ignores.

Sign conventions, for the disk-disk contact (on disk i; j gets the mirror image):
  overlap        delta = d_ij - s_ij,  d_ij = (d_i + d_j) / 2
  approach rate  ds/dt = -(v_i . t_ij) - (v_j . t_ji)   (negative while approaching)
  normal force   F_n = K_n delta - m_e gamma_n ds/dt     acting along -t_ij (repulsive when positive)
                 (K_n delta^(3/2) for contact_law="hertz"; F_n >= 0 enforced only with clamp_normal)
  shear force    v_s = (v_i - v_j) . b_ij, F_s = -sign(v_s) min(m_e gamma_s |v_s|, mu |F_n|) along b_ij
  m_e            2 m_i m_j / (m_i + m_j), the paper's "mass of one disk" (= m for equal disks)
The dissipative part of F_n is F_n - K_n delta; its power on the pair is (F_n - K_n delta) ds/dt <= 0, the
shear power is -min(...) |v_s| <= 0.  Kinks: at delta = 0 the force is taken as zero (one-sided
derivative from outside), at v_s = 0 sign(0) = 0, and at the Coulomb switch the derivative is the active
branch's (jnp.minimum picks one); no norm is differentiated at zero.

Walls (the two parallels): a disk whose centre is closer than d_i/2 to a parallel feels a linear spring
K_n delta_w along the inward normal (-e_theta at the bottom, +e_theta at the top) plus a dashpot
m gamma_w (rate of delta_w) with gamma_w from :func:`sphere_md.params.wall_damping`; frictionless.  The bottom
parallel may vibrate, theta_bot(t) = theta_bot + (A/R) sin(2 pi f t): the dashpot then acts on the speed
relative to the wall, and the wall's force times the wall's speed is the injected power.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from sphere_md import ablations
from sphere_md.params import Params, theta_bounds, wall_damping
from sphere_md.space import chart_theta, frame_of, height, pair_geometry, up_tangent


class Interactions(NamedTuple):
    """Result of one force evaluation (per system; arrays are per disk).

    force               total tangent force on each disk, (N, 3) [m g]
    dissipated_power    -sum F_diss . v over all dissipative forces (>= 0 for a correct law) [m g^(3/2) d^(1/2)]
    injected_power      power delivered by the driven wall [same units]
    potential_energy    gravity + elastic contact + elastic wall energy [m g d]
    n_contacts          number of touching disk pairs
    max_overlap_ratio   max over contacts of delta / d_ij (the guard stops a run above 1/2), scalar
    max_overlap_disk    the disk of that contact (the smaller index of the first such pair in row order)
    min_wall_gap        per disk, distance of the centre inside the band [d] (< 0: outside), (N,)
    max_pair_power      max over pairs of the power of that pair's dissipative forces (> 0 exposes a law that
                        is not purely dissipative, such as the frame-difference ablation)
    torque              with spin (:mod:`sphere_md.rotation`): torque about each disk's normal (N,) [m g d]
    spring              with spin: the contacts' tangential springs xi after the step (per half-list slot)
    spring_removed      with spin: spring energy removed by resets in this evaluation [m g d] (dissipated)
    ablation_power      sum_i (F_i^ablation - F_i^correct) . v_i of the pair law's ablation (0 without one) [same
                        units as the powers]; the integrators add what their own part of an ablation injects
    radial_load         per disk, sum_j F_n,ij sin(s_ij / 2R) (the chord family's radial load, else 0) (N,) [m g]

    With an ablation (:mod:`sphere_md.ablations`) ``force`` is the ablated model's, while dissipated_power,
    potential_energy, n_contacts and the overlaps are the correct model's at the same state.
    """

    force: jnp.ndarray
    dissipated_power: jnp.ndarray
    injected_power: jnp.ndarray
    potential_energy: jnp.ndarray
    n_contacts: jnp.ndarray
    max_overlap_ratio: jnp.ndarray
    max_overlap_disk: jnp.ndarray
    min_wall_gap: jnp.ndarray
    max_pair_power: jnp.ndarray
    torque: jnp.ndarray | None = None
    spring: jnp.ndarray | None = None
    spring_removed: jnp.ndarray | None = None
    ablation_power: jnp.ndarray | None = None
    radial_load: jnp.ndarray | None = None


def pair_constants(diam_i, diam_j, mass_i, mass_j):
    """(d_ij, m_e) of pairs: the contact distance (d_i + d_j) / 2 [d] and the effective mass
    2 m_i m_j / (m_i + m_j) [m] (module docstring)."""
    return 0.5 * (diam_i + diam_j), 2.0 * mass_i * mass_j / (mass_i + mass_j)


def contact_pair_terms(pos_i, pos_j, vel_i, vel_j, diam_i, diam_j, mass_i, mass_j, pair_mask, params: Params):
    """The disk-disk law for a batch of (i, j) rows, broadcast over leading axes (the correct law; the ablations
    evaluated from each end are :func:`sphere_md.ablations.ablated_pair_end`).

    Returns (force_i (..., 3), dissipative_power_i (...), elastic_energy (...), touching (...),
    overlap_ratio (...)): the force of j on i, the power F_diss,ij . v_i of its dissipative part, the
    elastic energy of the pair (counted once per row, so a double loop halves it), the contact indicator.
    """
    s, t_ij, t_ji, b = pair_geometry(pos_i, pos_j, params.radius, params.flat)
    d_ij, m_e = pair_constants(diam_i, diam_j, mass_i, mass_j)
    overlap = d_ij - s
    touching = pair_mask & (overlap > 0)
    s_dot = -jnp.sum(vel_i * t_ij, -1) - jnp.sum(vel_j * t_ji, -1)
    v_s = jnp.sum((vel_i - vel_j) * b, -1)
    elastic, energy, normal, shear = _normal_and_shear(overlap, touching, s_dot, v_s, m_e, params)
    normal_dissipative = normal - elastic
    shear_force = shear[..., None] * b
    force = -normal[..., None] * t_ij + shear_force
    dissipative_force = -normal_dissipative[..., None] * t_ij + shear_force
    power = jnp.sum(dissipative_force * vel_i, -1)
    return force, power, energy, touching, jnp.where(touching, overlap / d_ij, 0.0)


def contact_pair_forces(pos_i, pos_j, vel_i, vel_j, diam_i, diam_j, mass_i, mass_j, pair_mask, params: Params,
                        spin=None, constants=None):
    """The disk-disk law evaluated once per unordered pair (i, j), for both disks (the half-list pair loop).

    The same law as :func:`contact_pair_terms` (module docstring), with one geometry evaluation for the pair:
    j sees the mirror geometry t_ji and b_ji = n_j x n_i / |.| = -b, the same s_dot and the same
    v_s = (v_j - v_i) . b_ji, hence the same F_n and F_s:

        force_i = -F_n t_ij + F_s b,    force_j = -F_n t_ji - F_s b
        pair_power = F_diss,i . v_i + F_diss,j . v_j = (F_n - K_n delta) ds/dt + F_s v_s   (<= 0)

    Returns (force_i (..., 3), force_j (..., 3), pair_power (...), elastic_energy (...) (once per pair),
    touching (...), overlap_ratio (...)) [m g, m g^(3/2) d^(1/2), m g d].  The correct law only: the ablations
    evaluated from each end are :func:`sphere_md.ablations.ablated_pair_end` (the pair loops call it).

    ``spin`` = (omega_i, omega_j, v_half_i, v_half_j, omega_half_i, omega_half_j, xi_old, dt) for disk spin and
    the Cundall-Strack spring (:mod:`sphere_md.rotation`): the spins at the force evaluation, the half-step
    velocities and spins (for the spring's increment), the springs before the step.  The slip then includes
    the spins, the energy the springs', and three outputs follow: torque (the same on both disks), xi after
    the step, spring energy removed by resets.

    ``constants`` = (d_ij, m_e) of each pair (:func:`pair_constants`), precomputed (then diam_* and mass_* are
    not used): the neighbor list keeps them between rebuilds (:class:`sphere_md.neighbors.PairTable`).
    """
    s, t_ij, t_ji, b = pair_geometry(pos_i, pos_j, params.radius, params.flat)
    d_ij, m_e = pair_constants(diam_i, diam_j, mass_i, mass_j) if constants is None else constants
    overlap = d_ij - s
    touching = pair_mask & (overlap > 0)
    s_dot = -jnp.sum(vel_i * t_ij, -1) - jnp.sum(vel_j * t_ji, -1)
    v_s = jnp.sum((vel_i - vel_j) * b, -1)
    ratio = jnp.where(touching, overlap / d_ij, 0.0)
    if spin is None:
        elastic, energy, normal, shear = _normal_and_shear(overlap, touching, s_dot, v_s, m_e, params)
        shear_power = shear * v_s
        extra = ()
    else:
        from sphere_md.rotation import lever_arm, tangential_force

        omega_i, omega_j, v_half_i, v_half_j, omega_half_i, omega_half_j, xi_old, dt = spin
        arm = lever_arm(s, params.radius, params.flat)
        v_s = v_s + arm * (omega_i + omega_j)
        v_s_half = jnp.sum((v_half_i - v_half_j) * b, -1) + arm * (omega_half_i + omega_half_j)
        elastic, energy, normal, _ = _normal_and_shear(overlap, touching, s_dot, v_s, m_e, params)
        # A spring exists while in contact and for the evaluation at which its contact opens (then reset, its
        # energy removed); pairs that were not touching have none (xi_old = 0 stays 0).
        xi_half = jnp.where(touching | (xi_old != 0), xi_old + dt * v_s_half, 0.0)
        shear, xi, shear_power, spring_energy, removed = tangential_force(v_s, xi_half, normal, m_e, touching,
                                                                          params)
        energy = energy + spring_energy
        extra = (arm * shear, xi, removed)
    shear_force = shear[..., None] * b
    force_i = -normal[..., None] * t_ij + shear_force
    force_j = -normal[..., None] * t_ji - shear_force
    pair_power = (normal - elastic) * s_dot + shear_power
    return (force_i, force_j, pair_power, energy, touching, ratio) + extra


def _normal_and_shear(overlap, touching, s_dot, v_s, m_e, params: Params):
    """(elastic part K_n delta, elastic energy, F_n, F_s) of touching pairs (0 elsewhere); module docstring."""
    delta = jnp.where(touching, overlap, 0.0)
    if params.contact_law == "hertz":
        # sqrt of a masked argument: sqrt'(0) = inf would make the forward-mode tangent 0 * inf = NaN.
        sqrt_delta = jnp.where(touching, jnp.sqrt(jnp.where(touching, overlap, 1.0)), 0.0)
        elastic = params.k_n * delta * sqrt_delta
        energy = 0.4 * params.k_n * delta * delta * sqrt_delta
    else:
        elastic = params.k_n * delta
        energy = 0.5 * params.k_n * delta * delta
    normal = elastic - m_e * params.gamma_n * s_dot
    if params.clamp_normal:
        normal = jnp.maximum(normal, 0.0)
    normal = jnp.where(touching, normal, 0.0)
    shear = -jnp.sign(v_s) * jnp.minimum(m_e * params.gamma_s * jnp.abs(v_s), params.mu * jnp.abs(normal))
    shear = jnp.where(touching, shear, 0.0)
    return elastic, energy, normal, shear


def all_pairs(pos, vel, active, diameter, mass, params: Params, frames=None):
    """The pair loop over all N^2 ordered pairs (i != j, both active); :func:`interactions` uses it by default.

    Returns (force (N, 3), dissipated power, elastic energy, n_contacts, (max_overlap_ratio, its disk),
    max_pair_power, (ablation power, radial load (N,))): with an ablation evaluated from each end
    (:func:`sphere_md.ablations.is_per_end`; ``frames`` = (e_theta, e_phi) of every disk) the force is the
    ablation's, the dissipated power, energy, contacts and overlap the correct law's at the same state,
    max_pair_power the ablated law's, and the last pair its extra power sum_i (F_i^ablation - F_i^correct) . v_i
    and the chord family's radial load sum_j F_n,ij sin(a_ij) per disk (zeros for the correct law).
    """
    n = pos.shape[0]
    pair_mask = active[:, None] & active[None, :] & ~jnp.eye(n, dtype=bool)
    if ablations.is_per_end(params):
        d_ij, m_e = pair_constants(diameter[:, None], diameter[None, :], mass[:, None], mass[None, :])
        fi = (frames[0][:, None, :], frames[1][:, None, :])
        fj = (frames[0][None, :, :], frames[1][None, :, :])
        force, power, energy, touching, ratio, extra_power, radial, law_power = ablations.ablated_pair_end(
            pos[:, None, :], pos[None, :, :], vel[:, None, :], vel[None, :, :], d_ij, m_e, pair_mask, params, fi, fj,
            _normal_and_shear)
        return (jnp.sum(force, axis=1), -jnp.sum(power), 0.5 * jnp.sum(energy), jnp.sum(touching) // 2,
                _deepest(jnp.triu(ratio, 1).reshape(-1), n), jnp.max(law_power + law_power.T, initial=0.0),
                (jnp.sum(extra_power), jnp.sum(radial, axis=1)))
    force, power, energy, touching, ratio = contact_pair_terms(
        pos[:, None, :], pos[None, :, :], vel[:, None, :], vel[None, :, :],
        diameter[:, None], diameter[None, :], mass[:, None], mass[None, :], pair_mask, params)
    pair_power = power + power.T
    return (jnp.sum(force, axis=1), -jnp.sum(power), 0.5 * jnp.sum(energy),
            jnp.sum(touching) // 2, _deepest(jnp.triu(ratio, 1).reshape(-1), n), jnp.max(pair_power, initial=0.0),
            no_ablation(pos))


def no_ablation(pos):
    """The (ablation power, radial load (N,)) of the correct law: zeros."""
    return jnp.zeros((), pos.dtype), jnp.zeros(pos.shape[:1], pos.dtype)


def _deepest(ratio, n, rows=None):
    """(max overlap ratio, the disk of that pair): ``ratio`` flat over pairs, ``rows`` their first disk, the
    smaller index (default: an N x N matrix flattened, row = index // N; all_pairs passes its upper triangle, so
    both loops name the smaller index of the deepest pair, its ratio computed from that end).

    The disk is that of the first pair in row order holding the maximum: the smallest index where ratio ==
    max, row = index // N, without ``rows``; with them, the smallest first disk among those pairs, which is
    the same for a list in any slot order (the contact list is interleaved).  jnp.argmax's answer, but plain
    reductions that XLA's CPU backend splits over threads (argmax's variadic reduce runs on one: 82 against
    29 us for 40 000 pairs).
    """
    if ratio.size == 0:
        return jnp.zeros((), ratio.dtype), jnp.zeros((), jnp.int32)
    largest = jnp.max(ratio)
    if rows is None:
        k = jnp.min(jnp.where(ratio == largest, jnp.arange(ratio.size, dtype=jnp.int32), ratio.size - 1))
        disk = k // n
    else:   # the first such pair in row order has the smallest first disk: the same in any slot order
        disk = jnp.min(jnp.where(ratio == largest, rows.astype(jnp.int32), n - 1))
    return jnp.maximum(largest, 0.0), disk.astype(jnp.int32)


def deepest_contact(pos, active, diameter, params: Params, neighbors=None):
    """(max overlap ratio delta / d_ij over the touching pairs, the disk of that pair) at ``pos``: the values
    :func:`interactions` reports as max_overlap_ratio / max_overlap_disk (same pair order, same tie rule), from
    the geometry alone, for the run-time guard to name the disk only at a fault.

    ``neighbors``: None (all pairs) or a :class:`sphere_md.neighbors.NeighborList` valid at ``pos`` (its table
    when it has one: a contact list holds every touching pair, in the half list's order).
    """
    n = pos.shape[0]
    if neighbors is None:
        s = pair_geometry(pos[:, None, :], pos[None, :, :], params.radius, params.flat)[0]
        d_ij = 0.5 * (diameter[:, None] + diameter[None, :])
        mask = active[:, None] & active[None, :] & ~jnp.eye(n, dtype=bool)
        rows = None
    else:
        from sphere_md.neighbors import pair_table  # neighbors builds on this module

        table = neighbors.table
        if table is None:   # the half list's (only d_ij is used: the diameters stand in for the masses)
            table = pair_table(neighbors.pair_i, neighbors.pair_j, active, diameter, diameter)
        s = pair_geometry(pos[table.i], pos[table.j], params.radius, params.flat)[0]
        d_ij, mask, rows = table.contact_diameter, table.mask, table.i
    overlap = d_ij - s
    ratio = jnp.where(mask & (overlap > 0), overlap / d_ij, 0.0)
    if neighbors is None:
        ratio = jnp.triu(ratio, 1).reshape(-1)
    return _deepest(ratio, n, rows)


def outside_band(pos, active, params: Params, t):
    """Per disk, whether its centre is outside the band at time t (a wall gap < 0 in :func:`wall_terms`).

    Without the polar angle: theta < theta_top <=> z > cos(theta_top) and theta > theta_bot(t) <=>
    z < cos(theta_bot(t)) for the unit normals (cos decreases on [0, pi]); on the strip y > R L or
    y < -R (L + offset).  A few ulps from the angle test at the parallels, where a disk is already half way
    into the wall's spring.
    """
    theta_top, theta_bot = theta_bounds(params)
    offset, _ = wall_drive(params, t)
    if params.flat:
        y = pos[..., 1]
        out = (y > params.radius * (jnp.pi / 2 - theta_top)) | (y < params.radius * (jnp.pi / 2 - theta_bot - offset))
    else:
        z = pos[..., 2]
        out = (z > jnp.cos(theta_top)) | (z < jnp.cos(jnp.minimum(theta_bot + offset, jnp.pi)))
    return active & out


def wall_drive(params: Params, t):
    """Bottom-wall offset and speed along e_theta: (A/R) sin(2 pi f t) [rad], 2 pi f A cos(2 pi f t) [d/time]."""
    omega = 2.0 * jnp.pi * params.drive_frequency
    return (params.drive_amplitude / params.radius) * jnp.sin(omega * t), params.drive_amplitude * omega * jnp.cos(omega * t)


def _wall_law(theta, e_theta, vel, active, diameter, mass, params: Params, t):
    """The two parallels' law for a batch of disks (per disk, broadcast over leading axes): (force (..., 3),
    dashpot power (...), injected power (...), elastic energy (...), gap to the nearer wall (...), pushes
    (bottom, top) (...)) [m g, m g^(3/2) d^(1/2), m g d, d]; zero for a disk touching neither."""
    u = jnp.sum(vel * e_theta, -1)
    theta_top, theta_bot = theta_bounds(params)
    offset, wall_speed = wall_drive(params, t)
    gamma_w = wall_damping(params)
    half = 0.5 * diameter
    gap_bottom = params.radius * (theta_bot + offset - theta)
    gap_top = params.radius * (theta - theta_top)

    def one_wall(gap, closing_speed):
        overlap = half - gap
        touching = active & (overlap > 0)
        delta = jnp.where(touching, overlap, 0.0)
        elastic = params.k_n * delta
        push = elastic + mass * gamma_w * closing_speed
        if params.clamp_normal:
            push = jnp.maximum(push, 0.0)
        push = jnp.where(touching, push, 0.0)
        # The disk moves away from this wall at -closing_speed in the wall's frame.
        dashpot_power = -(push - elastic) * closing_speed
        return push, dashpot_power, 0.5 * params.k_n * delta * delta

    push_bottom, power_bottom, energy_bottom = one_wall(gap_bottom, u - wall_speed)
    push_top, power_top, energy_top = one_wall(gap_top, -u)
    force = (push_top - push_bottom)[..., None] * e_theta
    gaps = jnp.where(active, jnp.minimum(gap_bottom, gap_top), jnp.inf)
    return (force, power_bottom + power_top, -push_bottom * wall_speed, energy_bottom + energy_top, gaps,
            (push_bottom, push_top))


def wall_terms(pos, vel, active, diameter, mass, params: Params, t, with_pushes: bool = False):
    """Soft frictionless parallels: (force (N, 3), dissipated power, injected power, elastic energy, gaps (N,)),
    and the walls' normal forces (bottom, top) (N,) each when ``with_pushes``."""
    theta, e_theta = chart_theta(pos, params.radius, params.flat)
    force, power, injected, energy, gaps, pushes = _wall_law(theta, e_theta, vel, active, diameter, mass, params, t)
    out = (force, -jnp.sum(power), jnp.sum(injected), jnp.sum(energy), gaps)
    return out + (pushes,) if with_pushes else out


def listed_wall_terms(force, pos, vel, diameter, mass, params: Params, t, wall_disks, wall_mask):
    """``force`` (N, 3) plus the walls' force, and the dissipated power, injected power and elastic energy of
    :func:`wall_terms`, from the disks of a wall list alone (``wall_disks`` (W,) int32, ascending, padded with
    N - 1; ``wall_mask`` (W,): a real slot of an active disk).  Equal to wall_terms' when the list holds every
    disk that touches a wall (the others feel no wall force): :mod:`sphere_md.neighbors` keeps that invariant in
    the run loop.  The slots' forces are added into ``force`` (the pair loop's buffer) rather than into a
    zeroed (N, 3) one of their own: one pass over the disks fewer."""
    wall_disks = wall_disks.astype(jnp.uint32)       # no wrap-around of negative indices (see neighbor_pairs)
    theta, e_theta = chart_theta(pos[wall_disks], params.radius, params.flat)
    slot_force, power, injected, energy, _, _ = _wall_law(theta, e_theta, vel[wall_disks], wall_mask,
                                                          diameter[wall_disks], mass[wall_disks], params, t)
    force = force.at[wall_disks].add(slot_force, indices_are_sorted=True)
    return force, -jnp.sum(power), jnp.sum(injected), jnp.sum(energy)


def near_walls(pos, active, diameter, params: Params, margin):
    """Per disk, whether its centre is within d_i / 2 + ``margin`` [d] of a parallel (the bottom one widened by
    the drive amplitude |A|, so that the test holds at every phase of the drive): the wall list's test."""
    theta, _ = chart_theta(pos, params.radius, params.flat)
    theta_top, theta_bot = theta_bounds(params)
    reach = 0.5 * diameter + margin
    return active & ((params.radius * (theta - theta_top) < reach)
                     | (params.radius * (theta_bot - theta) < reach + jnp.abs(params.drive_amplitude)))


def interactions(pos, vel, active, diameter, mass, params: Params, t, neighbors=None, spin=None) -> Interactions:
    """Every force on every disk at one instant (see the module docstring for the laws).

    ``neighbors``: None for the O(N^2) loop over all pairs (:func:`all_pairs`), or a
    :class:`sphere_md.neighbors.NeighborList` valid at ``pos`` (every pair closer than the largest diameter
    is in it) for the O(N) loop over its pairs (:func:`sphere_md.neighbors.neighbor_pairs`).  Both give the
    same outputs up to the round-off of the summation order.

    ``spin`` = (omega, v_half, omega_half, xi, dt) for ``Params(spin=True)`` (:mod:`sphere_md.rotation`; needs
    ``neighbors``): adds the contacts' springs and torques and the walls' friction.  (No ablation with spin:
    :func:`sphere_md.validation.validate_params` refuses the pair.)
    """
    act = active.astype(pos.dtype)
    if spin is not None and neighbors is None:
        raise ValueError("the model with spin keeps its tangential springs per neighbor-list pair: pass neighbors")
    frames = frame_of(pos) if ablations.is_per_end(params) else None
    if neighbors is None and params.pair_backward == "blocked" and frames is None:
        from sphere_md.pair_gradient import all_pairs_blocked_backward  # builds on this module

        pair_loop = all_pairs_blocked_backward(pos, vel, active, diameter, mass, params)
    elif neighbors is None:
        pair_loop = all_pairs(pos, vel, active, diameter, mass, params, frames)
    else:
        from sphere_md.neighbors import neighbor_pairs  # import here: neighbors builds on this module

        pair_loop = neighbor_pairs(pos, vel, active, diameter, mass, params, neighbors, frames, spin)
    f_pair, diss_pair, e_pair, n_contacts, (max_ratio, max_disk), max_pair_power = pair_loop[:6]
    ablation_power, radial_load = pair_loop[6]
    table, f_wall = getattr(neighbors, "table", None), None
    if spin is None and table is not None and table.wall_disks is not None:
        # The run loop's wall list (sphere_md.neighbors): the wall law over the disks near a parallel only, their
        # forces added into the pair loop's buffer.
        f_contacts, diss_wall, injected, e_wall = listed_wall_terms(f_pair, pos, vel, diameter, mass, params, t,
                                                                    table.wall_disks, table.wall_mask)
        wall_gap = wall_terms(pos, vel, active, diameter, mass, params, t)[4]     # dropped where unused
    else:
        f_wall, diss_wall, injected, e_wall, wall_gap, pushes = wall_terms(pos, vel, active, diameter, mass, params,
                                                                           t, with_pushes=True)
    extra = {}
    if spin is not None:
        from sphere_md.rotation import wall_friction_terms

        torque, spring, removed = pair_loop[7]
        e_phi = frame_of(pos)[1] if not params.flat else jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0], pos.dtype),
                                                                           pos.shape)
        f_tan, wall_torque, diss_friction = wall_friction_terms(jnp.sum(vel * e_phi, -1), spin[0], diameter, mass,
                                                                *pushes, params)
        f_wall = f_wall + f_tan[..., None] * e_phi
        diss_wall = diss_wall + diss_friction
        extra = dict(torque=(torque + wall_torque) * act, spring=spring, spring_removed=removed)
    if f_wall is not None:
        f_contacts = f_pair + f_wall
    f_gravity = -(params.gravity * mass * act)[..., None] * up_tangent(pos, params.flat)
    e_gravity = jnp.sum(params.gravity * mass * act * height(pos, params.radius, params.flat))
    return Interactions(
        force=(f_contacts + f_gravity) * act[..., None],
        dissipated_power=diss_pair + diss_wall,
        injected_power=injected,
        potential_energy=e_gravity + e_pair + e_wall,
        n_contacts=n_contacts,
        max_overlap_ratio=max_ratio,
        max_overlap_disk=max_disk,
        min_wall_gap=wall_gap,
        max_pair_power=max_pair_power,
        ablation_power=ablation_power,
        radial_load=radial_load * act,
        **extra,
    )
