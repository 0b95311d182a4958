"""Benchmark: batch throughput of 10 s paper-like runs, vmap against a loop and SciPy.

Run:  python3 benchmarks/bench_batch.py [--sizes 1,16,256,1024,4096] [--duration 10]
          [--friction exact|smooth] [--cpu-devices N] [--solver modal|rk4]

With ``--cpu-devices 0`` the batch is sharded over one XLA host device per core
(:func:`mrhs_jax.use_cpu_cores`); the loop is the single jitted run on one device, as a
user would run it, measured both in this process and in a subprocess with XLA's default
single device; the ratios are taken against the faster of the two.

Simulations per second of ``batch_simulate`` (vmap, default chunks of 512 per device,
each device running its shard), of a Python loop over the single jitted run, and of the NumPy/SciPy
baseline (tests/support/numpy_model.py, DOP853 rtol 1e-6, one run measured), all in this run;
peak resident memory after each batch size. The parameters vary across the batch
(EI and rho by +-10%) so that no run is a copy of another.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "support"))


def rss():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="1,16,256,1024,4096")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--friction", default="exact")
    ap.add_argument("--loop-runs", type=int, default=8)
    ap.add_argument("--json", default=None)
    ap.add_argument("--cpu-devices", type=int, default=1,
                    help="CPU host devices for the batch (0: one per core); the loop always runs on the first")
    ap.add_argument("--solver", choices=("modal", "rk4"), default="modal", help="ModalRK4 (the default) or RK4, each at its default step")
    ap.add_argument("--loop-only", action="store_true", help="measure the loop only and print its rate as JSON")
    args = ap.parse_args(argv)
    import mrhs_jax as mj

    mj.use_cpu_cores(1 if args.loop_only else (args.cpu_devices or None))
    import jax

    from mrhs_jax._batch import batch_params, batch_simulate

    p = mj.default_params()
    kw = dict(friction=args.friction, solver=mj.RK4() if args.solver == "rk4" else mj.ModalRK4())
    print(f"devices: {len(jax.devices())} ({jax.devices()[0].platform}); friction {args.friction}; solver {args.solver}, "
          f"{mj.default_substeps(p.n_modes, p.Ts, kw['solver'], args.friction)} steps per period")
    ref = mj.reference_preset(p, "paper-like", duration=args.duration)
    out = {"duration_s": args.duration, "friction": args.friction, "solver": args.solver, "devices": [str(d) for d in jax.devices()], "batch": {}}
    # loop over the single jitted run
    mj.simulate(p, ref, **kw)
    t0 = time.perf_counter()
    for i in range(args.loop_runs):
        r = mj.simulate(p.replace(EI=0.08671 * (1 + 0.01 * i)), ref, **kw)
        jax.block_until_ready(r.theta_w)
    loop_rate = args.loop_runs / (time.perf_counter() - t0)
    if args.loop_only:
        print(json.dumps({"loop_runs_per_s": loop_rate}))
        return None
    out["loop_runs_per_s_this_process"] = loop_rate
    print(f"loop over the jitted single run: {loop_rate:.2f} runs/s")
    if len(jax.devices()) > 1:
        # the loop as a user runs it: a process with XLA's default single CPU device
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        cmd = [sys.executable, __file__, "--loop-only", "--duration", str(args.duration), "--friction", args.friction,
               "--solver", args.solver, "--loop-runs", str(args.loop_runs)]
        one = json.loads(subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1])
        print(f"loop in a one-device process: {one['loop_runs_per_s']:.2f} runs/s")
        out["loop_runs_per_s_one_device_process"] = one["loop_runs_per_s"]
        loop_rate = max(loop_rate, one["loop_runs_per_s"])
        print(f"ratios below against the faster loop: {loop_rate:.2f} runs/s")
    out["loop_runs_per_s"] = loop_rate
    from numpy_model import NumpyMRHS

    nm = NumpyMRHS(p)
    t0 = time.perf_counter()
    nm.simulate(np.asarray(ref.t), np.asarray(ref.theta_w), np.asarray(ref.theta_a), rtol=1e-6, atol=1e-9, fast=True)
    scipy_rate = 1.0 / (time.perf_counter() - t0)
    out["scipy_runs_per_s"] = scipy_rate
    print(f"SciPy baseline (DOP853 rtol 1e-6, smooth friction): {scipy_rate:.3f} runs/s")
    rng = np.random.default_rng(0)
    for B in [int(s) for s in args.sizes.split(",")]:
        pb = batch_params(p, {"EI": 0.08671 * (1 + 0.1 * rng.uniform(-1, 1, B)), "rho": 5.3e-3 * (1 + 0.1 * rng.uniform(-1, 1, B))})
        batch_simulate(pb, ref, **kw)  # compile
        t0 = time.perf_counter()
        res = batch_simulate(pb, ref, **kw)
        jax.block_until_ready(res.theta_w)
        dt = time.perf_counter() - t0
        out["batch"][B] = {"s": dt, "runs_per_s": B / dt, "vs_loop": B / dt / loop_rate, "vs_scipy": B / dt / scipy_rate, "peak_rss_MiB": rss()}
        print(f"batch {B:5d}: {dt:8.2f} s, {B / dt:8.2f} runs/s = {B / dt / loop_rate:6.1f}x the loop, {B / dt / scipy_rate:7.1f}x SciPy; "
              f"peak RSS {rss():.0f} MiB")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
