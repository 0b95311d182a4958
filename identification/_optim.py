"""The fit's least-squares solvers besides Levenberg-Marquardt: each one class of the
protocol of :mod:`identification._lm` (:class:`~identification.AbstractLeastSquaresSolver`:
``init``, ``step``, ``terminate`` with a :class:`~identification._lm.SolveResult`,
``postprocess``), driven on the host by :func:`~identification.solve_least_squares`.

- :class:`~identification.LevenbergMarquardt` (method ``"lm"``, the default; in
  :mod:`identification._lm`);
- :class:`OptimistixLevenbergMarquardt` (``"optimistix"``): optimistix's Levenberg-Marquardt
  in restarted rounds on the traced residual function (its solve compiles the simulation's
  forward, tangent and reverse passes: more compilation, the same algorithm family);
- :class:`Adam` (``"adam"``): optax's Adam on 1/2 |r|^2, its gradient J^T r from the
  compiled residuals-and-Jacobian program that the other solvers share;
- :class:`ScipyLeastSquares` (``"scipy"``): SciPy's ``least_squares`` (trust-region
  reflective by default, or MINPACK's ``"lm"``) on the same two compiled programs.

:func:`solver_for` turns the method a user names (a string of the CLI, or a solver
object) into the solver a stage runs with its budget of iterations.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from ._errors import FitError
from ._lm import AbstractLeastSquaresSolver, LeastSquaresProblem, LevenbergMarquardt, LMResult, SolveResult


class ScaledLevenbergMarquardt(optx.AbstractGaussNewton):
    """optimistix's Levenberg-Marquardt (damped Newton descent in a classical trust region)
    with the trust region enlarged whenever the model predicts the decrease well
    (ratio > 0.75, as in Nocedal and Wright) rather than only above 0.99."""

    rtol: float
    atol: float
    norm: object
    descent: optx.DampedNewtonDescent
    search: optx.ClassicalTrustRegion
    verbose: object

    def __init__(self, rtol, atol):
        self.rtol, self.atol = rtol, atol
        self.norm = optx.max_norm
        self.descent = optx.DampedNewtonDescent()
        self.search = optx.ClassicalTrustRegion(high_cutoff=0.75, low_cutoff=0.25, high_constant=2.0, low_constant=0.25)
        # one function object for every instance: the solver is part of the compiled solve's
        # key, and a fresh function would compile the solve again for each stage
        self.verbose = _quiet


def _quiet(**kw):
    return None


@dataclasses.dataclass(frozen=True)
class _State:
    """The host state of the solvers of this module: the point, its loss, the iterations
    entered (`k`), the history, the end's reason where decided, and the solver's own
    `extra` (Adam's moments and best point; optimistix's nothing)."""

    z: np.ndarray
    loss: float
    k: int
    history: list
    active: np.ndarray
    result: SolveResult | None = None
    extra: tuple = ()


def _loss(r) -> float:
    r = np.asarray(r, dtype=float)
    return 0.5 * float(r @ r) if np.all(np.isfinite(r)) else math.inf


def _at_end(problem, z):
    """The residuals and Jacobian at the end point `z` (the Jacobian None where the problem
    has no use for it: ``jacobian_at_end`` False)."""
    if problem.jacobian_at_end:
        r, J = problem.residuals_and_jacobian(z)
        return np.asarray(r, dtype=float), np.asarray(J, dtype=float)
    return np.asarray(problem.residuals(z), dtype=float), None


def _terminate_at_result_or_cap(self, problem, state):
    """``terminate`` of the solvers here: where a step decided the end, or at `max_steps`."""
    if state.result is not None:
        return True, state.result
    if state.k >= self.max_steps:
        return True, SolveResult.MAX_STEPS
    return False, None


@dataclasses.dataclass(frozen=True)
class OptimistixLevenbergMarquardt(AbstractLeastSquaresSolver):
    """optimistix's Levenberg-Marquardt (:class:`ScaledLevenbergMarquardt`) in rounds of
    `round_steps` iterations: the quantised closed loop makes the residuals piecewise smooth
    (an encoder count flips), which shrinks the trust region to nothing near a flip; each
    round restarts the trust region from the best point so far. Ends when a round succeeds
    or lowers the loss by less than `round_rtol` of it, or after `max_steps` iterations.

    Needs the problem's traced residual function (``LeastSquaresProblem.traced``) and cannot
    hold entries of z (``holds_entries`` False: a stage that holds some runs
    :class:`~identification.LevenbergMarquardt` instead, and says so)."""

    max_steps: int = 60
    rtol: float = 1e-6
    atol: float = 1e-6
    round_steps: int = 10
    round_rtol: float = 1e-6
    name: ClassVar[str] = "optimistix"
    holds_entries: ClassVar[bool] = False

    def init(self, problem, z0, active):
        if problem.traced is None:
            raise FitError("method 'optimistix' needs the traced residual function of the problem (LeastSquaresProblem.traced)")
        act = np.ones(np.size(z0), bool) if active is None else np.asarray(active, bool)
        if not act.all():
            raise FitError("method 'optimistix' does not hold entries of z; use LevenbergMarquardt ('lm')")
        z = np.array(z0, dtype=float)
        loss = _loss(problem.residuals(z))
        return _State(z, loss, 0, [{"iteration": 0, "loss": loss}], act, None if math.isfinite(loss) else SolveResult.NOT_FINITE_AT_START)

    terminate = _terminate_at_result_or_cap

    def step(self, problem, s):
        fn, args = problem.traced
        solver = ScaledLevenbergMarquardt(rtol=self.rtol, atol=self.atol)
        sol = optx.least_squares(fn, solver, jnp.asarray(s.z), args=args, max_steps=self.round_steps, throw=False, options={"jac": "fwd"})
        k = s.k + max(int(sol.stats["num_steps"]), 1)
        z_new = np.asarray(sol.value)
        loss_new = _loss(problem.residuals(z_new)) if np.all(np.isfinite(z_new)) else math.inf
        history = s.history + [{"iteration": k, "loss": loss_new}]
        if not math.isfinite(loss_new):
            return dataclasses.replace(s, k=k, history=history, result=SolveResult.REJECTS)
        z, loss = (z_new, loss_new) if loss_new < s.loss else (s.z, s.loss)
        result = None
        if sol.result == optx.RESULTS.successful:
            result = SolveResult.DECREASE
        elif s.loss - loss_new <= self.round_rtol * s.loss:
            result = SolveResult.DECREASE
        return _State(z, loss, k, history, s.active, result)

    def postprocess(self, problem, state, result):
        r, J = _at_end(problem, state.z)
        return LMResult(state.z, state.loss, result.converged, state.k, len(state.history) - 1, r, J, result.text(self.max_steps), state.history, result)


@dataclasses.dataclass(frozen=True)
class Adam(AbstractLeastSquaresSolver):
    """optax's Adam on the problem's value and gradient (a least-squares problem: 1/2 |r|^2
    and J^T r from its compiled Jacobian; a :class:`~identification.ScalarProblem`: its own,
    the experiment design's criterion), held entries masked; the best point seen is the
    result. Converged when the loss changes by less than `rtol` of it plus `atol` and the
    step is below 1e-6 (`rtol` = `atol` = 0: every step is taken); a non-finite value or
    gradient ends it at the best point so far."""

    max_steps: int = 60
    learning_rate: float = 0.02
    rtol: float = 1e-6
    atol: float = 1e-6
    name: ClassVar[str] = "adam"
    holds_entries: ClassVar[bool] = True

    def init(self, problem, z0, active):
        act = np.ones(np.size(z0), bool) if active is None else np.asarray(active, bool)
        z = jnp.asarray(np.array(z0, dtype=float))
        opt_state = optax.adam(self.learning_rate).init(z)
        # extra: (optax state, best loss, best z, previous loss)
        return _State(np.asarray(z), math.inf, 0, [], act, None, (opt_state, math.inf, np.asarray(z), math.inf))

    terminate = _terminate_at_result_or_cap

    def step(self, problem, s):
        opt_state, best_loss, best_z, prev = s.extra
        loss, g = problem.value_and_gradient(s.z)
        loss, g = float(loss), np.asarray(g, dtype=float)
        k = s.k + 1
        if math.isfinite(loss) and loss < best_loss:
            best_loss, best_z = loss, s.z
        if not math.isfinite(loss) or not np.all(np.isfinite(g)):
            history = s.history + [{"iteration": k, "loss": loss, "step": math.nan}]
            return _State(s.z, loss, k, history, s.active, SolveResult.NOT_FINITE_AT_START if s.k == 0 else SolveResult.REJECTS,
                          (opt_state, best_loss, best_z, loss))
        mask = jnp.asarray(s.active, dtype=float)
        upd, opt_state = optax.adam(self.learning_rate).update(jnp.asarray(g) * mask, opt_state, jnp.asarray(s.z))
        z = np.asarray(optax.apply_updates(jnp.asarray(s.z), upd * mask))
        step = float(jnp.linalg.norm(upd))
        history = s.history + [{"iteration": k, "loss": loss, "step": step}]
        result = SolveResult.DECREASE if abs(prev - loss) <= self.rtol * abs(loss) + self.atol and step < 1e-6 else None
        return _State(z, loss, k, history, s.active, result, (opt_state, best_loss, best_z, loss))

    def postprocess(self, problem, state, result):
        _, best_loss, best_z, _ = state.extra
        if not math.isfinite(best_loss):
            best_z = state.z
        r = J = None
        if isinstance(problem, LeastSquaresProblem):
            r, J = _at_end(problem, best_z)
            best_loss = _loss(r)
        return LMResult(np.asarray(best_z), best_loss, result.converged, state.k, state.k, r, J, result.text(self.max_steps), state.history, result)


# SciPy's status -> why it ended (scipy.optimize.least_squares: 0 max_nfev, 1 gtol, 2 ftol,
# 3 xtol, 4 ftol and xtol, -1 the lm method's improper input)
_SCIPY_STATUS = {0: SolveResult.MAX_STEPS, 1: SolveResult.GRADIENT, 2: SolveResult.DECREASE, 3: SolveResult.STEP, 4: SolveResult.DECREASE}


@dataclasses.dataclass(frozen=True)
class ScipyLeastSquares(AbstractLeastSquaresSolver):
    """SciPy's ``scipy.optimize.least_squares`` on the problem's two compiled programs (the
    Jacobian's program gives the residuals too: a call for the Jacobian at the point just
    evaluated reuses them), over the active entries; `algorithm` ``"trf"`` (trust-region
    reflective, default), ``"dogbox"`` or ``"lm"`` (MINPACK); `max_steps` bounds its
    function evaluations. One ``step`` runs SciPy to its end. SciPy is an optional
    dependency (``pip install scipy``)."""

    max_steps: int = 60
    ftol: float = 1e-6
    xtol: float = 1e-6
    gtol: float = 1e-10
    algorithm: str = "trf"
    name: ClassVar[str] = "scipy"
    holds_entries: ClassVar[bool] = True

    def __post_init__(self):
        if self.algorithm not in ("trf", "dogbox", "lm"):
            raise FitError(f"ScipyLeastSquares(algorithm={self.algorithm!r}): SciPy's least_squares has 'trf', 'dogbox' and 'lm'")

    def init(self, problem, z0, active):
        act = np.ones(np.size(z0), bool) if active is None else np.asarray(active, bool)
        z = np.array(z0, dtype=float)
        loss = _loss(problem.residuals(z))
        return _State(z, loss, 0, [{"iteration": 0, "loss": loss}], act, None if math.isfinite(loss) else SolveResult.NOT_FINITE_AT_START)

    def terminate(self, problem, state):
        if state.result is not None:
            return True, state.result
        return False, None

    def step(self, problem, s):
        try:
            from scipy.optimize import least_squares
        except ImportError as e:  # pragma: no cover - scipy is in the test extras
            raise FitError("method 'scipy' needs SciPy: pip install scipy") from e
        idx = np.nonzero(s.active)[0]
        if idx.size == 0:
            return dataclasses.replace(s, result=SolveResult.NOTHING_TO_FIT)
        full = lambda x: _put(s.z, idx, x)  # noqa: E731
        memo = {}
        history = list(s.history)

        def fun(x):
            r = np.asarray(problem.residuals(full(x)), dtype=float)
            memo.clear()
            history.append({"iteration": len(history), "loss": _loss(r)})
            return r if np.all(np.isfinite(r)) else np.full(r.shape, 1e150)

        def jac(x):
            key = x.tobytes()
            if key not in memo:
                _, J = problem.residuals_and_jacobian(full(x))
                memo[key] = np.asarray(J, dtype=float)[:, idx]
            return memo[key]

        out = least_squares(fun, s.z[idx], jac=jac, method=self.algorithm, ftol=self.ftol, xtol=self.xtol, gtol=self.gtol,
                            max_nfev=self.max_steps, x_scale="jac")
        z = full(out.x)
        return _State(z, _loss(out.fun), int(out.nfev), history, s.active, _SCIPY_STATUS.get(int(out.status), SolveResult.REJECTS))

    def postprocess(self, problem, state, result):
        r, J = _at_end(problem, state.z)
        return LMResult(state.z, _loss(r), result.converged, state.k, state.k, r, J, result.text(self.max_steps), state.history, result)


def _put(z, idx, x):
    out = np.array(z, dtype=float)
    out[idx] = x
    return out


METHODS = ("lm", "optimistix", "adam", "scipy")


def solver_for(method, *, max_steps: int = 60, rtol: float = 1e-6, atol: float = 1e-6, round_steps: int = 10, round_rtol: float = 1e-6,
               learning_rate: float = 0.02) -> AbstractLeastSquaresSolver:
    """The solver a stage runs: for a method named by a string (the CLI's ``--method``), its
    class with the stage's budget (`max_steps`, the tolerances); a solver object as it is
    (its own budget and tolerances: the stages' step caps do not apply)."""
    if isinstance(method, AbstractLeastSquaresSolver):
        return method
    made = {
        "lm": lambda: LevenbergMarquardt(max_steps=max_steps, ftol=rtol, xtol=rtol),
        "optimistix": lambda: OptimistixLevenbergMarquardt(max_steps=max_steps, rtol=rtol, atol=atol, round_steps=round_steps, round_rtol=round_rtol),
        "adam": lambda: Adam(max_steps=max_steps, learning_rate=learning_rate, rtol=rtol, atol=atol),
        "scipy": lambda: ScipyLeastSquares(max_steps=max_steps, ftol=rtol, xtol=rtol),
    }
    if method not in made:
        raise FitError(f"method must be one of {', '.join(map(repr, METHODS))} or a solver object (identification.AbstractLeastSquaresSolver), got {method!r}")
    return made[method]()


def method_name(method) -> str:
    """The method's short name for reports: the string, or the solver class's `name`."""
    return method if isinstance(method, str) else getattr(type(method), "name", type(method).__name__)


def iteration_printer(progress, what: str = "damping"):
    """One progress line per iteration: loss, `what` (the host LM's damping), accepted steps."""

    def show(step, loss, size, accepted):
        extra = f"  {what} {float(size):.3e}" if math.isfinite(float(size)) else ""
        progress.line(f"  iter {int(step):3d}  loss {float(loss):.6e}{extra}  accepted {int(accepted):3d}")

    return show
