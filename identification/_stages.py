"""The stages of a fit, each an object named by what it does.

A stage has a contract (:meth:`Stage.needs`: what it needs from the logs; a stage that
lacks it raises a :class:`FitError` naming the log and what is missing, unless it is
optional, when the driver skips it and records why), changes the parameters of a
:class:`FitState` (its docstring says which) and returns the new state. The driver
(:func:`identification.fit`) runs them in the order of a
:class:`~identification.Strategy`.

- :class:`SpectralStart`: EI from the FT spectrum: a ring-down's first-mode line, or the spectrum's shape during motion (no fit).
- :class:`ClosedLoopFit`: Levenberg-Marquardt on the closed loop from the references.
- :class:`ObserverReplay`: the logged voltages plus the controllers' gain times the
  error to the logged encoder angles (an output-error observer that cannot drift).
- :class:`SmoothReplay`: the plain replay of the logged voltages, smooth friction.
- :class:`ExactFrictionReplay`: the plain replay with exact stick-slip friction, the
  static friction levels by profile scans.
"""

from __future__ import annotations

import dataclasses

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from mrhs_jax import set_value
from mrhs_jax.toolkit import resolve_name

from . import _profile
from ._data import lacks_encoders, lacks_voltages, prepare_all
from ._errors import FitError
from ._exact import exact_polish
from ._freeset import FreeSet, value_of
from ._least_squares import fit_stage
from ._profile import at_once
from ._progress import Progress
from ._residuals import _RES, _RES_BATCH, _RJ, SimOptions, by_log, replay_loss
from ._result import FitResult
from ._spectral import MIN_MOTION_S, _lowest, ft_span, ring_window, spectral_stiffness


@dataclasses.dataclass
class FitProblem:
    """What every stage of one fit shares: the logs (`logs` run every stage,
    `exact_logs` only the exact-friction one), the free names, the optimiser `method`,
    the base simulation options `sim` (smoothing, substeps), `channels`, `sigma`, the
    keyword arguments of :func:`~identification.fit_stage` (`fit_kw`: max_steps,
    starts, seed, ...), the :class:`~identification._progress.Progress`, the control period `Ts` (s),
    `ahead` the fit's :class:`~identification._ahead.CompileAhead` (None: none)."""

    logs: list
    exact_logs: list
    free: tuple
    method: str
    sim: SimOptions
    channels: list | None
    sigma: dict | None
    fit_kw: dict
    progress: Progress
    Ts: float = 0.01
    ahead: object = None

    @property
    def all_logs(self) -> list:
        """Every log, the exact-only ones last."""
        return list(self.logs) + list(self.exact_logs)

    @property
    def max_steps(self) -> int:
        return int(self.fit_kw.get("max_steps", 60))

    def kw(self, **over) -> dict:
        """fit_stage's keyword arguments, `over` replacing the problem's."""
        return {**self.fit_kw, "channels": self.channels, "sigma": self.sigma, **over}


@dataclasses.dataclass
class FitState:
    """What passes from stage to stage: the current `params`; `result`, the last
    fitting stage's :class:`FitResult` (with covariance when it was the final one);
    `sim`, the simulation that gave it; `fitted`, whether a stage has fitted yet."""

    params: object
    result: FitResult | None = None
    sim: SimOptions | None = None
    fitted: bool = False
    notes: list = dataclasses.field(default_factory=list)


class Stage:
    """A step of the strategy. Subclasses set `optional` (skipped, not refused, when the
    logs lack what it needs), `fits` (it runs the optimiser) and implement
    :meth:`needs` and :meth:`run`."""

    optional = False
    fits = True
    summary = ""

    @property
    def name(self) -> str:
        return type(self).__name__

    def needs(self, problem: FitProblem) -> list[str]:
        """What the logs lack for this stage (empty when it can run)."""
        return []

    def check(self, problem: FitProblem) -> None:
        """Raise a :class:`FitError` naming each log and what it lacks for this stage."""
        missing = self.needs(problem)
        if missing:
            raise FitError(f"{self.name} cannot run: " + "; ".join(missing))

    def run(self, problem: FitProblem, state: FitState, final: bool) -> FitState:  # pragma: no cover - interface
        raise NotImplementedError

    def compile_ahead(self, problem: FitProblem, params) -> bool:
        """Compile the programs this stage will run, for logs like `problem`'s (the driver
        calls it in a background thread while the stages before run; a program depends on
        the free set, the options and the data's shapes, not on `params`' values). Returns
        whether it compiled anything; the default: nothing."""
        del problem, params
        return False

    def describe(self, state: FitState) -> str:
        return self.name


