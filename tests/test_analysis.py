"""The standard observables of sphere_md.analysis, each against a configuration whose answer is known.

References: a triangular lattice patch laid on a large sphere with the exponential map (|psi_6| = 1, contact
numbers counted by hand, psi_6's phase turning with the lattice), a square patch (psi_6 = 0), a geodesic
icosahedron (exactly 12 five-fold cells, Euler), a perfect lattice wrapped around the strip (no defect), uniform
random points (g = 1, and the uncorrected normalisation visibly not), rigid rotations (T_g = 0) and a flow with
known fluctuations, and the stress of two pressed disks worked out by hand.  Inactive slots must change nothing.
"""

import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

import sphere_md as sm
from sphere_md import analysis
from sphere_md.state import make_state


def _chart(n):
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    return np.arctan2(np.hypot(n[:, 0], n[:, 1]), n[:, 2]), np.mod(np.arctan2(n[:, 1], n[:, 0]), 2 * np.pi)


def _exp_at_equator(radius, along_theta, along_phi):
    """Exponential map at (theta, phi) = (pi/2, 0), where e_theta = -z and e_phi = +y (Rodrigues, numpy)."""
    p, e_theta, e_phi = np.array([1.0, 0, 0]), np.array([0, 0, -1.0]), np.array([0, 1.0, 0])
    v = along_theta[:, None] * e_theta + along_phi[:, None] * e_phi
    length = np.linalg.norm(v, axis=-1)
    unit = v / np.where(length > 0, length, 1.0)[:, None]
    angle = (length / radius)[:, None]
    return _chart(p * np.cos(angle) + unit * np.sin(angle))


def _lattice(radius, spacing, m, rotation=0.0, square=False):
    """Rhombic triangular (or square) lattice patch of (2m+1)^2 sites around the equator point phi = 0."""
    i, j = (x.ravel().astype(float) for x in np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1), indexing="ij"))
    if square:
        a_phi, a_theta = spacing * i, spacing * j
    else:
        a_phi, a_theta = spacing * (i + 0.5 * j), spacing * j * math.sqrt(3) / 2
    c, s = math.cos(rotation), math.sin(rotation)
    # Rotation by +beta from e_theta towards e_phi: the bond angle alpha = atan2(phi-part, theta-part) grows by beta.
    rt, rp = c * a_theta - s * a_phi, s * a_theta + c * a_phi
    theta, phi = _exp_at_equator(radius, rt, rp)
    interior = (np.abs(i) < m) & (np.abs(j) < m)
    return theta, phi, interior


BIG = sm.Params(radius=1000.0, latitude=0.05)  # band 100 d wide, curvature negligible over a 20 d patch


def _state(theta, phi, v_theta=None, v_phi=None, **kw):
    zero = np.zeros_like(theta)
    return make_state(theta, phi, zero if v_theta is None else v_theta, zero if v_phi is None else v_phi, **kw)


def _padded(state, extra_theta, extra_phi):
    """The same disks plus inactive slots at the given places (overlapping real disks on purpose)."""
    k = len(extra_theta)
    cat = lambda x, y: np.concatenate([np.asarray(x), y])  # noqa: E731
    return make_state(cat(state.theta, extra_theta), cat(state.phi, extra_phi), cat(state.v_theta, np.full(k, 3.0)),
                      cat(state.v_phi, np.full(k, -2.0)), active=cat(state.active, np.zeros(k, bool)))


# --- coordination and psi_6 -----------------------------------------------------------------------------------

