"""The fit's solvers as instances of one protocol (identification._optim): optimistix's
Levenberg-Marquardt, optax's Adam and SciPy's least_squares on problems with known answers,
held entries, the method a stage is given, and a newcomer's solver run by a fit stage."""

import jax.numpy as jnp
import numpy as np
import pytest

import identification as idn
from identification._errors import FitError
from identification._lm import LeastSquaresProblem, LMResult, SolveResult, solve
from identification._optim import method_name, solver_for

T = np.linspace(0.0, 3.0, 40)
Y = 2.0 * np.exp(-1.3 * T) + 0.5
TRUE = np.array([2.0, 1.3, 0.5])


def _exponential(traced=False):
    def res(z):
        z = np.asarray(z)
        return z[0] * np.exp(-z[1] * T) + z[2] - Y

    def rj(z):
        z = np.asarray(z)
        e = np.exp(-z[1] * T)
        return res(z), np.stack([e, -z[0] * T * e, np.ones_like(T)], axis=1)

    def fn(z, args):
        t, y = args
        return z[0] * jnp.exp(-z[1] * t) + z[2] - y

    return LeastSquaresProblem(res, rj, traced=(fn, (jnp.asarray(T), jnp.asarray(Y))) if traced else None)


@pytest.mark.parametrize("solver", [idn.ScipyLeastSquares(max_steps=200, ftol=1e-14, xtol=1e-14, gtol=1e-14),
                                    idn.ScipyLeastSquares(max_steps=200, ftol=1e-14, xtol=1e-14, gtol=1e-14, algorithm="lm"),
                                    idn.OptimistixLevenbergMarquardt(max_steps=200, rtol=1e-12, atol=1e-12, round_rtol=1e-14),
                                    idn.LevenbergMarquardt(max_steps=200, ftol=1e-14, xtol=1e-14)],
                         ids=["scipy-trf", "scipy-lm", "optimistix", "lm"])
def test_the_second_order_solvers_find_the_exponentials_parameters(solver):
    out = solve(solver, _exponential(traced=True), [1.0, 0.5, 0.4])
    assert out.converged, out.reason
    np.testing.assert_allclose(out.z, TRUE, rtol=1e-7)
    assert out.loss < 1e-20
    assert out.jacobian is not None and out.jacobian.shape == (T.size, 3)
    np.testing.assert_allclose(out.residuals, _exponential().residuals(out.z))


def test_adam_descends_and_keeps_the_best_point():
    out = solve(idn.Adam(max_steps=400, learning_rate=0.05), _exponential(), [1.5, 1.0, 0.6])
    start = 0.5 * float(np.sum(_exponential().residuals([1.5, 1.0, 0.6]) ** 2))
    assert out.loss < start / 100
    assert out.loss == pytest.approx(min(h["loss"] for h in out.history), rel=0.05)
    assert out.steps == len(out.history) and out.converged and out.result is SolveResult.DECREASE
    np.testing.assert_allclose(out.z, TRUE, rtol=1e-4)
    short = solve(idn.Adam(max_steps=5, learning_rate=0.05), _exponential(), [1.5, 1.0, 0.6])
    assert short.steps == 5 and not short.converged and short.result is SolveResult.MAX_STEPS


@pytest.mark.parametrize("solver", [idn.ScipyLeastSquares(max_steps=200, ftol=1e-14, xtol=1e-14, gtol=1e-14), idn.Adam(max_steps=50)])
def test_held_entries_stay_where_they_started(solver):
    out = solve(solver, _exponential(), [1.0, 0.5, 0.4], active=[True, True, False])
    assert out.z[2] == 0.4


def test_optimistix_cannot_hold_entries_and_needs_the_traced_residuals():
    with pytest.raises(FitError, match="does not hold entries"):
        solve(idn.OptimistixLevenbergMarquardt(), _exponential(traced=True), [1.0, 0.5, 0.4], active=[True, True, False])
    with pytest.raises(FitError, match="traced residual function"):
        solve(idn.OptimistixLevenbergMarquardt(), _exponential(), [1.0, 0.5, 0.4])
    assert not idn.OptimistixLevenbergMarquardt.holds_entries and idn.Adam.holds_entries


def test_a_method_is_a_name_with_the_stages_budget_or_a_solver_as_it_is():
    assert solver_for("lm", max_steps=7, rtol=1e-3) == idn.LevenbergMarquardt(max_steps=7, ftol=1e-3, xtol=1e-3)
    assert solver_for("scipy", max_steps=9).max_steps == 9 and solver_for("adam", learning_rate=0.1).learning_rate == 0.1
    mine = idn.ScipyLeastSquares(max_steps=3, algorithm="dogbox")
    assert solver_for(mine, max_steps=60) is mine
    assert [method_name(solver_for(m)) for m in ("lm", "optimistix", "adam", "scipy")] == ["lm", "optimistix", "adam", "scipy"]
    with pytest.raises(FitError, match="method must be one of 'lm', 'optimistix', 'adam', 'scipy' or a solver object"):
        solver_for("bfgs")
    with pytest.raises(FitError, match="'trf', 'dogbox' and 'lm'"):
        idn.ScipyLeastSquares(algorithm="newton")