def _ringing(problem, min_rest_s):
    """The logs with the FT channel and a ring-down (both references at rest for `min_rest_s` after a motion)."""
    return [lg for lg in problem.logs if "gamma_c" in lg.data and ring_window(lg, lg.ticks(problem.Ts), min_rest_s) is not None]


def _voltages(logs, Ts):
    return [m for m in (lacks_voltages(lg, Ts) for lg in logs) if m]


def _compile_lm_programs(fs, args) -> None:
    """A stage's two programs (its residuals with their Jacobian, and the residuals alone)
    called once each for `args`, at once in two threads: a compilation holds one core (XLA
    compiles a program on one thread), so the two take about as long as the longer one
    where a core is free (:meth:`Stage.compile_ahead`)."""
    z = jnp.zeros(len(fs.names))
    at_once(lambda prog: jax.block_until_ready(by_log(prog, z, args)), [_RJ, _RES])


@dataclasses.dataclass(frozen=True)
class SpectralStart(Stage):
    """EI from the rod's ringing in the FT spectrum (:func:`~identification.spectral_stiffness`).

    **Needs:** ``antenna.EI`` free, and in some log the FT channel ``gamma_c``: with a
    ring-down (both references at rest for `min_rest_s` (s) after a motion) the
    first-mode line is matched; without one, the shape of the spectrum during the motion
    (:func:`~identification.motion_stiffness`, at least MIN_MOTION_S of samples).
    **Changes:** ``antenna.EI`` (the start of the stages after it). **Returns:** the state
    with the new start; fits nothing. Optional in the default strategy (a log too short
    for either starts from the given EI).
    """

    summary = "EI from the FT spectrum: the ring-down's first-mode line, or the spectrum's shape during motion"

    iterations: int = 4
    tol: float = 2e-3
    min_rest_s: float = 0.6
    optional = True
    fits = False

    def needs(self, problem):
        if "antenna.EI" not in {resolve_name(n) for n in problem.free}:
            return ["antenna.EI is not free"]
        with_ft = [lg for lg in problem.logs if "gamma_c" in lg.data]
        if not with_ft:
            return [f"{lg.path}: no gamma_c column (the FT sensor)" for lg in problem.logs]
        if _ringing(problem, self.min_rest_s):
            return []
        long_enough = [lg for lg in with_ft if ft_span(lg) >= MIN_MOTION_S]
        if not long_enough:
            return [f"{lg.path}: no ring-down (both references at rest for {self.min_rest_s:g} s after a motion) "
                    f"and under {MIN_MOTION_S:g} s of gamma_c samples for the spectrum during motion" for lg in with_ft]
        return []

    def run(self, problem, state, final):
        p, info = spectral_stiffness(problem.logs, state.params, problem.sim, progress=problem.progress, iterations=self.iterations, tol=self.tol,
                                     min_rest_s=self.min_rest_s)
        state = dataclasses.replace(state, params=p)
        state.notes.append({"stage": self.name, **({"used": info["used"]} if info["used"] else info)})
        return state

    def describe(self, state):
        return "EI from the FT spectrum"


