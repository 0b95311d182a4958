"""The RK4 solver written out (mrhs_jax.RK4) against its Butcher tableau and known answers;
its own default step (solver=RK4())."""

from typing import ClassVar

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import mrhs_jax as mj
from mrhs_jax._solver import RK4, RK4Tableau


def _oscillator(w):
    return diffrax.ODETerm(lambda t, y, args: jnp.stack([y[1], -(w**2) * y[0] + jnp.cos(3.0 * t)]))


def _solve(solver, n, w=5.0, t1=2.0, **kw):
    sol = diffrax.diffeqsolve(_oscillator(w), solver, 0.0, t1, t1 / n, jnp.array([1.0, 0.0]), saveat=diffrax.SaveAt(t1=True),
                              stepsize_controller=diffrax.ConstantStepSize(), max_steps=n + 1, **kw)
    return np.asarray(sol.ys[-1])


def _exact(w=5.0, t=2.0):
    # y'' + w^2 y = cos 3t, y(0) = 1, y'(0) = 0
    a = 1.0 / (w**2 - 9.0)
    y = (1.0 - a) * np.cos(w * t) + a * np.cos(3.0 * t)
    yd = -(1.0 - a) * w * np.sin(w * t) - 3.0 * a * np.sin(3.0 * t)
    return np.array([y, yd])


def test_written_out_rk4_equals_the_tableau():
    for n in (10, 37, 200):
        np.testing.assert_allclose(_solve(RK4(), n), _solve(RK4Tableau(), n), rtol=1e-13, atol=1e-14)


def test_rk4_converges_at_fourth_order():
    errs = [np.abs(_solve(RK4(), n) - _exact()).max() for n in (50, 100, 200)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 3.8) & (orders < 4.2)), orders


def test_rk4_dense_output_locates_an_event_like_the_tableau():
    # first zero of y(t): the event root finder works on the Hermite dense output
    ev = diffrax.Event(lambda t, y, args, **kw: y[0], root_finder=optx.Newton(rtol=1e-12, atol=1e-12))
    ts = []
    for solver in (RK4(), RK4Tableau()):
        sol = diffrax.diffeqsolve(_oscillator(5.0), solver, 0.0, 2.0, 0.01, jnp.array([1.0, 0.0]), saveat=diffrax.SaveAt(t1=True),
                                  stepsize_controller=diffrax.ConstantStepSize(), max_steps=300, event=ev)
        ts.append(float(sol.ts[-1]))
    assert ts[0] == pytest.approx(ts[1], abs=1e-12)
    # the true first zero of y, by bisection on the closed form
    lo, hi = 0.0, 0.5
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _exact(t=mid)[0] > 0 else (lo, mid)
    assert ts[0] == pytest.approx(lo, abs=1e-6)


@pytest.mark.parametrize("friction", ["smooth", "exact"])
def test_simulator_with_either_rk4_agrees(params_one_mode, friction):
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=1.0)
    a = mj.simulate(params_one_mode, ref, friction=friction, quantization=False, solver=RK4())
    b = mj.simulate(params_one_mode, ref, friction=friction, quantization=False, solver=RK4Tableau())
    for ch in ("theta_w", "theta_a", "w_tip", "gamma_c_balance"):
        x, y = np.asarray(getattr(a, ch)), np.asarray(getattr(b, ch))
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9 * max(1.0, np.abs(y).max()))


def test_rk4_gradients_equal_the_tableau():
    def loss(w, solver):
        sol = diffrax.diffeqsolve(_oscillator(w), solver, 0.0, 1.0, 0.025, jnp.array([1.0, 0.0]), saveat=diffrax.SaveAt(t1=True),
                                  stepsize_controller=diffrax.ConstantStepSize(), max_steps=41)
        return sol.ys[-1].sum()

    g1 = jax.grad(loss)(5.0, RK4())
    g2 = jax.grad(loss)(5.0, RK4Tableau())
    assert float(g1) == pytest.approx(float(g2), rel=1e-12)


def test_rk4_default_substeps_bound_the_highest_mode():
    assert RK4().default_substeps(4) == 22 and RK4().default_substeps(1) == 16
    assert mj.default_substeps(4, solver=RK4()) == 22
    assert mj.default_substeps(4, solver=diffrax.Tsit5()) == 22  # any other solver: RK4's rule


class Heun(mj.AbstractPlantSolver):
    """A newcomer's solver, one class: Heun's second-order method with its own step rule."""

    term_structure: ClassVar = diffrax.ODETerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def default_substeps(self, n_modes, Ts=0.01, friction="exact"):
        return 200

    def order(self, terms):
        return 2

    def init(self, terms, t0, t1, y0, args):
        return None

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        h = t1 - t0
        k1 = terms.vf(t0, y0, args)
        k2 = terms.vf(t1, y0 + h * k1, args)
        y1 = y0 + 0.5 * h * (k1 + k2)
        return y1, None, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


def test_a_newcomers_solver_is_one_class(params_one_mode):
    assert mj.default_substeps(1, solver=Heun()) == 200
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=0.5)
    a = mj.simulate(params_one_mode, ref, friction="smooth", quantization=False, solver=Heun())
    b = mj.simulate(params_one_mode, ref, friction="smooth", quantization=False, solver=RK4())
    np.testing.assert_allclose(np.asarray(a.theta_a), np.asarray(b.theta_a), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(a.w_tip), np.asarray(b.w_tip), rtol=0, atol=1e-6)

    class NoRule(mj.AbstractPlantSolver):  # without its step rule it cannot be made
        term_structure: ClassVar = diffrax.ODETerm
        interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    with pytest.raises(TypeError):
        NoRule()
