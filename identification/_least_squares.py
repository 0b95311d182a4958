"""One least-squares fit of a free set to logs: the building block of every stage.

:func:`fit_stage` prepares the logs for one simulation (:class:`SimOptions`), compiles
its two programs (residuals; residuals and Jacobian), runs the optimiser from one or
several starts and, for a final fit, the Gauss-Newton covariance at the optimum with the
misfit test per channel.
"""

from __future__ import annotations

import time

import diffrax
import jax.numpy as jnp
import numpy as np

from mrhs_jax.toolkit import resolve_name

from ._data import MEASURED, n_nuisance, n_samples, prepare, prepare_all
from ._errors import FitError
from ._freeset import DEFAULT_FREE, SEARCH_FACTOR, FreeSet
from ._lm import LeastSquaresProblem, solve
from ._optim import iteration_printer, method_name, solver_for
from ._progress import as_progress
from ._residuals import _RES, _RJ, DEFAULT_SIM, SimOptions, by_log, channel_rmse, residual_vector
from ._result import FitResult
from ._uncertainty import channel_chi2, gauss_newton, misfit_test, misfit_warning


def fit_stage(logs, params, *, free=DEFAULT_FREE, fixed=(), method: str = "lm", options: SimOptions = DEFAULT_SIM, channels=None, sigma=None,
              max_steps: int = 60, rtol: float = 1e-6, atol: float = 1e-6, starts: int = 1, round_steps: int = 10, round_rtol: float = 1e-6,
              seed: int = 0, learning_rate: float = 0.02, feedback_gain: float = 0.0, progress=None, final: bool = True,
              report: bool = True) -> FitResult:
    """One fit of the free parameters to one or several logs (shared parameters).

    **Arguments:**

    - `logs`: :class:`~identification.ExperimentLog` s; `params`: initial and held values.
    - `free`: parameter names (dotted or aliases, ``"EI"`` included).
    - `fixed`: names among `free` held at their values in `params` (the compiled
      programs are those of `free`: stages that free and hold different subsets of one
      set share them); the result names only the others.
    - `method`: ``"lm"``, ``"optimistix"``, ``"adam"`` or ``"scipy"`` with this stage's
      budget (`max_steps`, `rtol`, ...), or a solver object
      (:class:`~identification.AbstractLeastSquaresSolver`) as it is
      (:func:`identification._optim.solver_for`).
    - `options`: the simulation fitted (:class:`SimOptions`); `feedback_gain`: with
      ``options.loop = "replay"``, the observer's gain on the logged encoder angles
      (times the controllers' own; 0: the plain replay, the same compiled program).
    - `channels`, `sigma`: channels used and their noise levels.
    - `max_steps`: iterations; `rtol`: relative decrease of the loss (or step in z) at
      which LM stops; `atol`, `round_steps`, `round_rtol`: optimistix's and Adam's.
    - `starts`: multi-start: also start from this many random points (+-30% log-normal).
    - `progress`: a :class:`~identification._progress.Progress`, a stream, or None.
    - `final`: False for an intermediate stage: estimates only (no covariance, no RMSE).
    - `report`: False: no per-channel RMSE (a caller that reports another simulation).

    **Returns:** a :class:`FitResult` with estimates, Gauss-Newton standard errors,
    correlations, singular values of the scaled sensitivity Jacobian, the misfit test
    and (with `report`) the per-channel RMSE of the fitted simulation.
    """
    t_start = time.perf_counter()
    prog = as_progress(progress)
    logs = list(logs)
    if not logs:
        raise FitError("no logs to fit")
    fs = FreeSet.build(params, free)
    held = {resolve_name(n) for n in fixed}
    unknown = held - set(fs.names)
    if unknown:
        raise FitError(f"fixed names {sorted(unknown)} are not among the free ones {list(fs.names)}")
    act = np.array([n not in held for n in fs.names])
    aidx = np.nonzero(act)[0]
    loop = options.loop
    data = prepare_all(logs, params, channels=channels, sigma=sigma, loop="feedback" if feedback_gain else loop, feedback_gain=feedback_gain)
    n_free = len(fs.names)
    args_fwd = (fs, params, data, options, diffrax.ForwardMode())
    res = lambda z: np.asarray(by_log(_RES, jnp.asarray(z), args_fwd))
    rj = lambda z: tuple(map(np.asarray, by_log(_RJ, jnp.asarray(z), args_fwd)))
    history: list[dict] = []
    z0 = np.zeros(n_free)
    solver = solver_for(method, max_steps=max_steps, rtol=rtol, atol=atol, round_steps=round_steps, round_rtol=round_rtol,
                        learning_rate=learning_rate)
    notes = []
    if not type(solver).holds_entries and not act.all():
        # optimistix's solve has no held parameters (the exact law's observer holds the V_f^S)
        notes.append(f"method {method_name(solver)!r} cannot hold {', '.join(sorted(held))} within the free set: this stage ran "
                     "Levenberg-Marquardt ('lm')")
        prog.line(f"  {notes[-1]}")
        solver = solver_for("lm", max_steps=max_steps, rtol=rtol)
    # an intermediate fit has no use for the Jacobian at its end point
    problem = LeastSquaresProblem(res, rj, jacobian_at_end=final, traced=(residual_vector, args_fwd))
    show = iteration_printer(prog)
    rng = np.random.default_rng(seed)
    starts_z = [z0] + [np.where(act, rng.normal(0.0, 0.3, n_free), 0.0) for _ in range(max(starts, 1) - 1)]
    best = None
    loss0 = None
    prog.status(f"  {method_name(solver)}: residuals and Jacobian of {n_free} parameters over {n_samples(data)} residuals (the first call compiles them)")
    for k, zs in enumerate(starts_z):
        if len(starts_z) > 1:
            prog.line(f" start {k + 1}/{len(starts_z)}")
        out = solve(solver, problem, zs, active=act, show=show)
        # the solvers' histories start with the start point (iteration 0) where they evaluate it
        first = bool(out.history) and out.history[0].get("iteration") == 0
        if first and loss0 is None:
            loss0 = out.history[0]["loss"]
        history.extend(out.history[1:] if first else out.history)
        if out.steps:
            prog.line(f"  {method_name(solver)}: {out.reason} after {out.steps} iterations ({out.accepted} accepted)")
        history.append({"start": k, "loss": float(out.loss), "converged": bool(out.converged), "iterations": int(out.steps)})
        if best is None or out.loss < best.loss:
            best = out
    z, loss, ok, iters = np.asarray(best.z), best.loss, best.converged, best.steps
    if loss0 is None:
        loss0 = 0.5 * float(np.sum(res(z0) ** 2))
    method = method_name(solver)
    names = [fs.names[i] for i in aidx]
    na = len(names)
    N = n_samples(data)
    nk = n_nuisance(data)
    common = dict(names=names, initial=np.array(fs.initial)[aidx], loss=float(loss), initial_loss=float(loss0), converged=bool(ok),
                  iterations=int(iters), history=history, params=fs.to_params(params, jnp.asarray(z)), method=method, n_residuals=N,
                  friction=options.friction, notes=notes, n_nuisance=nk)
    if not final:  # an intermediate stage: estimates only, no covariance or report
        nan = np.full(na, np.nan)
        return FitResult(values=fs.values(params, z)[aidx], stderr=nan, correlation=np.full((na, na), np.nan), singular_values=np.array([]),
                         unidentifiable=[], rmse=[], elapsed_s=time.perf_counter() - t_start, reduced_chi2=2.0 * float(loss) / max(N - na - nk, 1),
                         warnings=[], **common)
    # uncertainty: Gauss-Newton at the optimum
    r, J = best.residuals, best.jacobian
    if J is None or r is None:
        r, J = rj(z)
    J = J[:, aidx]
    s2 = float(r @ r) / max(N - na - nk, 1)
    if not np.all(np.isfinite(J)):
        raise FitError("the Jacobian at the estimate is not finite: the simulation fails near the optimum; check the initial values and the logs")
    D = fs.dvalue_dz(params, z).diagonal()[aidx]
    stderr, corr, S, unident = gauss_newton(r, J, names, D, s2)
    for nm in fs.at_bound(z):
        if nm in names:
            unident.append(f"{nm} ended at the edge of its search range (initial value x/÷ {SEARCH_FACTOR:g}): start nearer, or the data do not hold it")
    chans = channel_chi2(r, data, logs)
    test = misfit_test(s2, N, chans)
    rmse = []
    if report:
        prog.doing(f"per-channel RMSE of the fitted simulation ({loop}) on {len(logs)} log(s)")
        data_r = [prepare(lg, common["params"], channels=list(MEASURED), sigma=sigma, loop=loop) for lg in logs]
        rmse = channel_rmse(common["params"], data_r, logs, options)
    return FitResult(values=fs.values(params, z)[aidx], stderr=stderr, correlation=corr, singular_values=S, unidentifiable=unident, rmse=rmse,
                     elapsed_s=time.perf_counter() - t_start, reduced_chi2=s2, warnings=misfit_warning(test), misfit=test, channel_chi2=chans,
                     **common)
