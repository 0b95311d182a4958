"""The rig's terms at a fit's estimates, with their standard errors (identification/_rig.py).

The residuals solve for each log's terms inside every evaluation; the report wants them at
the estimates with what the data say of them. Per log: the inner solution and its
Gauss-Newton information (:data:`~identification._residuals._RIG`, the final stage's
simulation), scaled by the fit's reduced chi-square as the plant's are; plus what the
plant's own uncertainty adds, G Cov(z) G^T with G = d n / d z by central differences of the
inner solution over the free parameters that have a finite standard error (the terms move
with the plant: a motion-capture delay trades against the motors' lag).
"""

from __future__ import annotations

import diffrax
import jax.numpy as jnp
import numpy as np

from ._data import _Stacked, prepare_all
from ._freeset import FreeSet
from ._residuals import _RIG
from ._rig import NO_RIG, rig_report


def _solutions(z, fs, p, parts, sim):
    out = []
    for d in parts:
        sol = _RIG(jnp.asarray(z), (fs, p, (d,), sim, diffrax.ForwardMode()))[0]
        out.append({g: None if v is None else tuple(np.asarray(a) for a in v) for g, v in sol.items()})
    return out


def rig_terms_at(result, logs, sim, *, channels=None, sigma=None, progress=None) -> list[dict]:
    """Per log of `logs` (those the final stage fitted, prepared with their rig model), the
    terms of :func:`~identification._rig.rig_report`; empty where no log has rig terms."""
    if not any(getattr(lg, "rig", None) is not None and lg.rig.terms for lg in logs):
        return []
    p = result.params
    fs = FreeSet.build(p, result.names)
    data = prepare_all(logs, p, channels=channels, sigma=sigma, loop=sim.loop)
    parts = data.parts() if isinstance(data, _Stacked) else tuple(data)
    if progress is not None:
        progress.doing(f"the rig's terms of {len(parts)} log(s) at the estimates, and what the plant's uncertainty adds to them")
    z0 = np.zeros(len(fs.names))
    base = _solutions(z0, fs, p, parts, sim)
    # the plant's covariance in z (finite standard errors only)
    se = np.asarray(result.stderr, float)
    D = np.asarray(fs.dvalue_dz(p, jnp.asarray(z0))).diagonal()
    ok = np.isfinite(se) & (se > 0) & (np.abs(D) > 0)
    idx = np.nonzero(ok)[0]
    C = np.nan_to_num(np.asarray(result.correlation, float)[np.ix_(idx, idx)])
    sz = se[idx] / np.abs(D[idx])
    cov_z = C * np.outer(sz, sz)
    G = {}  # per log and group: (inner size, len(idx))
    for k, j in enumerate(idx):
        h = 0.05 * sz[k]
        zp, zm = z0.copy(), z0.copy()
        zp[j] += h
        zm[j] -= h
        up, dn = _solutions(zp, fs, p, parts, sim), _solutions(zm, fs, p, parts, sim)
        for li in range(len(parts)):
            for g in ("ft", "mocap"):
                if base[li][g] is None:
                    continue
                col = (up[li][g][0] - dn[li][g][0]) / (2 * h)
                G.setdefault((li, g), np.zeros((col.size, idx.size)))[:, k] = col
    out = []
    for li, lg in enumerate(logs):
        if lg.rig is None:
            out.append({"log": lg.path, "model": NO_RIG.describe(), "terms": {}})
            continue
        prop = {g: G[(li, g)] @ cov_z @ G[(li, g)].T for g in ("ft", "mocap") if (li, g) in G}
        out.append(rig_report(lg.rig, base[li], lg.path, result.reduced_chi2, prop))
    return out


__all__ = ["rig_terms_at"]
