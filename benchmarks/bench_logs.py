"""Benchmark: a fit's residual programs over several logs, three ways, in one process.

Run:  python3 benchmarks/bench_logs.py [--rounds 7] [--program jac|res]

The exact-friction replay of the README's two shipped logs (nine default free
parameters), its forward-mode Jacobian (``--program jac``, default) or its residual
vector, called

- ``threads``: as the fit calls it, once per log in threads
  (``identification._residuals.by_log``; the logs padded to one shape share one compiled
  single-log program);
- ``vmapped``: once over the stacked logs (the program vmaps them);
- ``in turn``: the single-log program once per log, one after the other.

The three are alternated call by call (the order reversed every other round); the report
is each one's median and minimum and the per-round ratios threads / vmapped. Compilation
(first calls) is timed apart. docs/performance.md, "Fit", quotes a run.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--program", choices=("jac", "res"), default="jac")
    a = ap.parse_args(argv)

    import diffrax
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import mrhs_jax as mj
    from identification import _residuals as R
    from identification import read_log
    from identification._data import _Stacked, prepare_all
    from identification._freeset import DEFAULT_FREE, FreeSet

    p = mj.default_params()
    logs = [read_log(ROOT / "data/logs/paper_like_synthetic.csv"), read_log(ROOT / "data/logs/breakaway_synthetic.csv")]
    fs = FreeSet.build(p, list(DEFAULT_FREE))
    st = prepare_all(logs, p, loop="replay")
    if not isinstance(st, _Stacked):
        sys.exit("the two logs did not stack")
    opts = R.SimOptions(friction="exact", loop="replay")
    prog = R._RJ if a.program == "jac" else R._RES
    z = jnp.full(len(fs.names), 1e-3)
    args_st = (fs, p, st, opts, diffrax.ForwardMode())
    args_1 = [(fs, p, (part,), opts, diffrax.ForwardMode()) for part in st.parts()]
    R.LOG_THREADS = max(R.LOG_THREADS, 2)

    def vmapped():
        jax.block_until_ready(prog(z, args_st))

    def in_turn():
        for x in args_1:
            jax.block_until_ready(prog(z, x))

    def threads():
        jax.block_until_ready(R.by_log(prog, z, args_st))

    ways = {"threads": threads, "vmapped": vmapped, "in turn": in_turn}
    for name, fn in (("vmapped", vmapped), ("single-log", lambda: jax.block_until_ready(prog(z, args_1[0])))):
        t = time.perf_counter()
        fn()
        print(f"first call ({name} program, compiles or reads it): {time.perf_counter() - t:.1f} s", flush=True)
    in_turn()
    times = {k: [] for k in ways}
    for r in range(a.rounds):
        order = list(ways) if r % 2 == 0 else list(ways)[::-1]
        for k in order:
            t = time.perf_counter()
            ways[k]()
            times[k].append(time.perf_counter() - t)
        print(f"round {r + 1}/{a.rounds}: " + ", ".join(f"{k} {times[k][-1]:.3f} s" for k in ways), flush=True)
    for k, v in times.items():
        print(f"{k:8s} median {statistics.median(v):.3f} s  minimum {min(v):.3f} s")
    ratios = sorted(x / y for x, y in zip(times["threads"], times["vmapped"]))
    print(f"threads / vmapped per round: median {statistics.median(ratios):.2f}, range {ratios[0]:.2f}-{ratios[-1]:.2f}")


if __name__ == "__main__":
    main()
