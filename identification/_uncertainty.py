"""Uncertainty, identifiability, and the test of a fit that misses.

- :func:`gauss_newton`: standard errors and correlations from the Gauss-Newton
  covariance s^2 (J^T J)^-1 at the optimum (s^2 the reduced chi-square), and the
  singular values of the scaled sensitivity Jacobian (columns d r / d z; d log theta
  for the positive parameters), whose small ones name the combinations the data cannot
  separate (their standard errors are then infinite).
- :func:`misfit_test`: whether the residuals are within what the noise allows. With
  Gaussian noise of the stated levels, the reduced chi-square of N residuals has mean 1
  and standard deviation sqrt(2/N); a value beyond 1 + 3 sqrt(2/N) is a miss (a local
  minimum, a model mismatch, or noise levels set too low), and the channels whose own
  reduced chi-square exceeds the same bound for their count carry the excess.
"""

from __future__ import annotations

import math

import numpy as np

from ._data import channel_layout

SIGMAS = 3.0  # the test's bound: 1 + SIGMAS sqrt(2 / N)


def chi2_bound(n: int) -> float:
    """The largest reduced chi-square that `n` residuals of the stated noise allow: 1 + 3 sqrt(2/n)."""
    return 1.0 + SIGMAS * math.sqrt(2.0 / max(int(n), 1))


def channel_chi2(r, data, logs) -> list[dict]:
    """Per log and channel: ``{"log", "channel", "n", "chi2"}``, chi2 = sum r^2 / n (the
    residuals `r` of `data`, prepared from `logs` in order)."""
    r = np.asarray(r, dtype=float)
    out = []
    for i, c, idx in channel_layout(data):
        n = int(idx.size)
        out.append({"log": logs[i].path, "channel": c, "n": n, "chi2": float(r[idx] @ r[idx]) / max(n, 1)})
    return out


def misfit_test(reduced_chi2: float, n_residuals: int, channels: list[dict]) -> dict:
    """The statistical test of the fit (module docstring): ``{"reduced_chi2", "bound",
    "n_residuals", "passed", "channels"}``, `channels` the (log, channel, chi2, bound)
    entries beyond their own bound, worst first. Plain Python values (JSON-ready)."""
    bound = chi2_bound(n_residuals)
    excess = [{"log": e["log"], "channel": e["channel"], "chi2": float(e["chi2"]), "bound": chi2_bound(e["n"]), "n": int(e["n"])}
              for e in channels if e["n"] > 0 and e["chi2"] > chi2_bound(e["n"])]
    excess.sort(key=lambda e: -(e["chi2"] - 1.0) * e["n"])
    return {"reduced_chi2": float(reduced_chi2), "bound": float(bound), "n_residuals": int(n_residuals),
            "passed": bool(reduced_chi2 <= bound), "channels": excess}


TRY_OTHER_STARTS = "Try other initial values (--init) or --starts"


def misfit_warning(test: dict) -> list[str]:
    """The warning of a failed :func:`misfit_test` (empty when it passed)."""
    if test["passed"]:
        return []
    where = "; ".join(f"{e['channel']} in {e['log']} ({e['chi2']:.3g} > {e['bound']:.3g})" for e in test["channels"][:6]) or "no single channel"
    return [f"reduced chi-square {test['reduced_chi2']:.4g} is beyond what the noise allows for {test['n_residuals']} residuals "
            f"({test['bound']:.4g} = 1 + 3 sqrt(2/N)): the model does not reproduce the logs within the noise levels (a local minimum, "
            f"noise levels set too low, or a model mismatch). Excess in: {where}. {TRY_OTHER_STARTS}"]


