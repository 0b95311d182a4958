"""The driver: a strategy of stages, run in order, and the one FitResult they give.

:func:`fit` runs the stages of a :class:`Strategy` (:mod:`identification._stages`):
optional stages whose needs the logs do not meet are skipped (and said so), a required
one refuses with a :class:`FitError`; the last fitting stage gives the estimates and
their covariance. When the fit misses by the statistical test
(:func:`~identification._uncertainty.misfit_test`: reduced chi-square beyond
1 + 3 sqrt(2/N)) and the strategy has a `retry`, the retry's stages run from the same
start (after the leading :class:`SpectralStart`) and the lower loss is kept. The
closed-loop simulation of every log at the estimates gives the RMSE of the report.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import numpy as np

from mrhs_jax.toolkit import resolve_name

from ._ahead import NONE, CompileAhead
from ._bounds import bounds_at_limits
from ._convergence import ConvergenceCheck, convergence_warning
from ._data import MEASURED, exact_only_log, prepare
from ._errors import FitError
from ._freeset import DEFAULT_FREE, value_of
from ._progress import as_progress
from ._residuals import DEFAULT_SIM, SimOptions, channel_rmse
from ._result import FitResult
from ._rig import RigModel, term_line
from ._registration import registration_advice
from ._optim import method_name, solver_for
from ._uncertainty import TRY_OTHER_STARTS, precision_warning
from ._rig_terms import rig_terms_at
from ._stages import (
    ClosedLoopFit,
    CycleRescan,
    ExactFrictionReplay,
    FitProblem,
    FitState,
    ObserverReplay,
    SmoothReplay,
    SpectralStart,
)


class Fallback:
    """A further path of a fit, tried after the main one; every path's result is kept, and the
    fit reports the one with the lowest loss. Subclasses say when they run (:meth:`wanted`,
    on the paths so far: ``[(path, state, summary)]``, the main path first) and run
    (:meth:`run`), and name their path's number in the records (`path`)."""

    path = 0
    name = "fallback"

    def wanted(self, paths) -> bool:
        raise NotImplementedError

    def run(self, problem, start, paths, records, method, initial) -> list:
        """The paths it adds, ``[(path, state, summary)]`` (``[]`` where it finds nothing):
        `start` is the start stages' point, `initial` the user's initial parameters."""
        raise NotImplementedError


def _kept(paths):
    """The state of the lowest-loss path so far."""
    return min(paths, key=lambda a: a[1].result.loss)[1]


def run_fallbacks(fallbacks, paths, problem, start, records, method, initial) -> list:
    """`paths` (the main path's first) with those of each of `fallbacks` that is wanted, in
    order (each asked with the paths before it); the fit keeps the lowest loss of them."""
    paths = list(paths)
    for fb in fallbacks:
        if fb.wanted(paths):
            paths += fb.run(problem, start, paths, records, method, initial)
    return paths


@dataclasses.dataclass(frozen=True)
class Retry(Fallback):
    """Where the main path's result fails the misfit test: the `stages` from the same start
    (the start stages' point)."""

    stages: tuple = ()
    path = 2
    name = "retry"

    def wanted(self, paths) -> bool:
        return not paths[0][1].result.misfit.get("passed", True)

    def run(self, problem, start, paths, records, method, initial) -> list:
        r = paths[0][1].result
        problem.progress.line(f"reduced chi-square {r.reduced_chi2:.4g} beyond {r.misfit['bound']:.4g} (the misfit test): "
                              f"trying again by {', '.join(s.name for s in self.stages)}")
        state = _run_path(problem, self.stages, dataclasses.replace(start, notes=list(start.notes)), records, self.path)
        return [(self.path, state, _summarise(method, state, records, self.path))]


@dataclasses.dataclass(frozen=True)
class Rescan(Fallback):
    """At the lowest-loss estimates so far: :class:`~identification._stages.CycleRescan`
    (`cycle`), its stages again from a lower minimum in EI (it decides itself whether it
    runs: logs without a ring-down, or a kept estimate that fails the misfit test)."""

    cycle: CycleRescan = None
    path = 3
    name = "rescan"

    def wanted(self, paths) -> bool:
        return True

    def run(self, problem, start, paths, records, method, initial) -> list:
        return _rescan(problem, self.cycle, start, _kept(paths), records, method)


