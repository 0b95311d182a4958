"""The fit's check of its own simulation: is the model's integration error inside the noise?

A fixed-step simulation has an integration error that a misfit test cannot see when it is
below the noise, yet it can move the minimum: on an excitation at the robot's limits the
error of a too-coarse stepping (a third of the FT noise) moved the wheel motor's A and B by
13 of their standard errors while the fit passed its test (docs/performance.md,
"Accuracy"). :class:`ConvergenceCheck` evaluates, at the estimates, the final stage's
residuals again with `factor` times the steps per control period, and compares:

- the loss: ``|L_fine - L| <= loss_tolerance`` (a change of a fraction of a unit of the
  log-likelihood is inside what the data can tell apart);
- the estimates: the Gauss-Newton step that the finer residuals ask for, against the
  step the fit's own ask for (zero at a converged minimum), linearised at the estimates:
  dz = -(J^T J)^+ J^T (r_fine - r), in each parameter's standard error at the stated noise
  levels, sqrt(diag (J^T J)^+); each must stay within ``shift_tolerance`` (0.1).

The result (:meth:`ConvergenceCheck.run`) is a JSON-ready dict (``passed``, the two
losses, the shifts per parameter, the settings) recorded in fit.json and report.md; a
failed check is a warning with the numbers and the remedy (fit again with the finer
setting, ``--substeps``).
"""

from __future__ import annotations

import dataclasses

import diffrax
import jax.numpy as jnp
import numpy as np

import mrhs_jax as mj
from mrhs_jax.toolkit import steps_per_period

from ._data import K_FINE, prepare_all
from ._freeset import FreeSet
from ._residuals import _RES, _RJ, SimOptions, by_log


@dataclasses.dataclass(frozen=True)
class ConvergenceCheck:
    """The check of the simulation's step at the estimates (see the module docstring).

    - `factor`: the finer setting's multiple of the steps per control period (2);
    - `loss_tolerance`: the largest |change of the loss| (1/2 chi^2) allowed (0.5);
    - `shift_tolerance`: the largest predicted move of an estimate, in its standard
      errors (0.1).
    """

    factor: int = 2
    loss_tolerance: float = 0.5
    shift_tolerance: float = 0.1

    def __post_init__(self):
        if not (isinstance(self.factor, int) and self.factor >= 2):
            raise ValueError(f"ConvergenceCheck.factor must be an integer >= 2, got {self.factor!r}")
        if not (self.loss_tolerance > 0 and self.shift_tolerance > 0):
            raise ValueError("ConvergenceCheck tolerances must be positive")

    def fine_options(self, params, sim: SimOptions) -> tuple[int, SimOptions]:
        """The solver steps per period the fit took under `sim` (the fit's simulations record
        K_FINE samples per period, each interval at least two steps), and the finer
        simulation's options (`factor` times those steps)."""
        n = int(sim.substeps or mj.default_substeps(params.n_modes, params.Ts, friction=sim.friction))
        n = steps_per_period(n, K_FINE)
        return n, sim.with_(substeps=self.factor * n)

    def compile_ahead(self, logs, params, free, sim: SimOptions, channels=None, sigma=None) -> bool:
        """Compile the finer residual program for logs like `logs` (a background job of the
        fit: a program depends on the free set, the options and the data's shapes only)."""
        fs = FreeSet.build(params, free)
        data = prepare_all(logs, params, channels=channels, sigma=sigma, loop=sim.loop)
        np.asarray(by_log(_RES, jnp.zeros(len(fs.names)), (fs, params, data, self.fine_options(params, sim)[1], diffrax.ForwardMode())))
        return True

    def run(self, result, logs, sim: SimOptions, *, channels=None, sigma=None) -> dict:
        """The check of `result` (a :class:`~identification.FitResult`) on the logs its final
        stage fitted, whose simulation was `sim`. Returns the JSON-ready record."""
        p = result.params
        base_steps, fine = self.fine_options(p, sim)
        fs = FreeSet.build(p, result.names)
        z = jnp.zeros(len(fs.names))
        data = prepare_all(logs, p, channels=channels, sigma=sigma, loop=sim.loop)
        r, J = by_log(_RJ, z, (fs, p, data, sim, diffrax.ForwardMode()))
        r, J = np.asarray(r), np.asarray(J)
        r_fine = np.asarray(by_log(_RES, z, (fs, p, data, fine, diffrax.ForwardMode())))
        loss, loss_fine = 0.5 * float(r @ r), 0.5 * float(r_fine @ r_fine)
        # dz = -(J^T J)^+ J^T (r_fine - r), by the SVD with the covariance's own truncation
        U, S, Vt = np.linalg.svd(J, full_matrices=False)
        keep = S > S[0] * 1e-12 if S.size and S[0] > 0 else np.zeros_like(S, bool)
        Sinv = np.where(keep, 1.0 / np.where(keep, S, 1.0), 0.0)
        dz = -(Vt.T * Sinv) @ (U.T @ (r_fine - r))
        # in standard errors at the stated noise levels, sqrt(diag (J^T J)^+) in z (the fit's own
        # are these times the reduced chi-square's root: on a noise-free log they vanish)
        se_z = np.sqrt(np.maximum(np.diag((Vt.T * Sinv**2) @ Vt), 0.0))
        D = np.diag(fs.dvalue_dz(p, z))
        shifts = {}
        for i, n in enumerate(result.names):
            bounded = np.isfinite(float(result.stderr[i])) and se_z[i] > 0
            shifts[n] = {"shift": float(D[i] * dz[i]), "in_stderr": float(dz[i] / se_z[i]) if bounded else None}
        worst = max((abs(v["in_stderr"]) for v in shifts.values() if v["in_stderr"] is not None), default=0.0)
        passed = abs(loss_fine - loss) <= self.loss_tolerance and worst <= self.shift_tolerance
        return {"passed": bool(passed), "substeps": base_steps, "fine_substeps": self.factor * base_steps, "loss": loss, "fine_loss": loss_fine,
                "loss_change": loss_fine - loss, "largest_shift_in_stderr": worst, "loss_tolerance": self.loss_tolerance,
                "shift_tolerance": self.shift_tolerance, "shifts": shifts}


def convergence_warning(check: dict) -> list[str]:
    """The warning of a failed check (empty when it passed)."""
    if check.get("passed", True):
        return []
    moved = sorted(((n, v["in_stderr"]) for n, v in check["shifts"].items() if v["in_stderr"] is not None), key=lambda a: -abs(a[1]))
    where = ", ".join(f"{n} {s:+.2f}" for n, s in moved[:4] if abs(s) > check["shift_tolerance"]) or "none beyond the tolerance"
    return [f"the simulation's step is too coarse for these logs: at {check['fine_substeps']} instead of {check['substeps']} steps per control "
            f"period the loss at the estimates changes by {check['loss_change']:+.3g} (tolerance {check['loss_tolerance']:g}) and the estimates "
            f"would move by up to {check['largest_shift_in_stderr']:.2f} standard errors ({where}); fit again with --substeps "
            f"{check['fine_substeps']} (Python: SimOptions(substeps={check['fine_substeps']}))"]


__all__ = ["ConvergenceCheck", "convergence_warning"]
