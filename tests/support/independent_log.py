"""A synthetic experiment log made by the independent NumPy/SciPy model (tests/support/numpy_model.py).

The plant is integrated by SciPy (DOP853, rtol 1e-9 by default) with exact stick-slip
friction located by events (default) or the smooth law, at the parameters' number of
modes, and measured through the same sensor model as :func:`identification.synthesize`
(encoders to the nearest count every tick, FT noise and offset on the moment balance,
motion capture at its own rate from the dense solution with noise, dropped samples,
references and applied voltages on the ticks). A fit of this log by mrhs_jax checks the
identification against a plant it did not simulate itself.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import reference_cache
from numpy_model import NumpyMRHS

import mrhs_jax as mj
from identification import ExperimentLog, SensorModel
from identification._synth import params_record

GENERATOR = "tests/support/independent_log.py (independent NumPy/SciPy model, tests/support/numpy_model.py)"


@dataclasses.dataclass(frozen=True)
class RigEffects:
    """How a lab's rig records the plant, beyond the sensors' noise (SI units): the motion
    capture's and the FT sensor's clocks late against the encoders by `mocap_delay` and
    `ft_delay` (s: the sample stamped t shows the plant at t - delay); the motion capture's
    frame shifted by `mocap_offset` (dx, dz, m) and rotated in-plane by `mocap_rotation`
    (rad) about the model's origin; the FT sensor drifting linearly by `ft_drift` (N m over
    the log) on top of its offset; the motion capture's first sample `mocap_phase` (s) after
    the first tick (its clock off the control ticks)."""

    mocap_delay: float = 0.0
    ft_delay: float = 0.0
    mocap_offset: tuple[float, float] = (0.0, 0.0)
    mocap_rotation: float = 0.0
    ft_drift: float = 0.0
    mocap_phase: float = 0.0

    def record(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else float(v)) for k, v in dataclasses.asdict(self).items()}


def independent_log(params, reference, *, seed: int, sensors: SensorModel | None = None, friction: str = "exact",
                    smoothing=(5.0, 100.0), rtol: float = 1e-9, rig: RigEffects | None = None) -> ExperimentLog:
    """Simulate an experiment with the independent model and measure it through the sensors.

    **Arguments:** `params` (``mrhs_jax.Params``: the truth, any n_modes); `reference`
    (``mrhs_jax.Reference``); `seed` of the noise and drops; `sensors`
    (:class:`identification.SensorModel`, default its defaults: FT 0.1 mN m noise + 0.2 mN m
    offset, motion capture 120 Hz, 0.2 mm); `friction`: ``"exact"`` (stick-slip by events)
    or ``"smooth"`` (scales `smoothing`, u/s); `rtol` of DOP853 (atol = rtol * 1e-3);
    `rig`: the rig's clocks, frames and drift (:class:`RigEffects`; None: none).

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

    rig = rig if rig is not None else RigEffects()
    n = params.n_modes

    def gamma_at(t):
        """The moment balance at time t from the dense solution (accelerations by a central
        difference of the segment's own interpolant, so never across an event or a tick)."""
        if friction == "exact":
            k = int(np.clip(np.searchsorted(starts, t, side="right") - 1, 0, starts.size - 1))
            f = out["dense"][k][2]
        else:
            k = int(np.clip(np.floor((t - ticks[0]) / params.Ts + 1e-9), 0, ticks.size - 1))
            t0, sol, _ = out["dense"][k]
            f = lambda tt: sol(tt - t0)  # noqa: E731
        h = 1e-6
        x = (f(t + h)[n + 2:] - f(t - h)[n + 2:]) / (2 * h)
        return nm.moment_balance(f(t), x)

    rng = np.random.default_rng(seed)
    tm = np.arange(ticks[0] + rig.mocap_phase, ticks[-1] + 1e-12, 1.0 / sensors.mocap_rate)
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
    if rig.ft_delay:
        gb = np.array([gamma_at(max(float(t) - rig.ft_delay, float(ticks[0]))) for t in ticks])
    else:
        gb = out["gamma_c_balance"]
    drift = rig.ft_drift * (ticks - ticks[0]) / max(float(ticks[-1] - ticks[0]), 1e-9)
    ft = gb + drift + sensors.ft_offset + sensors.ft_noise * rng.standard_normal(ticks.size)
    ft[rng.random(ticks.size) < sensors.ft_drop] = np.nan
    data["gamma_c"] = on(idx_tick, ft)
    pos = np.array([nm.positions(state_at(max(float(t) - rig.mocap_delay, float(ticks[0])))) for t in tm])
    c, s_ = np.cos(rig.mocap_rotation), np.sin(rig.mocap_rotation)
    for j in (0, 2):  # the motion capture's frame: rotated, then shifted
        p, z = pos[:, j].copy(), pos[:, j + 1].copy()
        pos[:, j] = c * p - s_ * z + rig.mocap_offset[0]
        pos[:, j + 1] = s_ * p + c * z + rig.mocap_offset[1]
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
            "control": json.dumps(mj.control_record(params)), "rig_effects": json.dumps(rig.record())}
    comments = ["SYNTHETIC DATA: made by the independent NumPy/SciPy model of tests/support/numpy_model.py through the sensor models above,"
                " not measured on a robot.",
                "gamma_c is the base moment (moment balance) plus the FT offset and noise; encoders read the nearest count."]
    return ExperimentLog(t=t_all, data=data, units={}, meta=meta, comments=comments, path="<independent>")
