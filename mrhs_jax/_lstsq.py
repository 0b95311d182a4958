"""Levenberg-Marquardt driven from the host around two compiled programs.

The fit's cost on a CPU is dominated by compiling the simulation, not by running it
(docs/performance.md, "Fit"). optimistix's Levenberg-Marquardt traces the residual
function through ``jax.linearize`` and transposes the linearisation for the gradient
J^T r: its compiled solve holds the forward, tangent and transposed (reverse-mode) passes
of the simulation, and took 45 s to compile for the exact stick-slip replay against 15 s
for the materialised Jacobian alone (measured, docs/performance.md). Here the loop is in
Python (a few microseconds per step against ~0.2-0.5 s per simulation) around

- ``residuals(z)``: the residual vector (trial points), and
- ``residuals_and_jacobian(z)``: the residuals and the Jacobian by forward mode
  (one ``jax.jvp`` per parameter, vmapped: one compiled program that also gives the
  Gauss-Newton covariance and the profile scans' projection basis),

so that every stage of a fit compiles two programs that the rest of the fit shares. After
an accepted step (and at the first) the trial point is evaluated by the second program
alone: the steps of a fit are mostly accepted, and the Jacobian there is then already at
hand (the exact replay's Jacobian costs about 2.6 residual evaluations, so an accepted
step costs that instead of 3.6; docs/performance.md, "Fit"); after a rejected step the
residuals alone. A caller that has no use for the Jacobian at the end (an intermediate
fit: ``jacobian_at_end=False``) gets the residuals alone at a trial point that ends the
run if accepted (the last iteration, or a step whose predicted decrease or length is
already below the tolerance), and the Jacobian only where the run goes on after all.

The algorithm is Marquardt's with Nielsen's damping update (K. Madsen, H. B. Nielsen,
O. Tingleff, *Methods for non-linear least squares problems*, 2nd ed., DTU 2004,
algorithm 3.16) and Moré's scaling (the damping acts on diag(J^T J), the largest
value seen per parameter): solve (J^T J + mu D) h = -J^T r, accept when the gain ratio
rho = (L(z) - L(z + h)) / (L(0) - L_lin(h)) is positive, then mu <- mu max(1/3,
1 - (2 rho - 1)^3); else mu <- nu mu, nu <- 2 nu.

The solver is an object of optimistix's shape (:class:`AbstractLeastSquaresSolver`:
``init``, ``step``, ``terminate`` with a :class:`SolveResult`, ``postprocess``), driven on the host
by :func:`solve`; :class:`LevenbergMarquardt` is the algorithm above, and a newcomer's
solver is one more class (tests/test_lm.py writes Gauss-Newton so). It lives here, in
``mrhs_jax`` (exported by :mod:`mrhs_jax.toolkit`), so that the simulator's own optimisations
can run it as the fit does; ``identification`` re-exports it with its other solvers
(identification/_optim.py).
"""

from __future__ import annotations

import abc
import dataclasses
import enum
import math
from typing import Callable, ClassVar

import numpy as np


@dataclasses.dataclass
class LMResult:
    z: np.ndarray
    loss: float
    converged: bool
    steps: int  # iterations (accepted and rejected)
    accepted: int
    residuals: np.ndarray
    jacobian: np.ndarray  # at `z`, all columns (held ones included)
    reason: str
    history: list
    # jacobian: None where the run ended at a point whose Jacobian was not asked for
    # (``jacobian_at_end=False``)
    result: "SolveResult | None" = None  # why it ended, as a value (reason is its text)


class SolveResult(enum.Enum):
    """Why a least-squares solve ended (:attr:`converged` says whether that is a minimum)."""

    GRADIENT = "gradient below tolerance"
    DECREASE = "relative decrease below tolerance"
    STEP = "step below tolerance"
    REJECTS_AT_MINIMUM = "rejected steps in a row at a (non-smooth) minimum"
    REJECTS = "rejected steps in a row"
    MAX_STEPS = "iterations"
    NOT_FINITE_AT_START = "the residuals or the Jacobian at the start are not finite"
    NOTHING_TO_FIT = "nothing to fit"

    @property
    def converged(self) -> bool:
        return self in (SolveResult.GRADIENT, SolveResult.DECREASE, SolveResult.STEP, SolveResult.REJECTS_AT_MINIMUM, SolveResult.NOTHING_TO_FIT)

    def text(self, count: int) -> str:
        """The reason in words; `count` is the iterations (MAX_STEPS) or the rejections in a row."""
        if self is SolveResult.MAX_STEPS:
            return f"{count} iterations"
        if self is SolveResult.REJECTS_AT_MINIMUM:
            return f"{count} rejected steps in a row at a (non-smooth) minimum"
        if self is SolveResult.REJECTS:
            return f"{count} rejected steps in a row"
        return self.value