def gauss_newton(r, J, names, D, s2):
    """Standard errors, correlations, singular values and identifiability at an optimum.

    **Arguments:** residuals `r` (N,), Jacobian `J` (N, n) in z, `names` (n), `D` = d
    theta / d z (n,), `s2` the reduced chi-square.

    **Returns:** ``(stderr (n,), correlation (n, n), singular values (n,), messages)``;
    a standard error is infinite for a parameter in a combination with relative singular
    value below 1e-6.
    """
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    Sinv2 = np.zeros_like(S)
    keep = S > S[0] * 1e-12
    Sinv2[keep] = 1.0 / S[keep] ** 2
    cov_z = (Vt.T * Sinv2) @ Vt * s2
    cov = cov_z * np.outer(D, D)
    stderr = np.sqrt(np.maximum(np.diag(cov), 0.0))
    d = stderr.copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = np.where(np.outer(d, d) > 0, cov / np.outer(d, d), np.nan)
    unident = []
    for i, sv in enumerate(S):
        if sv < 1e-6 * S[0]:
            v = Vt[i]
            comps = [f"{'+' if v[j] > 0 else '-'}{abs(v[j]):.2f} log {names[j]}" for j in np.argsort(-np.abs(v)) if abs(v[j]) > 0.1]
            unident.append(f"singular value {sv:.2e} (relative {sv / S[0]:.1e}): the data cannot separate " + " ".join(comps)
                           + ("; only the product EI is identifiable" if {"antenna.E", "antenna.I"} <= set(names) else ""))
            for j in range(len(names)):
                if abs(v[j]) > 0.1:
                    stderr[j] = math.inf
    return stderr, corr, S, unident


# the precision a fit of this model is expected to reach on a log that excites it (the
# trial on experiments the project did not design judges by the same levels,
# docs/identification.md): a relative standard error beyond it means the logs do not hold
# the parameter, and the user is told so rather than handed a number that looks fitted
PRECISION = 0.01  # the plant's parameters, relative
FRICTION_PRECISION = 0.05  # the static and kinetic friction levels V_f, relative
ZETA_PRECISION = 1e-3  # the rod's damping ratio, absolute
CORRELATED = 0.95  # |correlation| beyond which two weak parameters are named as a pair


def precision_warning(names, values, stderr, correlation, bounds=()) -> list[str]:
    """A warning naming the estimates whose standard error exceeds :data:`PRECISION`
    (:data:`FRICTION_PRECISION` for a V_f, :data:`ZETA_PRECISION` absolute for the damping
    ratio), with their relative standard errors and the strongly correlated pairs among
    them; ``[]`` where every estimate is within. Estimates reported elsewhere are left out:
    those at a bound of physics (`bounds`: one-sided) and those the data do not bound
    (infinite standard error: named "not bounded")."""
    names = list(names)
    values, stderr = np.asarray(values, dtype=float), np.asarray(stderr, dtype=float)
    weak = []
    for i, n in enumerate(names):
        if n in bounds or not np.isfinite(stderr[i]) or not np.isfinite(values[i]):
            continue
        if n == "antenna.zeta":
            if stderr[i] > ZETA_PRECISION:
                weak.append((i, f"{n} +- {stderr[i]:.2g} (absolute)"))
            continue
        level = FRICTION_PRECISION if ".Vf" in n else PRECISION
        rel = stderr[i] / abs(values[i]) if values[i] != 0 else math.inf
        if rel > level:
            weak.append((i, f"{n} +- {100 * rel:.2g}%"))
    if not weak:
        return []
    C = np.asarray(correlation, dtype=float)
    idx = [i for i, _ in weak]
    pairs = [f"{names[a]} and {names[b]} ({C[a, b]:+.3f})" for k, a in enumerate(idx) for b in idx[k + 1:]
             if C.shape == (len(names), len(names)) and np.isfinite(C[a, b]) and abs(C[a, b]) > CORRELATED]
    text = (f"these logs determine {', '.join(t for _, t in weak)} (one standard error) less well than the "
            f"{100 * PRECISION:g}% ({100 * FRICTION_PRECISION:g}% for V_f, {ZETA_PRECISION:g} for zeta) a fit of this model reaches on "
            "a log that excites them: the estimates are consistent with the data but do not pin the values down")
    if pairs:
        text += f"; correlated: {', '.join(pairs)} (the logs hold a combination of each pair, not each)"
    return [text + ". Add a log that excites them (mrhs design), or hold the ones known from elsewhere (--free)"]
