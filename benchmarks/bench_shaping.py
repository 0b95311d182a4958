"""Vibration-free moves against the anchors (docs/design.md, "Moves").

For each move of MOVES: the quintic reference of the presets, the ZV and ZVD shapers on
the model's first mode applied to it (ending at the same time T), and the reference of
mrhs_jax.shape_move (default: optimised through the paper's loop, n_modes = 4, exact
stick-slip friction, quantised encoders; `--loop smooth`: the smooth surrogate with
n_modes = 2), all checked with the paper's loop: residual vibration = RMS of w(L) and of
Gamma_c over the 2 s after T.

    python3 benchmarks/bench_shaping.py [--steps 8] [--loop exact|smooth] [--out benchmarks/results/shaping.json]
                                        [--moves 4,5] [--wheel-dead-band COUNTS]

`--wheel-dead-band`: the wheel controller's dead band e_min in encoder counts (Table II: 1),
for the what-if of docs/design.md (a controller setting, not the robot of Table II).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

import mrhs_jax as mj

D = math.radians
MOVES = [
    mj.Move(theta_0=0.0, theta_1=D(20), duration=1.0),
    mj.Move(theta_0=0.0, theta_1=D(10), duration=0.6),
    mj.Move(theta_0=D(-15), theta_1=D(15), duration=1.5),
    mj.Move(dp=0.10, duration=1.5),
    mj.Move(theta_0=0.0, theta_1=D(20), dp=0.05, duration=1.2),
]
RMS = ("w_tip_rms", "gamma_c_rms")
HORIZON = 3.5  # s: the longest move (1.5 s) and its 2 s window; one compiled program for all


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--loop", choices=("exact", "smooth"), default="exact")
    ap.add_argument("--out", default="benchmarks/results/shaping.json")
    ap.add_argument("--plot", default="benchmarks/results/shaping.png")
    ap.add_argument("--moves", default=None, help="comma-separated move numbers (1-based; default all)")
    ap.add_argument("--wheel-dead-band", type=float, default=None, metavar="COUNTS")
    args = ap.parse_args(argv)
    p4 = mj.default_params()
    if args.wheel_dead_band is not None:
        p4 = p4.replace(**{"wheel_control.e_min": args.wheel_dead_band * float(p4.wheel_motor.rad_per_count)})
    moves = MOVES if args.moves is None else [MOVES[int(k) - 1] for k in args.moves.split(",")]
    model, loop = (p4, mj.SimOptions(friction="exact", quantization=True)) if args.loop == "exact" else (mj.with_n_modes(p4, 2), mj.SimOptions(friction="smooth", quantization=False))
    basis = mj.ShapedMoveBasis()
    rows = []
    runs = []
    for mv in moves:
        t0 = time.perf_counter()
        sm = mj.shape_move(model, mv, basis=basis, loop=loop, steps=args.steps, horizon=HORIZON, progress=sys.stdout)
        t_opt = time.perf_counter() - t0
        refs = {
            "quintic": mj.quintic_move(p4, mv, HORIZON),
            "ZV": mj.shaped_quintic(p4, mv, mj.first_mode_shaper(p4, mj.zv_shaper), HORIZON),
            "ZVD": mj.shaped_quintic(p4, mv, mj.first_mode_shaper(p4, mj.zvd_shaper), HORIZON),
            "shaped": mj.shaped_reference(p4, mv, sm.coefficients, basis, horizon=HORIZON),
        }
        res = {}
        for name, ref in refs.items():
            r = mj.residual_vibration(p4, ref, mv, friction="exact", quantization=True)
            runs.append((mv, name, r.pop("run")))
            res[name] = r
        q = res["quintic"]
        row = dict(move=dict(theta_0_deg=math.degrees(mv.theta_0), theta_1_deg=math.degrees(mv.theta_1), dp_m=mv.dp, T_s=mv.duration),
                   optimise_s=t_opt, optimised_loop=dict(loop=args.loop, n_modes=model.n_modes, before=sm.before, after=sm.after), limits_usage=sm.limits_usage,
                   exact_n4=res,
                   ratio_quintic_over_shaped={k: q[k] / res["shaped"][k] for k in RMS},
                   ratio_zvd_over_shaped={k: res["ZVD"][k] / res["shaped"][k] for k in RMS},
                   moving_after_move_s={name: mj.moving_after_move(r, mv, p4) for name, r in res.items()})
        rows.append(row)
        print(json.dumps(row), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(dict(horizon_s=HORIZON, steps=args.steps, loop=args.loop,
                                              wheel_dead_band_counts=float(p4.wheel_control.e_min / p4.wheel_motor.rad_per_count),
                                              basis={ch: dict(n_envelope=b.n_envelope, n_modes=b.n_modes, n_slow=b.n_slow)
                                                     for ch, b in (("antenna", basis.antenna), ("platform", basis.platform))},
                                              rows=rows), indent=2))
    try:
        from mrhs_jax._plotting import _plt, save_figure

        plt = _plt()
        fig, ax = plt.subplots(len(moves), 2, figsize=(13, 2.6 * len(moves)), squeeze=False)
        for i, mv in enumerate(moves):
            for mv2, name, run in runs:
                if mv2 is not mv:
                    continue
                t = np.asarray(run.t)
                ax[i, 0].plot(t, np.asarray(run.w_tip) * 1e3, lw=0.8, label=name)
                ax[i, 1].plot(t, np.asarray(run.gamma_c_balance) * 1e3, lw=0.8, label=name)
            for a, lab in zip(ax[i], ("w(L) [mm]", "Gamma_c [mN m]")):
                a.axvline(mv.duration, color="k", lw=0.5)
                a.set_ylabel(lab)
                a.grid(alpha=0.3)
            ax[i, 0].set_title(f"move {MOVES.index(mv) + 1}: theta_a {math.degrees(mv.theta_0):g} -> {math.degrees(mv.theta_1):g} deg, dp {mv.dp:g} m, T {mv.duration:g} s", fontsize=8)
            ax[i, 0].legend(fontsize=7)
        ax[-1, 0].set_xlabel("t [s]")
        ax[-1, 1].set_xlabel("t [s]")
        save_figure(fig, args.plot)
    except Exception as exc:  # figures optional
        print("no figure:", exc)


if __name__ == "__main__":
    main()
