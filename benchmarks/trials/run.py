"""Fit trials of docs/identification.md (not tests: a few minutes each).

    python3 benchmarks/trials/run.py CASE STRATEGY     (from the repository root)

CASE: A (shipped log, +25% start), B (shipped log, mixed +-25% start), C (a log made from
parameters moved 5-10% with random signs, seed 11, fitted from Tables II-III), D (20%, seed 12).
STRATEGY (identification.Strategy): S0 (ClosedLoopFit with quantised encoders, then SmoothReplay;
no spectral start), S1 (S0 after SpectralStart), S2 (SpectralStart, SmoothReplay),
S4 (SpectralStart, unquantised ClosedLoopFit, SmoothReplay), S5 (the default: SpectralStart,
ObserverReplay of 8 steps, ExactFrictionReplay; a miss retried with ClosedLoopFit of 10 steps
first), S6 (ObserverReplay of 15 steps, no retry), S7 (ClosedLoopFit, ObserverReplay, no retry),
S8 (S5 with SmoothReplay in place of ExactFrictionReplay), S9 (ClosedLoopFit first, a miss
retried as S6). S0-S4 and S8 end with a smooth-friction replay, the others with ExactFrictionReplay.
Logs: the shipped ones (exact stick-slip); C and D are synthesised here with exact stick-slip.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import time

from common import FREE, TRUE, F, log_mixed, report, start_from

from identification._log import read_log

case, strat = sys.argv[1], sys.argv[2]
if case == "A":
    truth, log = TRUE, read_log("data/logs/paper_like_synthetic.csv", TRUE)
    p0 = start_from(TRUE, [1.25] * len(FREE))
elif case == "B":
    truth, log = TRUE, read_log("data/logs/paper_like_synthetic.csv", TRUE)
    p0 = start_from(TRUE, [1.25, 0.75] * 4 + [1.25])
elif case == "C":
    (truth, log), p0 = log_mixed(11), TRUE
elif case == "D":
    (truth, log), p0 = log_mixed(12, 0.2), TRUE
else:
    raise SystemExit(f"unknown case {case!r}")
S, St = F.Strategy, F
opts = {
    "S0": S((St.ClosedLoopFit(10, quantization=True), St.SmoothReplay())),
    "S1": S((St.SpectralStart(), St.ClosedLoopFit(10, quantization=True), St.SmoothReplay())),
    "S2": S((St.SpectralStart(), St.SmoothReplay())),
    "S4": S((St.SpectralStart(), St.ClosedLoopFit(10), St.SmoothReplay())),
    "S5": S.default(),
    "S6": S.default(observer_steps=15, retry=False),
    "S7": S.default(closed_loop_steps=10, retry=False),
    "S9": S.default(closed_loop_steps=10),  # a closed loop first, the retry without it
    "S8": S.default(exact=False),
}[strat]
t = time.perf_counter()
res = F.fit([log], p0, strategy=opts, progress=sys.stderr)
report(res, truth, f"case {case} {strat} ({time.perf_counter() - t:.0f} s)")
