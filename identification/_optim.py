"""The optimisers of a stage, on the residual vector r(z) of a compiled problem.

- :func:`host_lm` (method ``"lm"``, default): Levenberg-Marquardt driven from the host
  around the compiled residuals and Jacobian (:mod:`identification._lm`);
- :func:`optimistix_lm` (``"optimistix"``): optimistix's Levenberg-Marquardt in
  restarted rounds (its solve compiles the simulation's forward, tangent and reverse
  passes: more compilation, the same algorithm family);
- :func:`adam` (``"adam"``): optax's Adam on the scalar loss, reverse-mode gradients.

Each takes the start z and returns ``(z, loss, converged, iterations)``, appending its
iterations to `history`.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from ._errors import FitError
from ._lm import levenberg_marquardt
from ._residuals import residual_vector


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

    def __init__(self, rtol, atol, verbose=False):
        self.rtol, self.atol = rtol, atol
        self.norm = optx.max_norm
        self.descent = optx.DampedNewtonDescent()
        self.search = optx.ClassicalTrustRegion(high_cutoff=0.75, low_cutoff=0.25, high_constant=2.0, low_constant=0.25)
        self.verbose = verbose if callable(verbose) else (lambda **kw: None)


_PROGRESS = {"show": None, "offset": 0}


def _emit(k, loss, step_size, accepted):
    show = _PROGRESS["show"]
    if show is not None:
        show(int(k) + _PROGRESS["offset"], loss, step_size, accepted)


def _verbose(**kw):
    jax.debug.callback(_emit, kw["num_steps"][1], kw["loss_last_accepted_step"][1], kw["step_size"][1], kw["accepted_steps"][1])


def iteration_printer(progress, what: str = "damping"):
    """One progress line per iteration: loss, `what` (the host LM's damping, or
    optimistix's trust-region step size), accepted steps."""

    def show(step, loss, size, accepted):
        progress.line(f"  iter {int(step):3d}  loss {float(loss):.6e}  {what} {float(size):.3e}  accepted {int(accepted):3d}")

    return show


def host_lm(res, rj, zinit, *, act, max_steps, rtol, progress, history, last, jacobian_at_end=True):
    """Levenberg-Marquardt from the host; keeps the residuals and Jacobian at its end in `last`
    (the Jacobian None where `jacobian_at_end` is False and the run did not need it)."""
    out = levenberg_marquardt(res, rj, zinit, active=act, max_steps=max_steps, ftol=rtol, xtol=rtol, show=iteration_printer(progress),
                              jacobian_at_end=jacobian_at_end)
    if out.history:
        last.setdefault("loss0", out.history[0]["loss"])
    history.extend(out.history[1:])
    last[tuple(out.z)] = (out.residuals, out.jacobian)
    if out.steps:
        progress.line(f"  LM: {out.reason} after {out.steps} iterations ({out.accepted} accepted)")
    return out.z, out.loss, out.converged, out.steps


def optimistix_lm(res, args_fwd, zinit, *, act, max_steps, rtol, atol, round_steps, round_rtol, progress, history):
    """optimistix LM in rounds: the quantised closed loop makes the residuals piecewise
    smooth (an encoder count flips), which shrinks the trust region to nothing near a
    flip; each round restarts the trust region from the best point so far."""
    if not act.all():
        raise FitError("method 'optimistix' does not hold parameters of the free set; use method 'lm'")
    _PROGRESS["show"] = iteration_printer(progress, "step")
    done = 0
    # one solver (and one module-level progress hook): every stage and round with the
    # same shapes reuses the compiled solve
    solver = ScaledLevenbergMarquardt(rtol=rtol, atol=atol, verbose=_verbose)
    z = jnp.asarray(zinit)
    loss = 0.5 * float(np.sum(res(z) ** 2))
    ok = False
    while done < max_steps:
        _PROGRESS["offset"] = done
        sol = optx.least_squares(residual_vector, solver, z, args=args_fwd, max_steps=round_steps, throw=False, options={"jac": "fwd"})
        done += max(int(sol.stats["num_steps"]), 1)
        z_new = sol.value
        loss_new = 0.5 * float(np.sum(res(z_new) ** 2)) if bool(jnp.all(jnp.isfinite(z_new))) else math.inf
        history.append({"iteration": done, "loss": loss_new})
        if not math.isfinite(loss_new):
            break
        improved = loss - loss_new
        if loss_new < loss:
            z, loss = z_new, loss_new
        if sol.result == optx.RESULTS.successful or improved <= round_rtol * loss:
            ok = True
            break
    return np.asarray(z), loss, ok, done


def adam(args_rev, zinit, *, act, max_steps, rtol, atol, learning_rate, progress, history):
    """optax Adam on 1/2 |r|^2 (reverse mode); the best point seen is returned."""
    opt = optax.adam(learning_rate)
    mask = jnp.asarray(act, dtype=float)
    vg = eqx.filter_jit(jax.value_and_grad(lambda z: 0.5 * jnp.sum(residual_vector(z, args_rev) ** 2)))
    z = jnp.asarray(zinit)
    state = opt.init(z)
    best = (math.inf, z)
    prev = math.inf
    ok = False
    it = 0
    for it in range(1, max_steps + 1):
        loss, g = vg(z)
        loss = float(loss)
        if loss < best[0]:
            best = (loss, z)
        upd, state = opt.update(g * mask, state, z)
        z = optax.apply_updates(z, upd * mask)
        step = float(jnp.linalg.norm(upd))
        history.append({"iteration": it, "loss": loss, "step": step})
        progress.line(f"  iter {it:3d}  loss {loss:.6e}  step {step:.3e}")
        if abs(prev - loss) <= rtol * abs(loss) + atol and step < 1e-6:
            ok = True
            break
        prev = loss
    return np.asarray(best[1]), best[0], ok, it
