"""The fit on experiments the project did not design, on rods and rigs as a lab has them.

    python3 benchmarks/trials/unseen.py [--n 40] [--first 0] [--seed 9000] [--json FILE] [--table FILE]

Log i (seed S + i, ``numpy.random.default_rng``) is drawn as a lab's experiment that no one
here chose, and made by the independent NumPy/SciPy model of the tests
(tests/support/numpy_model.py through tests/support/independent_log.py: exact stick-slip located by events,
DOP853 at rtol 1e-9):

- the excitation: ``mrhs_jax.ExcitationSpace()`` (one to three platform moves of random
  distance, direction and profile; the antenna on a multisine or a chirp of 0.1-2 Hz and
  3-20 deg, or held; a final rest of 0-3 s, none in 20% of the draws; 5-12 s long);
- the truth: each of Tables II-III's nine fitted parameters 5-15% off, random signs;
- the rod: 4 to 8 modes, one damping ratio for all of them uniform in 0-2%;
- the rig (tests/support/independent_log.py's RigEffects): the FT sensor's and the motion
  capture's clocks 0-30 ms late, the motion capture's frame 0-5 mm off in x and z and
  0-1 deg rotated (random signs), the FT sensor drifting 0-0.5 mN m over the log, 0-5% of
  the FT and motion-capture samples dropped, the motion capture at 120 Hz starting
  0-8 ms after the first tick.

Each log is fitted as ``mrhs fit LOG`` fits it (``identification.fit`` with its defaults,
from Tables II-III at n = 4 modes), each fit in a fresh process (the compiled programs of
many fits in one process exhaust LLVM's memory: benchmarks/trials/robustness.py). A fit is

- **recovered** when the misfit test passed and every estimate is within 1% of its truth
  (the friction levels within 5%, or reported unbounded) and within 3 standard errors, the
  damping ratio within 0.1% of damping (or its one-sided bound above the truth);
- **flagged** when it is not recovered and the fit said so (the misfit test failed, or a
  warning: the registration's advice, the convergence check, estimates beyond the precision
  the criteria ask, identification/_uncertainty.py precision_warning);
- **silent** otherwise: the failure this trial exists to find.

`--json` is rewritten after every fit (and read back: a run continues where one stopped);
`--table` gets the summary (docs/identification.md quotes it).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "support"))

NINE = ("antenna.EI", "antenna.rho", "wheel_motor.A", "wheel_motor.B", "wheel_motor.VfS", "wheel_motor.VfK",
        "antenna_motor.A", "antenna_motor.B", "antenna_motor.VfS")
FRICTION = ("wheel_motor.VfS", "wheel_motor.VfK", "antenna_motor.VfS")
ZETA_ABS = 1e-3
DEG = math.pi / 180


def draw(seed: int) -> dict:
    """The i-th experiment's truth, rod and rig (JSON-ready)."""
    rng = np.random.default_rng(seed)
    factors = {n: float(1 + rng.choice([-1, 1]) * rng.uniform(0.05, 0.15)) for n in NINE}
    rig = {"mocap_delay": float(rng.uniform(0, 0.03)), "ft_delay": float(rng.uniform(0, 0.03)),
           "mocap_offset": [float(rng.choice([-1, 1]) * rng.uniform(0, 0.005)), float(rng.choice([-1, 1]) * rng.uniform(0, 0.005))],
           "mocap_rotation": float(rng.choice([-1, 1]) * rng.uniform(0, 1.0) * DEG), "ft_drift": float(rng.choice([-1, 1]) * rng.uniform(0, 5e-4)),
           "mocap_phase": float(rng.uniform(0, 1 / 120))}
    return {"seed": seed, "factors": factors, "n_modes": int(rng.integers(4, 9)), "zeta": float(rng.uniform(0, 0.02)),
            "drop": float(rng.uniform(0, 0.05)), "excitation_seed": int(rng.integers(2**31)), "rig": rig}


def make_log(d: dict):
    import jax.numpy as jnp
    from independent_log import RigEffects, independent_log

    import identification as idn
    import mrhs_jax as mj

    table = mj.default_params()
    truth = mj.default_params(n_modes=d["n_modes"])
    for n, f in d["factors"].items():
        truth = mj.set_value(truth, n, float(mj.get_value(table, n)) * f)
    truth = truth.replace(**{"antenna.zeta": jnp.full(d["n_modes"], d["zeta"])})
    exc = mj.ExcitationSpace().sample(truth, d["excitation_seed"])
    r = d["rig"]
    rig = RigEffects(mocap_delay=r["mocap_delay"], ft_delay=r["ft_delay"], mocap_offset=tuple(r["mocap_offset"]),
                     mocap_rotation=r["mocap_rotation"], ft_drift=r["ft_drift"], mocap_phase=r["mocap_phase"])
    sensors = idn.SensorModel(ft_drop=d["drop"], mocap_drop=d["drop"])
    log = independent_log(truth, exc.reference, seed=d["seed"], sensors=sensors, rig=rig)
    return log, truth, exc.description


