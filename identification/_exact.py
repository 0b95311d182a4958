"""The exact stick-slip replay: the algorithm of the ExactFrictionReplay stage.

Levenberg-Marquardt on every free parameter but the static friction levels V_f^S (zero
gradient), each V_f^S by profile scans (:mod:`identification._profile`) with candidate
refits; standard errors from Gauss-Newton plus what the V_f^S uncertainty carries into
the others (:func:`exact_polish`).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from mrhs_jax import get_value, set_value
from mrhs_jax.toolkit import resolve_name, unit_of

from ._data import MEASURED, n_nuisance, n_samples, prepare, prepare_all
from ._freeset import DEFAULT_FREE, value_of
from ._least_squares import fit_stage
from ._profile import (
    POLISH_ROUND,
    SCAN_FINAL,
    SCAN_ROUND,
    _iv,
    at_once,
    candidates,
    loss_near,
    plateau_middle,
    profile_scan,
    projection_basis,
)
from ._progress import as_progress
from ._residuals import DEFAULT_SIM, SimOptions, channel_rmse, replay_residuals
from ._result import FitResult
from ._uncertainty import channel_chi2, misfit_test, misfit_warning


@dataclasses.dataclass(frozen=True)
class PolishThresholds:
    """The exact stage's decisions, in units of the noise level s2 (the reduced chi-square
    of the fit so far, at least 1; a loss difference of 0.5 s2 is one sigma of the chi^2).

    - `take`: a candidate's refit is taken where it lowers the loss by more than this (one
      sigma); a V_f^S on an unbounded plateau within this of the profile's minimum is left
      alone (the data do not hold it);
    - `window`: the candidates the linearised profile cannot tell apart are those within
      this of its minimum (two sigma); one it puts lower by more than this is refitted to
      convergence, and a candidate taken by more than this starts another round of scans;
    - `plateau`: losses within this of each other make one plateau (its middle is the
      estimate);
    - `same_value`: a relative change below this is no move (a value already on the
      profile's minimum);
    - `final_grid`: the finer grid's relative step of the final scans;
    - `stderr_of_2sigma`: the V_f^S standard error as this fraction of the 2-sigma profile
      interval (the 1-sigma interval is often one plateau of the staircase).
    """

    take: float = 0.5
    window: float = 2.0
    plateau: float = 0.01
    same_value: float = 1e-9
    final_grid: float = 0.005
    stderr_of_2sigma: float = 0.25


DEFAULT_THRESHOLDS = PolishThresholds()


@dataclasses.dataclass
class _Polish:
    """One run of the exact stage: its context, and the point and scans it has reached."""

    logs: list
    names: list
    scan: list  # the V_f^S among the free parameters (profiled)
    cont: list  # the others (Levenberg-Marquardt)
    ex: SimOptions
    sigma: object
    channels: object
    steps: int
    prog: object
    batch_ready: object
    th: PolishThresholds
    p: object  # the current parameters
    method: object = "lm"  # the fits' solver (identification._optim.solver_for)
    r: FitResult | None = None  # the last Levenberg-Marquardt fit of the others
    s2: float = 1.0
    history: list = dataclasses.field(default_factory=list)
    profiles: dict = dataclasses.field(default_factory=dict)
    flat: set = dataclasses.field(default_factory=set)  # V_f^S the data do not bound, left alone
    version: int = 0  # bumped when a candidate is taken
    scanned_at: dict = dataclasses.field(default_factory=dict)  # the version each scan was made at

    def say(self, prof, what="scan"):
        self.prog.line(f"  {what} {prof['name']}: {prof['value']:.4g} {unit_of(prof['name'])} (1-sigma interval {_iv(prof['interval'])}; "
                       f"2-sigma {_iv(prof['interval_2sigma'])}; profile minimum {min(prof['loss']):.6g})")

    def scan_at(self, base, n, Q, **kw):
        self.prog.doing(f"  profile scan of {n}")
        return profile_scan(self.logs, base, n, self.ex, free=self.names, sigma=self.sigma, channels=self.channels, s2=self.s2, basis=Q,
                            batch_names=self.scan, batch_ready=self.batch_ready, progress=self.prog, **kw)

    def refit_at(self, base, n, v, show_against=None, long=False):
        """A short LM fit of the others with `n` set to `v` (a candidate, or a propagation
        end): POLISH_ROUND steps, or `steps` when `long`."""
        k = self.steps if long else POLISH_ROUND
        self.prog.doing(f"  refit of the others with {n} = {v:.5g} {unit_of(n)}" + (f" (up to {k} steps)" if long else ""))
        rc = fit_stage(self.logs, set_value(base, n, v), free=self.names, fixed=self.scan, options=self.ex, method=self.method, progress=None, max_steps=k,
                       round_steps=k, sigma=self.sigma, channels=self.channels, final=False)
        if show_against is not None:
            self.prog.line(f"  try {n} = {v:.4g} {unit_of(n)}: loss {rc.loss:.6g} (now {show_against:.6g})")
        return rc

    def basis(self):
        return projection_basis(self.logs, self.p, self.names, self.cont, self.ex, self.sigma, self.channels)

    def start_on_the_preferred_plateaus(self):
        """Step 0: each V_f^S on the plateau its profile prefers at the start. With the smooth
        stages' value, a breakaway off by a few ticks drags the others away before the scans
        can help (docs/fit.md, "The exact stage's choices")."""
        th = self.th
        self.prog.doing(f"  Jacobian of the exact replay over {len(self.logs)} log(s) for the scans' projection (the first call compiles it)")
        Q = self.basis()
        for n in self.scan:
            prof = self.scan_at(self.p, n, Q, extend=True)
            self.profiles[n] = prof
            self.say(prof, "start scan")
            cur = float(get_value(self.p, n))
            # on the lowest plateau already (a flat profile included: scanned again below)
            if abs(prof["value"] / cur - 1) <= th.same_value:
                continue
            # far from the optimum the linearised profile can prefer a wrong plateau: the move
            # is tried for real, a short refit of the others at each value, the lower loss kept
            r_cur, r_new = at_once(lambda v, n=n: self.refit_at(self.p, n, v), [cur, prof["value"]])
            keep = r_new if r_new.loss < r_cur.loss else r_cur
            self.prog.line(f"  start {n}: {float(get_value(keep.params, n)):.4g} {unit_of(n)} (refit losses {r_new.loss:.6g} at the scan's "
                           f"{prof['value']:.4g}, {r_cur.loss:.6g} at {cur:.4g})")
            self.p = keep.params

    def fit_the_others(self):
        """Step 1: Levenberg-Marquardt on every free parameter but the V_f^S."""
        self.prog.doing(f"  Levenberg-Marquardt on the {len(self.cont)} parameters other than V_f^S")
        self.r = fit_stage(self.logs, self.p, free=self.names, fixed=self.scan, options=self.ex, method=self.method, progress=self.prog, max_steps=self.steps,
                           round_steps=POLISH_ROUND, sigma=self.sigma, channels=self.channels, final=not self.scan, report=False)
        self.p, self.s2 = self.r.params, max(self.r.reduced_chi2, 1.0)
        self.history += self.r.history

    def candidate_rounds(self, rounds: int):
        """Step 2: profile scans of each V_f^S and the candidates they cannot rank tried for
        real, repeated while a candidate lowers the loss by more than `window`."""
        th = self.th
        for _ in range(max(rounds, 1) if self.scan else 0):
            self.prog.doing("  Jacobian of the exact replay for the scans' projection")
            Q = self.basis() if self.cont else None
            improved = False
            for n in self.scan:
                if n in self.flat:
                    continue
                prof = self.scan_at(self.p, n, Q, coarse=SCAN_ROUND)
                if None in prof["interval"]:
                    prof = self.scan_at(self.p, n, Q)
                self.profiles[n], self.scanned_at[n] = prof, self.version
                self.say(prof)
                cur = float(get_value(self.p, n))
                here = loss_near(prof, cur)
                if None in prof["interval"] and here <= min(prof["loss"]) + th.take * self.s2:
                    # on a plateau that reaches the scan's edge: not bounded by the data, nothing to
                    # choose. (Where the current value is not on it, the plateau is a candidate like
                    # any other: a plateau lower than the current loss left alone strands the fit
                    # above the minimum, docs/fit.md, "The exact stage's choices".)
                    self.flat.add(n)
                    continue
                if not self.cont:
                    self.p = set_value(self.p, n, prof["value"])
                    continue
                # the profile is linearised: try the candidates it cannot tell apart for real
                for c, predicted in candidates(prof, th.window * self.s2, cur):
                    # a plateau that the linearised scan puts lower by more than `window` is
                    # refitted to convergence: a breakaway a tick earlier or later can move the
                    # others far, and POLISH_ROUND steps from the current point end above the
                    # refitted minimum (docs/fit.md, "The exact stage's choices")
                    rc = self.refit_at(self.p, n, c, show_against=self.r.loss, long=predicted < here - th.window * self.s2)
                    if rc.loss < self.r.loss - th.take * self.s2:
                        # taken when better by `take`; another round of scans only when by
                        # `window` (the others have then moved enough to shift the profiles)
                        improved = improved or rc.loss < self.r.loss - th.window * self.s2
                        self.r, self.p = rc, rc.params
                        self.version += 1
                        self.history += [{"candidate": n, "value": c, "loss": rc.loss}]
                self.s2 = max(self.r.reduced_chi2, 1.0)
            if not improved:
                break

    def final_intervals(self):
        """Step 3: the intervals at the final point (a scan made before a candidate was taken
        is made again, on a finer grid, and a better plateau it shows tried for real), each
        V_f^S at its plateau's middle, and the final fit of the others."""
        th = self.th
        stale = [n for n in self.scan if n not in self.flat and self.scanned_at.get(n) != self.version]
        Q = self.basis() if stale else None
        for n in self.scan:
            if n in self.flat:
                continue
            if n in stale:
                prof = self.scan_at(self.p, n, Q, coarse=SCAN_FINAL, fine=th.final_grid)
                if None in prof["interval"]:  # wider than the fine grid: the full one
                    prof = self.scan_at(self.p, n, Q)
                self.profiles[n] = prof
                self.say(prof, "final scan")
                # the finer grid can show a better plateau: try it for real
                if min(prof["loss"]) < self.r.loss - th.take * self.s2 and abs(prof["value"] / float(get_value(self.p, n)) - 1) > th.same_value:
                    here = loss_near(prof, float(get_value(self.p, n)))
                    rc = self.refit_at(self.p, n, prof["value"], show_against=self.r.loss, long=min(prof["loss"]) < here - th.window * self.s2)
                    if rc.loss < self.r.loss - th.take * self.s2:
                        self.r, self.p = rc, rc.params
                        self.history += [{"candidate": n, "value": prof["value"], "loss": rc.loss}]
            # the same replay anywhere on the plateau: the estimate is its middle
            mid = plateau_middle(self.profiles[n], float(get_value(self.p, n)), th.plateau * self.s2)
            if mid is not None and None not in self.profiles[n]["interval"]:
                self.p = set_value(self.p, n, mid)
            self.profiles[n]["value"] = float(get_value(self.p, n))
        self.r = fit_stage(self.logs, self.p, free=self.names, fixed=self.scan, options=self.ex, method=self.method, progress=self.prog, max_steps=self.steps,
                           round_steps=POLISH_ROUND, sigma=self.sigma, channels=self.channels, final=True, report=False)
        self.p = self.r.params

    def replay_only(self) -> FitResult:
        """The result where only V_f^S are free: the replay's residuals at the scanned values."""
        rr = replay_residuals(self.logs, self.p, [], self.ex, self.sigma, self.channels)
        d_rr = prepare_all(self.logs, self.p, channels=self.channels, sigma=self.sigma, loop="replay")
        n_rr = n_samples(d_rr)
        return FitResult(names=[], values=np.zeros(0), initial=np.zeros(0), stderr=np.zeros(0), correlation=np.zeros((0, 0)), singular_values=np.zeros(0),
                         unidentifiable=[], rmse=[], loss=0.5 * float(rr @ rr), initial_loss=0.5 * float(rr @ rr), converged=True, iterations=0, history=[],
                         params=self.p, method="lm", elapsed_s=0.0, n_residuals=n_rr,
                         reduced_chi2=float(rr @ rr) / max(n_rr - len(self.scan) - n_nuisance(d_rr), 1), friction="exact",
                         channel_chi2=channel_chi2(rr, d_rr, self.logs), n_nuisance=n_nuisance(d_rr))

    def merged(self):
        """The scanned V_f^S and the Gauss-Newton estimates of the others, in the order of
        the free names: (values, standard errors, what is not identified)."""
        r = self.r
        vals, errs, unident = [], [], list(r.unidentifiable)
        for n in self.names:
            if n in self.scan:
                prof = self.profiles[n]
                lo, hi = prof["interval"]
                vals.append(prof["value"])
                # the profile is a staircase (a breakaway moves by whole ticks): its 1-sigma interval
                # is often one plateau, narrower than the scatter of the estimate; the standard
                # error is a fraction of the 2-sigma interval, which spans several plateaus
                lo2, hi2 = prof["interval_2sigma"]
                errs.append(math.inf if lo is None or hi is None else self.th.stderr_of_2sigma * (hi2 - lo2) if lo2 is not None and hi2 is not None else 0.5 * (hi - lo))
                if lo is None or hi is None:
                    g = prof["grid"]
                    span = f"{g[0] if lo is None else lo:.4g} .. {g[-1] if hi is None else hi:.4g} {unit_of(n)}"
                    side = "on either side" if lo is None and hi is None else "below" if lo is None else "above"
                    unident.append(f"{n} is not bounded {side} by the data (the exact-friction loss is within 1 sigma of its minimum over {span}, "
                                   "the scan's edge included): the logged pushes never rise slowly through it; a breakaway test would")
            else:
                i = r.names.index(n)
                vals.append(float(r.values[i]))
                errs.append(float(r.stderr[i]))
        return vals, errs, unident

    def propagate(self, vals, errs):
        """The Gauss-Newton errors hold V_f^S fixed: refit the others with each bounded V_f^S
        moved by -+ one standard error and add ((theta+ - theta-) / 2)^2 to their variances
        (linear propagation along the profile; a linearised response of the others
        overstates it, a breakaway one tick earlier being a jump that no small change of
        the others undoes). `errs` is updated."""
        names = self.names
        self.prog.line("  propagating the V_f^S uncertainty (two refits per bounded V_f^S)")
        extra = np.zeros(len(self.cont))
        bounded = [n for n in self.scan if np.isfinite(errs[names.index(n)]) and errs[names.index(n)] > 0]
        # the refits are independent of each other: all at once (threads)
        ends = at_once(lambda nv: self.refit_at(self.p, *nv),
                       [(n, vals[names.index(n)] + sgn * errs[names.index(n)]) for n in bounded for sgn in (-1.0, 1.0)])
        for i, n in enumerate(bounded):
            lo_end, hi_end = (np.asarray(e.values, dtype=float) for e in ends[2 * i : 2 * i + 2])
            shift = 0.5 * (hi_end - lo_end)
            extra += shift**2
            self.profiles[n]["shift_of_others_per_stderr"] = dict(zip(self.cont, map(float, shift)))
        for j, n in enumerate(self.cont):
            k = names.index(n)
            errs[k] = math.sqrt(errs[k] ** 2 + extra[j])


def exact_polish(logs, params, *, free=DEFAULT_FREE, options: SimOptions = DEFAULT_SIM, rounds: int = 2, steps: int = 12, propagate: bool = True,
                 progress=None, sigma=None, channels=None, report: bool = True, batch_ready=None,
                 thresholds: PolishThresholds = DEFAULT_THRESHOLDS, method="lm") -> FitResult:
    """The algorithm of the :class:`~identification.ExactFrictionReplay` stage: the replay with exact stick-slip friction.

    A smooth friction law is what makes gradients possible, but a robot sticks and slips
    exactly: fitted with the smooth law, a log with real stick-slip gave estimates biased
    by up to 13% (docs/identification.md). This stage refits the parameters with the
    exact law (``friction="exact"``: events at each breakaway and stop, gradients
    through them):

    0. Each V_f^S is first set to the minimum of its profile scan (below) at the start.
    1. Levenberg-Marquardt on every free parameter except the static friction levels
       V_f^S, whose gradient is zero (a breakaway happens on the tick at which the held
       voltage first exceeds it), `steps` steps.
    2. A profile scan of each V_f^S (:func:`profile_scan`, the others following to first
       order). A V_f^S on a plateau that reaches the scan's edge (unbounded on a side)
       is left alone: the data do not hold it. Otherwise the scan is a linearisation and
       cannot rank plateaus that are within 2 sigma of its minimum, so up to five of
       them (:func:`candidates`, an unbounded one included) are tried for real, each by
       a few LM steps (`steps`, to convergence, where the scan puts the plateau lower
       than the current one by more than 2 sigma: the others may have far to go); the
       lowest loss is kept if it is lower by more than 1 sigma. Repeated (at most
       `rounds` times) while a candidate lowers the loss by more than 2 sigma.
    3. The reported intervals are those of the last round's scans when no candidate was
       taken after them, else of a scan again at the final point (finer grid); each
       V_f^S on its profile's lowest plateau moves to the plateau's middle (the same
       replay: the data hold it anywhere on it); then the final LM run and its
       Gauss-Newton covariance.

    The V_f^S standard errors are a quarter of the width of the 2-sigma profile interval
    (the 1-sigma one is often a single plateau of the staircase, far narrower than the
    estimate's real spread: docs/fit.md, "The exact stage's choices"); infinite where
    the data do not bound it on one side (e.g. a controller whose minimum push always
    exceeds V_f^S). The others are Gauss-Newton (conditional on V_f^S) plus, with
    `propagate`, the shift of their estimates when each bounded V_f^S
    moves by one standard error (two short refits each), added in quadrature; the
    correlation matrix stays the conditional one. `report`: the per-channel RMSE of the
    exact replay at the estimates (:func:`fit` reports the closed loop's instead).
    `batch_ready`: see :func:`profile_scan` (the stage's scans' batched program compiling
    in the background). `thresholds`: the decisions' levels (:class:`PolishThresholds`).
    `method`: the solver of the fits of the others (as :func:`fit_stage` takes it; the V_f^S
    are held in them, so a solver that cannot hold entries runs Levenberg-Marquardt there,
    and the result's notes say so). The steps are the methods of :class:`_Polish`.
    """
    t0 = time.perf_counter()
    names = [resolve_name(n) for n in free]
    scan = [n for n in names if n.endswith("_motor.VfS")]
    run = _Polish(logs=logs, names=names, scan=scan, cont=[n for n in names if n not in scan], ex=options.with_(friction="exact", loop="replay"),
                  sigma=sigma, channels=channels, steps=steps, prog=as_progress(progress), batch_ready=batch_ready, th=thresholds, p=params,
                  method=method)
    if run.scan and run.cont:
        run.start_on_the_preferred_plateaus()
    if run.cont:
        run.fit_the_others()
    run.candidate_rounds(rounds)
    if run.cont and run.scan:
        run.final_intervals()
    if run.r is None:  # only V_f^S free
        run.r = run.replay_only()
    vals, errs, unident = run.merged()
    if run.cont and propagate and any(np.isfinite(errs[names.index(n)]) and errs[names.index(n)] > 0 for n in scan):
        run.propagate(vals, errs)
    r, p, prog = run.r, run.p, run.prog
    nn = len(names)
    corr = np.full((nn, nn), np.nan)
    ci = [names.index(n) for n in r.names]
    if ci:
        corr[np.ix_(ci, ci)] = r.correlation
    for n in scan:
        corr[names.index(n), names.index(n)] = 1.0
    n_res = r.n_residuals
    s2f = 2.0 * r.loss / max(n_res - nn - r.n_nuisance, 1)
    test = misfit_test(s2f, n_res, r.channel_chi2)
    rmse = r.rmse
    if report:
        prog.doing(f"  per-channel RMSE of the exact replay on {len(logs)} log(s)")
        data_r = [prepare(lg, p, channels=list(MEASURED), sigma=sigma, loop="replay") for lg in logs]
        rmse = channel_rmse(p, data_r, logs, run.ex)
    return FitResult(
        names=names, values=np.asarray(vals), initial=np.array([float(value_of(params, n)) for n in names]), stderr=np.asarray(errs),
        correlation=corr, singular_values=r.singular_values, unidentifiable=unident, rmse=rmse, loss=r.loss, initial_loss=r.initial_loss,
        converged=r.converged, iterations=r.iterations, history=run.history, params=p,
        method="exact stick-slip replay" + (" (V_f^S by profile scans and candidate fits)" if run.profiles else ""),
        elapsed_s=time.perf_counter() - t0, n_residuals=n_res, reduced_chi2=s2f, warnings=misfit_warning(test), friction="exact", profiles=run.profiles,
        misfit=test, channel_chi2=r.channel_chi2, n_nuisance=r.n_nuisance, notes=list(r.notes),
    )