@dataclasses.dataclass(frozen=True)
class LeastSquaresProblem:
    """Minimise 1/2 |r(z)|^2: `residuals(z)` -> r, `residuals_and_jacobian(z)` -> (r, dr/dz);
    `jacobian_at_end`: False where the caller has no use for the Jacobian at the end point."""

    residuals: Callable
    residuals_and_jacobian: Callable
    jacobian_at_end: bool = True
    # (fn, args) with fn(z, args) -> r traceable by JAX, for the solvers that trace the
    # residuals themselves (optimistix's); None where the problem has no such form
    traced: tuple | None = None

    def value_and_gradient(self, z):
        """(1/2 |r|^2, J^T r) at `z`: what a first-order solver needs."""
        r, J = (np.asarray(a, dtype=float) for a in self.residuals_and_jacobian(z))
        return 0.5 * float(r @ r) if np.all(np.isfinite(r)) else math.inf, J.T @ r


@dataclasses.dataclass(frozen=True)
class ScalarProblem:
    """Minimise a scalar f(z): `value_and_gradient(z)` -> (f, df/dz), for the first-order
    solvers (identification's Adam): the experiment design's criterion, for one."""

    value_and_gradient: Callable
    jacobian_at_end: bool = False


class AbstractLeastSquaresSolver(abc.ABC):
    """A host-driven least-squares solver, optimistix-shaped. :func:`solve` calls
    ``state = init(problem, z0, active)``, then ``terminate(problem, state)`` -> ``(done,
    result)`` before each ``state = step(problem, state)``, and ``postprocess(problem, state,
    result)`` -> :class:`LMResult` at the end. States are values: ``step`` returns a new one.
    A state has ``k`` (iterations entered), ``loss`` and ``history`` (a list of dicts, one
    per completed iteration: ``iteration``, ``loss``, ``accepted``).

    `name` is the solver's short name in reports (the CLI's ``--method``); `holds_entries`
    says whether it can hold entries of z at their start (``active``): a stage that holds
    some and is given a solver that cannot runs :class:`LevenbergMarquardt` instead and
    says so."""

    name: ClassVar[str] = "solver"
    holds_entries: ClassVar[bool] = True

    @abc.abstractmethod
    def init(self, problem: LeastSquaresProblem, z0, active):
        raise NotImplementedError

    @abc.abstractmethod
    def step(self, problem: LeastSquaresProblem, state):
        raise NotImplementedError

    @abc.abstractmethod
    def terminate(self, problem: LeastSquaresProblem, state) -> tuple[bool, SolveResult | None]:
        raise NotImplementedError

    @abc.abstractmethod
    def postprocess(self, problem: LeastSquaresProblem, state, result: SolveResult) -> LMResult:
        raise NotImplementedError


def solve(solver: AbstractLeastSquaresSolver, problem: LeastSquaresProblem, z0, *, active=None, show: Callable | None = None) -> LMResult:
    """Run `solver` on `problem` from `z0` (`active`: the entries that move; default all);
    `show(k, loss, damping, accepted)` after every completed iteration."""
    state = solver.init(problem, z0, active)
    while True:
        done, result = solver.terminate(problem, state)
        if done:
            return solver.postprocess(problem, state, result)
        n = len(state.history)
        state = solver.step(problem, state)
        if show is not None and len(state.history) > n:
            h = state.history[-1]
            show(h["iteration"], h["loss"], h.get("damping", math.nan), getattr(state, "accepted", 0))