@dataclasses.dataclass(frozen=True)
class ClosedLoopFit(Stage):
    """Levenberg-Marquardt on the closed loop: the controllers run from the logged
    references, so the simulation stays near the data even far from the optimum.

    **Needs:** the references (every log has them, or it is not read). **Changes:** the
    free parameters. `steps`: iterations (None: to convergence, the fit's `max_steps`);
    `quantization`: simulated encoders read whole counts (False: smooth residuals,
    measured more robust as a start). **Returns:** the estimate (covariance when last).
    """

    summary = "Levenberg-Marquardt on the closed loop from the logged references"

    steps: int | None = 10
    quantization: bool = False

    def run(self, problem, state, final):
        sim = problem.sim.with_(loop="closed", quantization=self.quantization)
        steps = problem.max_steps if self.steps is None else min(self.steps, problem.max_steps)
        r = fit_stage(problem.logs, state.params, free=problem.free, method=problem.method, options=sim, progress=problem.progress,
                      final=final, report=False, **problem.kw(max_steps=steps))
        return dataclasses.replace(state, params=r.params, result=r, sim=sim, fitted=True)

    def describe(self, state):
        return f"closed loop ({state.result.iterations} steps)"


@dataclasses.dataclass(frozen=True)
class ObserverReplay(Stage):
    """The replay of the logged voltages corrected towards the logged encoder angles:
    V = V_logged + gain K_c (theta_logged - theta_sim) (``voltage_feedback`` of
    :func:`mrhs_jax.simulate`), an output-error observer: an open-loop replay far from
    the optimum drifts away from the log (a breakaway a tick early or late is never
    corrected); this one cannot.

    `friction`: the law of the replay, ``"smooth"`` (default: residuals smooth in the
    parameters; its compiled programs are :class:`SmoothReplay`'s, the gain is data) or
    ``"exact"`` (stick-slip events, as :class:`ExactFrictionReplay`, whose programs it
    shares; the static friction levels V_f^S are held, their gradient is zero). On a log
    where the motors reverse often the smooth law is far from the robot (at the truth the
    smooth observer's loss is several times the exact one's on the minimax design of
    docs/design.md) and leads the exact stage into another minimum; the exact
    observer, its gain lowered in steps (3, then 1), does not (the default strategy's
    rescue, :meth:`Strategy.default`).

    **Needs:** ``V_w`` and ``V_a`` on every control tick, ``theta_w`` and ``theta_a``, in
    every log. **Changes:** the free parameters (V_f^S held with exact friction); `steps`
    iterations, `gain` times the controllers' proportional gains. **Returns:** the
    estimate. Optional in the default strategy (logs without encoders go straight to the
    replay).
    """

    summary = "Levenberg-Marquardt on the replay corrected towards the logged encoder angles"

    steps: int = 8
    gain: float = 1.0
    friction: str = "smooth"
    optional = True

    def __post_init__(self):
        if self.friction not in ("smooth", "exact"):
            raise ValueError(f"ObserverReplay(friction={self.friction!r}): 'smooth' or 'exact'")
        if not self.gain > 0:
            raise ValueError(f"ObserverReplay(gain={self.gain!r}): a positive multiple of the controllers' gains (SmoothReplay for none)")

    def needs(self, problem):
        return _voltages(problem.logs, problem.Ts) + [m for m in (lacks_encoders(lg) for lg in problem.logs) if m]

    def run(self, problem, state, final):
        sim = problem.sim.with_(loop="replay", friction=self.friction)
        kw = problem.kw(max_steps=min(self.steps, problem.max_steps))
        kw.setdefault("round_steps", 8)
        if state.fitted:
            kw["starts"] = 1
        if self.friction == "exact":
            kw["fixed"] = [n for n in map(resolve_name, problem.free) if n.endswith("_motor.VfS")]
        r = fit_stage(problem.logs, state.params, free=problem.free, method=problem.method, options=sim, feedback_gain=self.gain,
                      progress=problem.progress, final=final, report=False, **kw)
        return dataclasses.replace(state, params=r.params, result=r, sim=sim, fitted=True)

    def compile_ahead(self, problem, params):
        """The corrected replay's residuals and their Jacobian (the programs of its
        Levenberg-Marquardt fit, method ``"lm"``), the arguments built as
        :func:`~identification.fit_stage` builds them: the driver runs it first in the
        background where start stages (:class:`SpectralStart`) run before this stage."""
        if problem.method != "lm":
            return False
        fs = FreeSet.build(params, problem.free)
        d = prepare_all(problem.logs, params, channels=problem.channels, sigma=problem.sigma, loop="feedback", feedback_gain=self.gain)
        _compile_lm_programs(fs, (fs, params, d, problem.sim.with_(loop="replay", friction=self.friction), diffrax.ForwardMode()))
        return True

    def describe(self, state):
        law = ", exact friction" if self.friction == "exact" else ""
        return f"replay corrected towards the encoders{law} ({state.result.iterations} steps)"


