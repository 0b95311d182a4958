"""Accuracy of mrhs_jax.simulate at its default settings against the independent reference.

The reference is tests/support/numpy_model.py's exact stick-slip closed loop (n = 4 modes,
switches located by solve_ivp events, DOP853 at rtol 1e-9), run with the same quantised
controllers. The loops are compared count for count: the encoder sequences must agree
(a count flip is reported as such, not as an accuracy failure), then

- Gamma_c (moment balance, ``gamma_c_balance``): RMS over the ticks <= 0.02 mN m,
- p_b, p_t, h_t: max over the ticks <= 0.01 mm,
- theta_a: max over the ticks <= 0.001 deg,

on three scenarios: a 10 deg antenna step and a 3 s free ring; the paper-like run (10 s:
motion, sweep, 4 s ring-down); a run at parameters 5-10% away from Tables II-III.

:func:`errors` takes any ``mrhs_jax.simulate`` keyword arguments, so another integrator
or step count can be checked against the same thresholds (docs/model.md, "The
independent reference").
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import reference_cache
from numpy_model import NumpyMRHS

import mrhs_jax as mj

pytestmark = pytest.mark.slow  # minutes of compilation and simulation: CI runs it; `-m "not slow"` skips it

GAMMA_C_RMS = 0.02e-3  # N m
POSITION_MAX = 0.01e-3  # m
THETA_A_MAX = math.radians(0.001)  # rad
REFERENCE_RTOL = 1e-9

# 5-10% from Tables II-III, mixed signs; these values are in no file of the repository
PERTURBED = {
    "EI": 0.08671 * 1.062, "rho": 5.3e-3 * 0.947, "platform.M_b": 3.5 * 1.055, "platform.e": 0.005 * 0.93,
    "wheel_motor.A": 8.698 * 1.071, "wheel_motor.B": 42.857 * 0.938, "wheel_motor.VfS": 340.0 * 0.942, "wheel_motor.VfK": 18.6 * 1.085,
    "antenna_motor.A": 11956.0 * 0.926, "antenna_motor.B": 200.0 * 1.057, "antenna_motor.VfS": 18.0 * 1.068, "antenna_motor.k_t": 1.0e-3 * 1.08,
}


def scenario(name: str):
    """(params, reference) of a named scenario: ``ring``, ``paper_like``, ``perturbed``."""
    p = mj.default_params()
    if name == "ring":  # step 0 -> 10 deg at 0.5 s, then a 3 s free ring
        return p, mj.reference_preset(p, "ring", duration=3.5)
    if name == "paper_like":
        return p, mj.reference_preset(p, "paper-like")
    if name == "perturbed":  # platform forward and antenna sweep, 3.5 s
        q = p.replace(**PERTURBED)
        return q, mj.reference_preset(q, "validation", duration=3.5)
    raise ValueError(name)


@functools.lru_cache(maxsize=None)
def reference_run(name: str, rtol: float = REFERENCE_RTOL) -> dict:
    """The independent model's exact-friction closed loop of a scenario (cached)."""
    p, ref = scenario(name)
    nm = NumpyMRHS(p)
    return reference_cache.run(nm, "simulate_exact", np.asarray(ref.t), np.asarray(ref.theta_w), np.asarray(ref.theta_a), rtol=rtol, atol=rtol * 1e-3)


def errors(name: str, **simulate_kwargs) -> dict:
    """mrhs_jax.simulate(params, reference, **simulate_kwargs) (exact friction, quantised, as
    the defaults are) against :func:`reference_run`.

    **Returns:** dict with ``count_flip`` (None, or (channel, t of the first differing
    encoder reading)); ``gamma_c_rms`` (N m); ``p_b``, ``p_t``, ``h_t`` (max |error|, m) and
    their ``*_rms``; ``theta_a`` (max |error|, rad).
    """
    p, ref = scenario(name)
    r = mj.simulate(p, ref, **simulate_kwargs)
    o = reference_run(name)
    out = {"count_flip": None}
    for ch in ("enc_w", "enc_a"):
        bad = np.flatnonzero(np.asarray(getattr(r, ch)) != o[ch])
        if bad.size and out["count_flip"] is None:
            out["count_flip"] = (ch, float(o["t"][bad[0]]))
    d = lambda c: np.asarray(getattr(r, c)) - o[c]  # noqa: E731
    out["gamma_c_rms"] = float(np.sqrt(np.mean(d("gamma_c_balance") ** 2)))
    for c in ("p_b", "p_t", "h_t", "theta_a"):
        out[c] = float(np.max(np.abs(d(c))))
        out[c + "_rms"] = float(np.sqrt(np.mean(d(c) ** 2)))
    return out


def check(e: dict):
    assert e["count_flip"] is None, f"count flip: the encoder readings differ first at {e['count_flip']} (the integration error flipped a count; the quantised loops diverge from there)"
    assert e["gamma_c_rms"] <= GAMMA_C_RMS, f"Gamma_c RMS {e['gamma_c_rms'] * 1e3:.4f} mN m > 0.02"
    for c in ("p_b", "p_t", "h_t"):
        assert e[c] <= POSITION_MAX, f"{c} max {e[c] * 1e3:.5f} mm > 0.01"
    assert e["theta_a"] <= THETA_A_MAX, f"theta_a max {math.degrees(e['theta_a']):.5f} deg > 0.001"


@pytest.mark.parametrize("name", ["ring", "paper_like", "perturbed"])
def test_default_settings_meet_the_sensor_level_accuracy(name):
    check(errors(name))


def test_the_scenarios_exercise_the_loop():
    # the comparisons are not vacuous: the rod rings (Gamma_c swings far above the
    # threshold), the motors stick and slip, and the platform moves
    for name in ("ring", "paper_like", "perturbed"):
        o = reference_run(name)
        assert np.std(o["gamma_c_balance"]) > 10 * GAMMA_C_RMS, name
        assert len(o["events"]) >= 4, name
        assert o["stuck"][:, 1].any() and not o["stuck"][:, 1].all(), name
    assert np.ptp(reference_run("paper_like")["p_b"]) > 0.25
    assert np.ptp(reference_run("perturbed")["p_b"]) > 0.05
    ring = reference_run("ring")
    late = ring["t"] > 1.0
    assert np.ptp(ring["gamma_c_balance"][late]) > 10 * GAMMA_C_RMS  # still ringing after the step


def test_harness_passes_rk4_at_four_times_the_steps():
    # RK4 with 4 x 22 steps per tick (omega_4 h = 0.25) meets every threshold (the
    # paper-like run too: docs/performance.md; left out here to spare a compilation)
    for name in ("ring", "perturbed"):
        check(errors(name, solver=mj.RK4(), substeps=88))


def test_harness_detects_rk4_at_22_steps():
    # RK4 at omega_4 h = 1 damps and detunes the 346 Hz mode; on these two runs its
    # error flips an antenna count (measured: at 1.26 s and 2.27 s), and the loops diverge
    for name in ("ring", "perturbed"):
        e = errors(name, solver=mj.RK4(), substeps=22)
        assert e["count_flip"] is not None and e["count_flip"][0] == "enc_a", (name, e)
        with pytest.raises(AssertionError):
            check(e)
