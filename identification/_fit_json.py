"""Reading back a ``fit.json`` written by ``mrhs fit``: estimates and their covariance.

For studies downstream of a fit (``mrhs montecarlo``, :func:`mrhs_jax.monte_carlo`): the
simulator takes names, values and a covariance; this module turns a fit's file into them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mrhs_jax.toolkit import unique_keys

from ._errors import FitError


def read_fit_json(path: str | Path) -> dict:
    """The contents of a ``fit.json``; a missing, unreadable or malformed file is a :class:`FitError` naming it."""
    path = Path(path)
    try:
        fj = json.loads(path.read_text(), object_pairs_hook=unique_keys(str(path), FitError))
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
        _check_parameter(k, e, where)
    corr = fj.get("correlation")
    M = corr.get("matrix") if isinstance(corr, dict) else None
    n = len(pars)
    ok = isinstance(M, list) and len(M) == n and all(isinstance(r, list) and len(r) == n and all(_is_number(x) for x in r) for r in M)
    if not ok:
        raise FitError(f"{where}: correlation.matrix must be {n} x {n} numbers, one row and column per parameter")
    C = np.asarray(M, dtype=float)
    F = np.where(np.isfinite(C), C, 0.0)
    np.fill_diagonal(F, 1.0)
    if np.any(np.abs(F) > 1.0 + 1e-9):
        i, j = np.unravel_index(np.argmax(np.abs(F)), F.shape)
        raise FitError(f"{where}: correlation.matrix[{i}][{j}] = {F[i, j]:g}: a correlation lies in [-1, 1]")
    if np.any(np.abs(F - F.T) > 1e-9):
        i, j = np.unravel_index(np.argmax(np.abs(F - F.T)), F.shape)
        raise FitError(f"{where}: correlation.matrix is not symmetric ([{i}][{j}] = {F[i, j]:g}, [{j}][{i}] = {F[j, i]:g})")
    low = float(np.linalg.eigvalsh(F)[0])
    if low < -1e-8:
        raise FitError(f"{where}: correlation.matrix is not positive semi-definite (smallest eigenvalue {low:.3g}): no covariance has it")


def _check_parameter(k: str, e: dict, where: str) -> None:
    """One ``parameters`` entry: a known name, its unit the one mrhs fit writes (SI), its
    value within physics, and a finite standard error smaller than a positive value (a
    draw one standard error away would otherwise leave physics)."""
    import math

    from mrhs_jax import SPEC, ParameterError
    from mrhs_jax.toolkit import resolve_name, unit_of

    try:
        full = resolve_name(k)
    except ParameterError as exc:
        raise FitError(f"{where}: parameters.{k}: {exc}") from None
    unit = unit_of(full)
    if "unit" in e and e["unit"] != unit:
        raise FitError(f"{where}: parameters.{k}: unit {e['unit']!r}, but mrhs fit writes {full} in {unit!r} (SI); convert the value or the unit")
    spec = SPEC.get(full)
    lo, hi, lo_open = (spec.lower, spec.upper, spec.lower_open) if spec is not None else (0.0, math.inf, True)  # EI: positive
    v, se = float(e["value"]), float(e["stderr"])
    if v < lo or (lo_open and v == lo) or v > hi:
        raise FitError(f"{where}: parameters.{k}: value {v:g} {unit} is outside physics ({'(' if lo_open else '['}{lo:g}, {hi:g}])")
    if lo == 0 and math.isfinite(se) and v > 0 and se >= v:
        raise FitError(f"{where}: parameters.{k}: standard error {se:g} {unit} is not below its value {v:g}: draws from it would leave physics "
                       "(hold it at its estimate, or fit it from data that bound it)")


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


