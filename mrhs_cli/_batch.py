"""``mrhs sweep``, ``mrhs sensitivity`` and ``mrhs montecarlo``: batches of simulations.

A sweep spec is a small TOML file::

    preset = "paper-like"      # or reference = "ref.csv" (relative to the spec's folder)
    duration = 4.0             # s (presets)
    friction = "exact"         # simulation options
    chunk_size = 512           # optional: runs per compiled call (default 512 per device)

    [grid]                     # full factorial grid (values in the parameter's file unit)
    "antenna.E" = [1.0e11, 1.15e11, 1.3e11]
    "antenna_motor.k_t" = [8e-4, 1e-3]

    [random]                   # or random samples, uniform in [low, high]
    n = 256
    seed = 0
    "antenna.rho" = { low = 4.5e-3, high = 6.0e-3 }

The sweep writes ``sweep.csv`` (one row per run: the parameters and summary metrics, with
units in the header) and ``sweep.png`` (each metric against each swept parameter).
"""

from __future__ import annotations

import itertools
import json
import math
import time
import tomllib
from pathlib import Path

import numpy as np

from ._common import UsageError, add_params, check_out_dir, nonnegative_int, positive_int, seconds

_SPEC_KEYS = {"preset": str, "reference": str, "duration": (int, float), "friction": str, "chunk_size": int, "grid": dict, "random": dict}


def _number_list(path, table, k, v):
    if not isinstance(v, list) or not v or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        raise UsageError(f"{path}: [{table}] {k} must be a non-empty list of numbers, got {v!r}")


def check_spec(spec: dict, path) -> None:
    """A sweep spec's keys and types, before any simulation."""
    for k, v in spec.items():
        if k not in _SPEC_KEYS:
            raise UsageError(f"{path}: unknown key {k!r}; known: {', '.join(_SPEC_KEYS)}")
        if isinstance(v, bool) or not isinstance(v, _SPEC_KEYS[k]):
            raise UsageError(f"{path}: {k} = {v!r} has the wrong type")
    if spec.get("friction", "exact") not in ("exact", "smooth"):
        raise UsageError(f"{path}: friction = {spec['friction']!r} is not 'exact' or 'smooth'")
    if "chunk_size" in spec and spec["chunk_size"] < 1:
        raise UsageError(f"{path}: chunk_size must be >= 1")
    if "preset" in spec and "reference" in spec:
        raise UsageError(f"{path}: give preset or reference, not both")
    if "reference" in spec and "duration" in spec:
        raise UsageError(f"{path}: duration applies to a preset; the reference file's rows set its duration")
    for k, v in spec.get("grid", {}).items():
        _number_list(path, "grid", k, v)
    r = spec.get("random", {})
    for k in ("n", "seed"):
        if k in r and (isinstance(r[k], bool) or not isinstance(r[k], int) or r[k] < (1 if k == "n" else 0)):
            raise UsageError(f"{path}: [random] {k} must be an integer >= {1 if k == 'n' else 0}, got {r[k]!r}")
    for k, v in r.items():
        if k not in ("n", "seed") and isinstance(v, dict) and not all(
                isinstance(v.get(b), (int, float)) and not isinstance(v.get(b), bool) and math.isfinite(v.get(b)) for b in ("low", "high")):
            raise UsageError(f"{path}: [random] {k}: low and high must be finite numbers, got {v!r}")
        if k not in ("n", "seed") and isinstance(v, dict) and not v["low"] <= v["high"]:
            raise UsageError(f"{path}: [random] {k}: low {v['low']!r} is above high {v['high']!r}")


def check_batch_size(p, ref, n_runs: int, what: str) -> None:
    """The whole batch's results are held on the host: refuse, with the estimate, one beyond the memory bound."""
    from mrhs_jax.toolkit import MAX_SIMULATION_BYTES, SIM_BYTES_PER_TICK

    need = n_runs * int(ref.n_ticks) * SIM_BYTES_PER_TICK
    if need > MAX_SIMULATION_BYTES:
        raise UsageError(f"{what}: {n_runs} runs of {ref.n_ticks} control periods would hold about {need / 2**30:.3g} GiB of results "
                         f"({SIM_BYTES_PER_TICK} bytes per period), beyond the bound of {MAX_SIMULATION_BYTES / 2**30:g} GiB; run fewer or shorter")

