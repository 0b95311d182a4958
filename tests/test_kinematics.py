import jax
import jax.numpy as jnp
import numpy as np

import mrhs_jax as mj


def test_eqs_1_2_closed_values(params):
    # varphi = -90 deg: p_b = -R theta + e cos(theta - pi/2) = -R theta + e sin(theta)
    th = jnp.array([0.0, 0.3, -2.0, 10.0])
    p, h = mj.platform_position(params, th)
    R, e = 0.0272, 0.005
    np.testing.assert_allclose(p, -R * th + e * np.sin(th), rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(h, R - e * np.cos(th), rtol=1e-14)


def test_derivatives_match_autodiff(params):
    for th in (0.1, 1.7, -3.0):
        dp, dh, ddp, ddh = mj.platform_derivatives(params, th)
        p = lambda t: mj.platform_position(params, t)[0]
        h = lambda t: mj.platform_position(params, t)[1]
        np.testing.assert_allclose([dp, dh, ddp, ddh], [jax.grad(p)(th), jax.grad(h)(th), jax.grad(jax.grad(p))(th), jax.grad(jax.grad(h))(th)], rtol=1e-13, atol=1e-16)


def test_tip_position_geometry(params):
    pt, ht = mj.tip_position(params, 0.0, 0.0272, 0.0, 0.0)
    d, a, L = 0.156, np.radians(24.17), 0.474
    np.testing.assert_allclose([pt, ht], [d * np.cos(a) + L, 0.0272 + d * np.sin(a)], rtol=1e-14)
    # a deflection w moves the tip along the rod normal [-sin, cos]
    th = 0.4
    p0, h0 = mj.tip_position(params, 0.0, 0.0, th, 0.0)
    p1, h1 = mj.tip_position(params, 0.0, 0.0, th, 1e-3)
    np.testing.assert_allclose([p1 - p0, h1 - h0], [-1e-3 * np.sin(th), 1e-3 * np.cos(th)], rtol=1e-12)


def test_inverse_of_eq1_round_trip_and_vmap(params):
    th = jnp.linspace(-40.0, 40.0, 101)
    p, _ = mj.platform_position(params, th)
    back = mj.wheel_angle_from_position(params, p)
    np.testing.assert_allclose(back, th, atol=1e-12)
    one = jnp.stack([mj.wheel_angle_from_position(params, pi) for pi in p[:5]])
    np.testing.assert_allclose(jax.vmap(lambda x: mj.wheel_angle_from_position(params, x))(p[:5]), one, rtol=1e-15)


def test_inverse_gradients_implicit_vs_finite_differences(params):
    def f(pb, e):
        return mj.wheel_angle_from_position(params.replace(**{"platform.e": e}), pb)

    pb, e = 0.123, 0.005
    g_pb, g_e = jax.grad(f, argnums=(0, 1))(pb, e)
    h = 1e-6
    np.testing.assert_allclose(g_pb, (f(pb + h, e) - f(pb - h, e)) / (2 * h), rtol=1e-7)
    np.testing.assert_allclose(g_e, (f(pb, e + h) - f(pb, e - h)) / (2 * h), rtol=1e-6)
    # implicit-function value: dtheta/dp_b = 1 / (dp_b/dtheta)
    th = f(pb, e)
    dp, *_ = mj.platform_derivatives(params, th)
    np.testing.assert_allclose(g_pb, 1.0 / dp, rtol=1e-12)
