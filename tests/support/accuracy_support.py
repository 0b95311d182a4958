"""The comparison of a mrhs_jax run with the independent model's (tests/support/numpy_model.py) at the
robot's limits: tests/test_accuracy_limits.py and benchmarks/trials/accuracy_limits.py.

Bounds (docs/performance.md, "Accuracy"): Gamma_c (the moment balance, as the FT sensor
reads it) within 0.005 mN m RMS, and p_b, h_b, p_t, h_t within 0.005 mm at every tick.
"""

from __future__ import annotations

import numpy as np

GAMMA_C_RMS = 0.005e-3  # N m
POSITION_MAX = 0.005e-3  # m


def compare(r, o, p, quantised: bool = True) -> dict:
    """Errors of a mrhs_jax result `r` against the independent run `o` (parameters `p`;
    `quantised`: both encoders read whole counts, else the exact angles and nothing flips).

    Where an encoder reading differs (a count flip: the quantised loops then diverge, each
    a valid run of the robot), the errors are those before it, and the record gives the flip's
    time, the independent run's distance from the count boundary there and the angle's
    error just before (counts): a flip whose boundary distance is below the integration
    error is the loop's sensitivity, not a model error."""
    flip, k_end = None, None
    for ch, mot, ang in (("enc_w", p.wheel_motor, "theta_w"), ("enc_a", p.antenna_motor, "theta_a")) if quantised else ():
        bad = np.flatnonzero(np.asarray(getattr(r, ch)) != o[ch])
        if bad.size and (k_end is None or bad[0] < k_end):
            k = int(bad[0])
            rpc = float(mot.rad_per_count)
            # the reading at tick k comes from the angle at tick k
            frac = o[ang][k] / rpc
            err = (np.asarray(getattr(r, ang))[k] - o[ang][k]) / rpc
            flip = {"channel": ch, "t_s": float(o["t"][k]), "boundary_distance_counts": float(0.5 - abs(frac - np.round(frac))),
                    "angle_error_counts": float(err)}
            k_end = k
    sl = slice(None, k_end)
    d = lambda c: (np.asarray(getattr(r, c)) - o[c])[sl]  # noqa: E731
    g = d("gamma_c_balance")
    pos = max(float(np.max(np.abs(d(c)))) for c in ("p_b", "h_b", "p_t", "h_t"))
    return {"count_flip": flip, "gamma_c_rms_mNm": float(np.sqrt(np.mean(g**2))) * 1e3,
            "gamma_c_max_mNm": float(np.max(np.abs(g))) * 1e3, "position_max_mm": pos * 1e3}


def within(c) -> bool:
    return c["gamma_c_rms_mNm"] <= GAMMA_C_RMS * 1e3 and c["position_max_mm"] <= POSITION_MAX * 1e3
