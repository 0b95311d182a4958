"""The host-driven Levenberg-Marquardt (identification._lm) on problems with known answers."""

import numpy as np
import pytest

from identification._lm import levenberg_marquardt


def _rosenbrock():
    res = lambda z: np.array([10.0 * (z[1] - z[0] ** 2), 1.0 - z[0]])
    jac = lambda z: np.array([[-20.0 * z[0], 10.0], [-1.0, 0.0]])
    return res, lambda z: (res(z), jac(z))


def test_rosenbrock_from_the_classical_start():
    res, rj = _rosenbrock()
    out = levenberg_marquardt(res, rj, [-1.2, 1.0], max_steps=200, ftol=1e-12, xtol=1e-12)
    assert out.converged
    np.testing.assert_allclose(out.z, [1.0, 1.0], atol=1e-8)
    assert out.loss < 1e-16
    # the loss never rises over the accepted steps
    losses = [h["loss"] for h in out.history]
    assert all(b <= a for a, b in zip(losses, losses[1:]))


def test_exponential_fit_with_a_held_parameter():
    t = np.linspace(0.0, 3.0, 40)
    y = 2.0 * np.exp(-1.3 * t) + 0.5

    def res(z):
        return z[0] * np.exp(-z[1] * t) + z[2] - y

    def rj(z):
        e = np.exp(-z[1] * t)
        return res(z), np.stack([e, -z[0] * t * e, np.ones_like(t)], axis=1)

    out = levenberg_marquardt(res, rj, [1.0, 0.5, 0.4], active=[True, True, False], max_steps=100, ftol=1e-14, xtol=1e-14)
    assert out.z[2] == 0.4  # held exactly
    # with the offset held wrong, the optimum of the other two is that of the linear-in-A
    # problem at fixed rate: check stationarity of the active part instead of a value
    g = rj(out.z)[1][:, :2].T @ res(out.z)
    assert np.max(np.abs(g)) < 1e-8
    out2 = levenberg_marquardt(res, rj, [1.0, 0.5, 0.4], max_steps=100, ftol=1e-14, xtol=1e-14)
    np.testing.assert_allclose(out2.z, [2.0, 1.3, 0.5], rtol=1e-8)


def test_a_failing_trial_point_is_a_rejected_step():
    # residuals non-finite beyond z = 0.5, and a Jacobian that understates the slope by
    # half: the first Gauss-Newton step overshoots to z = 1.4, where the simulation fails
    def res(z):
        return np.array([np.nan if z[0] > 0.5 else z[0] - 0.4])

    rj = lambda z: (res(z), np.array([[0.5]]))
    out = levenberg_marquardt(res, rj, [-0.6], max_steps=200, xtol=1e-12)
    assert np.isfinite(out.loss)
    assert abs(out.z[0] - 0.4) < 1e-6
    assert any(not h["accepted"] for h in out.history[1:])


def test_a_trial_point_whose_jacobian_overflows_is_a_rejected_step():
    # r = z - 3 with its true slope, but beyond z = 1 the Jacobian is 1e200 (as a derivative
    # through a grazing stick-slip event can be), which overflows J^T J: those points are
    # rejected, the fit stops at z <= 1 with a finite Jacobian, and numpy warns of nothing
    def res(z):
        return np.array([z[0] - 3.0])

    rj = lambda z: (res(z), np.array([[1e200 if z[0] > 1.0 else 1.0]]))
    with np.errstate(all="raise"):
        out = levenberg_marquardt(res, rj, [0.0], max_steps=100)
    assert out.z[0] <= 1.0 and np.all(np.isfinite(out.jacobian)) and np.max(np.abs(out.jacobian)) == 1.0
    assert out.loss < 0.5 * 3.0**2  # it moved towards the minimum as far as usable points go
    assert any(not h["accepted"] for h in out.history[1:])


def test_non_finite_start_is_reported():
    res = lambda z: np.array([np.inf])
    out = levenberg_marquardt(res, lambda z: (res(z), np.ones((1, 1))), [0.0])
    assert not out.converged and "not finite" in out.reason


