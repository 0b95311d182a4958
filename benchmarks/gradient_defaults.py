"""The gradient of `bench_gradient.py`'s loss with the defaults of whichever checkout is imported.

Run in each of two checkouts, one process each, alternating (the machine is shared: only
alternating runs compare), for example against the code the numerical-core issue measured::

    git worktree add /tmp/old 9e2f89c
    MRHS_JAX_CACHE=off PYTHONPATH=/tmp/old python3 benchmarks/gradient_defaults.py old
    MRHS_JAX_CACHE=off PYTHONPATH=.        python3 benchmarks/gradient_defaults.py new

The loss is bench_gradient's (mean Gamma_c^2 and theta_a tracking error over the 10 s
paper-like run, smooth friction, unquantised feedback, as a function of EI, rho and the
antenna motor's A and B), with `simulate`'s default solver, steps and adjoint: `jax.jit`
of the loss and of its `jax.grad`, in that order; compile = first call minus the median of
five later calls; the gradient's ratio to the forward run per round of one call each.
"""

from __future__ import annotations

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import mrhs_jax as mj  # noqa: E402


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    label = argv[0] if argv else "this"
    p = mj.default_params()
    ref = mj.reference_preset(p, "paper-like", duration=10.0)

    def loss(x):
        q = p.replace(EI=x[0], rho=x[1], **{"antenna_motor.A": x[2], "antenna_motor.B": x[3]})
        r = mj.simulate(q, ref, friction="smooth", quantization=False)
        return jnp.mean(r.gamma_c_balance**2) * 1e4 + jnp.mean((r.theta_a - r.theta_a_ref) ** 2) * 1e3

    x0 = jnp.array([0.08671, 5.3e-3, 11956.0, 200.0])
    fns = {"forward": jax.jit(loss), "gradient": jax.jit(jax.grad(loss))}
    out = {}
    for k, f in fns.items():
        t0 = time.perf_counter()
        v = np.asarray(jax.block_until_ready(f(x0)))
        out[k] = {"first_s": time.perf_counter() - t0, "value": v.tolist()}
    ts = {k: [] for k in fns}
    for _ in range(5):
        for k, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(x0))
            ts[k].append(time.perf_counter() - t0)
    for k in fns:
        med = float(np.median(ts[k]))
        out[k].update(run_median_s=med, compile_s=out[k]["first_s"] - med, run_s=ts[k])
    out["ratio_per_round"] = [g / f for g, f in zip(ts["gradient"], ts["forward"])]
    print(f"{label}: forward compile {out['forward']['compile_s']:.1f} s, run {out['forward']['run_median_s'] * 1e3:.0f} ms; gradient compile "
          f"{out['gradient']['compile_s']:.1f} s, run {out['gradient']['run_median_s'] * 1e3:.0f} ms; gradient x forward per round, median "
          f"{np.median(out['ratio_per_round']):.2f}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