def test_triangular_patch_contacts_and_psi6():
    m = 6
    theta, phi, interior = _lattice(BIG.radius, 0.995, m)
    state = _state(theta, phi)
    coord = analysis.coordination(state, BIG)
    side = 2 * m + 1
    # Nearest-neighbour bonds of a rhombus: (side-1) side along each lattice vector, (side-1)^2 on the diagonal.
    assert int(coord.n_contacts) == 2 * (side - 1) * side + (side - 1) ** 2
    assert np.all(coord.coordination.values[interior] == 6)
    assert np.all(coord.coordination.values[~interior] < 6)
    topo = analysis.defects(state, BIG)  # a patch on a nearly flat sphere: its inside is a perfect lattice
    assert np.all(topo.voronoi_neighbors.values[interior] == 6)
    assert float(coord.mean_coordination) == pytest.approx(2 * int(coord.n_contacts) / theta.size)
    order = analysis.bond_order(state, BIG)
    assert np.all(order.n_neighbors.values[interior] == 6)
    assert np.min(order.psi6_abs.values[interior]) > 0.9999
    # Bonds along e_phi (alpha = pi/2 + k pi/3): psi_6 = exp(6 i pi/2) = -1.
    assert np.allclose(np.exp(1j * order.psi6_arg.values[interior]), -1.0, atol=1e-3)
    # Just out of contact (spacing 1.005): no contact, still six neighbours within the cutoff.
    apart = _state(*_lattice(BIG.radius, 1.005, m)[:2])
    assert int(analysis.coordination(apart, BIG).n_contacts) == 0
    assert np.all(analysis.bond_order(apart, BIG).n_neighbors.values[interior] == 6)


def test_psi6_phase_follows_rotation_and_square_lattice_has_none():
    beta = 0.07
    theta, phi, interior = _lattice(BIG.radius, 1.0, 4, rotation=beta)
    psi = analysis.bond_order(_state(theta, phi), BIG)
    assert np.allclose(np.exp(1j * psi.psi6_arg.values[interior]), -np.exp(6j * beta), atol=1e-3)
    assert float(psi.psi6_global) > 0.999
    theta, phi, interior = _lattice(BIG.radius, 1.0, 4, square=True)
    square = analysis.bond_order(_state(theta, phi), BIG)
    assert np.all(square.n_neighbors.values[interior] == 4)
    assert np.max(square.psi6_abs.values[interior]) < 1e-3


def test_inactive_disks_count_nowhere():
    theta, phi, interior = _lattice(BIG.radius, 0.99, 3)
    rng = np.random.default_rng(4)
    state = _state(theta, phi, rng.normal(size=theta.size), rng.normal(size=theta.size))
    padded = _padded(state, theta[:5] + 1e-4, phi[:5])  # inactive disks overlapping real ones
    for fn in (analysis.coordination, analysis.bond_order, analysis.granular_temperature, analysis.contact_stress,
               analysis.pair_correlation):
        ref, pad = fn(state, BIG), fn(padded, BIG)
        for name, var in ref.data_vars.items():
            got = pad[name].values
            if "particle" in var.dims:
                got = got[: theta.size]
                assert np.all((pad[name].values[theta.size:] == 0) | np.isnan(pad[name].values[theta.size:]))
            np.testing.assert_allclose(got, var.values, rtol=1e-12, atol=1e-14, err_msg=f"{fn.__name__}: {name}")


# --- defects ----------------------------------------------------------------------------------------------------

def _icosphere(frequency):
    golden = (1 + math.sqrt(5)) / 2
    base = np.array([[0, s1, s2 * golden] for s1 in (-1, 1) for s2 in (-1, 1)]
                    + [[s1, s2 * golden, 0] for s1 in (-1, 1) for s2 in (-1, 1)]
                    + [[s2 * golden, 0, s1] for s1 in (-1, 1) for s2 in (-1, 1)], float)
    points = []
    for a, b, c in ConvexHull(base).simplices:
        for i in range(frequency + 1):
            for j in range(frequency + 1 - i):
                k = frequency - i - j
                points.append((i * base[a] + j * base[b] + k * base[c]) / frequency)
    points = np.array(points)
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    return np.unique(np.round(points, 9), axis=0)


