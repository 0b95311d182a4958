"""sincos (mrhs_jax._trig): accuracy against NumPy, its domain, and its derivative."""

import jax
import jax.numpy as jnp
import numpy as np

from mrhs_jax._trig import MAX_ANGLE, sincos


def _ulps(got, want):
    return np.abs(np.asarray(got) - want) / np.spacing(np.maximum(np.abs(want), np.finfo(float).tiny))


def test_sincos_is_within_two_ulp_of_numpy():
    rng = np.random.default_rng(0)
    x = np.concatenate([
        np.linspace(-1e4, 1e4, 400_001),  # the wheel turns many times
        rng.uniform(-7.0, 7.0, 200_000),
        np.arange(-64, 65) * np.pi / 4,  # quadrant and octant boundaries
        [0.0, -0.0, 1e-300, 5e-324, np.pi / 2, -np.pi / 2, 1e6],
    ])
    s, c = jax.jit(sincos)(x)
    # near a zero of sin the ulp of the result is tiny: measure those against 1e-16 absolute
    for got, want in ((s, np.sin(x)), (c, np.cos(x))):
        big = np.abs(want) > 1e-3
        assert _ulps(got, want)[big].max() <= 2.0
        assert np.abs(np.asarray(got) - want)[~big].max() <= 2.3e-16
    zero = x == 0.0
    assert np.all(np.asarray(s)[zero] == 0.0) and np.all(np.asarray(c)[zero] == 1.0)


def test_sincos_is_nan_beyond_its_domain():
    s, c = sincos(jnp.array([MAX_ANGLE * 1.01, -MAX_ANGLE * 2, np.inf, np.nan]))
    assert np.all(np.isnan(s)) and np.all(np.isnan(c))
    s, c = sincos(jnp.array(MAX_ANGLE * 0.99))
    np.testing.assert_allclose([float(s), float(c)], [np.sin(MAX_ANGLE * 0.99), np.cos(MAX_ANGLE * 0.99)], atol=1e-8)


def test_sincos_derivatives_are_cos_and_minus_sin():
    x = jnp.linspace(-20.0, 20.0, 101)
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    dc = jax.vmap(jax.grad(lambda v: sincos(v)[1]))(x)
    np.testing.assert_allclose(ds, np.cos(x), rtol=0, atol=1e-15)
    np.testing.assert_allclose(dc, -np.sin(x), rtol=0, atol=1e-15)
    # forward mode and second derivatives too
    d2 = jax.vmap(jax.jacfwd(jax.jacfwd(lambda v: sincos(v)[0])))(x)
    np.testing.assert_allclose(d2, -np.sin(x), rtol=0, atol=1e-15)
