"""The designed excitation against the paper-like experiment, predicted and fitted
(docs/design.md, "Experiments").

1. identification.design_experiment with a one-mode model (default settings of
   `mrhs design`, fewer steps), the result evaluated with the paper's model (4 modes).
2. Predicted relative standard errors (Fisher information of the replay) of the design
   and of the paper-like preset of the same duration.
3. Synthetic logs of both (exact stick-slip, quantised encoders, the default sensors),
   several seeds, each fitted by identification.fit with the design's parameters free,
   started +5% off; the fitted standard errors and (estimate - truth) / stderr.

    python3 benchmarks/bench_design.py [--criterion d-optimal|worst] [--start-from design.json] [--steps 12] [--starts 2]
                                       [--seeds 1 2] [--out benchmarks/results/design.json]

`--criterion worst` (identification.WorstDetermined of EI, rho and the motors' A and B)
minimises the largest predicted variance of the parameters the target is about;
`--start-from` takes the first start's coefficients from an earlier result file.
`--refit RESULT.json` skips the design: it predicts again (the file's friction law, today's
`SimOptions(loop="replay", quantization=None)`) and fits again the logs of the design in that file and of the
paper-like experiment with today's fit, and rewrites the file's predictions, fits and
summary (its design is kept).

    python3 benchmarks/bench_design.py --refit benchmarks/results/design_minimax_exact.json --seeds 1 2
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import identification as idn
import mrhs_jax as mj

CORE = ("antenna.EI", "antenna.rho", "wheel_motor.A", "wheel_motor.B", "antenna_motor.A", "antenna_motor.B")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--criterion", choices=("d-optimal", "worst"), default="d-optimal")
    ap.add_argument("--friction", choices=("smooth", "exact"), default="smooth", help="the law of the information optimised")
    ap.add_argument("--start-from", default=None, help="a result JSON of this script: its coefficients start the first start")
    ap.add_argument("--learning-rate", type=float, default=0.1)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--starts", type=int, default=2)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default=None, help="default benchmarks/results/design.json, or the --refit file")
    ap.add_argument("--refit", default=None, metavar="RESULT.json", help="no design: fit the logs of this result's design again")
    ap.add_argument("--csv", default="benchmarks/results/design_reference.csv")
    args = ap.parse_args(argv)
    mj.enable_compilation_cache()
    out = Path(args.out or args.refit or "benchmarks/results/design.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    p4 = mj.default_params()
    p1 = mj.with_n_modes(p4, 1)
    exc = idn.MultisineExcitation()
    names = list(idn.DESIGN_FREE)
    if args.refit:
        result = json.loads(Path(args.refit).read_text())
        if result["names"] != names:
            sys.exit(f"{args.refit}: designed for {result['names']}, not today's DESIGN_FREE {names}")
        ref_d = exc.reference(p4, np.asarray(result["coefficients"]))
        ref_p = idn.paper_like_reference(p4, exc.duration)
        loop = idn.SimOptions(loop="replay", friction=result["friction"], quantization=None)
        result.update(_predictions(p4, {"design": ref_d, "paper-like": ref_p}, names, loop), quantised=loop.quantised)
        result["fits"] = []
        result["refit"] = dict(seeds=args.seeds, by="benchmarks/bench_design.py --refit", date=time.strftime("%Y-%m-%d"))
        return _fit_and_summarise(result, out, p4, names, ref_d, ref_p, args.seeds)
    t0 = time.perf_counter()
    criterion = idn.WorstDetermined(of=CORE) if args.criterion == "worst" else idn.DOptimal()
    initial = np.asarray(json.loads(Path(args.start_from).read_text())["coefficients"]) if args.start_from else None
    loop = idn.SimOptions(loop="replay", friction=args.friction, quantization=None)
    des = idn.design_experiment(p1, names, excitation=exc, loop=loop, criterion=criterion, starts=args.starts, steps=args.steps,
                                learning_rate=args.learning_rate, initial=initial, progress=sys.stdout)
    t_design = time.perf_counter() - t0
    ref_d = exc.reference(p4, des.coefficients)
    ref_p = idn.paper_like_reference(p4, exc.duration)
    Path(args.csv).write_text("# designed excitation (benchmarks/bench_design.py)\nt [s],p_b [m],theta_a [deg]\n" + "\n".join(
        f"{t:.6f},{p:.10g},{np.degrees(a):.10g}" for t, p, a in zip(np.asarray(ref_d.t), np.asarray(ref_d.p_b), np.asarray(ref_d.theta_a))) + "\n")
    result = dict(design_s=t_design, criterion=args.criterion, friction=args.friction, quantised=loop.quantised, start_from=args.start_from, learning_rate=args.learning_rate,
                  steps=args.steps, starts=args.starts, coefficients=des.coefficients.tolist(), history=des.history,
                  limits_usage=des.limits_usage, names=names, **_predictions(p4, {"design": ref_d, "paper-like": ref_p}, names, loop), fits=[])

    out.write_text(json.dumps(result, indent=2, default=float))
    print(json.dumps(result["predicted_stderr"], indent=1), flush=True)
    _fit_and_summarise(result, out, p4, names, ref_d, ref_p, args.seeds)


def _predictions(p4, refs, names, loop) -> dict:
    """log det F and the predicted relative standard errors of each experiment in `refs`."""
    F = {k: idn.fisher_information(p4, ref, names, loop=loop) for k, ref in refs.items()}
    return dict(log_det={k: float(np.linalg.slogdet(v)[1]) for k, v in F.items()},
                predicted_stderr={k: idn.predicted_stderr(v, names) for k, v in F.items()})


def _fit_and_summarise(result, out, p4, names, ref_d, ref_p, seeds):
    """Synthetic logs of the design and the paper-like experiment per seed, each fitted
    from +5%; the fits and the summary written into `result` and saved to `out`."""

    def save():
        out.write_text(json.dumps(result, indent=2, default=float))

    truth = {n: float(mj.get_value(p4, n)) for n in names}
    start = p4
    for n in names:
        start = mj.set_value(start, n, 1.05 * truth[n])
    for seed in seeds:
        for label, ref in (("design", ref_d), ("paper-like", ref_p)):
            log = idn.synthesize(p4, ref, seed=seed, label=f"{label} seed {seed}")
            t1 = time.perf_counter()
            fr = idn.fit([log], start, free=names)
            row = dict(experiment=label, seed=seed, elapsed_s=time.perf_counter() - t1, reduced_chi2=float(fr.reduced_chi2),
                       misfit_passed=bool(fr.misfit.get("passed", True)), friction=fr.friction,
                       paths=sorted({s["path"] for s in fr.stages if s["ran"]}), params={})
            for i, n in enumerate(fr.names):
                v, se = float(fr.values[i]), float(fr.stderr[i])
                row["params"][n] = dict(value=v, stderr=se, rel_stderr=se / truth[n], rel_error=(v - truth[n]) / truth[n],
                                        z=(v - truth[n]) / se if se > 0 else None)
            result["fits"].append(row)
            print(json.dumps(row), flush=True)
            save()
    # the summary: worst-determined of the core parameters, fitted and predicted
    summ = {}
    for label in ("design", "paper-like"):
        fits = [f for f in result["fits"] if f["experiment"] == label]
        rel = {n: float(np.mean([f["params"][n]["rel_stderr"] for f in fits])) for n in CORE}
        summ[label] = dict(mean_rel_stderr=rel, worst=max(rel, key=rel.get), worst_value=max(rel.values()),
                           max_abs_z=float(max(abs(f["params"][n]["z"]) for f in fits for n in names)),
                           predicted_worst=max(result["predicted_stderr"][label][n] for n in CORE))
    summ["worst_ratio_fitted"] = summ["paper-like"]["worst_value"] / summ["design"]["worst_value"]
    summ["worst_ratio_predicted"] = summ["paper-like"]["predicted_worst"] / summ["design"]["predicted_worst"]
    result["summary"] = summ
    save()
    print(json.dumps(summ, indent=1))


if __name__ == "__main__":
    main()