METRICS = {
    "theta_a_rmse": ("deg", "RMS of theta_a - theta_a* (tracking)"),
    "p_b_rmse": ("mm", "RMS of p_b - p_b* (tracking)"),
    "w_tip_max": ("mm", "max |w(L)|"),
    "gamma_c_max": ("mN m", "max |Gamma_c| (moment balance)"),
    "h_t_ptp": ("mm", "peak-to-peak tip height"),
}


def metrics(res) -> dict[str, np.ndarray]:
    deg = 180 / np.pi
    th = np.asarray(res.theta_a) - np.asarray(res.theta_a_ref)
    pb = np.asarray(res.p_b) - np.asarray(res.p_b_ref)
    return {
        "theta_a_rmse": np.sqrt(np.mean(th**2, axis=-1)) * deg,
        "p_b_rmse": np.sqrt(np.mean(pb**2, axis=-1)) * 1e3,
        "w_tip_max": np.max(np.abs(np.asarray(res.w_tip)), axis=-1) * 1e3,
        "gamma_c_max": np.max(np.abs(np.asarray(res.gamma_c_balance)), axis=-1) * 1e3,
        "h_t_ptp": np.ptp(np.asarray(res.h_t), axis=-1) * 1e3,
    }


def _samples(spec: dict, path) -> dict[str, np.ndarray]:
    from mrhs_jax.toolkit import resolve_name

    if "grid" in spec and "random" in spec:
        raise UsageError(f"{path}: give either [grid] or [random], not both")
    if "grid" in spec:
        names = list(spec["grid"])
        vals = [np.asarray(spec["grid"][k], dtype=float) for k in names]
        combos = np.array(list(itertools.product(*vals)))
        out = {k: combos[:, i] for i, k in enumerate(names)}
    elif "random" in spec:
        r = dict(spec["random"])
        n = int(r.pop("n", 64))
        rng = np.random.default_rng(int(r.pop("seed", 0)))
        out = {}
        for k, v in r.items():
            if not (isinstance(v, dict) and "low" in v and "high" in v):
                raise UsageError(f"{path}: [random] {k} must be {{ low = ..., high = ... }}")
            out[k] = rng.uniform(float(v["low"]), float(v["high"]), n)
    else:
        raise UsageError(f"{path}: a sweep needs a [grid] or a [random] table")
    seen = {}
    for k in out:
        name = resolve_name(k)
        if name in seen:
            raise UsageError(f"{path}: {seen[name]!r} and {k!r} name one parameter ({name}); give it once")
        seen[name] = k
    return out


def check_runs(p, samples: dict, path) -> None:
    """Each run's parameters through :func:`mrhs_jax.check_params`, as a parameter file's
    are (ranges, e < R, whole-period delays, the rod's small deflections): the first run
    refused is named with its values."""
    from mrhs_jax import ParameterError, check_params
    from mrhs_jax.toolkit import unit_of

    n = len(next(iter(samples.values())))
    for i in range(n):
        vals = {k: float(v[i]) for k, v in samples.items()}
        try:
            check_params(p, f"{path}: run {i + 1} of {n} (" + ", ".join(f"{k} = {v:g} {unit_of(k)}" for k, v in vals.items()) + ")", vals)
        except ParameterError as exc:
            raise UsageError(str(exc)) from None


