"""Robustness trial of the fit (a benchmark, not a test: minutes per fit).

    python3 benchmarks/trials/robustness.py [--n N] [--first I] [--independent K] [--first-independent J] [--seed S]
                                          [--designed K] [--first-designed J] [--starts-trial K] [--first-start J] [--json FILE]

Part 1: 20 logs (trial i = 0..19, seed S + i), each from its own random parameter set:
each of the nine default free parameters independently 5-20% off Tables II-III with a
random sign (``numpy.random.default_rng(S + i)``); the experiment cycles through four
kinds: ``paper-like`` (10 s, a ring-down at the end), ``no-rest`` (the paper-like
motion cut at 6 s: no rest period, so no ring-down: the spectral start reads the spectrum during the motion), ``single-motion`` (the
validation preset cut at 4 s: one platform motion), ``damped`` (paper-like with
antenna.zeta = 1% on every mode, antenna.zeta freed too, from 0). Each log is made with
exact stick-slip and fitted from Tables II-III by ``identification.fit`` (default
strategy). `--n` runs the first N of them.

Part 1b (``--independent K``, default 4): K paper-like logs made by the independent
NumPy/SciPy model of the tests (tests/support/numpy_model.py through tests/support/independent_log.py: n = 4
modes, exact stick-slip located by events, DOP853 at rtol 1e-9), each from its own random
parameter set drawn as above (``default_rng(S + 500 + k)``), fitted from Tables II-III:
the fit against a plant it did not simulate itself (20-40 s per log to make).

Part 1c (``--designed K``, default 0): K logs of the minimax designed excitation of the
quantised exact law (docs/design.md; ``benchmarks/results/design_minimax_exact_q.json``,
the reference built at Tables II-III, as a lab would run it), each from its own random parameter set drawn as
above (``default_rng(S + 700 + k)``), exact stick-slip: the motors reverse often, where
the smooth-friction stages mislead the fit (the rescue's case, docs/identification.md).

Part 2 (``--starts-trial K``, K > 0): the log of trial 0 fitted from K random starts,
each parameter within +-25% of its truth (uniform, seed S + 1000).

Each fit runs in a fresh process (spawned), one at a time: in one process, the programs
that every fit compiles piled up until LLVM could not allocate memory for more (after nine
fits, 2026-12-18). `--json` is rewritten after every fit.

A fit succeeds when its reduced chi-square is below 1.1 and every estimate with a finite
standard error is within 3 standard errors of the truth. Reported per fit: the time,
the reduced chi-square, the misfit test, the worst |error| / stderr, and for a failure
its cause (which estimates are off, which channels carry the excess).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent.parent
sys.path.insert(0, str(ROOT))

import identification as idn  # noqa: E402
import mrhs_jax as mj  # noqa: E402

FREE = list(idn.DEFAULT_FREE)
VERBOSE = "-v" in sys.argv
KINDS = ("paper-like", "no-rest", "single-motion", "damped")


def _random_truth(rng):
    """Tables II-III with each of the nine default free parameters independently 5-20% off,
    random signs: (the parameters, the factors truth / table)."""
    f = 1.0 + rng.choice([-1.0, 1.0], len(FREE)) * rng.uniform(0.05, 0.20, len(FREE))
    p = mj.default_params()
    for n, x in zip(FREE, f):
        p = mj.set_value(p, n, float(mj.get_value(p, n)) * x)
    return p, f


def make_trial(i: int, seed: int):
    p, f = _random_truth(np.random.default_rng(seed + i))
    kind = KINDS[i % len(KINDS)]
    free = list(FREE)
    if kind == "damped":
        p = mj.set_value(p, "antenna.zeta", 0.01)
        free.append("antenna.zeta")
    preset, dur = {"paper-like": ("paper-like", None), "no-rest": ("paper-like", 6.0), "single-motion": ("validation", 4.0),
                   "damped": ("paper-like", None)}[kind]
    ref = mj.reference_preset(p, preset, duration=dur)
    log = idn.synthesize(p, ref, seed=seed + i, friction="exact", label=f"robustness trial {i} ({kind})")
    log.path = f"trial{i}-{kind}"
    return kind, p, free, dict(zip(FREE, f.tolist())), log


def make_independent(k: int, seed: int):
    """Trial ``independent k``: a paper-like log of the independent model (tests/support/independent_log.py)."""
    sys.path.insert(0, str(ROOT / "tests" / "support"))
    from independent_log import independent_log

    p, f = _random_truth(np.random.default_rng(seed + 500 + k))
    log = independent_log(p, mj.reference_preset(p, "paper-like"), seed=seed + 500 + k)
    log.path = f"independent{k}"
    return "independent model", p, list(FREE), dict(zip(FREE, f.tolist())), log


def make_designed(k: int, seed: int):
    """Trial ``designed k``: a log of the quantised exact-law minimax design from a random parameter set."""
    p, f = _random_truth(np.random.default_rng(seed + 700 + k))
    table = mj.default_params()
    coefficients = json.loads((ROOT / "benchmarks" / "results" / "design_minimax_exact_q.json").read_text())["coefficients"]
    ref = idn.MultisineExcitation().reference(table, np.asarray(coefficients))
    log = idn.synthesize(p, ref, seed=seed + 700 + k, friction="exact", label=f"robustness trial designed {k}")
    log.path = f"designed{k}"
    return "designed", p, list(FREE), dict(zip(FREE, f.tolist())), log


def judge(res, truth):
    rows, worst = [], 0.0
    for n, v, se in zip(res.names, res.values, res.stderr):
        t = float(np.asarray(mj.get_value(truth, n)).flat[0])
        z = (v - t) / se if np.isfinite(se) and se > 0 else math.nan
        rows.append({"name": n, "truth": t, "estimate": float(v), "stderr": float(se), "relative_error": (v - t) / t if t else None, "z": z})
        if np.isfinite(z):
            worst = max(worst, abs(z))
    off = [r for r in rows if np.isfinite(r["z"]) and abs(r["z"]) > 3.0]
    ok = res.reduced_chi2 < 1.1 and not off
    cause = []
    if res.reduced_chi2 >= 1.1:
        cause.append(f"reduced chi-square {res.reduced_chi2:.3g}" + (" (excess in " + ", ".join(e["channel"] for e in res.misfit["channels"][:4]) + ")"
                                                                  if res.misfit.get("channels") else ""))
    if off:
        cause.append("off by more than 3 se: " + ", ".join(f"{r['name']} {r['relative_error']:+.2%} ({r['z']:+.1f} se)" for r in off))
    return ok, worst, rows, "; ".join(cause)


def run_one(tag, log, start, truth, free) -> dict:
    """Fit one log; the record of the fit (a crash is a failure with its cause)."""
    t = time.perf_counter()
    try:
        res = idn.fit([log], start, free=free, progress=idn.Progress(sys.stderr, every=30.0) if VERBOSE else None)
    except Exception as exc:  # a trial records a crash as a failure with its cause
        return {"trial": tag, "ok": False, "seconds": time.perf_counter() - t, "cause": f"{type(exc).__name__}: {exc}"}
    ok, worst, rows, cause = judge(res, truth)
    ran = [s["stage"] for s in res.stages if s["ran"]]
    return {"trial": tag, "ok": bool(ok), "seconds": time.perf_counter() - t, "reduced_chi2": float(res.reduced_chi2),
            "misfit_passed": bool(res.misfit["passed"]), "worst_z": worst, "cause": cause, "stages": ran, "estimates": rows}


def task(spec) -> dict:
    """One fit of the trial, `spec` = (part, index, seed): ``"trial"`` i, ``"independent"`` k,
    ``"designed"`` k or ``"start"`` k; run in its own process by :func:`main` (one process for many fits ran out
    of memory for LLVM's code after ~9 fits: every fit compiles its own programs)."""
    part, k, seed = spec
    mj.enable_compilation_cache()
    table = mj.default_params()
    made = time.perf_counter()
    if part == "trial":
        kind, truth, free, factors, log = make_trial(k, seed)
        start, tag = (mj.set_value(table, "antenna.zeta", 0.0) if "antenna.zeta" in free else table), f"trial {k} ({kind})"
    elif part == "independent":
        kind, truth, free, factors, log = make_independent(k, seed)
        start, tag = table, f"independent {k} (paper-like, independent model)"
    elif part == "designed":
        kind, truth, free, factors, log = make_designed(k, seed)
        start, tag = table, f"designed {k} (minimax design, quantised exact law)"
    else:
        kind, truth, free, factors, log = make_trial(0, seed)
        rng = np.random.default_rng(seed + 1000)
        for _ in range(k + 1):  # the k-th start of the sequence
            start = truth
            for n in free:
                start = mj.set_value(start, n, float(mj.get_value(truth, n)) * rng.uniform(0.75, 1.25))
        factors, tag = {n: float(mj.get_value(start, n)) / float(mj.get_value(truth, n)) for n in free}, f"start {k} (trial 0 log)"
    made = time.perf_counter() - made
    rec = run_one(tag, log, start, truth, free)
    rec["factors"] = factors
    rec["log_made_s"] = made
    return rec


def report(rec):
    if "estimates" not in rec:
        print(f"{rec['trial']}: FAILED ({rec['cause']})", flush=True)
        return
    print(f"{rec['trial']}: {'ok' if rec['ok'] else 'FAILED'} in {rec['seconds']:.0f} s, reduced chi-square {rec['reduced_chi2']:.4f} (misfit test "
          f"{'passed' if rec['misfit_passed'] else 'failed'}), worst {rec['worst_z']:.2f} se; stages {', '.join(rec['stages'])}"
          + (f"; cause: {rec['cause']}" if rec["cause"] else ""), flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20, help="the first N of the 20 logs")
    ap.add_argument("--first", type=int, default=0, help="start at this trial index")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--independent", type=int, default=4, help="paper-like logs of the independent model (part 1b)")
    ap.add_argument("--first-independent", type=int, default=0)
    ap.add_argument("--designed", type=int, default=0, help="logs of the exact-law minimax design (part 1c)")
    ap.add_argument("--first-designed", type=int, default=0)
    ap.add_argument("--starts-trial", type=int, default=0, help="fit the log of trial 0 from this many random starts (+-25%%)")
    ap.add_argument("--first-start", type=int, default=0, help="run the starts from this index on (the earlier ones drawn, not fitted)")
    ap.add_argument("--json", default=None)
    ap.add_argument("-v", action="store_true", help="progress lines of each fit on stderr")
    args = ap.parse_args(argv)
    specs = ([("trial", i, args.seed) for i in range(args.first, args.first + args.n)]
             + [("independent", k, args.seed) for k in range(args.first_independent, args.first_independent + args.independent)]
             + [("designed", k, args.seed) for k in range(args.first_designed, args.first_designed + args.designed)]
             + [("start", k, args.seed) for k in range(args.first_start, args.starts_trial)])
    out = []
    # each fit in a fresh process (spawned: no state of the parent's JAX), one at a time
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"), max_tasks_per_child=1) as pool:
        for spec in specs:
            print(f"{spec[0]} {spec[1]} ...", flush=True)
            try:
                rec = pool.submit(task, spec).result()
            except Exception as exc:  # the child died (e.g. out of memory): a failure with its cause
                rec = {"trial": f"{spec[0]} {spec[1]}", "ok": False, "seconds": math.nan, "cause": f"{type(exc).__name__}: {exc}"}
            out.append(rec)
            if "factors" in rec:
                print("  truth/table " if spec[0] != "start" else "  start/truth ", end="")
                print(", ".join(f"{n.split('.')[-1]} {x:.3f}" for n, x in rec["factors"].items()), flush=True)
            report(rec)
            if args.json:
                Path(args.json).write_text(json.dumps(out, indent=2, default=float))
    n_ok = sum(r["ok"] for r in out)
    print(f"success {n_ok}/{len(out)} ({100.0 * n_ok / max(len(out), 1):.0f}%); times " + ", ".join(f"{r['seconds']:.0f}" for r in out) + " s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
