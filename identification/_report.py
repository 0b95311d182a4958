"""Fit reports: JSON, a Markdown summary, and figures (trajectories, residuals, correlations)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import mrhs_jax as mj
from mrhs_jax import SPEC
from mrhs_jax.toolkit import MODEL_OPTIONS, unit_of

from ._data import REPORT_UNITS
from ._log import ExperimentLog
from ._residuals import SimOptions, _weigh_jit, simulate_log


def params_from_meta(log: ExperimentLog):
    """The parameters recorded in a synthetic log's metadata, or None."""
    raw = log.meta.get("params")
    if not raw:
        return None
    from mrhs_jax.toolkit import unique_keys

    from ._log import LogError

    where = f"{log.path}: metadata '# params:'"
    try:
        rec = json.loads(raw, object_pairs_hook=unique_keys(where, LogError))
    except json.JSONDecodeError as exc:
        raise LogError(f"{where}: not valid JSON ({exc}): the record of the parameters that made this synthetic log is cut or edited") from None
    if not isinstance(rec, dict):
        raise LogError(f"{where}: must be a JSON object {{name: value}}, got {type(rec).__name__}")
    tables: dict = {}
    for k, v in rec.items():
        if k in SPEC:
            sec, name = k.split(".")
            tables.setdefault(sec, {})[name] = v
        elif k in MODEL_OPTIONS:
            tables.setdefault("model", {})[k] = v
    try:
        return mj.load_params(tables)
    except mj.ParameterError as exc:
        raise LogError(f"{where}: {exc}") from None


def _fmt(x):
    return "inf" if not np.isfinite(x) else f"{x:.6g}"


