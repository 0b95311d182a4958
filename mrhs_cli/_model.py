"""``mrhs params``, ``mrhs modes`` and ``mrhs simulate``: the model on its own."""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from ._common import UsageError, add_params, check_plot, check_writable, experiment_control, load_cli_params, positive_int, seconds, write_csv


def cmd_params(args) -> int:
    from mrhs_jax import params_to_toml

    p = load_cli_params(args)
    src = ", ".join(args.params) if args.params else "defaults"
    sys.stdout.write(params_to_toml(p, header=f"# mrhs-jax parameters ({src})\n# cu = controller voltage unit; u = motor-model angle unit ({p.angle_unit})"))
    return 0


def modes_report(p) -> dict:
    """beta_i L, omega_i, f_i, mass fractions, static sag and base torque, as a dict."""
    from mrhs_jax import coupling_torque_printed, effective_mass_fractions, modes, static_modal_state, tip_deflection
    from mrhs_jax.toolkit import modal_constants, static_base_torque_closed_form, static_sag_closed_form

    m = modes(p)
    c = modal_constants(p.n_modes)
    phi = static_modal_state(p, 0.0, m)
    omega = np.asarray(m.omega)
    return {
        "n_modes": p.n_modes,
        "EI_N_m2": float(p.antenna.EI),
        "rho_kg_per_m": float(p.antenna.rho),
        "L_m": float(p.antenna.L),
        "modes": [
            {"i": i + 1, "beta_L": float(c["beta_L"][i]), "omega_rad_s": float(omega[i]), "f_Hz": float(omega[i] / (2 * np.pi)),
             "mass_fraction": float(effective_mass_fractions(p.n_modes)[i])}
            for i in range(p.n_modes)
        ],
        "static_at_theta_a_0": {
            "tip_sag_m": float(tip_deflection(m, phi)),
            "tip_sag_closed_form_m": float(static_sag_closed_form(p)),
            "base_torque_eq30_N_m": float(coupling_torque_printed(p, m, phi)),
            "base_torque_closed_form_N_m": float(static_base_torque_closed_form(p)),
        },
    }


def cmd_modes(args) -> int:
    rep = modes_report(load_cli_params(args))
    if args.json:
        print(json.dumps(rep, indent=2))
        return 0
    print(f"Clamped-free modes of the antenna: EI = {rep['EI_N_m2']:.5g} N m^2, rho = {rep['rho_kg_per_m']:.4g} kg/m, L = {rep['L_m']:.4g} m")
    print(f"{'i':>3} {'beta_i L':>12} {'omega_i [rad/s]':>16} {'f_i [Hz]':>10} {'mass fraction':>14}")
    for md in rep["modes"]:
        print(f"{md['i']:>3} {md['beta_L']:>12.8f} {md['omega_rad_s']:>16.4f} {md['f_Hz']:>10.4f} {md['mass_fraction']:>14.4f}")
    s = rep["static_at_theta_a_0"]
    print(f"static tip sag at theta_a = 0:  {s['tip_sag_m'] * 1e3:.4f} mm  (closed form -rho g L^4/(8 EI): {s['tip_sag_closed_form_m'] * 1e3:.4f} mm)")
    print(f"static base torque (30):        {s['base_torque_eq30_N_m'] * 1e3:.4f} mN m (closed form rho g L^2/2: {s['base_torque_closed_form_N_m'] * 1e3:.4f} mN m;"
          " (30) converges slowly in n)")
    return 0


def check_reference_options(args) -> None:
    """``--duration`` belongs to a preset: with ``--reference`` (whose rows set the span) it is refused."""
    if getattr(args, "reference", None) and getattr(args, "duration", None) is not None:
        raise UsageError("--duration applies to a preset; the reference file's rows set its duration")


def _reference(args, p):
    from mrhs_jax import read_reference_csv
    from mrhs_jax.toolkit import preset

    if args.reference:
        return read_reference_csv(p, args.reference)
    return preset(p, args.preset, args.duration)


