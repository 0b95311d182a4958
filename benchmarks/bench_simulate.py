"""Benchmark: one 10 s paper-like closed-loop run, mrhs-jax against a NumPy/SciPy baseline.

Run:  python3 benchmarks/bench_simulate.py [--duration 10] [--json out.json]

Both implementations are measured in this run, on this machine. The baseline is
tests/numpy_model.py (the same equations, written independently in NumPy, modes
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

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import jax  # noqa: E402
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
    return min(ts), out


def rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b**2)))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    p = mj.default_params()
    ref = mj.reference_preset(p, "paper-like", duration=args.duration)
    targs = (np.asarray(ref.t), np.asarray(ref.theta_w), np.asarray(ref.theta_a))
    res = {"duration_s": args.duration, "n_modes": p.n_modes, "substeps": mj.default_substeps(p.n_modes)}
    rss0 = peak_rss_mib()

    # --- mrhs-jax: default (exact stick-slip, quantised) and smooth unquantised
    for name, kw in (("jax_exact", dict()), ("jax_smooth_unquantised", dict(friction="smooth", quantization=False))):
        t0 = time.perf_counter()
        r = mj.simulate(p, ref, **kw)
        jax.block_until_ready(r.theta_w)
        first = time.perf_counter() - t0
        run, r = timed(lambda kw=kw: mj.simulate(p, ref, **kw))
        res[name] = {"run_s": run, "compile_s": first - run}
        if name == "jax_smooth_unquantised":
            jax_sm = r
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
    res["speedup_at_matched_accuracy_smooth"] = base / res["jax_smooth_unquantised"]["run_s"]
    res["speedup_vs_dop853_1e-9_exact"] = res["scipy"]["1e-09"]["run_s"] / res["jax_exact"]["run_s"]
    res["peak_rss_MiB"] = peak_rss_mib()
    res["peak_rss_before_MiB"] = rss0

    print(f"mrhs-jax, {args.duration:g} s paper-like run, n_modes = {p.n_modes}, {res['substeps']} RK4 steps per 10 ms period")
    for name in ("jax_exact", "jax_smooth_unquantised"):
        print(f"  {name:<26} run {res[name]['run_s'] * 1e3:8.1f} ms   compile {res[name]['compile_s']:.1f} s")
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
