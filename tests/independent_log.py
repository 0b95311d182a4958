"""A synthetic experiment log made by the independent NumPy/SciPy model (tests/numpy_model.py).

The plant is integrated by SciPy (DOP853, rtol 1e-9 by default) with exact stick-slip
friction located by events (default) or the smooth law, at the parameters' number of
modes, and measured through the same sensor model as :func:`identification.synthesize`
(encoders to the nearest count every tick, FT noise and offset on the moment balance,
motion capture at its own rate from the dense solution with noise, dropped samples,
references and applied voltages on the ticks). A fit of this log by mrhs_jax checks the
identification against a plant it did not simulate itself.
"""

from __future__ import annotations

import json

import numpy as np
import reference_cache
from numpy_model import NumpyMRHS

import mrhs_jax as mj
from identification import ExperimentLog, SensorModel
from identification._synth import params_record

GENERATOR = "tests/independent_log.py (independent NumPy/SciPy model, tests/numpy_model.py)"


def independent_log(params, reference, *, seed: int, sensors: SensorModel | None = None, friction: str = "exact",
                    smoothing=(5.0, 100.0), rtol: float = 1e-9) -> ExperimentLog:
    """Simulate an experiment with the independent model and measure it through the sensors.

    **Arguments:** `params` (``mrhs_jax.Params``: the truth, any n_modes); `reference`
    (``mrhs_jax.Reference``); `seed` of the noise and drops; `sensors`
    (:class:`identification.SensorModel`, default its defaults: FT 0.1 mN m noise + 0.2 mN m
    offset, motion capture 120 Hz, 0.2 mm); `friction`: ``"exact"`` (stick-slip by events)
    or ``"smooth"`` (scales `smoothing`, u/s); `rtol` of DOP853 (atol = rtol * 1e-3).

    **Returns:** an :class:`identification.ExperimentLog` (SI) labelled synthetic, with its
    generator, seed, sensor model, simulation options, parameters and controller constants
    in the metadata.
    """
    if friction not in ("exact", "smooth"):
        raise ValueError(f"friction must be 'exact' or 'smooth', got {friction!r}")
    sensors = sensors if sensors is not None else SensorModel()
    nm = NumpyMRHS(params, smoothing=smoothing, quantization=True)
    ticks = np.asarray(reference.t)
    args = (ticks, np.asarray(reference.theta_w), np.asarray(reference.theta_a))
    if friction == "exact":
        out = reference_cache.run(nm, "simulate_exact", *args, rtol=rtol, atol=rtol * 1e-3, dense=True)
        starts = np.array([s[0] for s in out["dense"]])

        def state_at(t):
            k = int(np.clip(np.searchsorted(starts, t, side="right") - 1, 0, starts.size - 1))
            return out["dense"][k][2](t)
    else:
        out = reference_cache.run(nm, "simulate", *args, rtol=rtol, atol=rtol * 1e-3, dense=True)

        def state_at(t):
            k = int(np.clip(np.floor((t - ticks[0]) / params.Ts + 1e-9), 0, ticks.size - 1))
            t0, sol, _ = out["dense"][k]
            return sol(t - t0)

    rng = np.random.default_rng(seed)
    tm = np.arange(ticks[0], ticks[-1] + 1e-12, 1.0 / sensors.mocap_rate)
    t_all = np.union1d(np.round(ticks, 9), np.round(tm, 9))
    idx_tick = np.searchsorted(t_all, np.round(ticks, 9))
    idx_moc = np.searchsorted(t_all, np.round(tm, 9))

    def on(idx, vals):
        col = np.full(t_all.size, np.nan)
        col[idx] = vals
        return col

    wm, am = params.wheel_motor, params.antenna_motor
    data = {"theta_w": on(idx_tick, out["enc_w"] * float(wm.rad_per_count)),
            "theta_a": on(idx_tick, out["enc_a"] * float(am.rad_per_count))}
    ft = out["gamma_c_balance"] + sensors.ft_offset + sensors.ft_noise * rng.standard_normal(ticks.size)
    ft[rng.random(ticks.size) < sensors.ft_drop] = np.nan
    data["gamma_c"] = on(idx_tick, ft)
    pos = np.array([nm.positions(state_at(t)) for t in tm])
    for j, name in enumerate(("p_b", "h_b", "p_t", "h_t")):
        x = pos[:, j] + sensors.mocap_noise * rng.standard_normal(tm.size)
        x[rng.random(tm.size) < sensors.mocap_drop] = np.nan
        data[name] = on(idx_moc, x)
    data["theta_w_ref"] = on(idx_tick, np.asarray(reference.theta_w))
    data["theta_a_ref"] = on(idx_tick, np.asarray(reference.theta_a))
    data["p_b_ref"] = on(idx_tick, np.asarray(reference.p_b))
    data["V_w"] = on(idx_tick, out["V_w"])
    data["V_a"] = on(idx_tick, out["V_a"])
    sim = {"friction": friction, "n_modes": params.n_modes, "method": "DOP853", "rtol": rtol, "atol": rtol * 1e-3}
    if friction == "smooth":
        sim["smoothing_u_per_s"] = list(map(float, smoothing))
    else:
        sim["stick_slip_events"] = len(out["events"])
    meta = {"format": "mrhs-log 1", "synthetic": "true", "generator": GENERATOR,
            "label": "synthetic experiment by the independent implementation", "seed": str(seed), "Ts_s": f"{params.Ts:g}",
            "simulation": json.dumps(sim), "sensors": json.dumps(sensors.__dict__), "params": json.dumps(params_record(params)),
            "control": json.dumps(mj.control_record(params))}
    comments = ["SYNTHETIC DATA: made by the independent NumPy/SciPy model of tests/numpy_model.py through the sensor models above,"
                " not measured on a robot.",
                "gamma_c is the base moment (moment balance) plus the FT offset and noise; encoders read the nearest count."]
    return ExperimentLog(t=t_all, data=data, units={}, meta=meta, comments=comments, path="<independent>")
