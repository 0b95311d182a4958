"""Accuracy of mrhs_jax.simulate at its default settings on excitations at the robot's limits.

The presets of tests/test_accuracy.py are gentle; these are not: three random draws of
``mrhs_jax.ExcitationSpace.at_limits()`` (short platform moves reversing often and antenna
oscillations of 2-5 Hz, both at 0.8-1.0 of their acceleration bounds) and the project's own
minimax experiment design (benchmarks/results/design_minimax_exact_q_reference.csv), each
against the independent model (tests/support/numpy_model.py: exact stick-slip by events, DOP853 at
rtol 1e-11). Bounds (tests/support/accuracy_support.py): Gamma_c 0.005 mN m RMS, positions 0.005 mm,

- on the replay of the independent run's voltages (the fit's path) and on the closed loop
  with the exact angles fed back: everywhere;
- on the quantised closed loop: up to the first count flip, and a flip only where the
  independent run's angle lies closer to the count boundary than the simulation's error
  (the quantised loops then diverge, each a valid run of the robot).

The design, run at 8 steps per period before the simultaneous-events fix, put Gamma_c 0.045
mN m RMS off (an antenna stop and a wheel reversal in one solver step).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
import reference_cache
from accuracy_support import compare, within
from numpy_model import NumpyMRHS

import mrhs_jax as mj

pytestmark = pytest.mark.slow  # minutes of simulation: CI runs it; `-m "not slow"` skips it

DESIGN = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "design_minimax_exact_q_reference.csv"
# the reference's tolerance: at rtol 1e-9 the independent model decided a marginal antenna
# breakaway the other way on one draw of the trial (benchmarks/results/accuracy_limits.json)
RTOL = 1e-11
SEEDS = (101, 102, 103)  # draws of the trial's space that no case of benchmarks/trials/accuracy_limits.py uses


@functools.lru_cache(maxsize=None)
def case(name):
    p = mj.default_params()
    ref = mj.read_reference_csv(p, DESIGN) if name == "design" else mj.ExcitationSpace.at_limits().sample(p, int(name)).reference
    args = (np.asarray(ref.t), np.asarray(ref.theta_w), np.asarray(ref.theta_a))
    o = reference_cache.run(NumpyMRHS(p), "simulate_exact", *args, rtol=RTOL, atol=RTOL * 1e-3)
    return p, ref, o


NAMES = [str(s) for s in SEEDS] + ["design"]


def test_the_draws_are_at_the_limits():
    p = mj.default_params()
    for name in NAMES[:3]:
        use = mj.MotionLimits().usage(p, case(name)[1])
        assert 0.79 <= float(use["p_b_dd"]) <= 1.0 and 0.79 <= float(use["theta_a_dd"]) <= 1.0, use
        assert all(float(v) <= 1.0 + 1e-9 for v in use.values()), use
        moves = mj.ExcitationSpace.at_limits().sample(p, int(name)).description["platform_moves"]
        assert np.count_nonzero(np.diff(np.sign([m["distance_m"] for m in moves]))) >= 1, moves  # the platform reverses
    assert len(case("design")[2]["events"]) > 100


@pytest.mark.parametrize("name", NAMES)
def test_replay_at_the_limits(name):
    p, ref, o = case(name)
    e = compare(mj.simulate(p, ref, voltages=(o["V_w"], o["V_a"])), o, p, quantised=False)  # nothing fed back: every tick compared
    assert within(e), e


@pytest.mark.parametrize("name", NAMES)
def test_closed_loop_at_the_limits(name):
    p, ref, o = case(name)
    e = compare(mj.simulate(p, ref), o, p)
    assert within(e), e
    flip = e["count_flip"]
    if flip is not None:  # only at a tick whose true angle is closer to the boundary than the error
        assert flip["boundary_distance_counts"] < abs(flip["angle_error_counts"]), e


@pytest.mark.parametrize("name", NAMES[:2])
def test_unquantised_closed_loop_at_the_limits(name):
    p, ref, _ = case(name)
    o = reference_cache.run(NumpyMRHS(p, quantization=False), "simulate_exact", np.asarray(ref.t), np.asarray(ref.theta_w),
                            np.asarray(ref.theta_a), rtol=RTOL, atol=RTOL * 1e-3)
    e = compare(mj.simulate(p, ref, quantization=False), o, p, quantised=False)
    assert e["count_flip"] is None and within(e), e