@dataclasses.dataclass(frozen=True)
class _LMState:
    z: np.ndarray
    r: np.ndarray
    J: np.ndarray | None
    Ja: np.ndarray | None
    A: np.ndarray | None
    g: np.ndarray | None
    D: np.ndarray | None
    idx: np.ndarray
    loss: float
    mu: float
    nu: float
    k: int
    accepted: int
    rejects: int
    history: list
    result: SolveResult | None = None  # set where a step or the start decides the end
    gradient_met: bool = False


@dataclasses.dataclass(frozen=True)
class LevenbergMarquardt(AbstractLeastSquaresSolver):
    """Marquardt's method with Nielsen's damping and Moré's scaling (module docstring).

    `max_steps`: iterations; `ftol`: converged when an accepted step lowers the loss by
    less than this fraction; `xtol`: or moves no active entry by more than this (z is a
    log scale: a relative change); `gtol`: or the scaled gradient is below this;
    `mu0`: the first damping; `max_rejects`: stop after this many rejected steps in a row
    (the damping has grown by 2^21: a non-smooth minimum, reported converged when the
    predicted decrease there is below `ftol`).

    A non-finite residual vector at a trial point is a rejected step, and so is a trial
    point whose Jacobian is not finite or overflows J^T J (where it is computed: with
    ``jacobian_at_end=False`` the end point's Jacobian is not, nor checked).
    """

    max_steps: int = 60
    ftol: float = 1e-6
    xtol: float = 1e-6
    gtol: float = 1e-10
    mu0: float = 1e-3
    max_rejects: int = 6
    name: ClassVar[str] = "lm"

    def init(self, problem, z0, active):
        z = np.array(z0, dtype=float)
        act = np.ones(z.size, bool) if active is None else np.asarray(active, bool)
        idx = np.nonzero(act)[0]
        r, J = (np.asarray(a, dtype=float) for a in problem.residuals_and_jacobian(z))
        if not np.all(np.isfinite(r)) or not np.all(np.isfinite(J)):
            return _LMState(z, r, J, None, None, None, None, idx, math.inf, self.mu0, 2.0, 0, 0, 0, [], SolveResult.NOT_FINITE_AT_START)
        loss = 0.5 * float(r @ r)
        history = [{"iteration": 0, "loss": loss}]
        if idx.size == 0:
            return _LMState(z, r, J, None, None, None, None, idx, loss, self.mu0, 2.0, 0, 0, 0, history, SolveResult.NOTHING_TO_FIT)
        Ja = J[:, idx]
        A, g = Ja.T @ Ja, Ja.T @ r
        D = np.maximum(np.diag(A), 1e-300)
        # mu is dimensionless: the damping term is mu diag(D)
        return _LMState(z, r, J, Ja, A, g, D, idx, loss, self.mu0, 2.0, 0, 0, 0, history)

    def terminate(self, problem, state):
        if state.result is not None:
            return True, state.result
        if state.k >= self.max_steps:
            return True, SolveResult.MAX_STEPS
        if float(np.max(np.abs(state.g) / np.sqrt(state.D))) <= self.gtol * max(math.sqrt(2 * state.loss), 1e-300):
            return True, SolveResult.GRADIENT  # found at the start of iteration k + 1, which counts as entered
        return False, None

    def step(self, problem, s):
        k = s.k + 1
        z, r, J, Ja, A, g, D, idx, loss, mu, nu = s.z, s.r, s.J, s.Ja, s.A, s.g, s.D, s.idx, s.loss, s.mu, s.nu
        accepted, rejects = s.accepted, s.rejects
        try:
            h = np.linalg.solve(A + mu * np.diag(D), -g)
        except np.linalg.LinAlgError:
            mu, nu = max(mu, 1e-12) * nu, 2 * nu
            return dataclasses.replace(s, k=k, mu=mu, nu=nu)
        ftol = self.ftol
        pred = -(g @ h + 0.5 * h @ A @ h)
        zt = z.copy()
        zt[idx] += h
        small = float(np.max(np.abs(h))) <= self.xtol * (1.0 + float(np.max(np.abs(zt[idx]))))
        # accepted, this trial point ends the run (for certain, or likely: a predicted
        # decrease below ftol is mostly the actual one): no Jacobian there, if not wanted
        ends = not problem.jacobian_at_end and (k == self.max_steps or small or pred <= ftol * loss)
        if ends:
            rt, Jn = np.asarray(problem.residuals(zt), dtype=float), None
        elif rejects == 0:
            # after an accepted step the next is accepted too, mostly: the trial point's
            # Jacobian comes with its residuals in one call (a rejected trial then costs a
            # Jacobian instead of a residual vector)
            rt, Jn = (np.asarray(a, dtype=float) for a in problem.residuals_and_jacobian(zt))
        else:
            rt, Jn = np.asarray(problem.residuals(zt), dtype=float), None
        lt = 0.5 * float(rt @ rt) if np.all(np.isfinite(rt)) else math.inf
        rho = (loss - lt) / pred if pred > 0 else -1.0
        ok = math.isfinite(lt) and rho > 0
        decrease = loss - lt
        done = ok and ((decrease <= ftol * lt and pred <= ftol * lt) or small)
        if ok and ends and (done or k == self.max_steps):
            # the run ends here and the caller has no use for the Jacobian
            z, r, J, Ja, A, g = zt, rt, None, None, None, None
            loss = lt
        elif ok:
            rn, Jn = (rt, Jn) if Jn is not None else (np.asarray(a, dtype=float) for a in problem.residuals_and_jacobian(zt))
            Jna = Jn[:, idx]
            with np.errstate(over="ignore", invalid="ignore"):
                An, gn = Jna.T @ Jna, Jna.T @ rn
            # a Jacobian that is not finite (or overflows the normal equations: a derivative
            # through a grazing stick-slip event can be ~1e200) makes the point unusable: the
            # step is rejected rather than taken to a point whose J would give NaN steps and
            # a meaningless covariance
            ok = bool(np.all(np.isfinite(rn)) and np.all(np.isfinite(An)) and np.all(np.isfinite(gn)))
            if ok:
                z, r, J, Ja, A, g = zt, rn, Jn, Jna, An, gn
                loss = 0.5 * float(r @ r)
                D = np.maximum(D, np.diag(A))
        if ok:
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            accepted += 1
            rejects = 0
        else:
            mu, nu = max(mu, 1e-12) * nu, 2 * nu
            rejects += 1
        history = s.history + [{"iteration": k, "loss": loss, "damping": mu, "accepted": bool(ok)}]
        result = None
        if ok and done:
            result = SolveResult.DECREASE if decrease <= ftol * loss else SolveResult.STEP
        elif rejects >= self.max_rejects:
            result = SolveResult.REJECTS_AT_MINIMUM if pred <= ftol * loss else SolveResult.REJECTS
        return _LMState(z, r, J, Ja, A, g, D, idx, loss, mu, nu, k, accepted, rejects, history, result)

    def postprocess(self, problem, state, result):
        steps = state.k + 1 if result is SolveResult.GRADIENT else state.k
        count = self.max_steps if result is SolveResult.MAX_STEPS else state.rejects
        return LMResult(state.z, state.loss, result.converged, steps, state.accepted, state.r, state.J, result.text(count), state.history, result)


