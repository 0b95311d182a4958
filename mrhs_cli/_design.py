"""``mrhs design`` (an excitation for identification) and ``mrhs shape`` (a vibration-free move)."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from ._common import (
    UsageError,
    add_params,
    check_plot,
    check_writable,
    load_cli_params,
    nonnegative_int,
    positive_float,
    positive_int,
    real_in,
    seconds,
    write_csv,
    write_json,
)


def _limits(args):
    from mrhs_jax import MotionLimits

    return MotionLimits(speed_fraction=args.speed_fraction, platform_acceleration=args.platform_acceleration,
                        antenna_acceleration=args.antenna_acceleration, platform_travel=args.platform_travel,
                        antenna_range=math.radians(args.antenna_range))


def _reference_columns(ref):
    return {"t": (np.asarray(ref.t), "s"), "p_b": (np.asarray(ref.p_b), "m"), "theta_a": (np.degrees(np.asarray(ref.theta_a)), "deg")}


def cmd_design(args) -> int:
    import identification as idn
    from mrhs_jax import with_n_modes

    p = load_cli_params(args)
    out = check_writable(args.out)
    report = Path(args.report) if args.report else None
    if report is not None and report.exists() and not report.is_dir():
        raise UsageError(f"--report {report}: exists and is not a directory")
    if not 0 < args.rest < args.duration:
        raise UsageError(f"--rest {args.rest} s must be positive and shorter than --duration {args.duration} s")
    # the names as the fit takes them (resolved once, twice-named and non-fittable refused)
    names = idn.check_free(args.free.split(","), "--free") if args.free is not None else list(idn.DESIGN_FREE)
    if args.worst_of and args.criterion != "worst":
        raise UsageError("--worst-of names the parameters of --criterion worst; give --criterion worst, or leave --worst-of out")
    exc = idn.MultisineExcitation(duration=args.duration, rest=args.rest)
    loop = idn.SimOptions(loop="closed" if args.loop == "closed-loop" else "replay", friction=args.friction, quantization=None)
    if args.criterion == "worst":
        of = idn.check_free(args.worst_of.split(","), "--worst-of") if args.worst_of else [n for n in idn.WorstDetermined().of if n in names]
        missing = [n for n in of if n not in names]
        if missing or not of:
            raise UsageError(f"--worst-of: {missing or 'nothing'} not among the designed parameters (--free) {names}")
        criterion = idn.WorstDetermined(of=tuple(of))
    else:
        criterion = idn.DOptimal()
    lim = _limits(args)
    p_opt = with_n_modes(p, args.design_modes)
    t0 = time.perf_counter()
    print(f"designing a {args.duration:g} s experiment ({exc.n_coefficients} coefficients, {args.starts} starts x {args.steps} steps, "
          f"{args.design_modes} mode(s), {args.loop} information with {args.friction} friction"
          f"{' and quantised encoders' if loop.quantised else ''}, {criterion.describe()}; "
          f"progress as {criterion.label}) for {', '.join(names)}", flush=True)
    res = idn.design_experiment(p_opt, names, excitation=exc, limits=lim, loop=loop, criterion=criterion, starts=args.starts, steps=args.steps,
                                learning_rate=args.learning_rate, seed=args.seed, progress=sys.stdout)
    ref = exc.reference(p, res.coefficients, lim)
    F_d = idn.fisher_information(p, ref, res.names, loop=loop)
    F_p = idn.fisher_information(p, idn.paper_like_reference(p, args.duration), res.names, loop=loop)
    se_d, se_p = idn.predicted_stderr(F_d, res.names), idn.predicted_stderr(F_p, res.names)
    write_csv(out, _reference_columns(ref), [
        f"mrhs-jax designed excitation ({criterion.describe()})",
        f"parameters: {', '.join(res.names)}; duration {args.duration:g} s, rest {args.rest:g} s; params: {', '.join(args.params) if args.params else 'defaults'}",
    ])
    print(f"\nlog det F: design {np.linalg.slogdet(F_d)[1]:.3f}, paper-like {np.linalg.slogdet(F_p)[1]:.3f} "
          f"({p.n_modes} modes; {time.perf_counter() - t0:.0f} s)")
    print(f"{'parameter':<20} {'design [%]':>12} {'paper-like [%]':>15} {'ratio':>8}   predicted relative standard errors")
    for n in res.names:
        print(f"{n:<20} {100 * se_d[n]:>12.4g} {100 * se_p[n]:>15.4g} {se_p[n] / se_d[n]:>8.3g}")
    for n, how in res.bounded_elsewhere.items():
        print(f"{n:<20} not seen by a smooth design: bounded by the {how}")
    cc = res.convergence
    print(f"convergence check ({args.design_modes} mode(s)): at {cc['fine_substeps']} instead of {cc['substeps']} steps per period the predicted "
          f"standard errors change by up to {100 * cc['largest_stderr_change']:.3g}% ({cc['of']}; tolerance {100 * cc['tolerance']:g}%): "
          + ("passed" if cc["passed"] else "FAILED"))
    if not cc["passed"]:
        print("warning: the design's simulation step is too coarse for this excitation: its predicted standard errors move with the "
              f"step (up to {100 * cc['largest_stderr_change']:.3g}% for {cc['of']}); evaluate it with more steps per period before relying on it")
    print(f"reference -> {out} (mrhs simulate --reference {out})")
    if report is not None:
        report.mkdir(parents=True, exist_ok=True)
        write_json(report / "design.json", dict(
            names=res.names, coefficients=res.coefficients, log_det_design=float(np.linalg.slogdet(F_d)[1]),
            log_det_paper_like=float(np.linalg.slogdet(F_p)[1]), stderr_design=se_d, stderr_paper_like=se_p,
            information_design=F_d, information_paper_like=F_p, limits_usage={k: float(v) for k, v in lim.usage(p, ref).items()},
            criterion=args.criterion, criterion_value=res.value, friction=args.friction, history=res.history, convergence=res.convergence, bounded_elsewhere=res.bounded_elsewhere, n_modes_design=args.design_modes, n_modes_evaluated=p.n_modes))
        _plot_design(ref, idn.paper_like_reference(p, args.duration), se_d, se_p, res.names, report / "design.png")
        print(f"report -> {report}/design.json, design.png")
    return 0


def _plot_design(ref, paper, se_d, se_p, names, path):
    from mrhs_jax.toolkit import pyplot as _plt, save_figure

    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    for r, lab in ((ref, "design"), (paper, "paper-like")):
        ax[0].plot(np.asarray(r.t), np.asarray(r.p_b) * 1e3, label=lab)
        ax[1].plot(np.asarray(r.t), np.degrees(np.asarray(r.theta_a)), label=lab)
    ax[0].set_ylabel("p_b* [mm]")
    ax[1].set_ylabel("theta_a* [deg]")
    x = np.arange(len(names))
    ax[2].bar(x - 0.2, [100 * se_d[n] for n in names], 0.4, label="design")
    ax[2].bar(x + 0.2, [100 * se_p[n] for n in names], 0.4, label="paper-like")
    ax[2].set_yscale("log")
    ax[2].set_xticks(x, [n.replace("_motor", "") for n in names], rotation=30, fontsize=7)
    ax[2].set_ylabel("predicted standard error [%]")
    for a in ax:
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    ax[0].set_xlabel("t [s]")
    ax[1].set_xlabel("t [s]")
    save_figure(fig, path)


def _say_if_not_better(history, rows) -> None:
    """Warnings where the optimisation took no step, and where another reference leaves
    less vibration in the check than the shaped one (by the objective's measure: the sum
    of the squared RMS of w(L) and Gamma_c, each relative to the quintic's)."""
    if len(history) < 2 or not history[-1] < history[0]:
        print("warning: no Levenberg-Marquardt step lowered the objective: the shaped reference is the quintic "
              "(docs/design.md, \"Moves\")")
    q = rows["quintic"]
    score = {name: (d["w_tip_rms"] / q["w_tip_rms"]) ** 2 + (d["gamma_c_rms"] / q["gamma_c_rms"]) ** 2 for name, d in rows.items()}
    best = min(score, key=score.get)
    if best != "shaped" and score[best] < score["shaped"]:
        print(f"warning: the {best} reference leaves less vibration than the shaped one in the check "
              f"((w/w_quintic)^2 + (Gamma/Gamma_quintic)^2: {score[best]:.3g} against {score['shaped']:.3g})")


def _say_moving_after(p, move, rows) -> None:
    """One warning, a line per reference after which a motor still slips (its loop hunting):
    the vibration after the move is then the lurches', not the reference's."""
    import mrhs_jax as mj

    end = move.duration + move.settle
    lines = []
    for name, d in rows.items():
        for motor, dt in mj.moving_after_move(d, move, p).items():
            at = d["last_slip_s"][motor]
            when = "still slips when the run ends" if at >= end - p.Ts - 1e-9 else f"last slips at t = {at:.2f} s"
            lines.append(f"  {name}: the {motor} motor {when}, {dt:.2f} s after the move")
    if lines:
        print("warning: a motor still slips after the move: its position loop keeps correcting about the target (stick-slip "
              "lurches larger than its dead band), and those lurches, not the reference, set the vibration after the move "
              "(docs/design.md, \"Moves\")")
        print("\n".join(lines))


def cmd_shape(args) -> int:
    import mrhs_jax as mj

    p = load_cli_params(args)
    out = check_writable(args.out)
    if args.json:
        check_writable(args.json, "--json", inputs=[args.out])
    if args.plot:
        check_plot(args.plot, "--plot", inputs=[args.out, args.json])
    try:
        move = mj.Move(theta_0=math.radians(args.theta0), theta_1=math.radians(args.theta1), dp=args.dp, duration=args.duration,
                       settle=args.settle)
    except mj.ShapingError as exc:
        raise UsageError(str(exc)) from None
    t0 = time.perf_counter()
    loop = mj.SimOptions(friction="exact", quantization=True) if args.loop == "exact" else mj.SimOptions(friction="smooth", quantization=False)
    try:
        basis = mj.ShapedMoveBasis(antenna=mj.ChannelBasis(n_modes=args.antenna_modes),
                                   platform=mj.ChannelBasis(n_modes=0, n_slow=args.platform_terms))
    except mj.ShapingError as exc:
        raise UsageError(str(exc)) from None
    model = p if args.design_modes is None else mj.with_n_modes(p, args.design_modes)
    print(f"optimising {basis.n_coefficients(move)} coefficients through the closed loop ({model.n_modes} modes, "
          f"{'exact stick-slip, quantised encoders' if args.loop == 'exact' else 'smooth friction, unquantised encoders'})", flush=True)
    sm = mj.shape_move(model, move, limits=_limits(args), basis=basis, loop=loop, steps=args.steps, progress=sys.stdout)
    ref = mj.shaped_reference(p, move, sm.coefficients, basis)
    try:
        mj.check_motion_limits(p, ref, _limits(args), "the shaped reference")
    except mj.ShapingError as exc:  # the limits are a penalty in the optimisation: a slight excess is said, not hidden
        print(f"warning: {exc}")
    refs = {"quintic": mj.quintic_move(p, move), "shaped": ref}
    for name, kind in (("ZV", mj.zv_shaper), ("ZVD", mj.zvd_shaper)):
        try:
            refs[name] = mj.shaped_quintic(p, move, mj.first_mode_shaper(p, kind))
        except mj.ShapingError as exc:
            print(f"{name}: {exc}")
    rows, runs = {}, {}
    for name, r in refs.items():
        d = mj.residual_vibration(p, r, move, friction="exact", quantization=True)
        runs[name] = d.pop("run")
        rows[name] = d
    write_csv(out, _reference_columns(ref), [
        "mrhs-jax vibration-free move (reference optimised through the closed loop)",
        f"move: theta_a {args.theta0:g} -> {args.theta1:g} deg, platform {args.dp:g} m in {args.duration:g} s; then at rest {args.settle:g} s",
    ])
    print(f"\nresidual vibration over the {args.settle:g} s after the move ({p.n_modes} modes, exact stick-slip, quantised encoders; "
          f"{time.perf_counter() - t0:.0f} s)")
    print(f"{'reference':<10} {'w(L) RMS [mm]':>14} {'Gamma_c RMS [mN m]':>19}")
    for name, d in rows.items():
        print(f"{name:<10} {1e3 * d['w_tip_rms']:>14.4g} {1e3 * d['gamma_c_rms']:>19.4g}")
    q, s = rows["quintic"], rows["shaped"]
    print(f"shaped against quintic: w(L) {q['w_tip_rms'] / s['w_tip_rms']:.3g}x lower, Gamma_c {q['gamma_c_rms'] / s['gamma_c_rms']:.3g}x lower")
    check = mj.residual_vibration_convergence(p, ref, move, rows["shaped"], rows["quintic"])
    print(f"convergence check: at {check['fine_substeps']} instead of {check['substeps']} steps per period the shaped reference's residual changes by "
          f"{100 * check['largest_change']:.3g}% of the quintic's (tolerance {100 * check['tolerance']:g}%): " + ("passed" if check["passed"] else "FAILED"))
    if not check["passed"]:
        print("warning: the simulation step is too coarse to resolve the shaped move's residual vibration: it changes with the step "
              f"by {100 * check['largest_change']:.3g}% of the quintic's")
    _say_if_not_better(sm.history, rows)
    _say_moving_after(p, move, rows)
    print(f"reference -> {out} (mrhs simulate --reference {out})")
    if args.json:
        write_json(args.json, dict(move=vars(move), residual=rows, coefficients=sm.coefficients, history=sm.history, convergence=check,
                                   limits_usage=sm.limits_usage, optimised_loop=dict(loop=args.loop, n_modes=model.n_modes, before=sm.before, after=sm.after)))
    if args.plot:
        from mrhs_jax.toolkit import pyplot as _plt, save_figure

        plt = _plt()
        fig, ax = plt.subplots(1, 3, figsize=(15, 4))
        for name, run in runs.items():
            t = np.asarray(run.t)
            ax[0].plot(t, np.degrees(np.asarray(run.theta_a_ref)), lw=0.8, label=name)
            ax[1].plot(t, 1e3 * np.asarray(run.w_tip), lw=0.8, label=name)
            ax[2].plot(t, 1e3 * np.asarray(run.gamma_c_balance), lw=0.8, label=name)
        for a, lab in zip(ax, ("theta_a* [deg]", "w(L) [mm]", "Gamma_c [mN m]")):
            a.axvline(move.duration, color="k", lw=0.5)
            a.set_ylabel(lab)
            a.set_xlabel("t [s]")
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
        save_figure(fig, args.plot)
        print(f"figures -> {args.plot}")
    return 0


def _add_limits(sp) -> None:
    g = sp.add_argument_group("motion limits")
    g.add_argument("--speed-fraction", type=real_in(0.0, 1.0, low_open=True), default=0.5, help="of each motor's top speed A V_sat / B (default 0.5)")
    g.add_argument("--platform-acceleration", type=real_in(0.0, 100.0, low_open=True, unit="m/s^2"), default=1.0, help="m/s^2 (default 1)")
    g.add_argument("--antenna-acceleration", type=real_in(0.0, 1e4, low_open=True, unit="rad/s^2"), default=50.0, help="rad/s^2 (default 50)")
    g.add_argument("--platform-travel", type=real_in(0.0, 50.0, low_open=True, unit="m"), default=0.3, help="|p_b - p_b(0)| bound, m (default 0.3)")
    g.add_argument("--antenna-range", type=real_in(0.0, 180.0, low_open=True, unit="deg"), default=30.0, help="|theta_a| bound, deg (default 30)")


def add_commands(sub) -> None:
    sp = sub.add_parser("design", help="design an excitation for identification (D-optimal or minimax), reference CSV and predicted standard errors")
    add_params(sp)
    sp.add_argument("--duration", type=seconds, default=10.0, help="experiment duration, s (default 10, as the paper-like preset)")
    sp.add_argument("--rest", type=real_in(0.0, 1e4, unit="s"), default=3.0, help="rest at the end for the ring-down, s (default 3)")
    sp.add_argument("--free", metavar="NAMES", help="comma-separated parameters to design for (default: EI, rho, the motors' A and B, the wheel's V_f^K)")
    sp.add_argument("--loop", choices=["replay", "closed-loop"], default="replay",
                    help="information of the replay of the applied voltages (what the fit uses; default) or of the closed loop")
    sp.add_argument("--friction", choices=["smooth", "exact"], default="smooth",
                    help="friction law of the simulation differentiated: smooth (default) or exact stick-slip with quantised encoders "
                         "(slower; predicts the fitted standard errors where motors stick)")
    sp.add_argument("--criterion", choices=["d-optimal", "worst"], default="d-optimal",
                    help="log det of the Fisher information (default), or the largest predicted variance of --worst-of (minimax)")
    sp.add_argument("--worst-of", metavar="NAMES", help="with --criterion worst: the parameters whose worst variance is minimised "
                    "(default: EI, rho, the motors' A and B)")
    sp.add_argument("--design-modes", type=positive_int, default=1, help="modes of the model optimised (default 1; the result is evaluated with --params)")
    sp.add_argument("--starts", type=positive_int, default=3, help="random starts of the optimisation")
    sp.add_argument("--steps", type=positive_int, default=30, help="Adam steps per start")
    sp.add_argument("--learning-rate", type=positive_float, default=0.1, help="Adam's learning rate on the coefficients")
    sp.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the random starts")
    _add_limits(sp)
    sp.add_argument("--out", required=True, help="reference CSV (t [s], p_b [m], theta_a [deg])")
    sp.add_argument("--report", metavar="DIR", help="design.json and design.png")
    sp.set_defaults(func=cmd_design)

    sp = sub.add_parser("shape", help="a vibration-free move optimised through the closed loop, against the quintic and ZV/ZVD shapers")
    add_params(sp)
    sp.add_argument("--theta0", type=real_in(-180.0, 180.0, unit="deg"), default=0.0, help="antenna start, deg")
    sp.add_argument("--theta1", type=real_in(-180.0, 180.0, unit="deg"), default=0.0, help="antenna end, deg")
    sp.add_argument("--dp", type=real_in(-50.0, 50.0, unit="m"), default=0.0, help="platform displacement, m")
    sp.add_argument("--duration", type=seconds, required=True, help="move duration T, s")
    sp.add_argument("--settle", type=seconds, default=2.0, help="window after the move for the residual vibration, s (default 2)")
    sp.add_argument("--loop", choices=["exact", "smooth"], default="exact",
                    help="the loop differentiated: exact stick-slip and quantised encoders, as checked (default), or the smooth surrogate")
    sp.add_argument("--design-modes", type=positive_int, default=None, help="modes of the model optimised (default: those of --params, the paper's 4)")
    sp.add_argument("--antenna-modes", type=nonnegative_int, default=2, help="rod modes whose frequencies the antenna's correction oscillates at (default 2)")
    sp.add_argument("--platform-terms", type=nonnegative_int, default=6, help="slow windowed terms cos(k pi t / T) of the platform's correction (default 6)")
    sp.add_argument("--steps", type=positive_int, default=8, help="Levenberg-Marquardt steps at most (default 8)")
    _add_limits(sp)
    sp.add_argument("--out", required=True, help="reference CSV (t [s], p_b [m], theta_a [deg])")
    sp.add_argument("--plot", metavar="PNG", help="before/after figure")
    sp.add_argument("--json", metavar="FILE", help="residual vibration and coefficients as JSON")
    sp.set_defaults(func=cmd_shape)
