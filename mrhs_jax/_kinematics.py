"""Platform and antenna kinematics, eqs. (1)-(5), and the inverse of (1).

Sign convention of the paper, kept: a positive wheel angle ``theta_w`` moves the
platform towards -X0 (eq. (1): p_b = -theta_w R + e cos(theta_w + varphi)).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._params import Params
from ._trig import sincos


def platform_position(params: Params, theta_w):
    """Eqs. (1)-(2): the platform centre of mass from the wheel angle.

    **Arguments:** `theta_w` wheel angle in rad (any shape).

    **Returns:** ``(p_b, h_b)`` in m, each of the shape of `theta_w`.
    """
    pl = params.platform
    s, c = sincos(theta_w + pl.varphi)
    p_b = -theta_w * pl.R + pl.e * c
    h_b = pl.R + pl.e * s
    return p_b, h_b


def platform_derivatives(params: Params, theta_w):
    """First and second derivatives of (1)-(2) with respect to ``theta_w``.

    **Returns:** ``(dp, dh, ddp, ddh)``: dp_b/dtheta_w and dh_b/dtheta_w in m/rad, and the
    second derivatives in m/rad^2. Then p_b_dd = dp theta_w_dd + ddp theta_w_d^2.
    """
    pl = params.platform
    s, c = sincos(theta_w + pl.varphi)
    return -pl.R - pl.e * s, pl.e * c, -pl.e * c, -pl.e * s


def axle_position(params: Params, p_b, h_b):
    """Eq. (4): the antenna motor axle r_a = r_b + d [cos alpha, sin alpha], in m."""
    pl = params.platform
    return p_b + pl.d * jnp.cos(pl.alpha), h_b + pl.d * jnp.sin(pl.alpha)


def rod_point(params: Params, p_b, h_b, theta_a, x, w):
    """Eq. (5): the point of the rod at arc position x (m) with deflection w (m), in m."""
    p_a, h_a = axle_position(params, p_b, h_b)
    s, c = sincos(theta_a)
    return p_a + x * c - w * s, h_a + x * s + w * c


def tip_position(params: Params, p_b, h_b, theta_a, w_tip):
    """Eq. (5) at x = L: the antenna tip ``(p_t, h_t)`` in m."""
    return rod_point(params, p_b, h_b, theta_a, params.antenna.L, w_tip)


def wheel_angle_from_position(params: Params, p_b, *, iterations: int = 30):
    """Invert (1): the wheel angle ``theta_w`` (rad) that puts the platform at ``p_b`` (m).

    dp_b/dtheta_w = -R - e sin(theta_w + varphi) < 0 for e < R, so (1) is strictly
    decreasing and the root is unique. Newton's method from theta_w = -p_b / R converges
    quadratically; a fixed number of iterations keeps it jit- and vmap-friendly. The
    derivative is given by the implicit-function theorem (custom JVP), not by unrolling.
    """
    return _invert(params.platform.R, params.platform.e, params.platform.varphi, jnp.asarray(p_b), iterations)


def _newton(R, e, varphi, p_b, iterations):
    def body(_, th):
        f = -th * R + e * jnp.cos(th + varphi) - p_b
        df = -R - e * jnp.sin(th + varphi)
        return th - f / df

    return jax.lax.fori_loop(0, iterations, body, -p_b / R)


_invert_core = jax.custom_jvp(_newton, nondiff_argnums=(4,))


def _invert(R, e, varphi, p_b, iterations):
    return _invert_core(R, e, varphi, p_b, iterations)


@_invert_core.defjvp
def _invert_jvp(iterations, primals, tangents):
    R, e, varphi, p_b = primals
    dR, de, dvarphi, dp = tangents
    th = _newton(R, e, varphi, p_b, iterations)
    # F(th; R, e, varphi, p_b) = -th R + e cos(th + varphi) - p_b = 0
    s, c = jnp.sin(th + varphi), jnp.cos(th + varphi)
    dF_dth = -R - e * s
    dF = -th * dR + c * de - e * s * dvarphi - dp
    return th, -dF / dF_dth