def judge(res, truth) -> dict:
    """The criteria of the module docstring, per parameter and overall."""
    import mrhs_jax as mj

    rows, ok = {}, True
    for n, v, se in zip(res.names, res.values, res.stderr):
        t = float(np.asarray(mj.get_value(truth, n)).flat[0])
        v, se = float(v), float(se)
        if n == "antenna.zeta":
            if n in res.bounds:
                good = res.bounds[n]["upper_95"] is not None and t <= res.bounds[n]["upper_95"]
            else:
                good = abs(v - t) < ZETA_ABS and abs(v - t) < 3 * se
            rows[n] = {"value": v, "truth": t, "stderr": se, "ok": bool(good)}
        else:
            pct = 100 * (v / t - 1)
            k = abs(v - t) / se if se > 0 else math.inf
            if n in FRICTION and not math.isfinite(se):
                good = True  # reported unbounded
            else:
                good = abs(pct) < (5 if n in FRICTION else 1) and k < 3
            rows[n] = {"value": v, "truth": t, "error_pct": pct, "error_in_stderr": k if math.isfinite(k) else None, "stderr": se, "ok": bool(good)}
        ok &= rows[n]["ok"]
    passed = bool(res.misfit.get("passed", False))
    flagged = (not passed) or bool(res.warnings)
    verdict = "recovered" if ok and passed else ("flagged" if flagged else "silent")
    return {"parameters": rows, "misfit_passed": passed, "reduced_chi2": float(res.reduced_chi2), "verdict": verdict,
            "warnings": list(res.warnings), "estimates_ok": bool(ok)}


def one(seed: int) -> dict:
    """Make and fit one log (in a fresh process)."""
    import identification as idn
    import mrhs_jax as mj

    d = draw(seed)
    t0 = time.perf_counter()
    log, truth, desc = make_log(d)
    t_make = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = idn.fit([log], mj.default_params())
    out = {**d, "excitation": desc, "duration_s": float(log.t[-1] - log.t[0]), "make_s": t_make, "fit_s": time.perf_counter() - t0,
           **judge(res, truth), "rig_estimates": res.rig, "stages": [{k: v for k, v in s.items() if k in ("path", "stage", "ran", "seconds")} for s in res.stages]}
    return out


def table(results: list) -> str:
    n = len(results)
    by = {v: sum(r["verdict"] == v for r in results) for v in ("recovered", "flagged", "silent")}
    fit_s = np.array([r["fit_s"] for r in results]) if results else np.zeros(1)
    lines = [f"{n} logs: {by['recovered']} recovered ({100 * by['recovered'] / max(n, 1):.0f}%), {by['flagged']} flagged, {by['silent']} silent; "
             f"fit time median {np.median(fit_s):.0f} s, 90th percentile {np.percentile(fit_s, 90):.0f} s", "",
             "| seed | s | modes | zeta % | rest | verdict | reduced chi2 | worst (name, % off, se) | advice |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        bad = [(k, v) for k, v in r["parameters"].items() if not v["ok"]]
        worst = "; ".join(f"{k} {v.get('error_pct', float('nan')):+.2f}% {v.get('error_in_stderr') or float('nan'):.1f}" for k, v in bad[:3]) or "-"
        advice = ", ".join(sorted({w.split('--rig default,')[1].split()[0] for w in r["warnings"] if "--rig default," in w})) or "-"
        rest = r["excitation"].get("rest_s", "?")
        lines.append(f"| {r['seed']} | {r['duration_s']:.1f} | {r['n_modes']} | {100 * r['zeta']:.2f} | {rest} | {r['verdict']} | "
                     f"{r['reduced_chi2']:.3f} | {worst} | {advice} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--seed", type=int, default=9000)
    ap.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "unseen.json"))
    ap.add_argument("--table", default=str(ROOT / "benchmarks" / "results" / "unseen.txt"))
    a = ap.parse_args(argv)
    path = Path(a.json)
    done = json.loads(path.read_text())["logs"] if path.exists() else []
    have = {r["seed"] for r in done}
    ctx = multiprocessing.get_context("spawn")
    for i in range(a.first, a.first + a.n):
        seed = a.seed + i
        if seed in have:
            continue
        t = time.perf_counter()
        with ctx.Pool(1) as pool:
            r = pool.apply(one, (seed,))
        done.append(r)
        done.sort(key=lambda x: x["seed"])
        path.write_text(json.dumps({"command": " ".join(["python3 benchmarks/trials/unseen.py"] + (argv or sys.argv[1:])),
                                    "date": time.strftime("%Y-%m-%d"), "logs": done}, indent=1, default=float))
        Path(a.table).write_text(table(done))
        print(f"[{time.perf_counter() - t:6.1f} s] seed {seed}: {r['verdict']} (reduced chi-square {r['reduced_chi2']:.3f}, fit {r['fit_s']:.0f} s)", flush=True)
    print(table(done))


if __name__ == "__main__":
    main()