@dataclasses.dataclass(frozen=True)
class Rescue(Fallback):
    """Where the lowest-loss result so far still fails the misfit test: the `stages` from
    the initial values (not the start stages' point: a ring-down's line read with the others
    5% off can put EI where the observers stall, docs/identification.md)."""

    stages: tuple = ()
    path = 4
    name = "rescue"

    def wanted(self, paths) -> bool:
        return not _kept(paths).result.misfit.get("passed", True)

    def run(self, problem, start, paths, records, method, initial) -> list:
        r = _kept(paths).result
        problem.progress.line(f"reduced chi-square {r.reduced_chi2:.4g} beyond {r.misfit['bound']:.4g} (the misfit test) after "
                              f"{len(paths)} path(s): the rescue by {', '.join(s.name for s in self.stages)}")
        state = _run_path(problem, self.stages, FitState(params=initial), records, self.path)
        return [(self.path, state, _summarise(method, state, records, self.path, lead=False))]


@dataclasses.dataclass(frozen=True)
class Strategy:
    """The stages of a fit, in order, and the further paths tried after them.

    - `stages`: :class:`~identification._stages.Stage` objects, a chain: each starts where
      the one before it ended;
    - `fallbacks`: :class:`Fallback` objects, tried in order after the chain, each where it
      is wanted (:class:`Retry`: the main path missed; :class:`Rescan`: a lower minimum in
      EI; :class:`Rescue`: everything so far missed); the fit keeps the lowest loss of all
      the paths;
    - `closed_loop_rmse`: report the RMSE of the closed-loop simulation at the estimates
      (the paper's comparison); False: of the simulation the last stage fitted.
    """

    stages: tuple = ()
    fallbacks: tuple = ()
    closed_loop_rmse: bool = True

    def fallback(self, kind: type):
        """The fallback of class `kind`, or None."""
        return next((f for f in self.fallbacks if isinstance(f, kind)), None)

    @classmethod
    def default(cls, *, closed_loop_steps: int = 0, observer_steps: int = 8, spectral: bool = True, exact: bool = True,
                retry: bool = True, rescan: bool = True) -> "Strategy":
        """The default: [SpectralStart], [ClosedLoopFit(closed_loop_steps)], ObserverReplay,
        then ExactFrictionReplay (or SmoothReplay with `exact` False). The retry: with a
        closed loop of 10 steps first when the first path had none, else without it and
        15 observer steps. The rescan (`rescan`): :class:`CycleRescan` at the kept
        estimates, the final stage again from a lower minimum in EI. The rescue (with
        `retry` and `exact`), from the initial values where everything before missed:
        ObserverReplay with exact friction at 3 times the controllers' gains, then at
        their gains (up to 30 steps each), then ExactFrictionReplay, a continuation from
        a tightly held replay to the plain one (for a log whose motors reverse so often
        that the smooth law misleads the stages that use it: docs/identification.md,
        "Why the fit is built as it is")."""
        def path(cl, ob):
            return ((SpectralStart(),) if spectral else ()) + ((ClosedLoopFit(cl),) if cl else ()) + (ObserverReplay(ob),) + (
                (ExactFrictionReplay(),) if exact else (SmoothReplay(),))

        fallbacks = []
        if retry:
            fallbacks.append(Retry(path(0, 15)[1 if spectral else 0:] if closed_loop_steps else path(10, observer_steps)[1 if spectral else 0:]))
        if rescan:
            fallbacks.append(Rescan(CycleRescan(then=(ExactFrictionReplay(),), friction="exact") if exact else
                                    CycleRescan(then=(SmoothReplay(),), friction="smooth")))
        if retry and exact:
            fallbacks.append(Rescue((ObserverReplay(30, gain=3.0, friction="exact"), ObserverReplay(30, friction="exact"), ExactFrictionReplay())))
        return cls(path(closed_loop_steps, observer_steps), tuple(fallbacks))

    @classmethod
    def replay(cls, *, spectral: bool = True) -> "Strategy":
        """[SpectralStart], then SmoothReplay to convergence; RMSE of the replay."""
        return cls(((SpectralStart(),) if spectral else ()) + (SmoothReplay(),), closed_loop_rmse=False)

    @classmethod
    def closed_loop(cls, *, spectral: bool = True) -> "Strategy":
        """[SpectralStart], then ClosedLoopFit to convergence (quantised encoders, as the
        robot's): for logs without the applied voltages."""
        return cls(((SpectralStart(),) if spectral else ()) + (ClosedLoopFit(steps=None, quantization=True),))