@dataclasses.dataclass(frozen=True)
class CycleRescan:
    """Look for a lower minimum in EI after the fit, and fit again from it.

    On logs without a ring-down the loss has minima in the rod's frequency a fraction of a
    cycle of the ringing apart, and the spectral start lands within a few of them. At the
    kept estimates (the other parameters fitted), the replay's loss with the final stage's
    friction law (`friction`: ``"exact"`` for ExactFrictionReplay) is scanned over
    first-mode frequency ratios within +-`span`, `step` apart (EI times the ratio squared;
    25 replays, on the CPU's cores at once); where its lowest point is lower than the
    estimate's, the stages `then` run from there (set by :meth:`Strategy.default`: the
    final stage) and the driver keeps the lower loss. Not a stage of a path: the driver
    runs it once the paths have ended (``Strategy.rescan``).

    A ring-down's first-mode line places the cycle where the other parameters are near
    their values: it is matched with them held, and the closed loop's ring frequency
    depends on the antenna motor's gains as well as on EI / rho (so a start a few per cent
    off in the motors shifts the line, and EI lands a cycle off on a long designed
    experiment: docs/identification.md). So where a log has a ring-down the rescan runs when the
    kept estimate fails the misfit test (`on_misfit`).

    **Needs:** ``antenna.EI`` free; no log with a ring-down, or a kept estimate that
    fails the misfit test; the logged voltages. Skipped, and listed under `stages`, where
    they are not met.
    """

    name = "CycleRescan"
    summary = "the replay's loss over the rod's frequency at the estimates"

    then: tuple = ()
    friction: str = "exact"
    span: float = 0.03
    step: float = 0.0025
    min_rest_s: float = 0.6
    on_misfit: bool = True

    def needs(self, problem: FitProblem, misfit_passed: bool = True) -> list[str]:
        """What is missing (empty: it runs); `misfit_passed`: the kept estimate's misfit test."""
        if "antenna.EI" not in {resolve_name(n) for n in problem.free}:
            return ["antenna.EI is not free"]
        rings = _ringing(problem, self.min_rest_s)
        if rings and (misfit_passed or not self.on_misfit):
            return [f"{', '.join(str(lg.path) for lg in rings)}: a ring-down (the spectral start's line places the cycle)"
                    + (" and the estimate passes the misfit test" if self.on_misfit else "")]
        return _voltages(problem.logs, problem.Ts)

    def candidate(self, problem: FitProblem, params):
        """``(params with EI at the scan's lowest point, or None where the estimate's is lowest; info)``."""
        prog = problem.progress
        EI0 = float(value_of(params, "antenna.EI"))
        grid = 1.0 + np.arange(-self.span, self.span + 0.5 * self.step, self.step)
        opts = problem.sim.with_(loop="replay", friction=self.friction)
        prog.doing(f"  rescan: {grid.size} replays ({self.friction} friction) over frequency ratios {grid[0]:.3f}..{grid[-1]:.3f}")
        losses = at_once(lambda r: replay_loss(problem.logs, set_value(params, "antenna.EI", EI0 * r * r), free=problem.free, options=opts,
                                               sigma=problem.sigma, channels=problem.channels), list(grid))
        scan = [(float(r), float(y)) for r, y in zip(grid, losses)]
        here = min(scan, key=lambda a: abs(a[0] - 1.0))[1]
        r_best, low = _lowest(scan), min(y for _, y in scan)
        info = {"scan": scan, "ratio": r_best, "loss_here": here, "loss_lowest": low}
        if low < here and abs(r_best - 1.0) > 0.5 * self.step:
            prog.line(f"  rescan: the replay's lowest loss {low:.6g} at frequency ratio {r_best:.4f} (the estimate's {here:.6g}): "
                      f"fitting again from EI {EI0 * r_best**2:.5g} N m^2")
            return set_value(params, "antenna.EI", EI0 * r_best**2), info
        prog.line(f"  rescan: the estimate's frequency is the scan's lowest (ratio {r_best:.4f})")
        return None, info


