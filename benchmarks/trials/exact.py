"""Fit trial: a log synthesised with EXACT stick-slip friction (as a real robot has), fitted
with the smooth-friction model from +25% on all nine parameters (docs/identification.md).

    python3 benchmarks/trials/exact.py [VS_WHEEL,VS_ANTENNA [SUBSTEPS]]   (from the repository root)

VS: the smooth-friction scales of the fit (u/s; default 5,100).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import time

from common import FREE, TRUE, F, report, start_from

import mrhs_jax as mj
from identification._synth import synthesize

ref = mj.reference_preset(TRUE, "paper-like")
log = synthesize(TRUE, ref, seed=1, friction="exact")
t = time.perf_counter()
vs = tuple(float(x) for x in sys.argv[1].split(",")) if len(sys.argv) > 1 else (5.0, 100.0)
sub = int(sys.argv[2]) if len(sys.argv) > 2 else None
res = F.fit([log], start_from(TRUE, [1.25] * len(FREE)), sim=F.SimOptions(smoothing=vs, substeps=sub), progress=sys.stderr)
report(res, TRUE, f"exact-friction log, +25% start ({time.perf_counter() - t:.0f} s)")
for row in res.rmse:
    print("   RMSE", {k: round(v["rmse"], 5) for k, v in row.items() if isinstance(v, dict)})
print("   warnings:", res.warnings)