def levenberg_marquardt(residuals: Callable, residuals_and_jacobian: Callable, z0, *, active=None, max_steps: int = 60,
                        ftol: float = 1e-6, xtol: float = 1e-6, gtol: float = 1e-10, mu0: float = 1e-3, max_rejects: int = 6,
                        show: Callable | None = None, jacobian_at_end: bool = True) -> LMResult:
    """Minimise 1/2 |r(z)|^2 over the entries of `z` marked `active` (default all):
    :func:`solve` with :class:`LevenbergMarquardt` (its tolerances there).

    **Arguments:** `residuals(z)` -> r (NumPy or JAX array); `residuals_and_jacobian(z)`
    -> (r, J) with J = dr/dz of shape (len(r), len(z)); `z0`; `active`: boolean mask
    of the entries that move (the others are held at `z0`); `show(k, loss, mu, accepted)`
    is called after every iteration; `jacobian_at_end`: False where the caller does not
    use the Jacobian at the end point (the result's ``jacobian`` is then None when the run
    ends on an accepted step that did not need it).
    """
    solver = LevenbergMarquardt(max_steps=max_steps, ftol=ftol, xtol=xtol, gtol=gtol, mu0=mu0, max_rejects=max_rejects)
    return solve(solver, LeastSquaresProblem(residuals, residuals_and_jacobian, jacobian_at_end), z0, active=active, show=show)
