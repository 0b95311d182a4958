"""A synthetic experiment log made by the independent NumPy/SciPy model (tests/numpy_model.py).

The plant is integrated by SciPy (DOP853, rtol 1e-9, mass matrix assembled row by row)
and measured through the same sensor model as :func:`identification.synthesize`
(encoders to the nearest count, FT noise and offset on the moment balance, motion
capture at its own rate with noise, dropped samples): a fit of this log by mrhs_jax
checks the identification against a plant it did not simulate itself.
"""

from __future__ import annotations

import json

import numpy as np
from numpy_model import NumpyMRHS

from identification._log import ExperimentLog
from identification._synth import SensorModel, params_record


def independent_log(params, reference, *, seed: int, sensors: SensorModel | None = None, smoothing=(5.0, 100.0)) -> ExperimentLog:
    sensors = sensors if sensors is not None else SensorModel()
    nm = NumpyMRHS(params, smoothing=smoothing, quantization=True)
    ticks = np.asarray(reference.t)
    out = nm.simulate(ticks, np.asarray(reference.theta_w), np.asarray(reference.theta_a), rtol=1e-9, atol=1e-12, dense=True)
    rng = np.random.default_rng(seed)
    Ts = params.Ts
    tm = np.arange(ticks[0], ticks[-1] + 1e-12, 1.0 / sensors.mocap_rate)
    t_all = np.union1d(np.round(ticks, 9), np.round(tm, 9))
    idx_tick = np.searchsorted(t_all, np.round(ticks, 9))
    idx_moc = np.searchsorted(t_all, np.round(tm, 9))

    def on(idx, vals):
        col = np.full(t_all.size, np.nan)
        col[idx] = vals
        return col

    X = out["state"]
    V = np.stack([out["V_w"], out["V_a"]], axis=1)
    wm, am = params.wheel_motor, params.antenna_motor
    data = {"theta_w": on(idx_tick, np.round(X[:, 0] / float(wm.rad_per_count)) * float(wm.rad_per_count)),
            "theta_a": on(idx_tick, np.round(X[:, 1] / float(am.rad_per_count)) * float(am.rad_per_count))}
    ft = np.array([nm.base_moment(X[k], V[k]) for k in range(ticks.size)])
    ft = ft + sensors.ft_offset + sensors.ft_noise * rng.standard_normal(ticks.size)
    ft[rng.random(ticks.size) < sensors.ft_drop] = np.nan
    data["gamma_c"] = on(idx_tick, ft)
    # motion capture from the dense solution of the period holding each sample time
    k_of = np.clip(np.floor((tm - ticks[0]) / Ts + 1e-9).astype(int), 0, ticks.size - 1)
    pos = np.array([nm.positions(out["dense"][k][1](t - out["dense"][k][0])) for k, t in zip(k_of, tm)])
    for j, name in enumerate(("p_b", "h_b", "p_t", "h_t")):
        x = pos[:, j] + sensors.mocap_noise * rng.standard_normal(tm.size)
        x[rng.random(tm.size) < sensors.mocap_drop] = np.nan
        data[name] = on(idx_moc, x)
    data["theta_w_ref"] = on(idx_tick, np.asarray(reference.theta_w))
    data["theta_a_ref"] = on(idx_tick, np.asarray(reference.theta_a))
    data["p_b_ref"] = on(idx_tick, np.asarray(reference.p_b))
    data["V_w"] = on(idx_tick, V[:, 0])
    data["V_a"] = on(idx_tick, V[:, 1])
    meta = {"format": "mrhs-log 1", "synthetic": "true", "generator": "tests/independent_log.py (NumPy/SciPy model, DOP853 rtol 1e-9)",
            "label": "synthetic experiment by the independent implementation", "seed": str(seed), "Ts_s": f"{Ts:g}",
            "simulation": json.dumps({"friction": "smooth", "smoothing_u_per_s": list(map(float, smoothing))}),
            "sensors": json.dumps(sensors.__dict__), "params": json.dumps(params_record(params))}
    comments = ["SYNTHETIC DATA: made by the independent NumPy/SciPy model of tests/numpy_model.py through the sensor models above."]
    return ExperimentLog(t=t_all, data=data, units={}, meta=meta, comments=comments, path="<independent>")