@dataclasses.dataclass(frozen=True)
class SmoothReplay(Stage):
    """The plain replay of the logged voltages with smooth friction, to convergence:
    residuals smooth in the parameters, exact forward-mode Jacobians through diffrax.
    Unbiased on logs of a smooth-friction plant; biased on a robot's stick-slip log (use
    :class:`ExactFrictionReplay` there).

    **Needs:** ``V_w`` and ``V_a`` on every control tick of every log. **Changes:** the
    free parameters (`max_steps` iterations; None: the fit's). **Returns:** the estimate
    (covariance when last).
    """

    summary = "Levenberg-Marquardt on the replay of the logged voltages, smooth friction"

    max_steps: int | None = None

    def needs(self, problem):
        return _voltages(problem.logs, problem.Ts)

    def run(self, problem, state, final):
        sim = problem.sim.with_(loop="replay")
        kw = problem.kw(max_steps=problem.max_steps if self.max_steps is None else self.max_steps)
        kw.setdefault("round_steps", 8)
        kw.setdefault("round_rtol", 1e-6)
        if state.fitted:
            kw["starts"] = 1
        r = fit_stage(problem.logs, state.params, free=problem.free, method=problem.method, options=sim, progress=problem.progress,
                      final=final, report=False, **kw)
        return dataclasses.replace(state, params=r.params, result=r, sim=sim, fitted=True)

    def describe(self, state):
        return "replay of the logged voltages"