def test_geodesic_icosahedron_has_twelve_fivefold_cells():
    points = _icosphere(4)
    assert points.shape[0] == 10 * 4**2 + 2
    for seed in range(50):  # a rotation that keeps every point 3 degrees from the poles
        rotated = Rotation.random(random_state=seed).apply(points)
        if np.max(np.abs(rotated[:, 2])) < math.cos(math.radians(3)):
            break
    theta, phi = _chart(rotated)
    params = sm.Params(radius=8.0, latitude=math.radians(89.9))
    topo = analysis.defects(_state(theta, phi), params, wall_layer=0.0)
    assert int(topo.n_interior) == points.shape[0]
    assert (int(topo.n5), int(topo.n7), int(topo.n_other)) == (12, 0, 0)
    assert int(topo.charge) == 12  # 6 chi of the sphere


def test_lattice_wrapped_on_the_strip_has_no_defect():
    cols, rows, a = 24, 8, 1.0
    radius = cols * a / (2 * math.pi)
    row_h = a * math.sqrt(3) / 2
    width = (rows - 1) * row_h + 1.0
    params = sm.Params(radius=radius, latitude=width / (2 * radius), flat=True)
    k, i = (x.ravel() for x in np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij"))
    x = (i + 0.5 * (k % 2)) * a
    y = (k - (rows - 1) / 2) * row_h
    state = _state(np.pi / 2 - y / radius, np.mod(x / radius, 2 * np.pi))
    topo = analysis.defects(state, params)
    inner = topo.boundary.values == 0
    assert int(topo.n_interior) == cols * (rows - 2)
    assert np.all(topo.voronoi_neighbors.values[inner] == 6)
    assert (int(topo.n5), int(topo.n7)) == (0, 0)
    for neighbors in ("cutoff", "voronoi"):
        order = analysis.bond_order(state, params, neighbors=neighbors)
        assert float(order.psi6_local) > 1 - 1e-9
        assert np.all(order.n_neighbors.values[inner] == 6)
    # One disk moved across a row by 0.65 spacing (past the circumcircle, 0.577): the disks around it become 5/7-fold.
    theta = np.asarray(state.theta).copy()
    theta[cols * 3 + 5] -= 0.65 * a / radius
    broken = analysis.defects(_state(theta, np.asarray(state.phi)), params)
    assert int(broken.n5) + int(broken.n7) > 0


# --- pair correlation -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("flat", [False, True])
def test_g_of_uniform_points_is_one_despite_the_walls(flat):
    params = sm.Params(radius=10.0, latitude=0.3, flat=flat)  # band 6 d wide: the walls matter at s ~ 4
    rng = np.random.default_rng(7)
    n, margin = 1500, 0.5
    half = float(params.latitude) - margin / float(params.radius)
    if flat:
        theta = np.pi / 2 - rng.uniform(-half, half, n)
    else:
        theta = np.arccos(rng.uniform(math.cos(np.pi / 2 + half), math.cos(np.pi / 2 - half), n))
    state = _state(theta, rng.uniform(0, 2 * np.pi, n))
    g = analysis.pair_correlation(state, params, s_max=4.0, bin_width=0.2, margin=margin)
    assert g.sizes["s"] == 20
    sigma = 1 / np.sqrt(g.expected_count.values)
    assert np.all(np.abs(g.g.values - 1) < 5 * sigma + 0.02), g.g.values
    assert abs(float(np.average(g.g.values, weights=g.expected_count.values)) - 1) < 0.01
    # The same counts over the naive shell (no band correction) would be far off at large s: the test has teeth.
    s, width = g.s.values, 0.2
    shell = 2 * np.pi * s * width if flat else 2 * np.pi * 10.0 * np.sin(s / 10.0) * width
    area = 2 * np.pi * 10.0 * (2 * 10.0 * half) if flat else 4 * np.pi * 100.0 * math.sin(half)
    naive = g.pair_count.values / (n * (n - 1) / area * shell)
    assert naive[-1] < 0.85
    # Ideal-gas points have little hexatic order once every disk has its full Voronoi shell.
    assert float(analysis.bond_order(state, params, neighbors="voronoi").psi6_local) < 0.6


def test_g_of_a_placed_packing_starts_at_contact():
    params = sm.Params(radius=10.0)
    state = sm.random_state(params, 400, seed=1)
    g = analysis.pair_correlation(state, params, s_max=3.0, bin_width=0.05)
    s = g.s.values
    assert np.all(g.pair_count.values[s < 0.975] == 0)
    first = np.argmax(s > 1.0)
    assert g.g.values[first] > 1.5  # the contact peak of a random packing at area fraction 0.35


# --- granular temperature -------------------------------------------------------------------------------------

def _band_points(params, n, rng):
    half = float(params.latitude) - 0.5 / float(params.radius)
    return np.pi / 2 + rng.uniform(-half, half, n), rng.uniform(0, 2 * np.pi, n)


@pytest.mark.parametrize("flat", [False, True])
def test_granular_temperature_removes_the_mean_flow_exactly(flat):
    params = sm.Params(radius=10.0, flat=flat)
    rng = np.random.default_rng(3)
    n = 300
    theta, phi = _band_points(params, n, rng)
    mass = rng.uniform(0.5, 2.0, n)
    rho = np.ones(n) if flat else 10.0 * np.sin(theta)
    rigid = _state(theta, phi, np.zeros(n), 0.8 * rho, mass=mass)
    assert float(analysis.granular_temperature(rigid, params).granular_temperature) < 1e-20
    assert float(sm.kinetic_energy(rigid)) > 10.0
    # Fluctuations with zero bin mean and zero bin L_z, on top of a per-bin rotation and meridional flow.
    temp = analysis.granular_temperature(rigid, params, n_bins=5)
    edges = np.linspace(np.pi / 4, 3 * np.pi / 4, 6)
    b = np.clip(np.searchsorted(edges, theta, side="right") - 1, 0, 4)
    d_theta, d_phi = rng.normal(size=n), rng.normal(size=n)
    for k in range(5):
        sel = b == k
        w = mass[sel]
        d_theta[sel] -= np.sum(w * d_theta[sel]) / np.sum(w)
        d_phi[sel] -= np.sum(w * rho[sel] * d_phi[sel]) / np.sum(w * rho[sel] ** 2) * rho[sel]
    omega, flow = rng.normal(size=5), rng.normal(size=5)
    state = _state(theta, phi, flow[b] + d_theta, omega[b] * rho + d_phi, mass=mass)
    temp = analysis.granular_temperature(state, params, n_bins=5)
    expected = np.sum(mass * (d_theta**2 + d_phi**2)) / (2 * n)
    assert float(temp.granular_temperature) == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(temp.bin_angular_velocity.values, omega, rtol=1e-10)
    np.testing.assert_allclose(temp.bin_mean_v_theta.values, flow, rtol=1e-10)
    # One bin: N T_g = KE - L_z^2 / (2 I_z) - P_theta^2 / (2 M), with sphere_md.observables' KE_rot.
    v_t, v_p = rng.normal(size=n), rng.normal(size=n)
    noisy = _state(theta, phi, v_t, v_p, mass=mass)
    one = analysis.granular_temperature(noisy, params, n_bins=1)
    expected = float(sm.kinetic_energy(noisy) - sm.kinetic_energy_rotation(noisy, params)) - np.sum(
        mass * v_t) ** 2 / (2 * np.sum(mass))
    assert n * float(one.granular_temperature) == pytest.approx(expected, rel=1e-10)
    # More bins fit more of the flow (least squares over a larger family): T_g can only fall.
    assert float(analysis.granular_temperature(noisy, params, n_bins=5).granular_temperature) <= float(
        one.granular_temperature)
    # One bin cannot remove a differential rotation: T_g > 0.
    one = analysis.granular_temperature(_state(theta, phi, np.zeros(n), omega[b] * rho, mass=mass), params, n_bins=1)
    assert float(one.granular_temperature) > 0.05


# --- contact stress -----------------------------------------------------------------------------------------------

def _pair(params, separation, along, theta0=np.pi / 2, vi=(0.0, 0.0)):
    """Disk i at (theta0, 0) and disk j a geodesic distance ``separation`` away along e_phi or e_theta."""
    radius = float(params.radius)
    if params.flat or along == "theta":
        dt, dp = (separation / radius, 0.0) if along == "theta" else (0.0, separation / radius)
    else:
        dt, dp = 0.0, separation / radius  # on the equator a parallel is a great circle
    theta, phi = np.array([theta0, theta0 + dt]), np.array([0.0, dp])
    return _state(theta, phi, np.array([vi[0], 0.0]), np.array([vi[1], 0.0]))


@pytest.mark.parametrize("flat", [False, True])
def test_stress_of_two_pressed_disks_by_hand(flat):
    params = sm.Params(radius=10.0, flat=flat)
    k_n, g_n, g_s, mu = 2000.0, 25.0, 25.0, 0.45
    area = 2 * np.pi * 10 * 2 * 10 * (np.pi / 4) if flat else 4 * np.pi * 100 * math.sin(np.pi / 4)
    delta, s = 0.01, 0.99
    # At rest, along the band: only sigma_phi_phi = K_n delta s / A.
    stress = analysis.contact_stress(_pair(params, s, "phi"), params)
    np.testing.assert_allclose(stress.stress.values, [[0, 0], [0, k_n * delta * s / area]], atol=1e-12)
    assert float(stress.pressure) == pytest.approx(k_n * delta * s / area / 2, rel=1e-9)
    # Along a meridian (off the equator on the sphere): sigma_theta_theta.
    stress = analysis.contact_stress(_pair(params, s, "theta", theta0=1.2), params)
    np.testing.assert_allclose(stress.stress.values, [[k_n * delta * s / area, 0], [0, 0]], atol=1e-12)
    # i approaches j at u (dashpot) and slides along e_theta at w: f on j = N e_phi + S e_theta (hand signs).
    for w in (0.1, 1.0):  # viscous, then Coulomb-capped shear
        u = 0.2
        normal = k_n * delta + g_n * u
        shear = min(g_s * w, mu * normal)
        stress = analysis.contact_stress(_pair(params, s, "phi", vi=(w, u)), params)
        np.testing.assert_allclose(stress.stress.values, [[0, shear * s / area], [0, normal * s / area]],
                                   rtol=1e-9, atol=1e-12)
    # Out of contact: zero.
    assert np.all(analysis.contact_stress(_pair(params, 1.001, "phi"), params).stress.values == 0)


# --- from a file --------------------------------------------------------------------------------------------------

def test_analyze_a_run_file(tmp_path):
    params = sm.Params(radius=6.0)
    state = sm.random_state(params, 60, seed=2)
    # chunk_steps = record_every: the same compiled program as tests/test_trajectory.py's runs.
    result = sm.simulate(params, state, steps=200, dt=1e-3, record_every=100, trajectory=True, chunk_steps=100)
    path = tmp_path / "run.nc"
    sm.write_netcdf(sm.to_xarray(result), path)
    out = analysis.analyze(path)
    final = result.final_state
    p2 = analysis.params_from_dataset(path)
    assert float(p2.radius) == 6.0 and float(p2.latitude) == pytest.approx(math.pi / 4)
    direct = analysis.coordination(final, params)
    assert float(out.mean_coordination) == float(direct.mean_coordination)
    assert float(out.granular_temperature) == pytest.approx(
        float(analysis.granular_temperature(final, params).granular_temperature), rel=1e-12)
    series = analysis.structure_series(path)
    assert series.sizes["time"] == 3
    assert float(series.mean_coordination[-1]) == float(direct.mean_coordination)
    assert int(result.series["n_contacts"][-1]) == int(direct.n_contacts)