def _split_logs(logs, exact_only):
    logs = list(logs)
    named = {id(lg) for lg in exact_only}
    given = {id(lg) for lg in logs}
    exact_logs = [lg for lg in logs if id(lg) in named or exact_only_log(lg)] + [lg for lg in exact_only if id(lg) not in given]
    ids = {id(lg) for lg in exact_logs}
    return [lg for lg in logs if id(lg) not in ids], exact_logs


def _report_rmse(params, logs, rsim: SimOptions, sigma) -> list[dict]:
    """The report's per-log, per-channel RMSE of the simulation `rsim` at `params`."""
    data = [prepare(lg, params, channels=list(MEASURED), sigma=sigma, loop=rsim.loop) for lg in logs]
    return channel_rmse(params, data, logs, rsim)


def _ahead_jobs(problem: FitProblem, strategy, lead: int, params, final_logs, convergence=None) -> list:
    """The background compilation of the first path: each stage that can run
    (:meth:`~identification.Stage.compile_ahead`; its first only where start stages run
    before it, in the main thread), then, where the path has an ExactFrictionReplay
    compiled ahead, the report's closed loop with exact friction."""
    stages = [st for st in strategy.stages[lead:] if not st.needs(problem)]
    jobs = [(id(st), f"{st.name}'s programs", functools.partial(st.compile_ahead, problem, params)) for st in stages[0 if lead else 1:]]
    # the exact stage's scans' batch: a job of its own, which the stage does not wait for
    jobs += [(("scans", id(st)), f"{st.name}'s batched scan replays", functools.partial(st.compile_scans_ahead, problem, params))
             for st in stages[1:] if isinstance(st, ExactFrictionReplay) and st.ahead]
    if strategy.closed_loop_rmse and any(isinstance(st, ExactFrictionReplay) and st.ahead for st in stages):
        rsim = problem.sim.with_(loop="closed", friction="exact")
        jobs.append((("rmse", "exact"), "the closed-loop simulation's programs",
                     lambda: _report_rmse(params, final_logs, rsim, problem.sigma) is not None))
    if convergence is not None and any(isinstance(st, ExactFrictionReplay) and st.ahead for st in stages):
        jobs.append((("convergence", "exact"), "the convergence check's finer replay",
                     functools.partial(convergence.compile_ahead, problem.all_logs, params, problem.free,
                                       problem.sim.with_(friction="exact", loop="replay"), problem.channels, problem.sigma)))
    return jobs


def _run_path(problem: FitProblem, stages, state: FitState, records: list, path: int, ahead: CompileAhead = NONE) -> FitState:
    prog = problem.progress
    runnable = []
    for st in stages:
        missing = st.needs(problem)
        if missing and st.optional:
            records.append({"path": path, "stage": st.name, "ran": False, "why": "; ".join(missing)})
            prog.line(f"{st.name}: skipped ({'; '.join(missing)})")
            continue
        if missing:
            st.check(problem)
        runnable.append(st)
    last_fit = max((i for i, st in enumerate(runnable) if st.fits), default=None)
    if last_fit is None:
        raise FitError("the strategy has no stage that fits these logs: " + "; ".join(f"{r['stage']}: {r['why']}" for r in records if not r["ran"]))
    for i, st in enumerate(runnable):
        t = time.perf_counter()
        prog.doing(f"{st.name}: {st.summary}")
        ahead.wait(id(st), prog)
        state = st.run(problem, state, final=(i == last_fit))
        rec = {"path": path, "stage": st.name, "ran": True, "seconds": time.perf_counter() - t, "what": st.describe(state)}
        if st.fits:
            rec.update(loss=float(state.result.loss), initial_loss=float(state.result.initial_loss), iterations=int(state.result.iterations),
                       reduced_chi2=float(state.result.reduced_chi2))
            state = dataclasses.replace(state, result=dataclasses.replace(state.result, history=[{"stage": st.name, **h} for h in state.result.history]))
            state.notes.append({"stage": st.name, "result": state.result})
        records.append(rec)
        prog.line(f"{st.name}: done in {rec['seconds']:.1f} s" + (f", loss {rec['loss']:.6g} (reduced chi-square {rec['reduced_chi2']:.4g})" if st.fits else ""))
        if i == last_fit:
            break
    return state