@pytest.mark.parametrize("mu0", [1e-6, 1e-3, 1e3])
def test_linear_least_squares_any_damping(mu0):
    rng = np.random.default_rng(3)
    A = rng.normal(size=(30, 4))
    b = rng.normal(size=30)
    res = lambda z: A @ z - b
    out = levenberg_marquardt(res, lambda z: (res(z), A), np.zeros(4), mu0=mu0, max_steps=200, ftol=1e-15, xtol=1e-15)
    np.testing.assert_allclose(out.z, np.linalg.lstsq(A, b, rcond=None)[0], rtol=1e-7, atol=1e-9)


def test_a_trial_point_after_an_accepted_step_is_evaluated_with_its_jacobian():
    """After an accepted step (and at the first) a trial point is evaluated by the residuals
    with the Jacobian alone, in one call; after a rejected one by the residuals alone, and
    again with the Jacobian only where it is accepted. Rosenbrock from the classical start
    rejects some steps on its way."""
    res0, rj0 = _rosenbrock()
    calls = []
    res = lambda z: (calls.append(("r", tuple(z))), res0(z))[1]
    rj = lambda z: (calls.append(("rj", tuple(z))), rj0(z))[1]
    out = levenberg_marquardt(res, rj, [-1.2, 1.0], max_steps=200, ftol=1e-12, xtol=1e-12)
    assert out.converged
    np.testing.assert_allclose(out.z, [1.0, 1.0], atol=1e-8)
    flags = [h["accepted"] for h in out.history[1:]]
    assert any(flags) and not all(flags)
    expected = ["rj"]  # the start
    for k, accepted in enumerate(flags):
        after_accepted = k == 0 or flags[k - 1]
        expected += ["rj"] if after_accepted else ["r", "rj"] if accepted else ["r"]
    assert [kind for kind, _ in calls] == expected
    # a point is evaluated twice only as a rejected step's successor: residuals, then Jacobian
    for (k1, z1), (k2, z2) in zip(calls, calls[1:]):
        assert z1 != z2 or (k1, k2) == ("r", "rj")
    assert sum(k == "r" for k, _ in calls) < sum(k == "rj" for k, _ in calls)


def _counted(res0, rj0):
    calls = []
    res = lambda z: (calls.append(("r", tuple(np.asarray(z, dtype=float)))), res0(z))[1]
    rj = lambda z: (calls.append(("rj", tuple(np.asarray(z, dtype=float)))), rj0(z))[1]
    return res, rj, calls


@pytest.mark.parametrize("max_steps", [5, 200])
def test_without_a_jacobian_at_the_end_the_last_trial_point_costs_residuals_only(max_steps):
    """An intermediate fit (``jacobian_at_end=False``): the same iterates, losses and
    stop as with the Jacobian at the end, one Jacobian call fewer, the last call the
    residuals alone, and no Jacobian returned (Rosenbrock, stopped by the step limit or by
    the step tolerance)."""
    runs = {}
    for jae in (True, False):
        res, rj, calls = _counted(*_rosenbrock())
        runs[jae] = (levenberg_marquardt(res, rj, [-1.2, 1.0], max_steps=max_steps, ftol=1e-12, xtol=1e-12, jacobian_at_end=jae), calls)
    (a, ca), (b, cb) = runs[True], runs[False]
    np.testing.assert_array_equal(a.z, b.z)
    assert [h["loss"] for h in a.history] == [h["loss"] for h in b.history]
    assert (a.reason, a.converged, a.steps) == (b.reason, b.converged, b.steps)
    assert a.jacobian is not None and b.jacobian is None
    assert a.history[-1]["accepted"] and cb[-1][0] == "r" and ca[-1][0] == "rj"
    assert sum(k == "rj" for k, _ in cb) == sum(k == "rj" for k, _ in ca) - 1
    np.testing.assert_array_equal(a.residuals, b.residuals)