def cmd_simulate(args) -> int:
    from mrhs_jax import simulate
    from mrhs_jax.toolkit import PRESETS, check_duration

    check_reference_options(args)
    inputs = [*(args.params or []), args.reference]
    out = check_writable(args.out, inputs=inputs)
    p = experiment_control(args, load_cli_params(args))
    if args.plot:
        check_plot(args.plot, "--plot", inputs=inputs + [args.out])
        from mrhs_jax.toolkit import pyplot as _plt

        _plt()  # matplotlib missing: refused before the run, not after the CSV
    if not args.reference and args.preset in PRESETS:  # the memory bound with the output substeps, before the reference is made
        check_duration(p, args.duration if args.duration is not None else PRESETS[args.preset]["duration"], substeps=args.output_substeps)
    ref = _reference(args, p)
    if args.reference:
        check_duration(p, float(ref.t[-1] - ref.t[0]), substeps=args.output_substeps, what="reference span")
    t0 = time.perf_counter()
    res = simulate(p, ref, friction=args.friction, output_substeps=args.output_substeps)
    np.asarray(res.theta_w)
    dt = time.perf_counter() - t0
    sel = res.fine if res.fine is not None else res
    meta = [
        "mrhs-jax simulation (model output, not a measurement)",
        f"reference: {args.reference or 'preset ' + args.preset}; params: {', '.join(args.params) if args.params else 'defaults'}",
        f"friction: {res.friction}; n_modes: {p.n_modes}; wheel_load: {p.wheel_load}; angle_unit: {p.angle_unit}; Ts: {p.Ts} s",
        "units: cu = controller voltage unit",
    ]
    write_csv(out, sel.columns(), meta)
    print(f"simulated {float(ref.t[-1] - ref.t[0]):.2f} s ({ref.n_ticks} ticks, {res.friction} friction) in {dt:.2f} s -> {out}")
    from mrhs_jax.toolkit import small_deflection_warning

    warn = small_deflection_warning(p, res.w_tip)
    if warn:
        print(f"warning: {warn}")
    if args.plot:
        from mrhs_jax.toolkit import plot_simulation

        plot_simulation(res, args.plot)
        print(f"figures -> {args.plot}")
    return 0


def add_commands(sub) -> None:
    sp = sub.add_parser("params", help="print the parameters (defaults plus overrides) as TOML with units")
    add_params(sp)
    sp.set_defaults(func=cmd_params)

    sp = sub.add_parser("modes", help="beam modes: beta_i L, omega_i, f_i, mass fractions, static sag and torque")
    add_params(sp)
    sp.add_argument("--n", type=positive_int, default=None, help="number of modes (default: the parameters' n_modes)")
    sp.add_argument("--json", action="store_true", help="print JSON")
    sp.set_defaults(func=cmd_modes)

    sp = sub.add_parser("simulate", help="closed-loop simulation to CSV (and figures)")
    add_params(sp)
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--preset", default="paper-like", help="reference preset (paper-like, validation, breakaway, ring, rest)")
    g.add_argument("--reference", metavar="FILE", help="reference CSV: t [s], p_b [m] or theta_w [rad], theta_a [deg|rad]")
    sp.add_argument("--duration", type=seconds, default=None, help="duration in s (presets)")
    sp.add_argument("--control", metavar="JSON", help='controller constants of the experiment, e.g. \'{"wheel_control.Vf_min": 0}\' (file units)')
    sp.add_argument("--friction", choices=["exact", "smooth"], default="exact", help="exact stick-slip (default) or the smooth law")
    sp.add_argument("--output-substeps", type=positive_int, default=1, help="samples per 10 ms period in the CSV")
    sp.add_argument("--out", required=True, help="output CSV")
    sp.add_argument("--plot", metavar="PNG", help="figure file (paper's Figures 3-6 layout)")
    sp.set_defaults(func=cmd_simulate)
