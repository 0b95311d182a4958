"""``mrhs synth`` and ``mrhs fit``: synthetic experiments and the fit of logs."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from ._common import (
    UsageError,
    add_params,
    check_out_dir,
    check_writable,
    experiment_control,
    nonnegative_int,
    positive_int,
    provenance,
    seconds,
    write_json,
)


def _sensor_model(text):
    """``--sensors`` JSON as a SensorModel: known names, finite values >= 0, fractions <= 1."""
    import math

    from identification import SensorModel

    from mrhs_jax.toolkit import unique_keys

    try:
        ov = json.loads(text, object_pairs_hook=unique_keys("--sensors", UsageError))
    except json.JSONDecodeError as exc:
        raise UsageError(f"--sensors: not valid JSON ({exc}); write e.g. '{{\"ft_noise\": 2e-4}}'") from None
    known = {f.name for f in dataclasses.fields(SensorModel)}
    if not isinstance(ov, dict):
        raise UsageError(f"--sensors: must be a JSON object {{name: value}} with names of identification.SensorModel ({', '.join(sorted(known))})")
    for k, v in ov.items():
        if k not in known:
            raise UsageError(f"--sensors: unknown name {k!r}; known: {', '.join(sorted(known))}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise UsageError(f"--sensors: {k} must be a finite number >= 0, got {v!r}")
        if k.endswith("_drop") and v >= 1:
            raise UsageError(f"--sensors: {k} is a fraction of samples dropped, in [0, 1), got {v!r}")
        if k == "mocap_rate" and v == 0:
            raise UsageError("--sensors: mocap_rate must be positive (Hz)")
    from identification import FitError

    try:
        return SensorModel(**ov)
    except FitError as exc:
        raise UsageError(f"--sensors: {exc}") from None


def cmd_synth(args) -> int:
    import mrhs_jax as mj
    from identification import write_log
    from identification import SensorModel, synthesize
    from mrhs_jax.toolkit import unit_of
    from mrhs_jax import read_reference_csv
    from mrhs_jax.toolkit import PRESETS, preset

    from ._model import check_reference_options

    check_reference_options(args)
    check_writable(args.out, inputs=[*(args.params or []), args.reference])
    sensors = _sensor_model(args.sensors) if args.sensors else SensorModel()
    p0 = mj.load_params(*(args.params or []))
    p = experiment_control(args, p0)
    ref = read_reference_csv(p, args.reference) if args.reference else preset(p, args.preset, args.duration)
    label = f"{'reference ' + args.reference if args.reference else 'preset ' + args.preset}; params: {', '.join(args.params) if args.params else 'defaults (Tables II, III)'}"
    before = mj.control_record(p0)
    changed = {k: v for k, v in mj.control_record(p).items() if v != before[k]}
    if changed:
        label += "; controller constants changed for this experiment: " + ", ".join(f"{k} = {v:g} {unit_of(k)}" for k, v in changed.items())
    log = synthesize(p, ref, seed=args.seed, sensors=sensors, friction=args.friction, label=label)
    prov = provenance(args.params)
    log.meta["mrhs_jax_version"] = prov["mrhs_jax_version"]
    if prov["params_files"]:
        log.meta["params_files"] = json.dumps(prov["params_files"])
    if not args.reference and PRESETS[args.preset].get("fit"):
        log.meta["fit"] = PRESETS[args.preset]["fit"]
        log.comments.insert(0, "This log is marked for the exact stick-slip stage of mrhs fit only (a breakaway test: the smooth friction law creeps where the robot sticks).")
    write_log(args.out, log, params=p)
    print(f"synthetic log ({float(ref.t[-1] - ref.t[0]):.2f} s, seed {args.seed}, {args.friction} friction) -> {args.out}")
    return 0


def check_init(init, base, free, path):
    """`--init` gives start values of the fitted parameters and nothing else: a model
    option, a controller constant or a held parameter that it changes is refused (the
    README: held values come from --params, controller constants from a log's
    '# control:' line), not applied without a word."""
    import numpy as np

    from mrhs_jax import SPEC
    from mrhs_jax.toolkit import MODEL_OPTIONS, control_names, get_file_value, unit_of

    for k in MODEL_OPTIONS:
        if getattr(init, k) != getattr(base, k):
            raise UsageError(f"--init {path}: changes model.{k} ({getattr(base, k)!r} -> {getattr(init, k)!r}); the model's options come "
                             "from --params, --init gives start values of the fitted parameters")
    fitted = set(free) | ({"antenna.E"} if "antenna.EI" in free else set())
    for key in SPEC:
        a, b = np.asarray(get_file_value(init, key), dtype=float), np.asarray(get_file_value(base, key), dtype=float)
        if key in fitted or np.array_equal(a, b):
            continue
        what = ("a controller constant, set per experiment (a log's '# control:' line, or --params)" if key in control_names()
                else f"not fitted (--free: {', '.join(free)}); held values come from --params")
        raise UsageError(f"--init {path}: sets {key} = {np.array2string(a, precision=6) if a.ndim else f'{float(a):g}'} {unit_of(key)}, "
                         f"which is {what}")
    return init


def strategy_from_args(args):
    """The :class:`identification.Strategy` that the command-line options ask for."""
    from identification import Strategy

    spectral = not args.no_spectral_init
    if args.loop == "replay":
        return Strategy.replay(spectral=spectral)
    if args.loop == "closed":
        return Strategy.closed_loop(spectral=spectral)
    return Strategy.default(closed_loop_steps=args.closed_loop_steps, spectral=spectral, exact=not args.no_exact_stage,
                            retry=not args.no_retry, rescan=not args.no_rescan)


# the rig's terms (identification.RigModel's fields; tests/test_rig.py checks they agree):
# named here so that the parser is built without importing the packages
RIG_TERMS = ("ft_drift", "ft_delay", "mocap_delay", "mocap_offset", "mocap_rotation")


def rig_model(text: str):
    """argparse type of --rig: a :class:`identification.RigModel` (default, none, all, or terms)."""
    import argparse

    from identification import RigModel

    try:
        return RigModel.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def cmd_fit(args) -> int:
    import mrhs_jax as mj
    from identification import DEFAULT_FREE, Progress, SimOptions, fit
    from identification.toolkit import lacks_voltages, prepare
    from identification import check_free
    from identification import read_log
    from identification.toolkit import MEASURED
    from identification.toolkit import params_from_meta, write_report
    from identification.toolkit import channel_rmse

    inputs = [*(args.params or []), *args.logs, *(args.exact_only or []), *(args.validate or []), args.init]
    check_writable(args.out, inputs=inputs)
    if args.report:
        if Path(args.report).resolve() == Path(args.out).resolve():
            raise UsageError(f"--report {args.report}: is --out's file; give a folder for the report")
        check_out_dir(args.report, "--report", inputs=inputs)
        check_writable(Path(args.report) / "fit.json", "--report", inputs=inputs)
    # the names are checked before any log is read or any simulation compiled
    free = check_free(",".join(args.free).split(",")) if args.free else list(DEFAULT_FREE)
    channels = args.channels.split(",") if args.channels is not None else None
    if channels is not None:
        bad = [c for c in channels if c.strip() not in MEASURED]
        if bad or not channels:
            raise UsageError(f"--channels: {', '.join(map(repr, bad)) or 'none given'}: not a measured channel; known: {', '.join(MEASURED)}")
        if len(set(channels)) != len(channels):
            raise UsageError("--channels: a channel is named twice")
        channels = [c.strip() for c in channels]
    seen = {}
    for f, role in [(f, "LOG") for f in args.logs] + [(f, "--exact-only") for f in (args.exact_only or [])]:
        key = Path(f).resolve()
        if key in seen:
            raise UsageError(f"{f}: given twice (as {seen[key]} and as {role}); give each log once")
        seen[key] = role
    base = mj.load_params(*(args.params or []))
    logs = [read_log(f, base) for f in args.logs]
    exact_only = [read_log(f, base) for f in (args.exact_only or [])]
    vlogs = [read_log(f, base) for f in (args.validate or [])]  # read (and checked) before the fit, not after it
    logs += exact_only
    init = check_init(mj.load_params(*(args.params or []), args.init), base, free, args.init) if args.init else base
    truth = params_from_meta(logs[0]) if logs[0].synthetic else None  # read (and checked) before the fit, not after it
    strategy = strategy_from_args(args)
    if args.loop == "auto" and any(lacks_voltages(lg, base.Ts) for lg in logs):
        from identification import Strategy

        strategy = Strategy.closed_loop(spectral=not args.no_spectral_init)
    progress = None if args.quiet else Progress(sys.stderr)
    from identification import Rescan, Retry

    retry, rescan = strategy.fallback(Retry), strategy.fallback(Rescan)
    print(f"fitting {len(free)} parameters ({', '.join(free)}) to {len(logs)} log(s) by {args.method}; stages: "
          f"{', '.join(s.name for s in strategy.stages)}" + (f" (retry: {', '.join(s.name for s in retry.stages)})" if retry else "")
          + (f" (then {rescan.cycle.name} where no log has a ring-down)" if rescan else ""),
          file=sys.stderr)
    from identification import ConvergenceCheck

    res = fit(logs, init, free=free, method=args.method, strategy=strategy, max_steps=args.max_steps, starts=args.starts, exact_only=exact_only,
              channels=channels, progress=progress, sim=SimOptions(substeps=args.substeps),
              convergence=None if args.no_convergence_check else ConvergenceCheck(), rig=args.rig,
              extend=None if args.extend == "none" else args.extend)
    reference, ref_label = (truth, "the parameters that made the synthetic log") if truth is not None else (base, "the model parameters (Tables II and III unless overridden)")
    out = res.to_json(reference)
    out["provenance"] = provenance(args.params, init=args.init)
    out["logs"] = [lg.path for lg in logs]
    out["synthetic_logs"] = [lg.synthetic for lg in logs]
    validation = None
    if args.validate:
        vloop = "replay" if args.loop == "replay" else "closed"
        if progress is not None:
            progress.doing(f"validation: {vloop} simulation of {len(vlogs)} log(s) with the estimates")
        vdata = [prepare(v, res.params, channels=list(MEASURED), loop=vloop) for v in vlogs]
        # a validation log no longer than a fitted one reuses the fit's compiled simulation (padded to its shapes)
        fitted = [prepare(lg, res.params, channels=list(MEASURED), loop=vloop) for lg in logs]
        validation = channel_rmse(res.params, vdata, vlogs, SimOptions(loop=vloop, friction=res.friction), like=fitted)
        out["validation_rmse"] = validation
        # the replay of the validation logs' voltages: free of the closed loop's sensitivity (a
        # 0.03% change of the wheel's A moved the closed-loop p_b RMSE from 0.20 to 0.34 mm)
        with_v = [v for v in vlogs if lacks_voltages(v, base.Ts) is None]
        if with_v:
            rdata = [prepare(v, res.params, channels=list(MEASURED), loop="replay") for v in with_v]
            out["validation_replay_rmse"] = channel_rmse(res.params, rdata, with_v, SimOptions(loop="replay", friction=res.friction))
        if progress is not None:
            progress.doing(None)
    print(f"{'converged' if res.converged else 'NOT converged'} after {res.iterations} iterations, loss {res.initial_loss:.4g} -> {res.loss:.4g}, "
          f"{res.elapsed_s:.1f} s -> {args.out}")
    from identification.toolkit import bound_text
    from identification.toolkit import term_line

    for n, e in out["parameters"].items():
        rel = e.get("relative_error")
        if n in res.bounds:  # at a bound of physics: the one-sided bound, not "+- inf"
            print(f"  {bound_text(n, res.bounds[n], e['unit'])}")
            continue
        print(f"  {n:22s} {e['value']:12.6g} +- {e['stderr']:.3g} {e['unit']:9s}" + ("" if rel is None else f"  ({rel:+.2%} from reference)"))
    mf = res.misfit
    print(f"  misfit test: reduced chi-square {mf['reduced_chi2']:.4g} over {mf['n_residuals']} residuals, bound {mf['bound']:.4g}: "
          + ("within the noise" if mf["passed"] else "MISSES (" + (", ".join(f"{e['channel']} of {Path(e['log']).name} {e['chi2']:.3g}" for e in mf["channels"][:6])
                                                              or "no single channel") + ")"))
    cc = res.convergence
    if cc:
        print(f"  convergence check: at {cc['fine_substeps']} instead of {cc['substeps']} steps per period the loss changes by {cc['loss_change']:+.3g}, "
              f"the estimates by up to {cc['largest_shift_in_stderr']:.3g} standard errors: " + ("passed" if cc["passed"] else "FAILED (see the warning)"))
    for e in res.rig:
        if e["terms"]:
            print(f"  rig terms of {Path(e['log']).name}: " + "; ".join(term_line(n, t) for n, t in e["terms"].items()))
    for row in out["rmse"] + (validation or []):
        print(f"  RMSE {Path(row['log']).name}: " + ", ".join(f"{c} {v['rmse']:.3g} {v['unit']}" for c, v in row.items() if c != "log"))
    for row in out.get("validation_replay_rmse", []):
        print(f"  RMSE {Path(row['log']).name} (replay of its voltages): " + ", ".join(f"{c} {v['rmse']:.3g} {v['unit']}" for c, v in row.items() if c != "log"))
    for u in res.notes:  # information: what the fit did
        print(f"  {u}")
    for u in res.unidentifiable + res.warnings:  # the result may be wrong, or the user should act
        print(f"  warning: {u}")
    write_json(args.out, out)  # after the estimates are printed: a failure here loses nothing on screen
    if args.report:
        ropts = SimOptions(loop="replay" if args.loop == "replay" else "closed", friction=res.friction)
        if progress is not None:
            what = "report.md" if args.no_plots else f"report.md and the plots of {len(logs)} log(s)"
            progress.doing(f"report: {what} -> {args.report}")
        files = write_report(res, logs, ropts, args.report, reference, ref_label, validation, plots=not args.no_plots)
        if progress is not None:
            progress.doing(None)
        write_json(Path(args.report) / "fit.json", out)
        print(f"report -> {args.report} ({', '.join(Path(f).name for f in files)})")
    if progress is not None:
        progress.close()
    return 0


def add_commands(sub) -> None:
    sp = sub.add_parser("synth", help="synthetic experiment log through sensor models (labelled synthetic)")
    add_params(sp)
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--preset", default="paper-like", help="paper-like, validation, breakaway, ring, rest")
    g.add_argument("--reference", metavar="FILE", help="reference CSV: t [s], p_b [m] or theta_w [rad], theta_a [deg|rad]")
    sp.add_argument("--duration", type=seconds, default=None, help="duration in s (presets)")
    sp.add_argument("--control", metavar="JSON", help='controller constants of the experiment (recorded in the log), e.g. \'{"wheel_control.Vf_min": 0}\'; '
                    "a preset's own (breakaway: the wheel's minimum push off) apply first")
    sp.add_argument("--seed", type=nonnegative_int, required=True, help="seed of the sensor noise and dropped samples (recorded in the log)")
    sp.add_argument("--friction", choices=["smooth", "exact"], default="exact",
                    help="friction of the simulated robot (default exact stick-slip, as a robot behaves)")
    sp.add_argument("--sensors", metavar="JSON", help='sensor model overrides, e.g. \'{"ft_noise": 2e-4}\'')
    sp.add_argument("--out", required=True, help="log CSV (mrhs-log 1)")
    sp.set_defaults(func=cmd_synth)

    sp = sub.add_parser("fit", help="fit plant parameters to experiment logs")
    add_params(sp)
    sp.add_argument("logs", nargs="+", metavar="LOG", help="experiment logs (mrhs-log 1 CSV; several share the parameters)")
    sp.add_argument("--free", action="append", metavar="NAMES", help="comma-separated parameters to fit (default: EI, rho, both motors' A, B, VfS, wheel VfK, the rod's damping zeta)")
    sp.add_argument("--init", metavar="FILE", help="partial parameter file with the initial values of the fitted parameters (a model option, controller constant or held value there is refused: those come from --params)")
    sp.add_argument("--exact-only", action="append", metavar="LOG",
                    help="a log fitted only by the exact stick-slip stage (e.g. a breakaway test; logs marked '# fit: exact-only' are so by themselves)")
    sp.add_argument("--method", choices=["lm", "optimistix", "adam", "scipy"], default="lm",
                    help="the solver of every stage: lm: Levenberg-Marquardt from the host around the compiled residuals and Jacobian (default); optimistix: optimistix LM (a stage that holds parameters, the exact one, runs lm and says so); adam: optax Adam on the loss; scipy: SciPy least_squares (trf) on the same compiled programs")
    sp.add_argument("--loop", choices=["auto", "replay", "closed"], default="auto",
                    help="auto: the default strategy (the closed loop only without logged voltages); replay: SmoothReplay only; closed: ClosedLoopFit only")
    sp.add_argument("--channels", help="comma-separated channels to fit (default: all measured ones present)")
    sp.add_argument("--max-steps", type=positive_int, default=60, help="Levenberg-Marquardt steps at most per stage")
    sp.add_argument("--closed-loop-steps", "--stage1-steps", dest="closed_loop_steps", type=nonnegative_int, default=0,
                    help="ClosedLoopFit: Levenberg-Marquardt steps on the closed loop before ObserverReplay (default 0: none; a fit that misses is retried with 10)")
    sp.add_argument("--no-retry", action="store_true",
                    help="no further path when the fit misses by the misfit test (neither the retry nor the rescue by the exact law's observer)")
    sp.add_argument("--no-rescan", action="store_true", help="no CycleRescan of EI after the fit (logs without a ring-down)")
    sp.add_argument("--no-spectral-init", action="store_true", help="do not start EI from the rod's spectral line in a ring-down")
    sp.add_argument("--no-exact-stage", action="store_true",
                    help="SmoothReplay instead of ExactFrictionReplay (the replay with exact stick-slip friction, V_f^S by profile scans): smooth-friction estimates only")
    sp.add_argument("--starts", type=positive_int, default=1, help="multi-start: number of starting points")
    sp.add_argument("--substeps", type=positive_int, default=None,
                    help="solver steps per 10 ms control period (default: the solver's own, 8 with exact friction, 16 with smooth)")
    sp.add_argument("--no-convergence-check", action="store_true",
                    help="skip the check at the estimates with twice the steps per period (loss and estimates; a warning where they move)")
    sp.add_argument("--rig", type=rig_model, default=None, metavar="TERMS",
                    help="the rig's terms estimated per log: default (rig.ft_drift, rig.ft_delay, rig.mocap_offset, and rig.mocap_delay, "
                         "rig.mocap_rotation on a log whose registration against the encoders finds them), none (the FT offset alone), all, "
                         "or a comma-separated list kept as named, e.g. default,mocap_delay; terms: " + ", ".join("rig." + t for t in RIG_TERMS))
    sp.add_argument("--extend", choices=["none", "auto"], default="none",
                    help="auto: where the motion capture's registration against the encoders finds a delay, rotation or offset that a --rig list leaves out, "
                         "fit again with it and keep it where the likelihood ratio says so (default none: a warning names it)")
    sp.add_argument("--validate", nargs="+", metavar="LOG", help="logs to reproduce with the fitted parameters (RMSE reported)")
    sp.add_argument("--out", required=True, help="fit.json")
    sp.add_argument("--report", metavar="DIR", help="write report.md and figures here")
    sp.add_argument("--no-plots", action="store_true", help="report.md without the figures")
    sp.add_argument("--quiet", action="store_true", help="no progress lines (by default: a line at least every 3 s, with elapsed time)")
    sp.set_defaults(func=cmd_fit)
