"""Synthetic experiments: the model run through sensor models (docs/model.md).

Sensor models (:class:`SensorModel`, all documented defaults, all recorded in the file):

- encoders: the controllers' own readings (nearest count) every 10 ms;
- FT sensor: the base torque (moment balance) + a constant offset + white Gaussian noise,
  every 10 ms, a fraction of samples dropped;
- motion capture: p_b, h_b, p_t, h_t at its own rate (default 120 Hz, not a multiple of the
  control rate) + white Gaussian noise, a fraction of samples dropped;
- references and applied voltages on the ticks, as the control board records them.

The file says ``# synthetic: true`` with the seed, the sensor model, the simulation
options and every parameter value that made it.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

import mrhs_jax as mj
from mrhs_jax import SPEC
from mrhs_jax.toolkit import get_file_value

from ._log import ExperimentLog


@dataclasses.dataclass(frozen=True)
class SensorModel:
    """The sensors of a synthetic experiment (SI units); every value is checked against
    :attr:`RANGES` when made."""

    ft_noise: float = 1.0e-4  # N m, standard deviation of the FT sensor noise
    ft_offset: float = 2.0e-4  # N m, constant offset of the FT sensor
    ft_drop: float = 0.01  # fraction of FT samples dropped
    mocap_rate: float = 120.0  # Hz
    mocap_noise: float = 2.0e-4  # m, standard deviation per coordinate
    mocap_drop: float = 0.02  # fraction of motion-capture samples dropped

    # what a real rig's sensors can be: beyond these a value is a unit mistake or a typo (a
    # 1e9 Hz motion capture would make a log of billions of rows)
    RANGES = {"ft_noise": (0.0, 0.1, "N m"), "ft_offset": (-1.0, 1.0, "N m"), "ft_drop": (0.0, 0.99, ""),
              "mocap_rate": (1.0, 2000.0, "Hz"), "mocap_noise": (0.0, 0.1, "m"), "mocap_drop": (0.0, 0.99, "")}

    def __post_init__(self):
        import math

        from ._errors import FitError

        for k, (lo, hi, unit) in self.RANGES.items():
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise FitError(f"SensorModel.{k} = {v!r}: must be a finite number in [{lo:g}, {hi:g}]{' ' + unit if unit else ''}")


def params_record(p) -> dict:
    """Every parameter value in file units, for a log's metadata."""
    rec = {}
    for k in SPEC:
        v = np.asarray(get_file_value(p, k))
        rec[k] = v.tolist() if v.ndim else float(v)
    rec.update(n_modes=p.n_modes, wheel_load=p.wheel_load, angle_unit=p.angle_unit, antenna_kinetics=p.antenna_kinetics, Ts=p.Ts)
    return rec


def synthesize(params, reference, *, seed: int, sensors: SensorModel = SensorModel(), friction: str = "exact",
               smoothing=(5.0, 100.0), label: str = "") -> ExperimentLog:
    """Simulate an experiment and measure it through the sensor models.

    **Arguments:** `params`, `reference` as for :func:`mrhs_jax.simulate`; `seed` for the
    noise; `sensors`; `friction`/`smoothing` of the simulation that plays the robot
    (default exact stick-slip, as a robot behaves; ``"smooth"`` makes a log that the
    smooth-friction model can fit exactly, for tests of the optimiser).

    **Returns:** an :class:`ExperimentLog` (SI units) labelled synthetic.
    """
    rng = np.random.default_rng(seed)
    sim = mj.simulate(params, reference, friction=friction, smoothing=smoothing, output_substeps=4)
    fine = sim.fine
    tf = np.asarray(fine.t)
    ticks = np.asarray(sim.t)
    Ts = params.Ts
    # motion-capture clock: its own rate, starting at t0
    tm = np.arange(ticks[0], ticks[-1] + 1e-12, 1.0 / sensors.mocap_rate)
    t_all = np.union1d(np.round(ticks, 9), np.round(tm, 9))
    n = t_all.size
    idx_tick = np.searchsorted(t_all, np.round(ticks, 9))
    idx_moc = np.searchsorted(t_all, np.round(tm, 9))

    def on(idx, vals):
        col = np.full(n, np.nan)
        col[idx] = vals
        return col

    wm, am = params.wheel_motor, params.antenna_motor
    data = {
        "theta_w": on(idx_tick, np.asarray(sim.enc_w) * float(wm.rad_per_count)),
        "theta_a": on(idx_tick, np.asarray(sim.enc_a) * float(am.rad_per_count)),
    }
    ft = np.asarray(sim.gamma_c_balance) + sensors.ft_offset + sensors.ft_noise * rng.standard_normal(ticks.size)
    ft[rng.random(ticks.size) < sensors.ft_drop] = np.nan
    data["gamma_c"] = on(idx_tick, ft)
    for name in ("p_b", "h_b", "p_t", "h_t"):
        x = np.interp(tm, tf, np.asarray(getattr(fine, name))) + sensors.mocap_noise * rng.standard_normal(tm.size)
        x[rng.random(tm.size) < sensors.mocap_drop] = np.nan
        data[name] = on(idx_moc, x)
    data["theta_w_ref"] = on(idx_tick, np.asarray(reference.theta_w))
    data["theta_a_ref"] = on(idx_tick, np.asarray(reference.theta_a))
    data["p_b_ref"] = on(idx_tick, np.asarray(reference.p_b))
    data["V_w"] = on(idx_tick, np.asarray(sim.V_w))
    data["V_a"] = on(idx_tick, np.asarray(sim.V_a))
    meta = {
        "format": "mrhs-log 1",
        "synthetic": "true",
        "generator": "mrhs-jax " + mj.__version__ + " identification.synthesize",
        "label": label or "synthetic experiment",
        "seed": str(seed),
        "Ts_s": f"{Ts:g}",
        "simulation": json.dumps({"friction": friction, **({"smoothing_u_per_s": list(map(float, smoothing))} if friction == "smooth" else {}),
                                  "output_substeps": 4, "solver": "ModalRK4",
                                  "substeps": mj.default_substeps(params.n_modes, Ts, friction=friction)}),
        "sensors": json.dumps(dataclasses.asdict(sensors)),
        "params": json.dumps(params_record(params)),
        # the controller constants of the experiment (read back by the fit: known, not fitted)
        "control": json.dumps(mj.control_record(params)),
    }
    comments = [
        "SYNTHETIC DATA: made by the mrhs-jax model through the sensor models above, not measured on a robot.",
        "gamma_c is the base moment (moment balance) plus the FT offset and noise; encoders read the nearest count.",
    ]
    return ExperimentLog(t=t_all, data=data, units={}, meta=meta, comments=comments, path="<synthetic>")
