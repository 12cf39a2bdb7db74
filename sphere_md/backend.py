"""CPU kernels: the elementwise functions whose XLA CPU lowering costs a step at large N, written branch-free.

Each function has jnp's values (to the ulp stated) and its own analytic derivative, so forward and reverse mode
do not differentiate the polynomials.  Physics modules import them from here; the why of each is in its
docstring, and docs/results/performance.md keeps the measurements behind them.

  safe_norm      |x| with a zero (not NaN) gradient at x = 0
  safe_divide    x / norm with 0 where norm == 0
  arctan2        jnp.arctan2's values, vectorised (XLA's CPU atan2 is a scalar library call)
  sincos         (cos x, sin x) materialised once (XLA's CPU fusion recomputes sin / cos in every consumer)
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

# Cephes' rational approximation of atan(u) = u + u z P(z) / Q(z), z = u^2, on |u| <= 0.66 (atan.c, double
# precision: relative error ~1e-16 there; in float32 it gives ~1.5 ulp like XLA's own atan2).
_ATAN_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
           -1.228866684490136173410e2, -6.485021904942025371773e1)
_ATAN_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
           4.853903996359136964868e2, 1.945506571482613964425e2)


def safe_norm(x, axis=-1):
    """|x| along ``axis`` with a zero (not NaN) gradient at x = 0 (self-pairs, coincident points)."""
    sq = jnp.sum(x * x, axis=axis)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


@jax.custom_jvp
def arctan2(y, x):
    """Four-quadrant arctangent of y / x [rad], in [-pi, pi], with arctan2(0, 0) = 0: jnp.arctan2's values.

    Why not jnp.arctan2: XLA's CPU backend evaluates it with a scalar library call, ~30 ns an element, the
    largest single cost of a step at N = 16 000 (pairs and walls).  This one is branch-free and vectorises
    (~4 ns): t = min(|x|, |y|) / max(|x|, |y|) in [0, 1]; atan(t) from Cephes' rational approximation,
    after atan(t) = pi/4 + atan((t - 1) / (t + 1)) for t > 0.66; then the octant and quadrant by
    pi/2 - r (|y| > |x|), pi - r (x < 0) and the sign of y.  Accuracy: 1 ulp in float64, 1.6 ulp in float32
    (measured against float64; XLA's: 1.4).  Differentiable (finite gradients everywhere, 0 at the origin).
    """
    ay, ax = jnp.abs(y), jnp.abs(x)
    big, small = jnp.maximum(ay, ax), jnp.minimum(ay, ax)
    t = small / jnp.where(big > 0, big, 1.0)
    reduced = t > 0.66
    u = jnp.where(reduced, (t - 1.0) / (t + 1.0), t)
    z = u * u
    p = (((_ATAN_P[0] * z + _ATAN_P[1]) * z + _ATAN_P[2]) * z + _ATAN_P[3]) * z + _ATAN_P[4]
    q = ((((z + _ATAN_Q[0]) * z + _ATAN_Q[1]) * z + _ATAN_Q[2]) * z + _ATAN_Q[3]) * z + _ATAN_Q[4]
    r = u + u * (z * p / q)
    r = jnp.where(reduced, math.pi / 4 + r, r)
    r = jnp.where(ay > ax, math.pi / 2 - r, r)
    r = jnp.where(x < 0, math.pi - r, r)
    return jnp.where(y < 0, -r, r)


@arctan2.defjvp
def _arctan2_jvp(primals, tangents):
    """d atan2(y, x) = (x dy - y dx) / (x^2 + y^2) (0 at the origin): the analytic derivative, so that forward
    and reverse mode do not differentiate the polynomial and its branches (several times the forward cost)."""
    y, x = primals
    dy, dx = tangents
    r2 = x * x + y * y
    positive = r2 > 0
    return arctan2(y, x), jnp.where(positive, (x * dy - y * dx) / jnp.where(positive, r2, 1.0), 0.0)


# Taylor coefficients of sin(x) / x and cos(x) in z = x^2, to the x^18 terms: on |x| <= pi/4 the first omitted
# terms are below 2e-18 (relative), so both are exact to float64 round-off there.
_SIN_TAYLOR = tuple((-1) ** k / math.factorial(2 * k + 1) for k in range(10))
_COS_TAYLOR = tuple((-1) ** k / math.factorial(2 * k) for k in range(10))
_FLOAT32_TERMS = 6
# pi/2 in two parts (Cody-Waite): the first has 33 significant bits, so k * _PIO2_HIGH is exact for |k| < 2^20.
_PIO2_HIGH = 1.5707963267341256
_PIO2_LOW = 6.077100506506192e-11


def _horner(coefficients, z):
    result = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        result = result * z + c
    return result


@jax.custom_jvp
def sincos(x):
    """(cos x, sin x) [-], element-wise: jnp.cos / jnp.sin's values (1 ulp in float64, ~1 ulp in float32).

    Why not jnp.cos and jnp.sin: XLA's CPU backend evaluates them as ~2.6 ns library calls and does not count
    them as expensive, so its fusion recomputes them in every consumer: the geodesic drift's nine outputs each
    paid two of them (0.56 ms of the step at N = 16 000).  Branch-free: r = x - k pi/2 with k = round(2x / pi)
    (pi/2 in two parts), |r| <= pi/4, the Taylor series of cos r and sin r to r^18 (exact to float64
    round-off there; to r^10 / r^11 in float32), then the quadrant k mod 4.  The drift angles |v| dt / R are
    tiny, so k = 0 and r = x.
    """
    k = jnp.round(x * (2.0 / math.pi))
    r = (x - k * _PIO2_HIGH) - k * _PIO2_LOW
    z = r * r
    # float32 needs the series to r^10 / r^11 only (the next terms are < 1.2e-10 at |r| = pi/4)
    terms = _FLOAT32_TERMS if jnp.result_type(x) == jnp.float32 else len(_COS_TAYLOR)
    cos_r, sin_r = _horner(_COS_TAYLOR[:terms], z), r * _horner(_SIN_TAYLOR[:terms], z)
    quadrant = k - 4.0 * jnp.floor(0.25 * k)
    cos_x = jnp.where(quadrant == 0, cos_r, jnp.where(quadrant == 1, -sin_r, jnp.where(quadrant == 2, -cos_r, sin_r)))
    sin_x = jnp.where(quadrant == 0, sin_r, jnp.where(quadrant == 1, cos_r, jnp.where(quadrant == 2, -sin_r, -cos_r)))
    return cos_x, sin_x


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    """d cos x = -sin x dx, d sin x = cos x dx."""
    (x,), (dx,) = primals, tangents
    cos_x, sin_x = sincos(x)
    return (cos_x, sin_x), (-sin_x * dx, cos_x * dx)


def safe_divide(x, norm):
    """x / norm, with 0 where norm == 0 (broadcast over the last axis of x)."""
    positive = norm > 0
    return x * jnp.where(positive, 1.0 / jnp.where(positive, norm, 1.0), 0.0)[..., None]


def default_float():
    """The float dtype of arrays made without one: float64 with jax x64 enabled, else float32 (jnp.zeros(()).dtype's
    answer, without compiling a program to get it)."""
    return np.dtype(jax.dtypes.canonicalize_dtype(np.float64))
