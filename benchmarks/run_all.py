"""Run every benchmark and collect the results in benchmarks/results/ (not tests: timings only).

    python3 benchmarks/run_all.py [--quick]
"""

import argparse
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a few minutes)")
    a = ap.parse_args()
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    jobs = [
        ["bench_simulate.py", "--json", str(out / "simulate.json")] + (["--duration", "4"] if a.quick else []),
        ["bench_batch.py", "--json", str(out / "batch.json")] + (["--sizes", "1,16,256", "--duration", "4"] if a.quick else []),
        ["bench_batch.py", "--cpu-devices", "0", "--json", str(out / "batch_all_cores.json")]
        + (["--sizes", "1,16,256", "--duration", "4"] if a.quick else ["--sizes", "1,256,1024"]),
        ["bench_gradient.py", "--repeat", "5", "--json", str(out / "gradient.json")] + (["--duration", "4"] if a.quick else []),
        ["bench_fit.py", "--json", str(out / "fit.json")],
        ["bench_fit.py", "--no-exact-stage", "--no-scipy", "--json", str(out / "fit_smooth_only.json")],
    ]
    rc = 0
    for j in jobs:
        print(f"== {' '.join(j)}", flush=True)
        rc |= subprocess.call([sys.executable, str(HERE / j[0])] + j[1:])
    return rc


if __name__ == "__main__":
    sys.exit(main())