def _summarise(method, state: FitState, records, path, lead: bool = True) -> dict:
    """initial loss, iterations, history and the method's description of one path
    (`lead`: it started from the start stages' point, path 0)."""
    fits = [n["result"] for n in state.notes if "result" in n]
    parts = [r["what"] for r in records if r.get("ran") and r["path"] in ((0, path) if lead else (path,))]
    return {"initial_loss": fits[0].initial_loss, "iterations": sum(f.iterations for f in fits),
            "history": [h for f in fits for h in f.history], "method": f"{method_name(method)}: " + ", then ".join(parts)}


def fit(logs, params, *, free=DEFAULT_FREE, method="lm", strategy: Strategy | None = None, sim: SimOptions = DEFAULT_SIM,
        progress=None, exact_only=(), convergence: ConvergenceCheck | None = ConvergenceCheck(), rig: RigModel | None = None,
        extend: str | None = None, **kw) -> FitResult:
    """Fit the free parameters to one or several logs (shared parameters).

    **Arguments:**

    - `logs`: :class:`~identification.ExperimentLog` s; `params`: the initial values
      (and the held ones).
    - `free`: names (dotted or aliases); default :data:`DEFAULT_FREE` (ten: Tables II-III's nine and the rod's damping).
    - `method`: the solver of every stage's fits: ``"lm"`` (default), ``"optimistix"``,
      ``"adam"`` or ``"scipy"`` (each stage gives it its budget of iterations), or a solver
      object (:class:`~identification.AbstractLeastSquaresSolver`, e.g.
      ``identification.ScipyLeastSquares(algorithm="lm")``), used as it is. A stage that
      holds parameters within its free set (the exact stage's V_f^S) runs
      Levenberg-Marquardt where the solver cannot hold them (optimistix's), and the
      result's notes say so.
    - `strategy`: the stages (:class:`Strategy`); default :meth:`Strategy.default` when
      every log holds the applied voltages, else :meth:`Strategy.closed_loop`.
    - `sim`: the simulation's smoothing scales and substeps (the stages set the loop and
      the friction law).
    - `progress`: a stream (e.g. ``sys.stderr``) or a
      :class:`~identification._progress.Progress` for lines with elapsed time at least
      every few seconds; None: quiet.
    - `exact_only`: logs fitted only by :class:`ExactFrictionReplay`, besides those marked
      ``# fit: exact-only`` (e.g. a breakaway test: the smooth law creeps where the robot
      sticks).
    - `convergence`: the check of the simulation's step at the estimates
      (:class:`~identification.ConvergenceCheck`: the loss and the estimates with twice
      the steps per period; a warning with the numbers where they move), or None.
    - `rig`: the rig's nuisance terms estimated per log (:class:`~identification.RigModel`:
      stream delays, the motion capture's frame, the FT drift; identification/_rig.py);
      None: :meth:`RigModel.default`, which adds to a log the motion capture's delay or
      rotation where its registration finds them (a note says so). A log that carries its
      own (``log.rig``) keeps it.
    - `extend`: ``"auto"``: where the motion capture's registration finds a term that a
      rig model named by the user leaves out, fit again with it and keep the extended fit where the likelihood
      ratio says so (2 dL beyond chi^2_k at 0.99 for k more terms), with a note; None
      (default): the warning names the option instead.
    - further keywords go to :func:`~identification.fit_stage` (``max_steps``,
      ``starts``, ``channels``, ``sigma``, ``seed``, ``learning_rate``, ...).

    **Returns:** the :class:`FitResult`: estimates, standard errors, the misfit test,
    what each stage did, the closed-loop RMSE per log and channel.
    """
    t_fit = time.perf_counter()
    solver_for(method)  # a method that is not one is refused before the first stage
    prog = as_progress(progress)
    logs, exact_logs = _split_logs(logs, exact_only)
    rig = RigModel.default() if rig is None else rig
    logs, exact_logs = ([lg if lg.rig is not None else dataclasses.replace(lg, rig=rig) for lg in group] for group in (logs, exact_logs))
    # the motion capture registered against the encoders: what the rig model leaves out, named
    registrations, rig_advice, extensions, registered = {}, [], {}, []
    for group in (logs, exact_logs):
        for i, lg in enumerate(group):
            reg, advice = registration_advice(lg, params, lg.rig)
            registrations[lg.path] = reg
            if not reg.skipped:
                prog.line(f"{lg.path}: the motion capture registered against the encoders: delay {reg.delay * 1e3:+.2f} ms, frame offset "
                          f"({reg.dx * 1e3:+.2f}, {reg.dz * 1e3:+.2f}) mm, rotation {math.degrees(reg.rotation):+.3f} deg")
            if not advice:
                continue
            wider = dataclasses.replace(lg.rig, **{term: True for term, _ in advice})
            if lg.rig.from_registration:
                # the default rig model: a term the registration finds is estimated (it costs
                # the plant's precision only where the rig has it)
                group[i] = dataclasses.replace(lg, rig=wider)
                registered.append(f"{lg.path}: the motion capture's registration found {', '.join('rig.' + t for t, _ in advice)}: "
                                  "estimated with the plant (the default rig model adds what the registration finds)")
                prog.line(registered[-1])
            else:
                rig_advice += [text for _, text in advice]
                extensions[id(lg)] = wider
    if not logs:
        raise FitError("every log is exact-only: the other stages need at least one log (e.g. the paper-like experiment)")
    if strategy is None:
        from ._data import lacks_voltages

        strategy = Strategy.default() if not any(lacks_voltages(lg, params.Ts) for lg in logs) else Strategy.closed_loop()
    if exact_logs and not any(isinstance(s, ExactFrictionReplay) for s in strategy.stages):
        raise FitError(f"{', '.join(lg.path for lg in exact_logs)}: exact-only logs are fitted by ExactFrictionReplay, which this strategy does not run")
    channels, sigma = kw.pop("channels", None), kw.pop("sigma", None)
    problem = FitProblem(logs=logs, exact_logs=exact_logs, free=tuple(free), method=method, sim=sim, channels=channels, sigma=sigma, fit_kw=kw,
                         progress=prog, Ts=float(params.Ts))
    free_names = list(dict.fromkeys(resolve_name(n) for n in free))
    user_initial = np.array([float(value_of(params, n)) for n in free_names])
    records: list = []
    ahead = NONE
    try:
        # the leading start stages run once: the retry starts where they left the parameters
        lead = 0
        while lead < len(strategy.stages) and not strategy.stages[lead].fits:
            lead += 1
        start = FitState(params=params)
        # the later steps' programs compile in the background while the first stages run
        ahead = CompileAhead(_ahead_jobs(problem, strategy, lead, params, logs + exact_logs, convergence))
        problem.ahead = ahead
        if lead:
            start = _run_starts(problem, strategy.stages[:lead], start, records)
        state = _run_path(problem, strategy.stages[lead:], dataclasses.replace(start, notes=list(start.notes)), records, 1, ahead)
        paths = [(1, state, _summarise(method, state, records, 1))]
        paths = run_fallbacks(strategy.fallbacks, paths, problem, start, records, method, params)
        n_best, best, info = min(paths, key=lambda a: a[1].result.loss)
        r = best.result
        warnings, notes = list(r.warnings), registered + list(r.notes)
        if rig_advice:  # the data say what is missing: not "other initial values"
            warnings = [w.replace(TRY_OTHER_STARTS, "The motion capture's registration names what the rig model leaves out (next warning)")
                        for w in warnings] + rig_advice
        for n in best.notes:  # what the path's earlier stages said of themselves
            for m in getattr(n.get("result"), "notes", []):
                if m not in notes:
                    notes.insert(0, m)
        history = info["history"]
        for _, o, oi in paths:
            if o is not best:
                notes.append(f"another path ({oi['method']}) ended at reduced chi-square {o.result.reduced_chi2:.4g}; kept the lowest loss")
        if len(paths) > 1:
            history = [{"attempt": n_best}] + history
        final_logs = logs + exact_logs
        check, at_bounds = {}, {}
        fitted = final_logs if r.friction == "exact" else logs  # the logs the final stage fitted
        if convergence is not None and best.sim is not None:
            prog.doing(f"convergence check: the estimates' loss with {convergence.factor} times the steps per period")
            ahead.wait(("convergence", r.friction), prog)
            check = convergence.run(r, fitted, best.sim, channels=channels, sigma=sigma)
            warnings += convergence_warning(check)
            prog.line(f"convergence check: loss {check['loss']:.6g} -> {check['fine_loss']:.6g} at {check['fine_substeps']} steps per period, "
                      f"estimates within {check['largest_shift_in_stderr']:.3f} standard errors: {'passed' if check['passed'] else 'FAILED'}")
        if best.sim is not None:
            at_bounds = bounds_at_limits(r, fitted, best.sim, channels=channels, sigma=sigma, progress=prog)
            for n, b in at_bounds.items():
                prog.line(f"{n} at its bound {b['at']:g}: " + (f"below {b['upper_95']:.3g} (95%, one-sided)" if b["upper_95"] is not None else "not bounded"))
        warnings += precision_warning(r.names, r.values, r.stderr, r.correlation, at_bounds)
        rig_terms = rig_terms_at(r, fitted, best.sim, channels=channels, sigma=sigma, progress=prog) if best.sim is not None else []
        for e in rig_terms:
            reg = registrations.get(e["log"])
            if reg is not None:
                e["registration"] = {"skipped": reg.skipped} if reg.skipped else {"terms": reg.report(), "rms_m": reg.rms, "samples": reg.samples}
            for n, t in e["terms"].items():
                prog.line(f"{e['log']}: {term_line(n, t)}")
        if strategy.closed_loop_rmse:
            rsim = sim.with_(loop="closed", friction=r.friction)
            prog.doing(f"closed-loop simulation with the estimates against the {len(final_logs)} log(s)")
            ahead.wait(("rmse", r.friction), prog)
        else:
            rsim = best.sim
            prog.doing(f"the fitted simulation with the estimates against the {len(final_logs) if r.friction == 'exact' else len(logs)} log(s)")
            final_logs = final_logs if r.friction == "exact" else logs
        rmse = _report_rmse(r.params, final_logs, rsim, sigma)
        stages = [{k: v for k, v in rec.items()} for rec in records]
        out = dataclasses.replace(r, initial=user_initial, initial_loss=info["initial_loss"], iterations=info["iterations"], history=history,
                                   method=info["method"], warnings=warnings, notes=notes, rmse=rmse, stages=stages, convergence=check, bounds=at_bounds,
                                   rig=rig_terms, elapsed_s=time.perf_counter() - t_fit)
        if extend == "auto" and extensions:
            ahead.close(prog)
            ahead = NONE
            out = _extended(out, logs, exact_logs, extensions, params, dict(free=free, method=method, strategy=strategy, sim=sim, progress=prog,
                                                                             convergence=convergence, channels=channels, sigma=sigma, **kw))
        return out
    except KeyboardInterrupt:
        ahead = NONE  # stop now, not after the background compilation
        raise
    finally:
        ahead.close(prog)
        prog.doing(None)


