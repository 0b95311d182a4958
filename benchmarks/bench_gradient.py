"""Benchmark: the gradient of a scalar loss over a closed-loop run, against the forward run.

Run:  python3 benchmarks/bench_gradient.py [--duration 10] [--repeat 5] [--solver modal|rk4] [--defaults] [--json out.json]

The loss is that of a fit of the FT sensor and the encoders: mean(Gamma_c^2) scaled plus
the mean squared tracking error of theta_a, over a paper-like run with smooth friction and
unquantised feedback, as a function of (EI, rho, A_a, B_a). Measured in this run, each
jitted: the forward run (the default path), the reverse-mode gradient by the default
`TickAdjoint`, by diffrax's `RecursiveCheckpointAdjoint` (JAX's reverse mode through every
step), and the forward-mode gradient (`jax.jacfwd`, `diffrax.ForwardMode`; its cost grows
with the number of parameters, reverse mode's does not). For each: compile time (first
call minus the median of the later calls, tracing included) and the run time after
compilation: `repeat` rounds of one call of each variant in turn, each round's ratio to its
own forward call (median and range over the rounds); the gradients are checked equal.

``--defaults``: only the forward run and ``jax.grad``, with `simulate`'s default solver,
steps and adjoint, and nothing of the package beyond ``simulate``, ``default_params`` and
``reference_preset``: the same measurement runs against another commit's checkout, one
process each, alternating (the machine is shared: only alternating runs compare), e.g.
against the code the numerical-core issue measured::

    git worktree add /tmp/old 9e2f89c
    MRHS_JAX_CACHE=off PYTHONPATH=/tmp/old python3 benchmarks/bench_gradient.py --defaults
    MRHS_JAX_CACHE=off PYTHONPATH=.        python3 benchmarks/bench_gradient.py --defaults
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

import mrhs_jax as mj

X0 = jnp.array([0.08671, 5.3e-3, 11956.0, 200.0])  # (EI, rho, A_a, B_a) of Tables II-III


def gradient_loss(p, ref, solver=None):
    """The benchmark's loss of x = (EI, rho, A_a, B_a): mean Gamma_c^2 (scaled) plus the mean
    squared theta_a tracking error over `ref`, smooth friction, unquantised feedback;
    ``loss(x, adjoint=None)``."""

    def loss(x, adjoint=None):
        q = p.replace(EI=x[0], rho=x[1], **{"antenna_motor.A": x[2], "antenna_motor.B": x[3]})
        r = mj.simulate(q, ref, friction="smooth", quantization=False, solver=solver, adjoint=adjoint)
        return jnp.mean(r.gamma_c_balance**2) * 1e4 + jnp.mean((r.theta_a - r.theta_a_ref) ** 2) * 1e3

    return loss


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--solver", choices=("modal", "rk4"), default="modal")
    ap.add_argument("--defaults", action="store_true", help="the forward run and jax.grad only, with simulate's defaults (any checkout)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    p = mj.default_params()
    ref = mj.reference_preset(p, "paper-like", duration=args.duration)
    solver = None if args.defaults else mj.ModalRK4() if args.solver == "modal" else mj.RK4()

    loss = gradient_loss(p, ref, solver)
    x0 = X0
    variants = (
        ("forward", jax.jit(loss)),
        ("gradient", jax.jit(jax.grad(loss))),  # the default: TickAdjoint
    )
    if args.defaults:
        res = {"duration_s": args.duration, "solver": "simulate's default", "substeps": "default"}
    else:
        res = {"duration_s": args.duration, "solver": args.solver, "substeps": mj.default_substeps(p.n_modes, p.Ts, solver, "smooth")}
        variants += (
            ("gradient_diffrax", jax.jit(jax.grad(lambda x: loss(x, diffrax.RecursiveCheckpointAdjoint())))),
            ("gradient_forward_mode", jax.jit(jax.jacfwd(lambda x: loss(x, diffrax.ForwardMode())))),
        )
    values, first = {}, {}
    for name, fn in variants:
        t0 = time.perf_counter()
        values[name] = np.asarray(jax.block_until_ready(fn(x0)))
        first[name] = time.perf_counter() - t0
    # rounds of one call of each variant in turn: each round's ratios compare calls made
    # within seconds of each other, so a change of the shared machine's load between
    # blocks of calls does not enter them (measured 2026-12-20: the forward run's median in
    # blocks of 7 calls was 54, 66 and 111 ms in three runs of this benchmark)
    ts = {name: [] for name, _ in variants}
    for _ in range(args.repeat):
        for name, fn in variants:
            t0 = time.perf_counter()
            jax.block_until_ready(fn(x0))
            ts[name].append(time.perf_counter() - t0)
    fwd = np.array(ts["forward"])
    print(f"{args.duration:g} s paper-like run, smooth friction, unquantised, {res['solver']}, {res['substeps']} steps per period;"
          f" {args.repeat} rounds of one call of each")
    for name, _ in variants:
        run = np.array(ts[name])
        per_round = run / fwd
        r = res[name] = {"compile_s": first[name] - float(np.median(run)), "run_s": ts[name], "ratio_per_round": per_round.tolist(),
                         "ratio_median": float(np.median(per_round)), "ratio_range": [float(per_round.min()), float(per_round.max())]}
        if name != "forward" and "gradient_diffrax" in values:
            r["max_rel_diff_to_diffrax"] = float(np.max(np.abs(values[name] - values["gradient_diffrax"]) / np.abs(values["gradient_diffrax"])))
        print(f"  {name:<22} run median {np.median(run) * 1e3:7.1f} ms (min {run.min() * 1e3:.1f}, max {run.max() * 1e3:.1f})"
              f"   compile {r['compile_s']:.1f} s   x forward, per round: median {r['ratio_median']:.2f} (range {r['ratio_range'][0]:.2f}-{r['ratio_range'][1]:.2f})"
              + (f"   rel. diff. to diffrax's {r['max_rel_diff_to_diffrax']:.1e}" if "max_rel_diff_to_diffrax" in r else ""))
    res["ratio_median"] = res["gradient"]["ratio_median"]
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