def markdown(result, reference, ref_label: str, logs, validation=None) -> str:
    js = result.to_json(reference)
    lines = [
        "# mrhs-jax fit report",
        "",
        f"Logs: {', '.join(lg.path for lg in logs)}" + (" (SYNTHETIC)" if any(lg.synthetic for lg in logs) else ""),
        f"Method: {result.method}; converged: {result.converged}; iterations: {result.iterations}; "
        f"loss {result.initial_loss:.6g} -> {result.loss:.6g}; reduced chi^2 {result.reduced_chi2:.4g}; {result.elapsed_s:.1f} s",
        "",
        f"## Parameters (reference: {ref_label})",
        "",
        "| parameter | estimate | std. error | unit | initial | reference | rel. error | (est - ref) / s.e. |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n, e in js["parameters"].items():
        rel = e.get("relative_error")
        z = e.get("error_in_stderr")
        se = _fmt(e["stderr"]) if "upper_95" not in e else ("< " + _fmt(e["upper_95"]) + " (95%, one-sided)" if e["upper_95"] is not None else "at its bound")
        lines.append(f"| {n} | {_fmt(e['value'])} | {se} | {e['unit']} | {_fmt(e['initial'])} | {_fmt(e.get('reference', np.nan))} | "
                     f"{'' if rel is None else f'{rel:+.3%}'} | {'' if z is None else f'{z:+.2f}'} |")
    if any(e["terms"] for e in result.rig):
        from ._rig import term_line

        lines += ["", "## The rig's terms (per log; identification/_rig.py)", "", "| log | term | estimate |", "|---|---|---|"]
        for e in result.rig:
            for n, t in e["terms"].items():
                lines.append(f"| {e['log']} | rig.{n} | {term_line(n, t).split(' = ', 1)[1]} |")
            reg = e.get("registration", {})
            if reg.get("terms"):
                lines.append(f"| {e['log']} | registration against the encoders | " + "; ".join(
                    term_line(n, t).split(' = ', 1)[1] + f" ({n})" for n, t in reg["terms"].items()) + " |")
    lines += ["", "## Per-channel RMSE (paper's units; FT offset and the rig's terms removed)", "", "| log | channel | RMSE | noise level | samples |",
              "|---|---|---|---|---|"]
    for row in js["rmse"] + (validation or []):
        for c, v in row.items():
            if c == "log":
                continue
            lines.append(f"| {row['log']} | {c} | {v['rmse']:.4g} {v['unit']} | {v['noise']:.3g} {v['unit']} | {v['samples']} |")
    if result.profiles:
        lines += ["", "## Profile scans (exact stick-slip; the loss is piecewise constant in V_f^S)", "",
                  "| parameter | estimate | 1-sigma interval | scanned |", "|---|---|---|---|"]
        for n, prof in result.profiles.items():
            lo, hi = prof["interval"]
            lines.append(f"| {n} | {prof['value']:.5g} | {'unbounded' if lo is None else f'{lo:.5g}'} .. {'unbounded' if hi is None else f'{hi:.5g}'} | "
                         f"{min(prof['grid']):.4g} .. {max(prof['grid']):.4g} |")
    mf = result.misfit
    if mf:
        verdict = "within the noise" if mf["passed"] else "**MISSES: beyond what the noise allows**"
        lines += ["", "## Misfit test", "", f"Reduced chi-square {mf['reduced_chi2']:.4g} over {mf['n_residuals']} residuals; bound "
                  f"1 + 3 sqrt(2/N) = {mf['bound']:.4g}: {verdict}."]
        if mf["channels"]:
            lines += ["", "| log | channel | reduced chi-square | bound | samples |", "|---|---|---|---|---|"]
            lines += [f"| {e['log']} | {e['channel']} | {e['chi2']:.4g} | {e['bound']:.4g} | {e['n']} |" for e in mf["channels"]]
    cc = result.convergence
    if cc:
        verdict = "passed" if cc["passed"] else "**FAILED: the simulation's step is too coarse for these logs**"
        lines += ["", "## Convergence check", "", f"At the estimates, {cc['fine_substeps']} instead of {cc['substeps']} solver steps per "
                  f"control period: loss {cc['loss']:.6g} -> {cc['fine_loss']:.6g} ({cc['loss_change']:+.3g}; tolerance {cc['loss_tolerance']:g}), "
                  f"estimates within {cc['largest_shift_in_stderr']:.3g} standard errors (tolerance {cc['shift_tolerance']:g}): {verdict}.", "",
                  "| parameter | predicted shift | in standard errors |", "|---|---|---|"]
        for n, v in cc["shifts"].items():
            k = "" if v["in_stderr"] is None else f"{v['in_stderr']:+.3f}"
            lines.append(f"| {n} | {v['shift']:.3g} | {k} |")
    if result.stages:
        lines += ["", "## Stages", "", "| path | stage | ran | loss | seconds | note |", "|---|---|---|---|---|---|"]
        for s in result.stages:
            lines.append(f"| {s['path']} | {s['stage']} | {'yes' if s['ran'] else 'skipped'} | {s.get('loss', ''):{'.6g' if 'loss' in s else ''}} | "
                         f"{s.get('seconds', 0.0):.1f} | {s.get('what', s.get('why', ''))} |")
    if result.unidentifiable:
        lines += ["", "## Identifiability", ""] + [f"- {u}" for u in result.unidentifiable]
    if result.warnings:
        lines += ["", "## Warnings", ""] + [f"- {u}" for u in result.warnings]
    if result.notes:
        lines += ["", "## Notes", ""] + [f"- {u}" for u in result.notes]
    sv = np.asarray(result.singular_values)
    lines += ["", f"Singular values of the scaled sensitivity Jacobian (relative): {', '.join(f'{x:.2e}' for x in sv / sv[0])}", ""]
    return "\n".join(lines) + "\n"


def plot_fit(result, logs, options: SimOptions, outdir: Path):
    """trajectories_N.png (simulated against logged), residuals_N.png, correlation.png."""
    from mrhs_jax.toolkit import pyplot as _plt, plot_simulation, save_figure

    plt = _plt()
    files = []
    for k, lg in enumerate(logs):
        sim, d = simulate_log(result.params, lg, options)
        meas = {}
        for c in ("p_b", "h_b", "theta_a", "gamma_c", "p_t", "h_t"):
            if c in lg.data:
                t, x = lg.channel(c)
                if c == "gamma_c" and c in d.channels:
                    # show the log with its fitted offset removed (the channel's samples: the padding left out)
                    ch = d.channels[c]
                    m = np.asarray(ch.mask) > 0
                    i0, w = np.asarray(ch.i0)[m], np.asarray(ch.w)[m]
                    g = np.asarray(sim.gamma_c_balance)
                    x = x - np.mean(np.asarray(ch.y)[m] - ((1 - w) * g[i0] + w * g[i0 + 1]))
                meas["gamma_c_balance" if c == "gamma_c" else c] = (t, x)
        files.append(plot_simulation(sim, outdir / f"trajectories_{k}.png", measured=meas, title=f"fitted model against {Path(lg.path).name}"))
        chans = list(d.channels)
        fig, ax = plt.subplots(len(chans), 1, figsize=(11, 1.8 * len(chans)), sharex=True)
        ax = np.atleast_1d(ax)
        r = _weigh_jit(sim, d.channels)  # the residuals of the simulation above (not a second run)
        for a, c in zip(ax, chans):
            ch = d.channels[c]
            m = np.asarray(ch.mask) > 0  # the channel's samples, the padding left out
            i0, w = np.asarray(ch.i0)[m], np.asarray(ch.w)[m]
            tf = np.asarray(sim.t)
            t = (1 - w) * tf[i0] + w * tf[i0 + 1]
            u, f = REPORT_UNITS[c]
            a.plot(t, np.asarray(r[c])[m] * ch.sigma * f, ".", ms=1.5)
            a.axhline(0, color="k", lw=0.5)
            a.set_ylabel(f"{c} [{u}]", fontsize=8)
            a.grid(alpha=0.3)
        ax[-1].set_xlabel("t [s]")
        fig.suptitle(f"residuals (simulation - log), {Path(lg.path).name}")
        files.append(save_figure(fig, outdir / f"residuals_{k}.png"))
    fig, a = plt.subplots(figsize=(6.5, 5.5))
    C = np.nan_to_num(np.asarray(result.correlation))
    im = a.imshow(C, vmin=-1, vmax=1, cmap="RdBu_r")
    a.set_xticks(range(len(result.names)), result.names, rotation=60, ha="right", fontsize=7)
    a.set_yticks(range(len(result.names)), result.names, fontsize=7)
    fig.colorbar(im, ax=a, label="correlation")
    a.set_title("parameter correlations (Gauss-Newton)")
    files.append(save_figure(fig, outdir / "correlation.png"))
    if result.profiles:
        fig, ax = plt.subplots(1, len(result.profiles), figsize=(5.5 * len(result.profiles), 3.8), squeeze=False)
        for a, (n, prof) in zip(ax[0], result.profiles.items()):
            g, L = np.asarray(prof["grid"]), np.asarray(prof["loss"])
            a.semilogy(g, L - L.min() + 1e-2, ".-", lw=0.8)
            a.axhline(0.5 * max(result.reduced_chi2, 1.0), color="k", lw=0.6, ls="--", label="1 sigma")
            a.axvline(prof["value"], color="C3", lw=0.8, label="estimate")
            a.set_xlabel(f"{n} [{unit_of(n)}]")
            a.set_ylabel("loss - min (+0.01)")
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
        fig.suptitle("profile scans of the static friction levels (exact stick-slip replay)")
        files.append(save_figure(fig, outdir / "profiles.png"))
    return files


def write_report(result, logs, options, outdir, reference, ref_label, validation=None, plots=True):
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "report.md").write_text(markdown(result, reference, ref_label, logs, validation))
    files = [outdir / "report.md"]
    if plots:
        files += plot_fit(result, logs, options, outdir)
    return files

