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
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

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


def levenberg_marquardt(residuals: Callable, residuals_and_jacobian: Callable, z0, *, active=None, max_steps: int = 60,
                        ftol: float = 1e-6, xtol: float = 1e-6, gtol: float = 1e-10, mu0: float = 1e-3, max_rejects: int = 6,
                        show: Callable | None = None, jacobian_at_end: bool = True) -> LMResult:
    """Minimise 1/2 |r(z)|^2 over the entries of `z` marked `active` (default all).

    **Arguments:** `residuals(z)` -> r (NumPy or JAX array); `residuals_and_jacobian(z)`
    -> (r, J) with J = dr/dz of shape (len(r), len(z)); `z0`; `active`: boolean mask
    of the entries that move (the others are held at `z0`); `max_steps`: iterations;
    `ftol`: converged when an accepted step lowers the loss by less than this fraction;
    `xtol`: or moves no active entry by more than this (z is a log scale: a relative
    change); `gtol`: or the scaled gradient is below this; `max_rejects`: stop after this
    many rejected steps in a row (the damping has grown by 2^21: a non-smooth minimum,
    reported converged when the predicted decrease there is below `ftol`); `show(k,
    loss, mu, accepted)` is called after every iteration; `jacobian_at_end`: False where
    the caller does not use the Jacobian at the end point (the result's ``jacobian`` is
    then None when the run ends on an accepted step that did not need it).

    A non-finite residual vector at a trial point is a rejected step, and so is a trial
    point whose Jacobian is not finite or overflows J^T J (where it is computed: with
    ``jacobian_at_end=False`` the end point's Jacobian is not, nor checked).
    """
    z = np.array(z0, dtype=float)
    act = np.ones(z.size, bool) if active is None else np.asarray(active, bool)
    idx = np.nonzero(act)[0]
    r, J = (np.asarray(a, dtype=float) for a in residuals_and_jacobian(z))
    if not np.all(np.isfinite(r)) or not np.all(np.isfinite(J)):
        return LMResult(z, math.inf, False, 0, 0, r, J, "the residuals or the Jacobian at the start are not finite", [])
    loss = 0.5 * float(r @ r)
    history = [{"iteration": 0, "loss": loss}]
    if idx.size == 0:
        return LMResult(z, loss, True, 0, 0, r, J, "nothing to fit", history)
    Ja = J[:, idx]
    A, g = Ja.T @ Ja, Ja.T @ r
    D = np.maximum(np.diag(A), 1e-300)
    mu = mu0  # dimensionless: the damping term is mu diag(D)
    nu = 2.0
    accepted = rejects = 0
    converged, reason = False, f"{max_steps} iterations"
    k = 0
    for k in range(1, max_steps + 1):
        if float(np.max(np.abs(g) / np.sqrt(D))) <= gtol * max(math.sqrt(2 * loss), 1e-300):
            converged, reason = True, "gradient below tolerance"
            break
        try:
            h = np.linalg.solve(A + mu * np.diag(D), -g)
        except np.linalg.LinAlgError:
            mu, nu = max(mu, 1e-12) * nu, 2 * nu
            continue
        pred = -(g @ h + 0.5 * h @ A @ h)
        zt = z.copy()
        zt[idx] += h
        small = float(np.max(np.abs(h))) <= xtol * (1.0 + float(np.max(np.abs(zt[idx]))))
        # accepted, this trial point ends the run (for certain, or likely: a predicted
        # decrease below ftol is mostly the actual one): no Jacobian there, if not wanted
        ends = not jacobian_at_end and (k == max_steps or small or pred <= ftol * loss)
        if ends:
            rt, Jn = np.asarray(residuals(zt), dtype=float), None
        elif rejects == 0:
            # after an accepted step the next is accepted too, mostly: the trial point's
            # Jacobian comes with its residuals in one call (a rejected trial then costs a
            # Jacobian instead of a residual vector)
            rt, Jn = (np.asarray(a, dtype=float) for a in residuals_and_jacobian(zt))
        else:
            rt, Jn = np.asarray(residuals(zt), dtype=float), None
        lt = 0.5 * float(rt @ rt) if np.all(np.isfinite(rt)) else math.inf
        rho = (loss - lt) / pred if pred > 0 else -1.0
        ok = math.isfinite(lt) and rho > 0
        decrease = loss - lt
        done = ok and ((decrease <= ftol * lt and pred <= ftol * lt) or small)
        if ok and ends and (done or k == max_steps):
            # the run ends here and the caller has no use for the Jacobian
            z, r, J, Ja, A, g = zt, rt, None, None, None, None
            loss = lt
        elif ok:
            rn, Jn = (rt, Jn) if Jn is not None else (np.asarray(a, dtype=float) for a in residuals_and_jacobian(zt))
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
        history.append({"iteration": k, "loss": loss, "damping": mu, "accepted": bool(ok)})
        if show is not None:
            show(k, loss, mu, accepted)
        if ok and done:
            converged, reason = True, "relative decrease below tolerance" if decrease <= ftol * loss else "step below tolerance"
            break
        if rejects >= max_rejects:
            converged = pred <= ftol * loss
            reason = f"{rejects} rejected steps in a row" + (" at a (non-smooth) minimum" if converged else "")
            break
    return LMResult(z, loss, converged, k, accepted, r, J, reason, history)