def _extended(first: FitResult, logs, exact_logs, extensions, params, kw) -> FitResult:
    """`--extend auto`: the fit again with each log's rig model extended by the terms its
    registration found (`extensions`: id of log -> RigModel); the extended result where the
    likelihood ratio is beyond chi^2_k(0.99) for its k more values, else `first`; each with a
    note of the comparison."""
    prog = kw["progress"]
    ext = lambda lg: dataclasses.replace(lg, rig=extensions[id(lg)]) if id(lg) in extensions else lg  # noqa: E731
    added = sorted({t for lg in logs + exact_logs if id(lg) in extensions for t in extensions[id(lg)].terms if t not in lg.rig.terms})
    prog.line(f"--extend auto: fitting again with {', '.join('rig.' + t for t in added)} (the motion capture's registration found them)")
    second = fit([ext(lg) for lg in logs], params, exact_only=[ext(lg) for lg in exact_logs], extend=None, **kw)
    k = max(second.n_nuisance - first.n_nuisance, 1)
    ratio = 2.0 * (first.loss - second.loss)
    bound = chi2_quantile_99(k)
    keep = ratio > bound
    note = (f"--extend auto: with {', '.join('rig.' + t for t in added)} the loss fell from {first.loss:.6g} to {second.loss:.6g} "
            f"(likelihood ratio {ratio:.4g} for {k} more value(s), beyond {bound:.4g} at 0.99 is {'yes' if keep else 'no'}): "
            + ("kept the extended fit" if keep else "kept the fit without them"))
    prog.line(note)
    kept = second if keep else first
    warnings = [w for w in kept.warnings if not (keep and "(or --extend auto)" in w)]
    return dataclasses.replace(kept, notes=[note] + list(kept.notes), warnings=warnings, elapsed_s=first.elapsed_s + second.elapsed_s)


