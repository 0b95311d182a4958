"""Benchmark: the whole fit of the shipped paper-like log, and SciPy least_squares on the same problem.

Run:  python3 benchmarks/bench_fit.py [--scipy-max-nfev 300] [--no-exact-stage] [--with-breakaway]

1. ``identification.fit`` from data/init_25pct_off.toml (the staged fit; JAX
   forward-mode Jacobians; with stage 3, the exact stick-slip replay, unless
   ``--no-exact-stage``), compilation included, in this process; with
   ``--with-breakaway`` the shipped breakaway test too (exact-only, stage 3).
2. Stage 3's continuous problem (the exact stick-slip replay, the static friction levels
   held at the fit's estimates, the other seven parameters started 5% above the fit's
   estimates): the host Levenberg-Marquardt with JAX forward-mode Jacobians
   (``identification.fit_stage``, its compilation included: a fresh free set) against
   ``scipy.optimize.least_squares`` (trf) with finite-difference Jacobians
   (``jac="2-point"``) on the same jitted residuals (compiled before its clock starts).
   Both times are measured here, in the same run.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--scipy-max-nfev", type=int, default=300)
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-exact-stage", action="store_true", help="the fit without stage 3 (smooth friction only)")
    ap.add_argument("--no-scipy", action="store_true", help="skip the SciPy comparison of the replay stage")
    ap.add_argument("--with-breakaway", action="store_true", help="fit the shipped breakaway test too (exact-only)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    import diffrax
    import jax.numpy as jnp
    from scipy.optimize import least_squares

    import identification as idn
    import mrhs_jax as mj
    from identification._fit import _RES, FitOptions, FreeSet, prepare_all

    base = mj.load_params()
    init = mj.load_params(ROOT / "data/init_25pct_off.toml")
    log = idn.read_log(ROOT / "data/logs/paper_like_synthetic.csv", base)
    logs = [log] + ([idn.read_log(ROOT / "data/logs/breakaway_synthetic.csv", base)] if args.with_breakaway else [])
    t_import = time.perf_counter() - t0
    t1 = time.perf_counter()
    res = idn.fit(logs, init, options=FitOptions(exact_polish=not args.no_exact_stage))
    t_fit = time.perf_counter() - t1
    truth = base
    errs = {n: float(v / float(mj.get_value(truth, n)) - 1) for n, v in zip(res.names, res.values)}
    out = {"logs": [lg.path for lg in logs], "fit_s_including_compilation": t_fit, "imports_s": t_import, "converged": res.converged, "iterations": res.iterations,
           "loss": res.loss, "reduced_chi2": res.reduced_chi2, "friction_of_estimates": res.friction, "exact_stage": not args.no_exact_stage,
           "relative_errors": errs, "stderr": dict(zip(res.names, map(float, res.stderr)))}
    print(f"mrhs-jax fit ({'without' if args.no_exact_stage else 'with'} stage 3), compilation included: {t_fit:.1f} s ({res.iterations} iterations, "
          f"converged {res.converged}, loss {res.loss:.6g}, reduced chi2 {res.reduced_chi2:.3f}, estimates from {res.friction} friction)")
    for n, e, se in zip(errs, errs.values(), res.stderr):
        print(f"  {n:22s} {e:+.3%}  ({(e * float(mj.get_value(truth, n))) / se if se > 0 else float('nan'):+.1f} se)")

    if args.no_scipy:
        out["peak_rss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        if args.json:
            Path(args.json).write_text(json.dumps(out, indent=2))
        return out
    # --- stage 3's continuous problem: host LM with JAX Jacobians vs SciPy FD least squares
    held = [n for n in res.names if n.endswith("VfS")]
    cont = [n for n in res.names if n not in held]
    start = res.params
    for n in cont:
        start = mj.set_value(start, n, mj.get_value(start, n) * 1.05)
    ex = FitOptions(friction="exact", loop="replay")
    t2 = time.perf_counter()
    r2 = idn.fit_stage(logs, start, free=cont, options=ex, max_steps=40, final=False)
    t_jax = time.perf_counter() - t2
    fs = FreeSet.build(start, cont)
    d = prepare_all(logs, start, loop="replay")
    args_r = (fs, start, d, ex, diffrax.ForwardMode())
    np.asarray(_RES(jnp.zeros(len(cont)), args_r))  # compiled already by fit_stage; SciPy's clock starts after
    nfev = [0]

    def fun(z):
        nfev[0] += 1
        return np.asarray(_RES(jnp.asarray(z), args_r))

    t3 = time.perf_counter()
    sp = least_squares(fun, np.zeros(len(cont)), jac="2-point", method="trf", max_nfev=args.scipy_max_nfev, xtol=1e-10, ftol=1e-10)
    t_sp = time.perf_counter() - t3
    loss_sp = 0.5 * float(sp.fun @ sp.fun)
    out.update(exact_stage_problem={"parameters": cont, "start": "fit estimates +5%", "jax_lm_s_with_compilation": t_jax, "jax_loss": r2.loss,
                                    "jax_iterations": r2.iterations, "scipy_fd_s": t_sp, "scipy_loss": loss_sp, "scipy_nfev": nfev[0],
                                    "scipy_status": int(sp.status), "ratio_scipy_over_jax": t_sp / t_jax})
    print(f"stage 3's continuous problem ({len(cont)} parameters, exact stick-slip replay, from the estimates +5%): mrhs-jax LM "
          f"{t_jax:.1f} s with its compilation ({r2.iterations} iterations, loss {r2.loss:.6g}); SciPy least_squares, FD Jacobians "
          f"{t_sp:.1f} s ({nfev[0]} residual evaluations, status {sp.status}, loss {loss_sp:.6g}); ratio {t_sp / t_jax:.1f}x")
    out["peak_rss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory {out['peak_rss_MiB']:.0f} MiB")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
