"""Shared pieces of the fit trials (benchmarks/trials/run.py)."""
import numpy as np

import identification as F
import mrhs_jax as mj
from identification._synth import synthesize

TRUE = mj.default_params()
FREE = list(F.DEFAULT_FREE)

def start_from(p, factors):
    for n, f in zip(FREE, factors):
        p = mj.set_value(p, n, float(mj.get_value(p, n)) * f)
    return p

def report(res, truth, tag):
    errs = {}
    for i, n in enumerate(res.names):
        ref = float(mj.get_value(truth, n))
        v = float(res.values[i])
        errs[n] = ((v - ref) / ref * 100, (v - ref) / res.stderr[i] if res.stderr[i] > 0 else np.nan)
    print(f"== {tag}: chi2 {res.reduced_chi2:.3f} iters {res.iterations} {res.elapsed_s:.0f}s", flush=True)
    for n, (e, z) in errs.items():
        print(f"   {n:24s} {e:+8.3f}%  {z:+6.1f} se", flush=True)
    return errs

def log_mixed(seed=11, scale=0.10, friction="exact"):
    rng = np.random.default_rng(seed)
    f = 1 + scale * rng.choice([-1, 1], len(FREE)) * rng.uniform(0.5, 1.0, len(FREE))
    p = start_from(TRUE, f)
    ref = mj.reference_preset(p, "paper-like")
    return p, synthesize(p, ref, seed=seed, friction=friction)