@dataclasses.dataclass(frozen=True)
class ExactFrictionReplay(Stage):
    """The replay of the logged voltages with exact stick-slip friction (events at every
    breakaway and stop), on every log, the exact-only ones (breakaway tests) included
    (:func:`~identification.exact_polish`): Levenberg-Marquardt on all but the static
    friction levels, each V_f^S by profile scans and candidate refits.

    **Needs:** ``V_w`` and ``V_a`` on every control tick of every log, exact-only ones
    included. **Changes:** every free parameter. `rounds` of scans, `steps` LM steps per
    run, `propagate` the V_f^S uncertainty into the others (two refits per V_f^S),
    `ahead`: its programs (and the report's exact closed loop) compiled in a background
    thread while the stages before run (:meth:`compile_ahead`, identification/_ahead.py).
    **Returns:** the estimate with its covariance and profiles, if it lowers the smooth
    replay's loss at its start on the logs both fit; else `fallback` (a
    :class:`SmoothReplay`) runs from the start and its estimate stands (with a warning).
    """

    summary = "the replay with exact stick-slip friction, V_f^S by profile scans"

    rounds: int = 2
    steps: int = 12
    propagate: bool = True
    fallback: Stage | None = SmoothReplay()
    ahead: bool = True

    def needs(self, problem):
        return _voltages(problem.all_logs, problem.Ts)

    def compile_ahead(self, problem, params):
        """The exact replay's residuals and their Jacobian over every log (with `ahead`):
        the programs of :func:`~identification.exact_polish`'s scans and fits, the
        arguments built as it builds them."""
        if not self.ahead:
            return False
        _compile_lm_programs(*self._exact_args(problem, params))
        return True

    @staticmethod
    def _exact_args(problem, params):
        """The free set and the arguments of the exact replay's programs over every log,
        built as :func:`~identification.exact_polish` builds them."""
        fs = FreeSet.build(params, problem.free)
        ex = problem.sim.with_(friction="exact", loop="replay")
        d = prepare_all(problem.all_logs, params, channels=problem.channels, sigma=problem.sigma, loop="replay")
        return fs, (fs, params, d, ex, diffrax.ForwardMode())

    def compile_scans_ahead(self, problem, params):
        """The program of the profile scans' batched replays (identification/_profile.py,
        :data:`~identification._profile.SCAN_BATCH`), a job of its own after
        :meth:`compile_ahead`'s: the stage does not wait for it, its scans replay one point
        at a time until it is ready."""
        scan = tuple(n for n in map(resolve_name, problem.free) if n.endswith("_motor.VfS"))
        if not (self.ahead and scan and _profile.SCAN_BATCH > 1):
            return False
        fs, args = self._exact_args(problem, params)
        np.asarray(by_log(_RES_BATCH, jnp.zeros(len(fs.names)), args, scan, jnp.asarray(_profile.batch_rows(params, scan)), axis=1))
        return True

    def scans_ready(self, problem):
        """Whether the scans' batched program is compiled (its background job done), as a
        callable for :func:`~identification.exact_polish`; None without a background."""
        if problem.ahead is None:
            return None
        return lambda: problem.ahead.done(("scans", id(self)))

    def run(self, problem, state, final):
        prog = problem.progress
        start = state.params
        # the smooth replay's loss at the start, on the logs that run every stage (the
        # compiled program of the replays before: nothing new to compile)
        sim_s = problem.sim.with_(loop="replay")
        fs = FreeSet.build(start, problem.free)
        prog.doing("  the smooth replay's loss at the start")
        d = prepare_all(problem.logs, start, channels=problem.channels, sigma=problem.sigma, loop="replay")
        rs = np.asarray(by_log(_RES, jnp.zeros(len(fs.names)), (fs, start, d, sim_s, diffrax.ForwardMode())))
        L_smooth = 0.5 * float(rs @ rs)
        all_logs = problem.all_logs
        if problem.exact_logs:
            prog.line(f"  with the exact-only log(s) {', '.join(lg.path for lg in problem.exact_logs)}")
        r3 = exact_polish(all_logs, start, free=problem.free, options=problem.sim, rounds=self.rounds, steps=self.steps, propagate=self.propagate,
                          progress=prog, sigma=problem.sigma, channels=problem.channels, report=False, batch_ready=self.scans_ready(problem),
                          method=problem.method)
        shared = {lg.path for lg in problem.logs}
        L_exact = 0.5 * sum(e["chi2"] * e["n"] for e in r3.channel_chi2 if e["log"] in shared)
        if L_exact < L_smooth or self.fallback is None:
            r3 = dataclasses.replace(r3, notes=[f"{self.name} lowered the loss on the logs that every stage fits from {L_smooth:.6g} (smooth "
                                                f"friction, at its start) to {L_exact:.6g}: the estimates are the exact-friction ones"] + list(r3.notes))
            return dataclasses.replace(state, params=r3.params, result=r3, sim=problem.sim.with_(friction="exact", loop="replay"), fitted=True)
        prog.line(f"  {self.name} ended higher ({L_exact:.6g} against {L_smooth:.6g}): {self.fallback.name} from its start")
        st = self.fallback.run(problem, dataclasses.replace(state, params=start), final)
        return dataclasses.replace(st, result=dataclasses.replace(st.result, warnings=list(st.result.warnings) + [
            f"{self.name} ended at a higher loss ({L_exact:.6g} against {L_smooth:.6g} on the logs every stage fits); kept the "
            f"{self.fallback.name} estimates"] + ([f"the exact-only log(s) {', '.join(lg.path for lg in problem.exact_logs)} did not enter these "
                                                   "estimates"] if problem.exact_logs else [])))

    def describe(self, state):
        if state.result is not None and state.result.friction == "exact":
            return state.result.method
        return f"{self.name} (not kept), then {self.fallback.describe(state) if self.fallback else ''}"


__all__ = ["FitProblem", "FitState", "Stage", "SpectralStart", "ClosedLoopFit", "ObserverReplay", "SmoothReplay", "ExactFrictionReplay"]
