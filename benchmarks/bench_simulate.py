"""Benchmark: one 10 s paper-like closed-loop run: the default solver against RK4 and a NumPy/SciPy baseline.

Run:  python3 benchmarks/bench_simulate.py [--duration 10] [--repeat 5] [--rk4-matched 88] [--rk4-accuracy 44] [--json out.json]

Solvers (all in this run): the default ``ModalRK4`` at its default step, ``RK4`` at its
default (22 steps per period for n = 4) and RK4 at ``--rk4-matched`` steps per period
(chosen to reach the default's Gamma_c accuracy). Their Gamma_c (moment balance) RMS
error is measured on the unquantised exact-friction run against RK4 at 400 steps per
period; their run times (median and range of ``repeat`` calls) on the default run
(exact stick-slip, quantised) and on the smooth unquantised one. With exact friction
also both defaults with the event segments stepped by ``diffrax.diffeqsolve``
(tests/support/diffeqsolve_segment.py) as the baseline.

Both implementations are measured in this run, on this machine. The baseline is
tests/support/numpy_model.py (the same equations, written independently in NumPy, modes
eliminated by hand, solve_ivp between the 10 ms ticks). Accuracy is judged on
unquantised runs with smooth friction (quantised feedback turns tiny numerical
differences into count flips, docs/performance.md), against SciPy DOP853 at rtol 1e-10.
Reported: run time after compilation, compile time, the speed ratio at matched accuracy,
peak resident memory.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "support"))

import jax  # noqa: E402
from diffeqsolve_segment import diffeqsolve_stepping  # noqa: E402
from numpy_model import NumpyMRHS  # noqa: E402

import mrhs_jax as mj  # noqa: E402


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed(fn, repeat=3):
    ts = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        jax.block_until_ready(out)
        ts.append(time.perf_counter() - t0)
    return ts, out


def rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--rk4-matched", type=int, default=88, help="RK4 steps per period for the default's Gamma_c accuracy")
    ap.add_argument("--rk4-accuracy", default="44", help="further RK4 steps per period for the accuracy table only")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    p = mj.default_params()
    ref = mj.reference_preset(p, "paper-like", duration=args.duration)
    targs = (np.asarray(ref.t), np.asarray(ref.theta_w), np.asarray(ref.theta_a))
    res = {"duration_s": args.duration, "n_modes": p.n_modes}
    rss0 = peak_rss_mib()

    # --- mrhs-jax: accuracy of Gamma_c on the unquantised exact-friction run, per solver
    solvers = {"modal_default": (mj.ModalRK4(), None), "rk4_default": (mj.RK4(), None), "rk4_matched": (mj.RK4(), args.rk4_matched)}
    fine = mj.simulate(p, ref, quantization=False, solver=mj.RK4(), substeps=400)
    res["accuracy_vs_rk4_400"] = {}
    extra = {f"rk4_{k}": (mj.RK4(), int(k)) for k in args.rk4_accuracy.split(",") if k}
    for name, (sv, k) in {**solvers, **extra}.items():
        r = mj.simulate(p, ref, quantization=False, solver=sv, substeps=k)
        d = lambda c, r=r: np.asarray(getattr(r, c)) - np.asarray(getattr(fine, c))  # noqa: E731
        res["accuracy_vs_rk4_400"][name] = {
            "substeps": k or mj.default_substeps(p.n_modes, p.Ts, sv), "gamma_c_rms_mNm": float(np.sqrt(np.mean(d("gamma_c_balance") ** 2))) * 1e3,
            "p_t_max_mm": float(np.abs(d("p_t")).max()) * 1e3, "h_t_max_mm": float(np.abs(d("h_t")).max()) * 1e3,
            "theta_a_max_deg": float(np.degrees(np.abs(d("theta_a")).max()))}
    # --- run times: default (exact stick-slip, quantised) and smooth unquantised
    for fr, kw in (("exact", dict()), ("smooth_unquantised", dict(friction="smooth", quantization=False))):
        for name, (sv, k) in solvers.items():
            key = f"{name}_{fr}"
            t0 = time.perf_counter()
            r = mj.simulate(p, ref, solver=sv, substeps=k, **kw)
            jax.block_until_ready(r.theta_w)
            first = time.perf_counter() - t0
            ts, r = timed(lambda kw=kw, sv=sv, k=k: mj.simulate(p, ref, solver=sv, substeps=k, **kw), args.repeat)
            res[key] = {"run_s": ts, "median_s": float(np.median(ts)), "compile_s": first - float(np.median(ts)),
                        "substeps": k or mj.default_substeps(p.n_modes, p.Ts, sv, kw.get("friction", "exact"))}
            if key == "modal_default_smooth_unquantised":
                jax_sm = r
    # --- exact friction with the event segments stepped by diffeqsolve (tests/support/diffeqsolve_segment.py):
    # the baseline of the written-out steps
    with diffeqsolve_stepping():
        for name, (sv, k) in (("modal_default", solvers["modal_default"]), ("rk4_default", solvers["rk4_default"])):
            t0 = time.perf_counter()
            jax.block_until_ready(mj.simulate(p, ref, solver=sv, substeps=k).theta_w)
            first = time.perf_counter() - t0
            ts, _ = timed(lambda sv=sv, k=k: mj.simulate(p, ref, solver=sv, substeps=k), args.repeat)
            res[f"{name}_exact_diffeqsolve"] = {"run_s": ts, "median_s": float(np.median(ts)), "compile_s": first - float(np.median(ts)),
                                                "substeps": k or mj.default_substeps(p.n_modes, p.Ts, sv)}
    res["speedup_vs_rk4_default_diffeqsolve_exact"] = res["rk4_default_exact_diffeqsolve"]["median_s"] / res["modal_default_exact"]["median_s"]
    for fr in ("exact", "smooth_unquantised"):
        m = res[f"modal_default_{fr}"]["median_s"]
        res[f"speedup_vs_rk4_default_{fr}"] = res[f"rk4_default_{fr}"]["median_s"] / m
        res[f"speedup_vs_rk4_matched_{fr}"] = res[f"rk4_matched_{fr}"]["median_s"] / m
    res["peak_rss_after_jax_MiB"] = peak_rss_mib()

    # --- reference and baseline
    nm = NumpyMRHS(p, quantization=False)
    t0 = time.perf_counter()
    truth = nm.simulate(*targs, rtol=1e-10, atol=1e-13, fast=True)
    res["scipy_reference_rtol1e-10_s"] = time.perf_counter() - t0
    chans = ("theta_w", "theta_a", "w_tip", "gamma_c")
    res["jax_error"] = {c: rel_err(getattr(jax_sm, c), truth[c]) for c in chans}
    res["scipy"] = {}
    for rtol in (1e-4, 1e-6, 1e-8, 1e-9):
        nm.nfev = 0
        t0 = time.perf_counter()
        out = nm.simulate(*targs, rtol=rtol, atol=rtol * 1e-3, fast=True)
        dt = time.perf_counter() - t0
        res["scipy"][f"{rtol:g}"] = {"run_s": dt, "rhs_evals": nm.nfev, "error": {c: rel_err(out[c], truth[c]) for c in chans}}
    # matched accuracy: the loosest SciPy tolerance at least as accurate as mrhs-jax in every channel
    jerr = res["jax_error"]
    matched = None
    for key, v in sorted(res["scipy"].items(), key=lambda kv: -float(kv[0])):
        if all(v["error"][c] <= jerr[c] for c in chans):
            matched = key
            break
    res["matched_scipy_rtol"] = matched
    base = res["scipy"][matched]["run_s"] if matched else res["scipy"]["1e-09"]["run_s"]
    res["speedup_at_matched_accuracy_smooth"] = base / res["modal_default_smooth_unquantised"]["median_s"]
    res["speedup_vs_dop853_1e-9_exact"] = res["scipy"]["1e-09"]["run_s"] / res["modal_default_exact"]["median_s"]
    res["peak_rss_MiB"] = peak_rss_mib()
    res["peak_rss_before_MiB"] = rss0

    print(f"mrhs-jax, {args.duration:g} s paper-like run, n_modes = {p.n_modes}")
    print("  accuracy, unquantised exact friction, against RK4 at 400 steps per period:")
    for name, a in res["accuracy_vs_rk4_400"].items():
        print(f"    {name:<14} {a['substeps']:3d} steps: Gamma_c RMS {a['gamma_c_rms_mNm']:.2e} mN m, p_t {a['p_t_max_mm']:.1e} mm, "
              f"h_t {a['h_t_max_mm']:.1e} mm, theta_a {a['theta_a_max_deg']:.1e} deg")
    for fr in ("exact", "smooth_unquantised"):
        for name in solvers:
            r = res[f"{name}_{fr}"]
            print(f"  {fr:<19} {name:<14} {r['substeps']:3d} steps: run median {r['median_s'] * 1e3:7.1f} ms "
                  f"(range {min(r['run_s']) * 1e3:.1f}-{max(r['run_s']) * 1e3:.1f})   compile {r['compile_s']:.1f} s")
        print(f"  {fr}: default {res[f'speedup_vs_rk4_default_{fr}']:.2f}x faster than RK4's default, "
              f"{res[f'speedup_vs_rk4_matched_{fr}']:.2f}x than RK4 at matched Gamma_c accuracy")
        if fr == "exact":
            for name in ("modal_default", "rk4_default"):
                r = res[f"{name}_exact_diffeqsolve"]
                print(f"  exact, segments by diffeqsolve {name:<14} {r['substeps']:3d} steps: run median {r['median_s'] * 1e3:7.1f} ms "
                      f"(range {min(r['run_s']) * 1e3:.1f}-{max(r['run_s']) * 1e3:.1f})   compile {r['compile_s']:.1f} s")
            print(f"  exact: default {res['speedup_vs_rk4_default_diffeqsolve_exact']:.2f}x faster than RK4's default stepped by diffeqsolve")
    jerr = res["jax_error"]
    print("  accuracy (relative RMS vs DOP853 rtol 1e-10): " + ", ".join(f"{c} {e:.1e}" for c, e in jerr.items()))
    print("SciPy solve_ivp DOP853 baseline (same equations, NumPy):")
    for k, v in res["scipy"].items():
        print(f"  rtol {k:>6}: run {v['run_s']:7.2f} s, {v['rhs_evals']:7d} RHS evals, errors " + ", ".join(f"{e:.1e}" for e in v["error"].values()))
    print(f"speed ratio at matched accuracy (SciPy rtol {matched}): {res['speedup_at_matched_accuracy_smooth']:.1f}x")
    print(f"speed ratio, exact-friction default vs SciPy DOP853 rtol 1e-9: {res['speedup_vs_dop853_1e-9_exact']:.1f}x")
    print(f"peak resident memory: {res['peak_rss_MiB']:.0f} MiB (after JAX runs: {res['peak_rss_after_jax_MiB']:.0f} MiB)")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
