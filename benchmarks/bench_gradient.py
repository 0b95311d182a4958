"""Benchmark: the reverse-mode gradient of a scalar loss over a closed-loop run, against the forward run.

Run:  python3 benchmarks/bench_gradient.py [--duration 10] [--repeat 5] [--solver modal|rk4] [--json out.json]

The loss is that of a fit of the FT sensor and the encoders: mean(Gamma_c^2) scaled plus
the mean squared tracking error of theta_a, over a paper-like run with smooth friction and
unquantised feedback, as a function of (EI, rho, A_a, B_a). Both sides of the ratio are
jitted and measured in this run: compile time (first call minus a later call) and the
run time after compilation (median and spread of `repeat` calls).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import mrhs_jax as mj


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--solver", choices=("modal", "rk4"), default="modal")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    p = mj.default_params()
    ref = mj.reference_preset(p, "paper-like", duration=args.duration)
    solver = mj.ModalRK4() if args.solver == "modal" else mj.RK4()

    def loss(x):
        q = p.replace(EI=x[0], rho=x[1], **{"antenna_motor.A": x[2], "antenna_motor.B": x[3]})
        r = mj.simulate(q, ref, friction="smooth", quantization=False, solver=solver)
        return jnp.mean(r.gamma_c_balance**2) * 1e4 + jnp.mean((r.theta_a - r.theta_a_ref) ** 2) * 1e3

    x0 = jnp.array([0.08671, 5.3e-3, 11956.0, 200.0])
    res = {"duration_s": args.duration, "solver": args.solver, "substeps": mj.default_substeps(p.n_modes, p.Ts, solver, "smooth")}
    for name, fn in (("forward", jax.jit(loss)), ("gradient", jax.jit(jax.grad(loss)))):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x0))
        first = time.perf_counter() - t0
        ts = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(x0))
            ts.append(time.perf_counter() - t0)
        res[name] = {"compile_s": first - float(np.median(ts)), "run_s": ts}
    fwd, grd = np.array(res["forward"]["run_s"]), np.array(res["gradient"]["run_s"])
    res["ratio_median"] = float(np.median(grd) / np.median(fwd))
    res["ratio_range"] = [float(grd.min() / fwd.max()), float(grd.max() / fwd.min())]
    print(f"{args.duration:g} s paper-like run, smooth friction, unquantised, {args.solver}, {res['substeps']} steps per period")
    for name in ("forward", "gradient"):
        r = res[name]
        print(f"  {name:<9} run median {np.median(r['run_s']) * 1e3:7.1f} ms (min {min(r['run_s']) * 1e3:.1f}, max {max(r['run_s']) * 1e3:.1f})"
              f"   compile {r['compile_s']:.1f} s")
    print(f"gradient / forward: {res['ratio_median']:.2f}x (range {res['ratio_range'][0]:.2f}-{res['ratio_range'][1]:.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
