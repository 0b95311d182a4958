"""sin and cos of one angle together, from multiplies and adds (for the vector field).

Why not ``jnp.sin``: XLA on CPU recomputes an elementwise producer inside every fused
kernel that consumes it, and the plant's sin and cos feed about seven kernels of each
vector-field evaluation. XLA's f64 sine costs about 7.6 ns an element here, so the
duplicated transcendentals were more than half of a batched evaluation (this module
halves it: docs/performance.md has the times). This
version is polynomial arithmetic that XLA vectorises, and is as accurate:

- Range reduction by the nearest multiple k of pi/2, r = x - k pi/2, with pi/2 split in
  three parts (Cody and Waite; the constants of Cephes' ``sin.c``, doubled), exact for
  |k| < 2^29;
- Cephes' minimax polynomials for sin and cos on [-pi/4, pi/4];
- the quadrant k mod 4 selects (+-sin r, +-cos r).

Measured against NumPy: at most 2 ulp of sin and cos over |x| <= 1e4 rad
(tests/test_trig.py). Beyond |x| = :data:`MAX_ANGLE` the reduction loses digits: the
result is NaN there, so that a simulation that reaches such an angle fails (status
"non-finite state") instead of returning a wrong value.

The derivative is given exactly (custom JVP: d sin = cos dx, d cos = -sin dx), so
forward and reverse differentiation do not go through the polynomials.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

MAX_ANGLE = 1.0e8  # rad; |k| pi/2 exact in the three-part reduction well beyond this

# pi/2 = _P1 + _P2 + _P3 (Cephes DP1..DP3 for pi/4, times 2; _P1 has 24 significant bits)
_P1 = 1.57079625129699707031e0
_P2 = 7.54978941586159635336e-8
_P3 = 5.39030285815811905290e-15
_TWO_OVER_PI = 2.0 / np.pi
# Cephes sin.c: sin r = r + r^3 S(r^2), cos r = 1 - r^2/2 + r^4 C(r^2) on [-pi/4, pi/4]
_SIN = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
        -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
        2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)


def _horner(z, coefs):
    p = coefs[0]
    for c in coefs[1:]:
        p = p * z + c
    return p


@jax.custom_jvp
def sincos(x):
    """``(sin x, cos x)`` for an array `x` in rad (float64), to 2 ulp; NaN for |x| > 1e8."""
    x = jnp.asarray(x)
    k = jnp.round(x * _TWO_OVER_PI)
    r = ((x - k * _P1) - k * _P2) - k * _P3
    z = r * r
    s = r + r * z * _horner(z, _SIN)
    c = 1.0 - 0.5 * z + z * z * _horner(z, _COS)
    q = k - 4.0 * jnp.floor(0.25 * k)  # quadrant 0..3
    sn = jnp.where(q < 0.5, s, jnp.where(q < 1.5, c, jnp.where(q < 2.5, -s, -c)))
    cn = jnp.where(q < 0.5, c, jnp.where(q < 1.5, -s, jnp.where(q < 2.5, -c, s)))
    far = jnp.abs(x) > MAX_ANGLE
    return jnp.where(far, jnp.nan, sn), jnp.where(far, jnp.nan, cn)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)
