"""Reading back a ``fit.json`` written by ``mrhs fit``: estimates and their covariance.

For studies downstream of a fit (``mrhs montecarlo``, :func:`mrhs_jax.monte_carlo`): the
simulator takes names, values and a covariance; this module turns a fit's file into them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ._errors import FitError


def read_fit_json(path: str | Path) -> dict:
    """The contents of a ``fit.json``; a missing, unreadable or malformed file is a :class:`FitError` naming it."""
    path = Path(path)
    try:
        fj = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FitError(f"{path}: cannot read a fit.json ({exc})") from None
    if not isinstance(fj, dict) or "parameters" not in fj or "correlation" not in fj:
        raise FitError(f"{path}: not a fit.json written by mrhs fit (no 'parameters' and 'correlation')")
    check_fit_json(fj, where=str(path))
    return fj


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def check_fit_json(fj: dict, where: str = "fit.json") -> None:
    """Refuse a fit's contents that :func:`covariance_from_fit` cannot use, naming the entry.

    Each ``parameters`` entry needs a finite number ``value`` and a number ``stderr``
    (infinite where the data do not bound it); ``correlation.matrix`` is square, one row
    per parameter, numbers (NaN allowed).
    """
    pars = fj.get("parameters")
    if not isinstance(pars, dict) or not pars:
        raise FitError(f"{where}: 'parameters' must be a non-empty object {{name: {{value, stderr, ...}}}}")
    for k, e in pars.items():
        if not isinstance(e, dict) or not _is_number(e.get("value")) or not _is_number(e.get("stderr")):
            raise FitError(f"{where}: parameters.{k} needs numbers 'value' and 'stderr', got {e!r:.80}")
        if not np.isfinite(e["value"]) or e["stderr"] < 0 or np.isnan(e["stderr"]):
            raise FitError(f"{where}: parameters.{k}: value {e['value']!r} and stderr {e['stderr']!r} must be finite and >= 0 (stderr may be inf)")
    corr = fj.get("correlation")
    M = corr.get("matrix") if isinstance(corr, dict) else None
    n = len(pars)
    ok = isinstance(M, list) and len(M) == n and all(isinstance(r, list) and len(r) == n and all(_is_number(x) for x in r) for r in M)
    if not ok:
        raise FitError(f"{where}: correlation.matrix must be {n} x {n} numbers, one row and column per parameter")


def covariance_from_fit(fit_json: dict, *, hold_unidentifiable: bool = False):
    """(names, values, covariance) from a ``fit.json`` written by ``mrhs fit``.

    A parameter without a finite standard error (the data do not bound it, e.g. a
    static friction level the logs never probe) has no covariance: an error, unless
    `hold_unidentifiable`, which leaves it out (hold it at its estimate:
    :func:`unidentifiable_in_fit` names them). A correlation the fit could not give
    (NaN: a V_f^S found by a profile scan) is taken as 0.
    """
    check_fit_json(fit_json)
    pars = fit_json["parameters"]
    names = list(pars)
    se = np.array([pars[k]["stderr"] for k in names], dtype=float)
    C = np.asarray(fit_json["correlation"]["matrix"], dtype=float)
    bad = [k for k, s in zip(names, se) if not np.isfinite(s)]
    if bad and not hold_unidentifiable:
        raise FitError(f"fit.json has parameters without a finite standard error ({', '.join(bad)}): not identifiable, no covariance "
                       "(hold them at their estimates with --hold-unidentifiable)")
    keep = [i for i, k in enumerate(names) if k not in bad]
    C = np.where(np.isfinite(C), C, 0.0)[np.ix_(keep, keep)]
    np.fill_diagonal(C, 1.0)
    se = se[keep]
    names = [names[i] for i in keep]
    return names, np.array([pars[k]["value"] for k in names]), C * np.outer(se, se)


def unidentifiable_in_fit(fit_json: dict) -> dict:
    """{name: estimate} of the parameters of a ``fit.json`` without a finite standard error."""
    return {k: float(v["value"]) for k, v in fit_json["parameters"].items() if not np.isfinite(float(v["stderr"]))}


