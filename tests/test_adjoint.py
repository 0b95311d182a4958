"""TickAdjoint (mrhs_jax/_adjoint.py): the same derivatives as JAX's own reverse mode through
diffrax, and as forward mode, for every kind of input the closed loop reads."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrhs_jax as mj


@pytest.fixture(scope="module")
def short_run(params):
    ref = mj.reference_preset(params, "paper-like", duration=0.4)
    r0 = mj.simulate(params, ref, friction="smooth", quantization=False)
    return ref, r0


def _loss(params, ref, V_w, x, Va, q0, adjoint, quantization=True):
    """A fit-like loss of parameters `x`, the antenna's replayed voltages `Va` and the initial angles `q0`."""
    p = params.replace(EI=x[0], rho=x[1], **{"antenna_motor.A": x[2], "wheel_motor.B": x[3]})
    r = mj.simulate(p, ref, friction="smooth", quantization=quantization, voltages=(V_w, Va),
                    initial_state=(q0, jnp.zeros_like(q0)), adjoint=adjoint)
    return (jnp.mean(r.gamma_c_balance**2) * 1e4 + jnp.mean((r.theta_a - r.theta_a_ref) ** 2) * 1e3
            + jnp.mean((r.p_b - r.p_b_ref) ** 2) * 1e4 + jnp.mean(r.enc_a) * 1e-3)


@pytest.mark.parametrize("solver", ["modal", "rk4"])
def test_the_default_smooth_run_is_the_diffeqsolve_run(params, short_run, solver):
    """With TickAdjoint (the default) the period's fixed steps are a plain scan of the solver's
    steps: the same run as diffeqsolve's (RK4 carries its first-same-as-last stage)."""
    ref, _ = short_run
    kw = dict(solver=mj.RK4(), output_substeps=2) if solver == "rk4" else {}
    r0 = mj.simulate(params, ref, friction="smooth", quantization=False, **kw)
    r1 = mj.simulate(params, ref, friction="smooth", quantization=False, adjoint=diffrax.RecursiveCheckpointAdjoint(), **kw)
    for ch in ("theta_w", "theta_a", "p_t", "gamma_c_balance"):
        a, b = np.asarray(getattr(r0, ch)), np.asarray(getattr(r1, ch))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())
        assert np.abs(b).max() > 0


def test_tick_adjoint_equals_diffrax_reverse_mode_and_forward_mode(params, short_run):
    ref, r0 = short_run
    x0 = jnp.array([params.antenna.EI, params.antenna.rho, params.antenna_motor.A, params.wheel_motor.B])
    q0 = jnp.concatenate([jnp.stack([r0.theta_w[0], r0.theta_a[0]]), r0.phi[0]])
    Va = r0.V_a
    grads = {}
    for name, adj in (("tick", mj.TickAdjoint()), ("diffrax", diffrax.RecursiveCheckpointAdjoint())):
        grads[name] = jax.grad(lambda x, v, q: _loss(params, ref, r0.V_w, x, v, q, adj), argnums=(0, 1, 2))(x0, Va, q0)
    # forward mode along one random direction of every input at once
    key = jax.random.split(jax.random.PRNGKey(0), 3)
    dirs = (x0 * jax.random.normal(key[0], (4,)), jax.random.normal(key[1], Va.shape), 1e-3 * jax.random.normal(key[2], q0.shape))
    _, jvp = jax.jvp(lambda x, v, q: _loss(params, ref, r0.V_w, x, v, q, diffrax.ForwardMode()), (x0, Va, q0), dirs)
    for g_t, g_d in zip(grads["tick"], grads["diffrax"]):
        g_t, g_d = np.asarray(g_t), np.asarray(g_d)
        np.testing.assert_allclose(g_t, g_d, rtol=1e-9, atol=1e-12 * np.abs(g_d).max())
        assert np.abs(g_t).max() > 0
    directional = sum(float(jnp.vdot(g, d)) for g, d in zip(grads["tick"], dirs))
    assert directional == pytest.approx(float(jvp), rel=1e-9)


def test_vmap_of_the_gradient_matches_a_loop(params, short_run):
    ref, r0 = short_run
    q0 = jnp.concatenate([jnp.stack([r0.theta_w[0], r0.theta_a[0]]), r0.phi[0]])
    grad = jax.grad(lambda x: _loss(params, ref, r0.V_w, x, r0.V_a, q0, None, quantization=False))
    xs = jnp.array([[params.antenna.EI, params.antenna.rho, params.antenna_motor.A, params.wheel_motor.B]]) * jnp.array([[1.0], [1.08]])
    batch = jax.vmap(grad)(xs)
    loop = jnp.stack([grad(x) for x in xs])
    np.testing.assert_allclose(batch, loop, rtol=1e-12, atol=1e-15 * np.abs(loop).max())
    assert not np.allclose(batch[0], batch[1])


def test_tick_adjoint_refuses_exact_friction(params, short_run):
    ref, _ = short_run
    with pytest.raises(ValueError, match="smooth friction"):
        mj.simulate(params, ref, adjoint=mj.TickAdjoint())
