"""The result of a fit, and its JSON form (every value a plain Python number, string,
list or dict: nothing that :func:`json.dumps` cannot write)."""

from __future__ import annotations

import dataclasses

import numpy as np

from mrhs_jax import get_value
from mrhs_jax.toolkit import unit_of


def plain(x):
    """`x` with every NumPy/JAX scalar or array turned into Python numbers and lists,
    recursively through dicts, lists and tuples (NumPy bools become ``bool``)."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, (np.ndarray, np.generic)) or type(x).__module__.startswith("jax"):
        return plain(np.asarray(x).tolist())
    return x


@dataclasses.dataclass(frozen=True)
class FitResult:
    """Estimates and what the data say about them (a value: a stage that adds to it makes a
    new one by :func:`dataclasses.replace`).

    `names`, `values`, `initial`, `stderr` (SI, shape (n,)); `correlation` (n, n);
    `warnings`: where the result may be wrong or the user should act; `notes`: what
    the fit did, for information (another path's loss, which stage's estimates stand);
    `singular_values` of the scaled sensitivity Jacobian; `unidentifiable`: messages;
    `rmse`: per log and channel, in the paper's units (docs/fit.md); `loss` and
    `initial_loss` (1/2 chi^2); `reduced_chi2` = 2 loss / (N - n); `n_residuals` N;
    `misfit`: the statistical test of :func:`identification._uncertainty.misfit_test`
    (``passed``, ``bound``, the ``channels`` that carry an excess); `channel_chi2`: per
    log and channel; `stages`: what each stage of the strategy did (name, ran or why
    skipped, loss, iterations, seconds); `friction`: the law of the simulation that gave
    the estimates; `profiles`: the exact stage's profile scans; `params`: the parameters
    at the estimates; `convergence`: the check of the simulation's step at the
    estimates (:class:`~identification.ConvergenceCheck`; empty when not run);
    `bounds`: for an estimate at its bound of physics (the damping ratio at 0), its
    one-sided 95% bound (identification/_bounds.py): name -> ``{"upper_95", "at", "conditional"}``.
    """

    names: list[str]
    values: np.ndarray
    initial: np.ndarray
    stderr: np.ndarray
    correlation: np.ndarray
    singular_values: np.ndarray
    unidentifiable: list[str]
    rmse: list[dict]
    loss: float
    initial_loss: float
    converged: bool
    iterations: int
    history: list[dict]
    params: object
    method: str
    elapsed_s: float
    n_residuals: int
    reduced_chi2: float
    warnings: list = dataclasses.field(default_factory=list)
    notes: list = dataclasses.field(default_factory=list)
    friction: str = "smooth"
    profiles: dict = dataclasses.field(default_factory=dict)
    misfit: dict = dataclasses.field(default_factory=dict)
    channel_chi2: list = dataclasses.field(default_factory=list)
    stages: list = dataclasses.field(default_factory=list)
    convergence: dict = dataclasses.field(default_factory=dict)
    bounds: dict = dataclasses.field(default_factory=dict)
    n_nuisance: int = 0  # values solved for inside the residuals (FT offsets, the rig's terms): degrees of freedom they take
    rig: list = dataclasses.field(default_factory=list)  # per log, the rig's terms: identification/_rig.py, rig_report

    def to_json(self, reference_params=None) -> dict:
        """The result as plain JSON values; with `reference_params`, each estimate's
        relative error and (estimate - reference) / standard error."""
        pars = {}
        for i, n in enumerate(self.names):
            entry = {"value": float(self.values[i]), "stderr": float(self.stderr[i]), "unit": unit_of(n), "initial": float(self.initial[i])}
            if reference_params is not None:
                ref = float(np.asarray(get_value(reference_params, n)).flat[0])
                entry["reference"] = ref
                entry["relative_error"] = (float(self.values[i]) - ref) / ref if ref != 0 else None
                entry["error_in_stderr"] = (float(self.values[i]) - ref) / float(self.stderr[i]) if self.stderr[i] > 0 else None
            if n in self.bounds:  # at a bound: the one-sided bound (the Gauss-Newton stderr kept, meaningless there)
                entry.update(at_bound=self.bounds[n]["at"], upper_95=self.bounds[n]["upper_95"])
                entry.pop("error_in_stderr", None)
            pars[n] = entry
        return plain({
            "parameters": pars,
            "rmse": self.rmse,
            "converged": bool(self.converged),
            "iterations": int(self.iterations),
            "loss": float(self.loss),
            "initial_loss": float(self.initial_loss),
            "reduced_chi2": float(self.reduced_chi2),
            "n_residuals": int(self.n_residuals),
            "misfit": self.misfit,
            "channel_chi2": self.channel_chi2,
            "stages": self.stages,
            "convergence": self.convergence,
            "bounds": self.bounds,
            "rig": self.rig,
            "n_nuisance": int(self.n_nuisance),
            "method": self.method,
            "friction": self.friction,
            "profiles": self.profiles,
            "elapsed_s": float(self.elapsed_s),
            "correlation": {"names": self.names, "matrix": np.asarray(self.correlation).tolist()},
            "identifiability": {"singular_values": np.asarray(self.singular_values).tolist(), "not_separable": self.unidentifiable},
            "warnings": self.warnings,
            "notes": self.notes,
            "history": self.history,
        })
