"""The exact stick-slip replay: the algorithm of the ExactFrictionReplay stage.

Levenberg-Marquardt on every free parameter but the static friction levels V_f^S (zero
gradient), each V_f^S by profile scans (:mod:`identification._profile`) with candidate
refits; standard errors from Gauss-Newton plus what the V_f^S uncertainty carries into
the others (:func:`exact_polish`).
"""

from __future__ import annotations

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


def exact_polish(logs, params, *, free=DEFAULT_FREE, options: SimOptions = DEFAULT_SIM, rounds: int = 2, steps: int = 12, propagate: bool = True,
                 progress=None, sigma=None, channels=None, report: bool = True, batch_ready=None) -> FitResult:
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
    (the 1-sigma one is often a single plateau of the staircase: measured, it put the
    truth 5.7 of its half-widths away where the 2-sigma rule gives 1.1); infinite where
    the data do not bound it on one side (e.g. a controller whose minimum push always
    exceeds V_f^S). The others are Gauss-Newton (conditional on V_f^S) plus, with
    `propagate`, the shift of their estimates when each bounded V_f^S
    moves by one standard error (two short refits each), added in quadrature; the
    correlation matrix stays the conditional one. `report`: the per-channel RMSE of the
    exact replay at the estimates (:func:`fit` reports the closed loop's instead).
    `batch_ready`: see :func:`profile_scan` (the stage's scans' batched program compiling
    in the background).
    """
    t0 = time.perf_counter()
    names = [resolve_name(n) for n in free]
    scan = [n for n in names if n.endswith("_motor.VfS")]
    cont = [n for n in names if n not in scan]
    ex = options.with_(friction="exact", loop="replay")
    prog = as_progress(progress)
    p = params
    history, profiles = [], {}
    r = None
    s2 = 1.0
    def say(prof, what="scan"):
        prog.line(f"  {what} {prof['name']}: {prof['value']:.4g} {unit_of(prof['name'])} (1-sigma interval {_iv(prof['interval'])}; "
                  f"2-sigma {_iv(prof['interval_2sigma'])}; profile minimum {min(prof['loss']):.6g})")

    def scan_at(base, n, Q, **kw):
        prog.doing(f"  profile scan of {n}")
        return profile_scan(logs, base, n, ex, free=names, sigma=sigma, channels=channels, s2=s2, basis=Q, batch_names=scan, batch_ready=batch_ready, progress=prog, **kw)

    def refit_at(base, n, v, show_against=None, long=False):
        """A short LM fit of the others with `n` set to `v` (a candidate, or a propagation
        end): POLISH_ROUND steps, or `steps` when `long`."""
        k = steps if long else POLISH_ROUND
        prog.doing(f"  refit of the others with {n} = {v:.5g} {unit_of(n)}" + (f" (up to {k} steps)" if long else ""))
        rc = fit_stage(logs, set_value(base, n, v), free=names, fixed=scan, options=ex, progress=None, max_steps=k,
                       round_steps=k, sigma=sigma, channels=channels, final=False)
        if show_against is not None:
            prog.line(f"  try {n} = {v:.4g} {unit_of(n)}: loss {rc.loss:.6g} (now {show_against:.6g})")
        return rc

    flat = set()
    if scan and cont:
        # start each V_f^S on the plateau its profile prefers: with the smooth stages' value, a
        # breakaway off by a few ticks drags the others away (measured on a breakaway-test
        # log: the LM ended at a loss 45 times the noise level before the scans could help)
        prog.doing(f"  Jacobian of the exact replay over {len(logs)} log(s) for the scans' projection (the first call compiles it)")
        Q = projection_basis(logs, p, names, cont, ex, sigma, channels)
        for n in scan:
            prof = scan_at(p, n, Q, extend=True)
            profiles[n] = prof
            say(prof, "start scan")
            cur = float(get_value(p, n))
            # on the lowest plateau already (a flat profile included: scanned again below)
            if abs(prof["value"] / cur - 1) <= 1e-9:
                continue
            # far from the optimum the linearised profile can prefer a wrong plateau (measured:
            # the antenna's V_f^S put at half its truth after 8 smooth observer steps): the
            # move is tried for real, a short refit of the others at each value, and the
            # lower loss kept
            r_cur, r_new = at_once(lambda v: refit_at(p, n, v), [cur, prof["value"]])
            keep = r_new if r_new.loss < r_cur.loss else r_cur
            prog.line(f"  start {n}: {float(get_value(keep.params, n)):.4g} {unit_of(n)} (refit losses {r_new.loss:.6g} at the scan's "
                      f"{prof['value']:.4g}, {r_cur.loss:.6g} at {cur:.4g})")
            p = keep.params
    if cont:
        prog.doing(f"  Levenberg-Marquardt on the {len(cont)} parameters other than V_f^S")
        r = fit_stage(logs, p, free=names, fixed=scan, options=ex, progress=prog, max_steps=steps, round_steps=POLISH_ROUND,
                      sigma=sigma, channels=channels, final=not scan, report=False)
        p, s2 = r.params, max(r.reduced_chi2, 1.0)
        history += r.history
    version, scanned_at = 0, {}  # p's version (bumped when a candidate is taken), per scan
    for _ in range(max(rounds, 1) if scan else 0):
        prog.doing("  Jacobian of the exact replay for the scans' projection")
        Q = projection_basis(logs, p, names, cont, ex, sigma, channels) if cont else None
        improved = False
        for n in scan:
            if n in flat:
                continue
            prof = scan_at(p, n, Q, coarse=SCAN_ROUND)
            if None in prof["interval"]:
                prof = scan_at(p, n, Q)
            profiles[n], scanned_at[n] = prof, version
            say(prof)
            cur = float(get_value(p, n))
            here = loss_near(prof, cur)
            if None in prof["interval"] and here <= min(prof["loss"]) + 0.5 * s2:
                # on a plateau that reaches the scan's edge: not bounded by the data, nothing to
                # choose. (Where the current value is not on it, the plateau is a candidate like
                # any other: a plateau lower than the current loss left alone strands the fit
                # above the minimum, docs/fit.md, "The exact stage's choices".)
                flat.add(n)
                continue
            if not cont:
                p = set_value(p, n, prof["value"])
                continue
            # the profile is linearised: try the candidates it cannot tell apart (within 2 sigma) for real
            for c, predicted in candidates(prof, 2.0 * s2, cur):
                # a plateau that the linearised scan puts lower by more than 2 sigma is refitted
                # to convergence: a breakaway a tick earlier or later can move the others far,
                # and POLISH_ROUND steps from the current point end above the refitted minimum
                # (docs/fit.md, "The exact stage's choices")
                rc = refit_at(p, n, c, show_against=r.loss, long=predicted < here - 2.0 * s2)
                if rc.loss < r.loss - 0.5 * s2:
                    # taken when better by more than 1 sigma; another round of scans only when
                    # by more than 2 (the others have then moved enough to shift the profiles)
                    improved = improved or rc.loss < r.loss - 2.0 * s2
                    r, p = rc, rc.params
                    version += 1
                    history += [{"candidate": n, "value": c, "loss": rc.loss}]
            s2 = max(r.reduced_chi2, 1.0)
        if not improved:
            break
    if cont and scan:
        # the intervals at the final point (the estimates stay where the candidates put
        # them): a scan made before a candidate was taken is made again, on a finer grid
        stale = [n for n in scan if n not in flat and scanned_at.get(n) != version]
        Q = projection_basis(logs, p, names, cont, ex, sigma, channels) if stale else None
        for n in scan:
            if n in flat:
                continue
            if n in stale:
                prof = scan_at(p, n, Q, coarse=SCAN_FINAL, fine=0.005)
                if None in prof["interval"]:  # wider than the fine grid: the full one
                    prof = scan_at(p, n, Q)
                profiles[n] = prof
                say(prof, "final scan")
                # the finer grid can show a better plateau: try it for real
                if min(prof["loss"]) < r.loss - 0.5 * s2 and abs(prof["value"] / float(get_value(p, n)) - 1) > 1e-9:
                    here = loss_near(prof, float(get_value(p, n)))
                    rc = refit_at(p, n, prof["value"], show_against=r.loss, long=min(prof["loss"]) < here - 2.0 * s2)
                    if rc.loss < r.loss - 0.5 * s2:
                        r, p = rc, rc.params
                        history += [{"candidate": n, "value": prof["value"], "loss": rc.loss}]
            # the same replay anywhere on the plateau: the estimate is its middle
            mid = plateau_middle(profiles[n], float(get_value(p, n)), 0.01 * s2)
            if mid is not None and None not in profiles[n]["interval"]:
                p = set_value(p, n, mid)
            profiles[n]["value"] = float(get_value(p, n))
        r = fit_stage(logs, p, free=names, fixed=scan, options=ex, progress=prog, max_steps=steps, round_steps=POLISH_ROUND,
                      sigma=sigma, channels=channels, final=True, report=False)
        p = r.params
    if r is None:  # only V_f^S free
        rr = replay_residuals(logs, p, [], ex, sigma, channels)
        d_rr = prepare_all(logs, p, channels=channels, sigma=sigma, loop="replay")
        n_rr = n_samples(d_rr)
        r = FitResult(names=[], values=np.zeros(0), initial=np.zeros(0), stderr=np.zeros(0), correlation=np.zeros((0, 0)), singular_values=np.zeros(0),
                      unidentifiable=[], rmse=[], loss=0.5 * float(rr @ rr), initial_loss=0.5 * float(rr @ rr), converged=True, iterations=0, history=[],
                      params=p, method="lm", elapsed_s=0.0, n_residuals=n_rr, reduced_chi2=float(rr @ rr) / max(n_rr - len(scan) - n_nuisance(d_rr), 1), friction="exact",
                      channel_chi2=channel_chi2(rr, d_rr, logs), n_nuisance=n_nuisance(d_rr))
    # merge: the scanned V_f^S into the Gauss-Newton result, in the order of `free`
    vals, errs, unident = [], [], list(r.unidentifiable)
    for n in names:
        if n in scan:
            prof = profiles[n]
            lo, hi = prof["interval"]
            vals.append(prof["value"])
            # the profile is a staircase (a breakaway moves by whole ticks): its 1-sigma interval
            # is often one plateau, narrower than the scatter of the estimate; the standard
            # error is a quarter of the 2-sigma interval, which spans several plateaus
            lo2, hi2 = prof["interval_2sigma"]
            errs.append(math.inf if lo is None or hi is None else 0.25 * (hi2 - lo2) if lo2 is not None and hi2 is not None else 0.5 * (hi - lo))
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
    # the Gauss-Newton errors hold V_f^S fixed; add what its uncertainty carries into the
    # others: refit them with each bounded V_f^S moved by -+ one standard error and add
    # ((theta+ - theta-) / 2)^2 to their variances (linear propagation along the profile)
    if cont and propagate and any(np.isfinite(errs[names.index(n)]) and errs[names.index(n)] > 0 for n in scan):
        # refit the others with each bounded V_f^S moved by -+ one standard error. (A
        # linearised version, the least-squares response of the others to the change of
        # the residuals, overstated it: a breakaway one tick earlier is a jump that no
        # small change of the others undoes; measured, wheel V_f^K 2.05 cu against 0.24.)
        prog.line("  propagating the V_f^S uncertainty (two refits per bounded V_f^S)")
        extra = np.zeros(len(cont))
        bounded = [n for n in scan if np.isfinite(errs[names.index(n)]) and errs[names.index(n)] > 0]
        # the refits are independent of each other: all at once (threads)
        ends = at_once(lambda nv: refit_at(p, *nv),
                       [(n, vals[names.index(n)] + sgn * errs[names.index(n)]) for n in bounded for sgn in (-1.0, 1.0)])
        for i, n in enumerate(bounded):
            lo_end, hi_end = (np.asarray(e.values, dtype=float) for e in ends[2 * i : 2 * i + 2])
            shift = 0.5 * (hi_end - lo_end)
            extra += shift**2
            profiles[n]["shift_of_others_per_stderr"] = dict(zip(cont, map(float, shift)))
        for j, n in enumerate(cont):
            k = names.index(n)
            errs[k] = math.sqrt(errs[k] ** 2 + extra[j])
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
        rmse = channel_rmse(p, data_r, logs, ex)
    return FitResult(
        names=names, values=np.asarray(vals), initial=np.array([float(value_of(params, n)) for n in names]), stderr=np.asarray(errs),
        correlation=corr, singular_values=r.singular_values, unidentifiable=unident, rmse=rmse, loss=r.loss, initial_loss=r.initial_loss,
        converged=r.converged, iterations=r.iterations, history=history, params=p, method="exact stick-slip replay" + (" (V_f^S by profile scans and candidate fits)" if profiles else ""),
        elapsed_s=time.perf_counter() - t0, n_residuals=n_res, reduced_chi2=s2f, warnings=misfit_warning(test), friction="exact", profiles=profiles,
        misfit=test, channel_chi2=r.channel_chi2, n_nuisance=r.n_nuisance,
    )

