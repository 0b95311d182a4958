"""The simulator's accuracy on random excitations at the robot's limits (docs/performance.md, "Accuracy").

Each excitation is drawn from ``mrhs_jax.ExcitationSpace.at_limits()`` (seeds 0..N-1: short
platform moves reversing often and antenna oscillations of 2-5 Hz, both at 0.8-1.0 of their
acceleration bounds), plus the project's own designed excitations
(benchmarks/results/design_*_reference.csv). The independent model (tests/support/numpy_model.py:
exact stick-slip located by events, DOP853 at rtol 1e-11, the same quantised controllers; at
rtol 1e-9 it decided a marginal breakaway the other way on one draw, and the table gives its
own difference from the 1e-11 run)
runs each; mrhs_jax at its default settings runs

- the closed loop (its own controllers; the encoder sequences must agree count for count),
- the closed loop with the exact angles fed back (both models without quantisation),
- the replay of the independent run's applied voltages (the fit's open-loop path),

and the table gives Gamma_c's RMS error (mN m, the moment balance, as the FT sensor reads
it) and the largest position error of p_b, h_b, p_t, h_t (mm) for each. Bounds (the
accuracy issue): 0.005 mN m and 0.005 mm.

    python3 benchmarks/trials/accuracy_limits.py [--n 20] [--substeps N] [--out benchmarks/results/accuracy_limits]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "support"))

import reference_cache  # noqa: E402
from accuracy_support import GAMMA_C_RMS, POSITION_MAX, compare, within  # noqa: E402
from numpy_model import NumpyMRHS  # noqa: E402

import mrhs_jax as mj  # noqa: E402

DESIGNS = sorted((ROOT / "benchmarks" / "results").glob("design*_reference.csv"))


REFERENCE_RTOL = 1e-11  # DOP853's; atol = rtol * 1e-3


class _Run:
    """An independent run's outputs as attributes (to compare two of its runs)."""

    def __init__(self, o):
        self.__dict__.update(o)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=20, help="random excitations (seeds 0..n-1)")
    ap.add_argument("--substeps", type=int, default=None, help="solver steps per period (default: the solver's own)")
    ap.add_argument("--no-designs", action="store_true", help="leave out the designed excitations")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "accuracy_limits"))
    a = ap.parse_args(argv)
    mj.enable_compilation_cache()
    p = mj.default_params()
    space = mj.ExcitationSpace.at_limits()
    cases = [(f"random {s}", space.sample(p, s)) for s in range(a.n)]
    if not a.no_designs:
        cases += [(f"design {f.stem}", mj.Excitation(mj.read_reference_csv(p, f), -1, {"file": f.name})) for f in DESIGNS]
    kw = {} if a.substeps is None else {"substeps": a.substeps}
    rows = []
    t_start = time.time()
    for i, (name, ex) in enumerate(cases):
        ref = ex.reference
        args = (np.asarray(ref.t), np.asarray(ref.theta_w), np.asarray(ref.theta_a))
        o = reference_cache.run(NumpyMRHS(p), "simulate_exact", *args, rtol=REFERENCE_RTOL, atol=REFERENCE_RTOL * 1e-3)
        # the reference's own check: at rtol 1e-9 it can decide a marginal breakaway the other way
        o_loose = reference_cache.run(NumpyMRHS(p), "simulate_exact", *args, rtol=1e-9, atol=1e-12)
        ref_self = compare(_Run(o_loose), o, p)
        closed = compare(mj.simulate(p, ref, **kw), o, p)
        # (the replay's encoder readings are not fed back: a reading that differs is no divergence)
        replay = compare(mj.simulate(p, ref, voltages=(o["V_w"], o["V_a"]), **kw), o, p, quantised=False)
        # the closed loop with the exact angles fed back (both models): no count to flip
        o_c = reference_cache.run(NumpyMRHS(p, quantization=False), "simulate_exact", *args, rtol=REFERENCE_RTOL, atol=REFERENCE_RTOL * 1e-3)
        continuous = compare(mj.simulate(p, ref, quantization=False, **kw), o_c, p, quantised=False)
        use = {k: round(float(v), 3) for k, v in mj.MotionLimits().usage(p, ref).items()}
        row = {"case": name, "events": len(o["events"]), "usage": use, "closed_loop": closed, "replay": replay,
               "closed_loop_unquantised": continuous, "reference_at_rtol_1e-9": ref_self, "description": ex.description}
        rows.append(row)
        ok = all(within(c) for c in (closed, replay, continuous))
        fl = closed["count_flip"]
        print(f"[{i + 1}/{len(cases)} {time.time() - t_start:.0f} s] {name}: {len(o['events'])} events; closed loop "
              f"Gamma_c {closed['gamma_c_rms_mNm']:.5f} mN m RMS, positions {closed['position_max_mm']:.5f} mm"
              + ("" if fl is None else f" (before a count flip of {fl['channel']} at {fl['t_s']:.2f} s, {fl['boundary_distance_counts']:.1e} "
                                       f"counts from the boundary, angle error {fl['angle_error_counts']:.1e} counts)")
              + f"; unquantised {continuous['gamma_c_rms_mNm']:.5f} mN m, {continuous['position_max_mm']:.5f} mm"
              + f"; replay {replay['gamma_c_rms_mNm']:.5f} mN m, {replay['position_max_mm']:.5f} mm {'ok' if ok else 'MISS'}"
              + f"; the reference at rtol 1e-9: {ref_self['gamma_c_rms_mNm']:.5f} mN m, {ref_self['position_max_mm']:.5f} mm"
              + ("" if ref_self["count_flip"] is None else f" (a count flip at {ref_self['count_flip']['t_s']:.2f} s)"), flush=True)
    loops = ("closed_loop", "closed_loop_unquantised", "replay")
    summary = {"n_cases": len(rows), "substeps": a.substeps or mj.default_substeps(p.n_modes),
               "closed_loop_count_flips": [{"case": r["case"], **r["closed_loop"]["count_flip"]} for r in rows if r["closed_loop"]["count_flip"]],
               **{f"worst_{lp}": {k: max(r[lp][k] for r in rows) for k in ("gamma_c_rms_mNm", "position_max_mm")} for lp in loops},
               **{f"within_bounds_{lp}": sum(within(r[lp]) for r in rows) for lp in loops},
               "date": time.strftime("%Y-%m-%d"), "wall_s": round(time.time() - t_start, 1)}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"summary": summary, "cases": rows}, indent=1))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