def cmd_sweep(args) -> int:
    from mrhs_jax import batch_params, batch_simulate
    from mrhs_jax import SPEC, load_params
    from mrhs_jax.toolkit import resolve_name
    from mrhs_jax import read_reference_csv
    from mrhs_jax.toolkit import preset
    from mrhs_jax.toolkit import DEG

    path = Path(args.spec)
    check_out_dir(args.out, inputs=[path, *(args.params or [])])
    if path.is_dir():
        raise UsageError(f"{path}: is a directory, not a sweep spec")
    try:
        spec = tomllib.loads(path.read_bytes().decode("utf-8-sig"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"{path}: {exc}") from None
    check_spec(spec, path)
    p = load_params(*(args.params or []))
    # a relative reference is the spec's neighbour, wherever the command runs from
    ref = read_reference_csv(p, path.parent / spec["reference"]) if "reference" in spec else preset(p, spec.get("preset", "paper-like"), spec.get("duration"))
    samples = _samples(spec, path)
    check_batch_size(p, ref, len(next(iter(samples.values()))), str(path))
    check_runs(p, samples, path)
    # file units -> internal units (degrees for angles); the ranges were checked by check_runs
    internal = {}
    for k, v in samples.items():
        name = resolve_name(k)
        if name in SPEC:
            internal[name] = v * DEG if SPEC[name].internal == "rad" and SPEC[name].unit == "deg" else v
        else:
            internal[name] = v
    pb = batch_params(p, internal)
    t0 = time.perf_counter()
    res = batch_simulate(pb, ref, chunk_size=int(spec["chunk_size"]) if "chunk_size" in spec else None, friction=spec.get("friction", "exact"), raise_on_failure=False)
    dt = time.perf_counter() - t0
    m = metrics(res)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from mrhs_jax.toolkit import unit_of

    cols = [(k, samples[k], unit_of(k)) for k in samples] + [(k, v, METRICS[k][0]) for k, v in m.items()]
    cols.append(("status", np.asarray(res.status), "1"))
    with open(out / "sweep.csv", "w") as fh:
        fh.write(f"# mrhs sweep {path}: {len(next(iter(samples.values())))} runs, {dt:.1f} s\n")
        fh.write(",".join(f"{n} [{u}]" for n, _, u in cols) + "\n")
        for i in range(len(cols[0][1])):
            fh.write(",".join(f"{float(c[1][i]):.8g}" for c in cols) + "\n")
    n_bad = int(np.sum(np.asarray(res.status) != 0))
    print(f"{len(cols[0][1])} runs in {dt:.1f} s ({n_bad} failed) -> {out / 'sweep.csv'}")
    try:
        from mrhs_jax.toolkit import pyplot as _plt, save_figure

        plt = _plt()
        names = list(samples)
        fig, ax = plt.subplots(len(METRICS), len(names), figsize=(3.5 * len(names), 2.2 * len(METRICS)), squeeze=False)
        for i, (mk, (u, _doc)) in enumerate(METRICS.items()):
            for j, k in enumerate(names):
                ax[i, j].plot(samples[k], m[mk], ".", ms=3)
                ax[i, j].set_xlabel(f"{k} [{unit_of(k)}]", fontsize=7)
                ax[i, j].set_ylabel(f"{mk} [{u}]", fontsize=7)
                ax[i, j].grid(alpha=0.3)
        print(f"figure -> {save_figure(fig, out / 'sweep.png', dpi=90)}")
    except RuntimeError as exc:
        print(f"no figure: {exc}")
    return 0


def cmd_sensitivity(args) -> int:
    from mrhs_jax import sensitivities
    from mrhs_jax import load_params
    from mrhs_jax.toolkit import resolve_name
    from mrhs_jax.toolkit import preset

    check_out_dir(args.out, inputs=args.params or [])
    names = [s.strip() for s in args.names.split(",")]
    if not all(names):
        raise UsageError(f"--names: an empty name in {args.names!r}")
    full = [resolve_name(n) for n in names]
    if len(set(full)) != len(full):
        raise UsageError(f"--names: a parameter is named twice in {args.names!r}")
    from identification import check_free

    check_free(names, "--names")  # what a derivative can be taken in (not a delay, not an encoder's resolution)
    p = load_params(*(args.params or []))
    ref = preset(p, args.preset, args.duration)
    t0 = time.perf_counter()
    out = sensitivities(p, ref, names)
    dt = time.perf_counter() - t0
    d = Path(args.out)
    d.mkdir(parents=True, exist_ok=True)
    chans = list(out["ranking"])
    R = np.array([[dict(out["ranking"][c])[n] for n in out["names"]] for c in chans])
    with open(d / "ranking.csv", "w") as fh:
        fh.write("# RMS over time of the scaled sensitivity (d y / d theta) theta / RMS(y), forward mode, smooth friction, unquantised\n")
        fh.write("channel,rank,parameter,scaled_sensitivity [1]\n")
        for c in chans:
            for r, (n, v) in enumerate(out["ranking"][c], start=1):
                fh.write(f"{c},{r},{n},{v:.6g}\n")
    (d / "sensitivity.json").write_text(json.dumps({"ranking": out["ranking"], "elapsed_s": dt}, indent=2))
    print(f"sensitivities of {len(chans)} outputs to {len(names)} parameters in {dt:.1f} s -> {d / 'ranking.csv'}")
    for c in chans:
        top = out["ranking"][c][:3]
        print(f"  {c:16s} " + ", ".join(f"{n} {v:.3g}" for n, v in top))
    try:
        from mrhs_jax.toolkit import pyplot as _plt, save_figure

        plt = _plt()
        fig, ax = plt.subplots(figsize=(1.2 * len(names) + 3, 0.5 * len(chans) + 2))
        im = ax.imshow(np.log10(np.maximum(R, 1e-6)), cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(names)), out["names"], rotation=50, ha="right", fontsize=8)
        ax.set_yticks(range(len(chans)), chans, fontsize=8)
        for i in range(len(chans)):
            for j in range(len(names)):
                ax.text(j, i, f"{R[i, j]:.2g}", ha="center", va="center", fontsize=6, color="w")
        fig.colorbar(im, ax=ax, label="log10 scaled sensitivity")
        ax.set_title("scaled sensitivity (RMS over time)")
        print(f"heat map -> {save_figure(fig, d / 'sensitivity.png')}")
    except RuntimeError as exc:
        print(f"no figure: {exc}")
    return 0


