"""Benchmark: two checkouts of the package timed call by call, alternating, on the same cases.

Run:  python3 benchmarks/compare_checkouts.py A B [--cases closed_exact,replay_jac,...] [--rounds 11] [--json out.json]

`A` and `B` are folders that hold a checkout of the project (``git worktree add /tmp/old
<commit>``, or ``.``). One worker process imports each (``PYTHONPATH``); both compile every
case first (on a persistent compilation cache of their own in a temporary folder, so the
programs of a rerun with ``--cache`` are read back), then the driver asks them for one call
at a time, A then B in one round and B then A in the next. The report is, per case, each
side's median and the median of the per-round ratios B / A with their quartiles: on a
shared machine whose load changes from one minute to the next, only calls made side by
side compare (docs/performance.md: separate runs of one code moved by 2x in an hour). Run
it with the same folder twice (an A/A comparison) to see what the pairing leaves: about
+-10% on the 2-core machine of docs/performance.md.

Cases (each a jitted call of the package's public or fit-internal API, the same in every
checkout since 2026-12-18):

- ``closed_exact``, ``closed_smooth``: the 10 s paper-like closed loop, `simulate`'s
  defaults with exact (stick-slip events) or smooth friction;
- ``replay_res``, ``replay_jac``: the exact-friction replay of the README's two shipped
  logs, its residual vector and its forward-mode Jacobian over the nine default free
  parameters (the programs of the fit's ExactFrictionReplay stage, called as the fit
  calls them: ``identification._residuals.by_log`` where the checkout has it, one call
  per log in threads, else the stacked logs' program);
- ``gradient``: the reverse-mode gradient of bench_gradient.py's loss (smooth friction,
  unquantised, 10 s), with `simulate`'s default adjoint.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CASES = ("closed_exact", "closed_smooth", "replay_res", "replay_jac", "gradient")


def _worker(names, cache):
    """Build the cases, compile them, say 'ready', then time one call per line on stdin."""
    import diffrax
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    import mrhs_jax as mj

    p = mj.default_params()
    ref = mj.reference_preset(p, "paper-like", duration=10.0)
    cases = {}

    def closed(friction):
        return lambda k: mj.simulate(p, ref, friction=friction, check=False).gamma_c_balance

    cases["closed_exact"], cases["closed_smooth"] = closed("exact"), closed("smooth")
    if {"replay_res", "replay_jac"} & set(names):
        from identification import read_log
        from identification._data import prepare_all
        from identification._freeset import DEFAULT_FREE, FreeSet
        from identification._residuals import SimOptions, residual_vector, residuals_and_jacobian

        logs = [read_log(ROOT / "data/logs/paper_like_synthetic.csv"), read_log(ROOT / "data/logs/breakaway_synthetic.csv")]
        fs = FreeSet.build(p, list(DEFAULT_FREE))
        args = (fs, p, prepare_all(logs, p, loop="replay"), SimOptions(friction="exact", loop="replay"), diffrax.ForwardMode())
        n = len(fs.names)
        from identification import _residuals as R

        if hasattr(R, "by_log"):  # as the fit calls them: one call per log, in threads
            cases["replay_res"] = lambda k: R.by_log(R._RES, jnp.full(n, 1e-3 * k), args)
            cases["replay_jac"] = lambda k: R.by_log(R._RJ, jnp.full(n, 1e-3 * k), args)
        else:  # checkouts before 2026-12-21: the stacked logs' program
            res, jac = eqx.filter_jit(residual_vector), eqx.filter_jit(residuals_and_jacobian)
            cases["replay_res"] = lambda k: res(jnp.full(n, 1e-3 * k), args)
            cases["replay_jac"] = lambda k: jac(jnp.full(n, 1e-3 * k), args)
    if "gradient" in names:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from bench_gradient import X0, gradient_loss  # this folder's benchmark, the checkout's package

        grad = jax.jit(jax.grad(gradient_loss(p, ref)))
        cases["gradient"] = lambda k: grad(X0 * (1.0 + 1e-4 * k))
    for name in names:
        jax.block_until_ready(cases[name](0))
    print("ready", flush=True)
    for line in sys.stdin:
        name, k = line.split()
        t = time.perf_counter()
        jax.block_until_ready(cases[name](int(k)))
        print(f"{time.perf_counter() - t:.6f}", flush=True)


def compare(a, b, names, rounds, cache, progress=print):
    """Per case: both sides' call times (s), alternated; returns {case: {"a": [...], "b": [...]}}."""
    procs = []
    for side, folder in (("A", a), ("B", b)):
        env = dict(os.environ, PYTHONPATH=str(Path(folder).resolve()))
        progress(f"[{side}] compiling {', '.join(names)} in a worker importing {folder}")
        procs.append(subprocess.Popen([sys.executable, __file__, "--worker", ",".join(names), "--cache", os.path.join(cache, side)],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=tempfile.gettempdir()))
    try:
        for side, p in zip("AB", procs):
            if p.stdout.readline().strip() != "ready":
                raise SystemExit(f"the worker of side {side} failed before its first call (its error is above)")
        out = {}
        for name in names:
            t = {0: [], 1: []}
            for r in range(rounds):
                for i in ((0, 1) if r % 2 == 0 else (1, 0)):
                    procs[i].stdin.write(f"{name} {r + 1}\n")
                    procs[i].stdin.flush()
                    t[i].append(float(procs[i].stdout.readline()))
            out[name] = {"a": t[0], "b": t[1]}
            ratio = np.asarray(t[1]) / np.asarray(t[0])
            progress(f"{name:14s} A median {np.median(t[0]) * 1e3:8.1f} ms   B median {np.median(t[1]) * 1e3:8.1f} ms   "
                     f"B/A per round: median {np.median(ratio):.3f}, quartiles {np.percentile(ratio, 25):.3f}-{np.percentile(ratio, 75):.3f}")
        return out
    finally:
        for p in procs:
            p.stdin.close()
            p.wait()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("a", nargs="?")
    ap.add_argument("b", nargs="?")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument("--rounds", type=int, default=11)
    ap.add_argument("--cache", default=None, help="the compilation caches' folder (kept; default: a temporary one)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker is not None:
        return _worker(args.worker.split(","), args.cache)
    if args.a is None or args.b is None:
        ap.error("give the two checkouts' folders, A and B")
    names = [n for n in args.cases.split(",") if n]
    bad = [n for n in names if n not in CASES]
    if bad:
        ap.error(f"unknown case(s) {', '.join(bad)}; the cases are {', '.join(CASES)}")
    if args.cache is not None:
        out = compare(args.a, args.b, names, args.rounds, args.cache)
    else:
        with tempfile.TemporaryDirectory(prefix="mrhs-compare-") as cache:
            out = compare(args.a, args.b, names, args.rounds, cache)
    if args.json:
        Path(args.json).write_text(json.dumps({"a": str(args.a), "b": str(args.b), "rounds": args.rounds, "times_s": out}, indent=1))


if __name__ == "__main__":
    main()
