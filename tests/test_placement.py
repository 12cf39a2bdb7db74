"""Random initial states (issue 2, "What to build"): non-overlapping, inside the band, uniform by area,
reproducible from the seed, up to the documented area-fraction limit; velocities of the given speed.

Independent references: a brute-force numpy double loop for the geodesic distances (not the k-d tree of the
placement), the fused force kernel for the contact count, Kolmogorov-Smirnov tests for uniformity.  The
timing at N = 10^4 (area fraction 0.8) is measured outside CI: docs/results/core.md.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import sphere_md as sm
from sphere_md.forces import interactions
from sphere_md.initial import MAX_AREA_FRACTION, PlacementError, area_fraction, place_disks, random_velocities
from sphere_md.space import to_embedded

LAT = math.radians(45.0)


def _radius_for(n, fraction, flat=False, lat=LAT):
    """Sphere (or strip) radius at which n unit disks fill ``fraction`` of the band."""
    per_r2 = 2 * math.pi * 2 * lat if flat else 4 * math.pi * math.sin(lat)
    return math.sqrt(n * math.pi / 4 / fraction / per_r2)


def _min_distance(params, theta, phi):
    """Smallest distance between two centres, all pairs (numpy, independent of the placement's k-d tree)."""
    radius = float(params.radius)
    if params.flat:
        x, y = radius * phi, radius * (np.pi / 2 - theta)
        dx = x[:, None] - x[None, :]
        period = 2 * np.pi * radius
        dx -= period * np.round(dx / period)
        s = np.hypot(dx, y[:, None] - y[None, :])
    else:
        n = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
        cross = np.cross(n[:, None, :], n[None, :, :])
        s = radius * np.arctan2(np.linalg.norm(cross, axis=-1), n @ n.T)
    np.fill_diagonal(s, np.inf)
    return s.min()


@pytest.mark.parametrize("flat", [False, True])
def test_dense_placement_has_no_overlap_and_stays_in_the_band(flat):
    n, fraction = 400, 0.8
    params = sm.Params(radius=_radius_for(n, fraction, flat), latitude=LAT, flat=flat)
    assert area_fraction(params, n) == pytest.approx(fraction)
    state = sm.random_state(params, n, seed=3, dtype=jnp.float64)
    theta, phi = np.asarray(state.theta), np.asarray(state.phi)
    assert _min_distance(params, theta, phi) >= 1.0 - 1e-9
    margin = 0.5 / float(params.radius)
    assert np.all(np.abs(theta - np.pi / 2) <= LAT - margin + 1e-12)  # centres at least d/2 inside the band
    assert np.all((phi >= 0) & (phi < 2 * np.pi))
    # the force kernel agrees: no disk-disk contact, no wall overlap, so the initial PE is gravity alone
    pos, vel = to_embedded(state.theta, state.phi, state.v_theta, state.v_phi, params.radius, flat)
    inter = jax.jit(interactions)(pos, vel, state.active, state.diameter, state.mass, params.astype(jnp.float64), 0.0)
    assert int(inter.n_contacts) == 0
    assert float(jnp.min(inter.min_wall_gap)) >= 0.5 - 1e-9


def test_placement_is_uniform_by_area():
    """z = cos(theta) and phi uniform (equal areas of a spherical zone have equal ranges of z)."""
    lat = math.radians(60.0)
    n = 3000
    params = sm.Params(radius=_radius_for(n, 0.05, lat=lat), latitude=lat)  # dilute: the relaxation barely moves
    theta, phi = place_disks(params, n, np.random.default_rng(11))
    half = lat - 0.5 / float(params.radius)
    z_lo, z_hi = math.cos(np.pi / 2 + half), math.cos(np.pi / 2 - half)
    assert stats.kstest(np.cos(theta), stats.uniform(z_lo, z_hi - z_lo).cdf).pvalue > 1e-3
    assert stats.kstest(phi, stats.uniform(0, 2 * np.pi).cdf).pvalue > 1e-3
    # negative control: the same sample is clearly not uniform in theta (that draw crowds the parallels)
    assert stats.kstest(theta, stats.uniform(np.pi / 2 - half, 2 * half).cdf).pvalue < 1e-6


def test_dense_placement_keeps_large_scale_uniformity():
    """At area fraction 0.8 the relaxation moves disks locally only: equal-area zones hold equal numbers."""
    n = 1500
    params = sm.Params(radius=_radius_for(n, 0.8), latitude=LAT)
    theta, _ = place_disks(params, n, np.random.default_rng(5))
    half = LAT - 0.5 / float(params.radius)
    z_lo, z_hi = math.cos(np.pi / 2 + half), math.cos(np.pi / 2 - half)
    counts, _ = np.histogram(np.cos(theta), bins=4, range=(z_lo, z_hi))
    assert np.all(np.abs(counts / (n / 4) - 1) < 0.1), counts


def test_placement_is_reproducible_from_the_seed():
    params = sm.Params(radius=8.0)
    a = sm.random_state(params, 150, seed=4, dtype=jnp.float64)
    b = sm.random_state(params, 150, seed=4, dtype=jnp.float64)
    c = sm.random_state(params, 150, seed=5, dtype=jnp.float64)
    for name in ("theta", "phi", "v_theta", "v_phi"):
        assert np.asarray(getattr(a, name)).tobytes() == np.asarray(getattr(b, name)).tobytes()
    assert not np.allclose(np.asarray(a.theta), np.asarray(c.theta))


def test_above_the_documented_limit_is_refused():
    params = sm.Params(radius=10.0)
    n_max = int(MAX_AREA_FRACTION / area_fraction(params, 1))
    with pytest.raises(PlacementError, match=rf"above the placement limit {MAX_AREA_FRACTION}"):
        place_disks(params, n_max + 1, np.random.default_rng(0))
    # a band narrower than a disk cannot hold one
    with pytest.raises(PlacementError, match="narrower than one disk"):
        place_disks(sm.Params(radius=10.0, latitude=0.04), 2, np.random.default_rng(0))


def test_placement_reaches_the_limit():
    """Just below MAX_AREA_FRACTION the placement succeeds (the limit documented is one it really reaches)."""
    n = 400
    fraction = MAX_AREA_FRACTION - 0.005
    params = sm.Params(radius=_radius_for(n, fraction), latitude=LAT)
    theta, phi = place_disks(params, n, np.random.default_rng(2))
    assert _min_distance(params, theta, phi) >= 1.0 - 1e-9


def test_velocities_have_the_speed_and_random_directions():
    params = sm.Params(radius=10.0)
    rng = np.random.default_rng(8)
    n = 4000
    theta = np.arccos(rng.uniform(-0.7, 0.7, n))
    v_theta, v_phi = random_velocities(params, theta, rng, 1.7, zero_momentum=False)
    np.testing.assert_allclose(np.hypot(v_theta, v_phi), 1.7, rtol=1e-12)
    angle = np.mod(np.arctan2(v_phi, v_theta), 2 * np.pi)
    assert stats.kstest(angle, stats.uniform(0, 2 * np.pi).cdf).pvalue > 1e-3
    # zero_momentum: no net L_z (rigid rotation removed), RMS speed kept
    v_theta, v_phi = random_velocities(params, theta, rng, 1.7, zero_momentum=True)
    lz = np.sum(10.0 * np.sin(theta) * v_phi)
    assert abs(lz) < 1e-9 * np.sum(10.0 * np.sin(theta) * np.abs(v_phi))
    assert np.sqrt(np.mean(v_theta**2 + v_phi**2)) == pytest.approx(1.7, rel=1e-12)
    # on the strip the momentum along the band vanishes instead
    v_theta, v_phi = random_velocities(params.replace(flat=True), theta, rng, 1.0, zero_momentum=True)
    assert abs(np.sum(v_phi)) < 1e-9 * n