def test_a_trial_point_expected_to_end_the_run_that_does_not_gets_its_jacobian():
    """A step whose predicted decrease is below ftol is evaluated by the residuals alone;
    where it is accepted and the run goes on after all (the actual decrease larger), the
    Jacobian follows at that point, and the run is the same as with the Jacobian at the end.
    (An exponential fit with noise, a loose ftol: found by a search of seeds.)"""
    t = np.linspace(0.0, 3.0, 40)
    rng = np.random.default_rng(21)
    y = 2.0 * np.exp(-1.3 * t) + 0.5 + rng.uniform(0.01, 0.5) * rng.normal(size=40)
    for _ in range(4):  # the fourth start of the search's draws
        z0 = [rng.uniform(0.5, 4), rng.uniform(0.2, 3), rng.uniform(-1, 1)]
    res0 = lambda z: z[0] * np.exp(-z[1] * t) + z[2] - y
    rj0 = lambda z: (res0(z), np.stack([np.exp(-z[1] * t), -z[0] * t * np.exp(-z[1] * t), np.ones_like(t)], 1))
    res, rj, calls = _counted(res0, rj0)
    b = levenberg_marquardt(res, rj, z0, max_steps=50, ftol=0.03, xtol=1e-9, jacobian_at_end=False)
    a = levenberg_marquardt(res0, rj0, z0, max_steps=50, ftol=0.03, xtol=1e-9)
    np.testing.assert_array_equal(a.z, b.z)
    assert a.reason == b.reason == "relative decrease below tolerance"
    assert all(h["accepted"] for h in b.history[1:])
    kinds = [k for k, _ in calls]
    assert kinds == ["rj", "rj", "r", "rj", "r"]
    assert calls[2][1] == calls[3][1]  # the Jacobian at the accepted point that did not end the run


def test_a_newcomers_solver_is_one_class():
    """Gauss-Newton with step halving, written against the protocol, driven by the same loop."""
    import dataclasses

    from identification._lm import AbstractLeastSquaresSolver, LeastSquaresProblem, LMResult, SolveResult, solve

    @dataclasses.dataclass(frozen=True)
    class State:
        z: np.ndarray
        loss: float
        k: int
        history: list
        result: SolveResult | None = None

    class GaussNewton(AbstractLeastSquaresSolver):
        def init(self, problem, z0, active):
            z = np.array(z0, float)
            r = problem.residuals(z)
            return State(z, 0.5 * float(r @ r), 0, [{"iteration": 0, "loss": 0.5 * float(r @ r)}])

        def step(self, problem, s):
            r, J = problem.residuals_and_jacobian(s.z)
            h = np.linalg.lstsq(J, -r, rcond=None)[0]
            t = 1.0
            while True:
                zt = s.z + t * h
                rt = problem.residuals(zt)
                lt = 0.5 * float(rt @ rt)
                if lt < s.loss or t < 1e-8:
                    break
                t *= 0.5
            result = SolveResult.DECREASE if s.loss - lt <= 1e-14 * s.loss else None
            return State(zt, lt, s.k + 1, s.history + [{"iteration": s.k + 1, "loss": lt, "accepted": True}], result)

        def terminate(self, problem, s):
            if s.result is not None:
                return True, s.result
            return (s.k >= 100, SolveResult.MAX_STEPS if s.k >= 100 else None)

        def postprocess(self, problem, s, result):
            r, J = problem.residuals_and_jacobian(s.z)
            return LMResult(s.z, s.loss, result.converged, s.k, s.k, r, J, result.text(s.k), s.history, result)

    res, rj = _rosenbrock()
    shown = []
    out = solve(GaussNewton(), LeastSquaresProblem(res, rj), [-1.2, 1.0], show=lambda *a: shown.append(a))
    assert out.converged and out.result is SolveResult.DECREASE
    np.testing.assert_allclose(out.z, [1.0, 1.0], atol=1e-8)
    assert len(shown) == out.steps


def test_why_a_solve_ended_is_a_value():
    from identification._lm import SolveResult

    res, rj = _rosenbrock()
    out = levenberg_marquardt(res, rj, [-1.2, 1.0], max_steps=3)
    assert out.result is SolveResult.MAX_STEPS and not out.converged and out.reason == "3 iterations"
    out = levenberg_marquardt(res, rj, [1.0, 1.0])
    assert out.result is SolveResult.GRADIENT and out.converged and out.reason == "gradient below tolerance"
    out = levenberg_marquardt(res, rj, [-1.2, 1.0], active=[False, False])
    assert out.result is SolveResult.NOTHING_TO_FIT and out.converged and out.steps == 0
