"""Fit trials of docs/identification.md (not tests: a few minutes each).

    python3 benchmarks/trials/run.py CASE STRATEGY     (from the repository root)

CASE: A (shipped log, +25% start), B (shipped log, mixed +-25% start), C (a log made from
parameters moved 5-10% with random signs, seed 11, fitted from Tables II-III), D (20%, seed 12).
STRATEGY: S0 (closed loop with quantised encoders, then replay; no spectral start),
S1 (S0 with the spectral start of EI), S2 (spectral start, replay only),
S4 (spectral start, unquantised stage 1, replay), S5 (the default since session 4: spectral
start, stage 2a, the replay corrected towards the logged encoder angles, 8 steps, then
stage 3; a flagged result retried with 10 closed-loop steps first), S6 (no stage 1, 15 steps
of stage 2a, no retry), S7 (stage 1, stage 2a, no retry), S8 (S5 without stage 3: smooth
friction only), S9 (session 3's default: stage 1 first, a flagged result retried as S6).
Every strategy but S8 ends with stage 3 (the exact stick-slip replay, V_f^S by profile scans).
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
opts = {
    "S0": F.FitOptions(spectral_init=False, stage1_steps=10, stage1_quantization=True, feedback_steps=0, retry=False),
    "S1": F.FitOptions(stage1_steps=10, stage1_quantization=True, feedback_steps=0, retry=False),
    "S2": F.FitOptions(stage1_steps=0, feedback_steps=0, retry=False),
    "S4": F.FitOptions(stage1_steps=10, feedback_steps=0, retry=False),
    "S5": F.FitOptions(),
    "S6": F.FitOptions(stage1_steps=0, feedback_steps=15, retry=False),
    "S7": F.FitOptions(stage1_steps=10, retry=False),
    "S9": F.FitOptions(stage1_steps=10),  # session 3's default: stage 1 first, the retry without it
    "S8": F.FitOptions(exact_polish=False),
}[strat]
t = time.perf_counter()
res = F.fit([log], p0, options=opts, progress=sys.stderr)
report(res, truth, f"case {case} {strat} ({time.perf_counter() - t:.0f} s)")
