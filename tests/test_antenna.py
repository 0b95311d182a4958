"""antenna_response against closed forms and an independent finite-element solution of (14)-(16)."""

import jax
import jax.numpy as jnp
import numpy as np
from fe_beam import FEBeam

import mrhs_jax as mj


def _motion(ts):
    th = 0.25 * np.sin(2 * np.pi * 1.3 * ts) + 0.1
    thdd = -0.25 * (2 * np.pi * 1.3) ** 2 * np.sin(2 * np.pi * 1.3 * ts)
    pdd = 0.8 * np.sin(2 * np.pi * 2.1 * ts)
    hdd = 0.005 * (2 * np.pi * 7.0) ** 2 * np.sin(2 * np.pi * 7.0 * ts)
    return th, thdd, pdd, hdd


def test_rest_stays_at_static_equilibrium(params):
    ts = jnp.linspace(0.0, 1.0, 101)
    r = mj.antenna_response(params, ts, 0.3 * jnp.ones(101), jnp.zeros(101), jnp.zeros(101), jnp.zeros(101), atol=1e-16)
    sag = mj.tip_deflection(mj.modes(params), mj.static_modal_state(params, 0.3))
    np.testing.assert_allclose(r["w_tip"], sag, rtol=0, atol=1e-12)  # 1 pm: the solver tolerance
    np.testing.assert_allclose(r["gamma_c_balance"], 5.3e-3 * 9.81 * 0.474**2 / 2 * np.cos(0.3), rtol=1e-8)


def test_response_against_finite_element_beam(params):
    ts = np.linspace(0.0, 1.0, 1001)
    ins = _motion(ts)
    fe = FEBeam(float(params.EI), float(params.antenna.rho), float(params.antenna.L), n_el=16)
    w_fe, g_fe = fe.respond(ts, *ins, g=9.81, dt=2.5e-5)
    errs = {}
    for n in (1, 2, 4):
        r = mj.antenna_response(params, ts, *ins, n_modes=n)
        errs[n] = (np.max(np.abs(r["w_tip"] - w_fe)) / np.max(np.abs(w_fe)), np.max(np.abs(r["gamma_c_balance"] - g_fe)) / np.max(np.abs(g_fe)))
    assert errs[4][0] < 2e-3 and errs[4][1] < 5e-3
    assert errs[4][0] < errs[2][0] < errs[1][0]
    # the printed (30) converges more slowly than the balance
    r4 = mj.antenna_response(params, ts, *ins, n_modes=4)
    e30 = np.max(np.abs(r4["gamma_c"] - g_fe)) / np.max(np.abs(g_fe))
    assert e30 > errs[4][1]


def test_gradients_wrt_EI_rho_against_finite_differences(params):
    ts = jnp.linspace(0.0, 0.5, 201)
    ins = [jnp.asarray(v) for v in _motion(np.asarray(ts))]

    def loss(EI, rho):
        r = mj.antenna_response(params.replace(EI=EI, rho=rho), ts, *ins, n_modes=2, rtol=1e-11, atol=1e-14)
        return jnp.mean(r["w_tip"] ** 2) * 1e6 + jnp.mean(r["gamma_c_balance"] ** 2) * 1e4

    EI, rho = 0.08671, 5.3e-3
    g = jax.grad(loss, argnums=(0, 1))(EI, rho)
    h = 1e-6
    fd = [(loss(EI * (1 + h), rho) - loss(EI * (1 - h), rho)) / (2 * h * EI), (loss(EI, rho * (1 + h)) - loss(EI, rho * (1 - h))) / (2 * h * rho)]
    np.testing.assert_allclose(g, fd, rtol=2e-5)


def test_jit_and_vmap_match_a_loop(params):
    ts = jnp.linspace(0.0, 0.3, 61)
    ins = [jnp.asarray(v) for v in _motion(np.asarray(ts))]
    EIs = jnp.array([0.07, 0.08671, 0.1])
    f = jax.jit(lambda EI: mj.antenna_response(params.replace(EI=EI), ts, *ins, n_modes=2)["w_tip"])
    batch = jax.vmap(f)(EIs)
    loop = jnp.stack([f(e) for e in EIs])
    np.testing.assert_allclose(batch, loop, rtol=1e-12, atol=1e-15)
    assert not np.allclose(batch[0], batch[2])
