"""Benchmark: the fit of the shipped logs, cold and warm, and SciPy least_squares on the same residuals.

Run:  python3 benchmarks/bench_fit.py [--case main|paper] [--no-scipy] [--json FILE]

1. ``identification.fit`` (the default strategy: SpectralStart, ObserverReplay,
   ExactFrictionReplay) from data/init_25pct_off.toml, on ``--case main`` the README's
   main command (paper-like log and the breakaway test, exact-only) or ``--case paper``
   (the paper-like log alone). Each run is a fresh process with the persistent
   compilation cache in a new, empty folder: the first run is **cold** (every program
   compiled), the second **warm** (the programs read from that cache), as a user's first
   and second ``mrhs fit``. Imports are timed apart.
2. In the first process, after its fit: ExactFrictionReplay's continuous problem (the
   exact stick-slip replay, the V_f^S held at the estimates, the other parameters
   started 5% above them) by the host Levenberg-Marquardt with JAX forward-mode
   Jacobians (``identification.fit_stage``), and by ``scipy.optimize.least_squares``
   (trf) on the same compiled residuals, with finite-difference Jacobians
   (``jac="2-point"``) and with the JAX Jacobian (``jac`` from the same compiled
   program); all in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def child(case: str, cache: str, scipy: bool, scipy_max_nfev: int) -> dict:
    t0 = time.perf_counter()
    import diffrax
    import jax.numpy as jnp
    import numpy as np

    import identification as idn
    import mrhs_jax as mj
    from identification._data import prepare_all
    from identification._freeset import FreeSet
    from identification._residuals import _RES, _RJ, by_log

    mj.enable_compilation_cache(cache)
    base = mj.load_params()
    init = mj.load_params(ROOT / "data/init_25pct_off.toml")
    logs = [idn.read_log(ROOT / "data/logs/paper_like_synthetic.csv", base)]
    if case == "main":
        logs.append(idn.read_log(ROOT / "data/logs/breakaway_synthetic.csv", base))
    out = {"case": case, "imports_s": time.perf_counter() - t0}
    t1 = time.perf_counter()
    res = idn.fit(logs, init, progress=idn.Progress(sys.stderr, every=10.0))
    out["fit_s"] = time.perf_counter() - t1
    out.update(loss=res.loss, reduced_chi2=res.reduced_chi2, misfit_passed=res.misfit["passed"], friction=res.friction,
               estimates={n: float(v) for n, v in zip(res.names, res.values)}, stderr={n: float(s) for n, s in zip(res.names, res.stderr)},
               relative_errors={n: float(v) / float(mj.get_value(base, n)) - 1 for n, v in zip(res.names, res.values)},
               stages=[{k: s[k] for k in ("path", "stage", "ran", "seconds") if k in s} for s in res.stages])
    if scipy:
        from scipy.optimize import least_squares

        held = [n for n in res.names if n.endswith("VfS")]
        cont = [n for n in res.names if n not in held]
        start = res.params
        for n in cont:
            start = mj.set_value(start, n, mj.get_value(start, n) * 1.05)
        ex = idn.SimOptions(friction="exact", loop="replay")
        t2 = time.perf_counter()
        r2 = idn.fit_stage(logs, start, free=cont, options=ex, max_steps=40, final=False)
        t_jax = time.perf_counter() - t2
        fs = FreeSet.build(start, cont)
        d = prepare_all(logs, start, loop="replay")
        args_r = (fs, start, d, ex, diffrax.ForwardMode())
        np.asarray(by_log(_RES, jnp.zeros(len(cont)), args_r))  # compiled already by fit_stage: SciPy's clock starts after
        nfev = [0, 0]

        def fun(z):
            nfev[0] += 1
            return np.asarray(by_log(_RES, jnp.asarray(z), args_r))

        def jac(z):
            nfev[1] += 1
            return np.asarray(by_log(_RJ, jnp.asarray(z), args_r)[1])

        t3 = time.perf_counter()
        sp = least_squares(fun, np.zeros(len(cont)), jac="2-point", method="trf", max_nfev=scipy_max_nfev, xtol=1e-10, ftol=1e-10)
        t_fd = time.perf_counter() - t3
        fd = {"s": t_fd, "loss": 0.5 * float(sp.fun @ sp.fun), "residual_evaluations": nfev[0], "status": int(sp.status)}
        nfev[0] = 0
        t4 = time.perf_counter()
        sj = least_squares(fun, np.zeros(len(cont)), jac=jac, method="trf", max_nfev=scipy_max_nfev, xtol=1e-10, ftol=1e-10)
        t_sj = time.perf_counter() - t4
        sjr = {"s": t_sj, "loss": 0.5 * float(sj.fun @ sj.fun), "residual_evaluations": nfev[0], "jacobian_evaluations": nfev[1], "status": int(sj.status)}
        out["continuous_problem"] = {"parameters": cont, "start": "estimates +5%", "host_lm_jax_jacobian": {"s_with_compilation": t_jax, "loss": r2.loss,
                                     "iterations": r2.iterations}, "scipy_fd_jacobian": fd, "scipy_jax_jacobian": sjr}
    out["peak_rss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", choices=["main", "paper"], default="main")
    ap.add_argument("--no-scipy", action="store_true")
    ap.add_argument("--scipy-max-nfev", type=int, default=300)
    ap.add_argument("--warm-only", metavar="CACHE", help="one run with an existing cache folder")
    ap.add_argument("--json", default=None)
    ap.add_argument("--child", metavar="CACHE", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print("RESULT " + json.dumps(child(args.case, args.child, not args.no_scipy, args.scipy_max_nfev)))
        return 0
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}

    def run(cache, scipy):
        cmd = [sys.executable, __file__, "--child", cache, "--case", args.case] + ([] if scipy else ["--no-scipy"])
        t = time.perf_counter()
        p = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, text=True, check=True)
        line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")][-1]
        return {**json.loads(line[7:]), "process_s": time.perf_counter() - t}

    results = {}
    with tempfile.TemporaryDirectory(prefix="mrhs-bench-cache-") as tmp:
        cache = args.warm_only or tmp
        if not args.warm_only:
            results["cold"] = run(cache, not args.no_scipy)
        results["warm"] = run(cache, False)
    for k, r in results.items():
        print(f"{k}: fit {r['fit_s']:.1f} s (imports {r['imports_s']:.1f} s, process {r['process_s']:.1f} s), reduced chi-square "
              f"{r['reduced_chi2']:.4f}, misfit test {'passed' if r['misfit_passed'] else 'FAILED'}, loss {r['loss']:.6g}")
        for s in r["stages"]:
            print(f"    {s['stage']:20s} " + (f"{s['seconds']:6.1f} s" if s["ran"] else "skipped"))
    r = results.get("cold", results["warm"])
    for n, e in r["relative_errors"].items():
        print(f"  {n:22s} {e:+.3%}  ({e * abs(r['estimates'][n] / (1 + e)) / r['stderr'][n]:+.2f} se)")
    cp = r.get("continuous_problem")
    if cp:
        h, fd, sj = cp["host_lm_jax_jacobian"], cp["scipy_fd_jacobian"], cp["scipy_jax_jacobian"]
        print(f"continuous problem of ExactFrictionReplay ({len(cp['parameters'])} parameters, from the estimates +5%): host LM with JAX "
              f"Jacobians {h['s_with_compilation']:.1f} s with its compilation (loss {h['loss']:.6g}); SciPy least_squares with FD Jacobians "
              f"{fd['s']:.1f} s ({fd['residual_evaluations']} residual evaluations, loss {fd['loss']:.6g}); SciPy with the JAX Jacobian "
              f"{sj['s']:.1f} s ({sj['jacobian_evaluations']} Jacobians, loss {sj['loss']:.6g})")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