def cmd_montecarlo(args) -> int:
    from identification import covariance_from_fit, read_fit_json, unidentifiable_in_fit
    from mrhs_jax import monte_carlo
    from mrhs_jax import load_params, set_value
    from mrhs_jax.toolkit import unit_of
    from mrhs_jax.toolkit import preset

    check_out_dir(args.out, inputs=[args.fit, *(args.params or [])])
    p = load_params(*(args.params or []))
    fj = read_fit_json(args.fit)
    names, mean, cov = covariance_from_fit(fj, hold_unidentifiable=args.hold_unidentifiable)
    if args.hold_unidentifiable:
        for n, v in unidentifiable_in_fit(fj).items():
            p = set_value(p, n, v)
            print(f"  {n:22s} {v:.6g} {unit_of(n)} held at its estimate (no finite standard error)")
    # the fitted values are the centre; the fit's other settings stay as in --params. The
    # centre goes through a parameter file's checks (VfK below VfS, the rod's small
    # deflections, ...) with the fit's values on these --params
    from mrhs_jax import ParameterError, check_params

    centre = p
    for n, v in zip(names, np.asarray(mean, dtype=float)):
        centre = set_value(centre, n, float(v))
    try:
        check_params(centre, f"{args.fit}: its estimates on the parameters of --params")
    except ParameterError as exc:
        raise UsageError(str(exc)) from None
    ref = preset(p, args.preset, args.duration)
    check_batch_size(p, ref, args.n, "--n")
    t0 = time.perf_counter()
    mc = monte_carlo(p, ref, names, mean, cov, args.n, seed=args.seed, friction=args.friction, chunk_size=args.chunk_size)
    dt = time.perf_counter() - t0
    d = Path(args.out)
    d.mkdir(parents=True, exist_ok=True)
    t = np.asarray(ref.t)
    units = {"p_t": ("mm", 1e3), "h_t": ("mm", 1e3), "gamma_c_balance": ("mN m", 1e3), "w_tip": ("mm", 1e3)}
    with open(d / "bands.csv", "w") as fh:
        fh.write(f"# Monte Carlo: {args.n} draws from N(estimate, covariance) of {args.fit}; percentiles {mc['percentiles']}\n")
        fh.write("t [s]," + ",".join(f"{c}_p{q:g} [{units[c][0]}]" for c in mc["bands"] for q in mc["percentiles"]) + "\n")
        for k in range(t.size):
            fh.write(f"{t[k]:.4f}," + ",".join(f"{mc['bands'][c][i, k] * units[c][1]:.6g}" for c in mc["bands"] for i in range(len(mc["percentiles"]))) + "\n")
    print(f"{args.n} runs in {dt:.1f} s ({mc['n_reflected']} draws reflected to positive) -> {d / 'bands.csv'}")
    for n, v, s in zip(names, mean, np.sqrt(np.diag(cov))):
        print(f"  {n:22s} {v:.6g} +- {s:.3g} {unit_of(n)}")
    if "w_tip" in mc["bands"]:
        from mrhs_jax.toolkit import small_deflection_warning

        warn = small_deflection_warning(p, mc["bands"]["w_tip"])  # the band's edges: draws the linear beam does not describe
        if warn:
            print(f"warning: within the {mc['percentiles'][0]:g}-{mc['percentiles'][-1]:g}% band of the draws {warn}")
    try:
        from mrhs_jax.toolkit import pyplot as _plt, save_figure

        plt = _plt()
        fig, ax = plt.subplots(len(mc["bands"]), 1, figsize=(10, 2.3 * len(mc["bands"])), sharex=True)
        for a, (c, b) in zip(ax, mc["bands"].items()):
            u, f = units[c]
            a.fill_between(t, b[0] * f, b[-1] * f, alpha=0.35, label=f"{mc['percentiles'][0]:g}-{mc['percentiles'][-1]:g}%")
            a.plot(t, b[len(b) // 2] * f, lw=1.0, label="median")
            a.set_ylabel(f"{c} [{u}]")
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
        ax[-1].set_xlabel("t [s]")
        fig.suptitle(f"Monte Carlo over the fit's covariance ({args.n} runs)")
        print(f"figure -> {save_figure(fig, d / 'bands.png')}")
    except RuntimeError as exc:
        print(f"no figure: {exc}")
    return 0


def _add_cpu_devices(sp) -> None:
    sp.add_argument("--cpu-devices", type=nonnegative_int, default=0, metavar="N",
                    help="CPU host devices to shard the batch over (default 0: one per core; 1: no sharding)")


def add_commands(sub) -> None:
    sp = sub.add_parser("montecarlo", help="Monte Carlo over a fit's covariance: percentile bands of tip position and Gamma_c")
    add_params(sp)
    sp.add_argument("--fit", required=True, help="fit.json from mrhs fit")
    sp.add_argument("--n", type=positive_int, default=256, help="number of parameter draws from the fit's covariance")
    sp.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the draws")
    sp.add_argument("--preset", default="paper-like", help="reference preset simulated for each draw")
    sp.add_argument("--duration", type=seconds, default=None, help="duration in s (default: the preset's)")
    sp.add_argument("--friction", choices=["exact", "smooth"], default="exact", help="friction law of the simulations")
    sp.add_argument("--chunk-size", type=positive_int, default=None, help="runs per compiled call (default 512 per device)")
    sp.add_argument("--hold-unidentifiable", action="store_true",
                    help="hold parameters without a finite standard error at their estimates (else refused)")
    _add_cpu_devices(sp)
    sp.add_argument("--out", required=True, help="output folder")
    sp.set_defaults(func=cmd_montecarlo)
    sp = sub.add_parser("sweep", help="batch simulations over a grid or random samples of parameters")
    add_params(sp)
    sp.add_argument("spec", help="sweep spec (TOML, see mrhs_cli/_batch.py)")
    sp.add_argument("--out", required=True, help="output folder")
    _add_cpu_devices(sp)
    sp.set_defaults(func=cmd_sweep)
    sp = sub.add_parser("sensitivity", help="scaled sensitivities of the outputs to the parameters (forward mode)")
    add_params(sp)
    sp.add_argument("--preset", default="paper-like", help="reference preset whose run is differentiated")
    sp.add_argument("--duration", type=seconds, default=None, help="duration in s (default: the preset's)")
    sp.add_argument("--names", default="antenna.EI,antenna.rho,wheel_motor.A,wheel_motor.B,wheel_motor.VfS,wheel_motor.VfK,wheel_motor.k_t,"
                    "antenna_motor.A,antenna_motor.B,antenna_motor.VfS,antenna_motor.k_t,platform.e,platform.M_b")
    sp.add_argument("--out", required=True, help="output folder")
    sp.set_defaults(func=cmd_sensitivity)