def chi2_quantile_99(k: int) -> float:
    """The chi-square distribution's 0.99 quantile for k degrees of freedom (Wilson-Hilferty:
    6.59 for k = 1 against 6.63, within 1% for every k >= 1, tests/test_rig.py)."""
    z = 2.3263478740408408  # the normal's 0.99 quantile
    return k * (1 - 2 / (9 * k) + z * math.sqrt(2 / (9 * k))) ** 3


def _rescan(problem, rescan, start, kept, records, method) -> list:
    """Strategy.rescan at the kept estimates: its stages from a lower minimum in EI, as a
    path ``[(3, state, summary)]``, or ``[]`` where it does not run or finds none."""
    prog = problem.progress
    missing = rescan.needs(problem, misfit_passed=bool(kept.result.misfit.get("passed", True)))
    if missing:
        records.append({"path": 3, "stage": rescan.name, "ran": False, "why": "; ".join(missing)})
        return []
    t = time.perf_counter()
    prog.doing(f"{rescan.name}: {rescan.summary}")
    cand, scan = rescan.candidate(problem, kept.params)
    records.append({"path": 3, "stage": rescan.name, "ran": True, "seconds": time.perf_counter() - t, "ratio": scan["ratio"],
                    "what": "EI rescanned" + ("" if cand is None else f", fitted again from frequency ratio {scan['ratio']:.4f}")})
    prog.line(f"{rescan.name}: done in {records[-1]['seconds']:.1f} s")
    if cand is None:
        return []
    state3 = _run_path(problem, rescan.then, FitState(params=cand, notes=list(start.notes)), records, 3)
    better = state3.result.loss < kept.result.loss
    prog.line(f"{rescan.name}: loss {state3.result.loss:.6g} {'below' if better else 'not below'} {kept.result.loss:.6g}")
    return [(3, state3, _summarise(method, state3, records, 3))]


def _run_starts(problem, stages, state, records):
    """The leading stages that set the start (they fit nothing)."""
    prog = problem.progress
    for st in stages:
        missing = st.needs(problem)
        if missing:
            if not st.optional:
                st.check(problem)
            records.append({"path": 0, "stage": st.name, "ran": False, "why": "; ".join(missing)})
            prog.line(f"{st.name}: skipped ({'; '.join(missing)})")
            continue
        t = time.perf_counter()
        prog.doing(f"{st.name}: {st.summary}")
        state = st.run(problem, state, final=False)
        records.append({"path": 0, "stage": st.name, "ran": True, "seconds": time.perf_counter() - t, "what": st.describe(state)})
        prog.line(f"{st.name}: done in {records[-1]['seconds']:.1f} s")
    return state


__all__ = ["Fallback", "Rescan", "Rescue", "Retry", "Strategy", "fit"]
