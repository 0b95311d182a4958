"""The fit of a log made by the independent NumPy/SciPy implementation, at the paper's configuration.

The log (tests/support/independent_log.py): n = 4 modes, exact stick-slip friction located by
events, DOP853 at rtol 1e-9; the paper-like run (10 s: motion, sweep, 4 s at rest for
the ring-down) through the sensor model of identification.synthesize; the truth 5-10%
away from Tables II-III in the nine parameters of Tables II-III (mixed signs). The fit
starts from Tables II-III (mj.default_params()) with identification.DEFAULT_FREE.
Every estimate must be within 1% of the truth (V_f^S, V_f^K within 5% where the data
bound them: finite standard error) and within 3 standard errors, the rod's damping
(free by default, truth 0) within 0.1% of damping or its one-sided bound above the truth;
reduced chi-square below 1.2.
"""

import math

import numpy as np
import pytest
from independent_log import independent_log

import identification as idn
import mrhs_jax as mj

pytestmark = pytest.mark.slow  # minutes of compilation and simulation: CI runs it; `-m "not slow"` skips it

# the truth: Tables II-III moved 5-10%, mixed signs (values in no parameter file)
TRUTH = {
    "antenna.EI": 0.08671 * 1.062, "antenna.rho": 5.3e-3 * 0.947,
    "wheel_motor.A": 8.698 * 1.071, "wheel_motor.B": 42.857 * 0.938, "wheel_motor.VfS": 340.0 * 0.942, "wheel_motor.VfK": 18.6 * 1.085,
    "antenna_motor.A": 11956.0 * 0.926, "antenna_motor.B": 200.0 * 1.057, "antenna_motor.VfS": 18.0 * 1.068,
}
FRICTION_LEVELS = ("wheel_motor.VfS", "wheel_motor.VfK", "antenna_motor.VfS", "antenna_motor.VfK")


def truth_params():
    return mj.default_params().replace(**TRUTH)


@pytest.fixture(scope="module")
def log():
    p = truth_params()
    return independent_log(p, mj.reference_preset(p, "paper-like"), seed=2024)


ZETA_ABS = 1e-3  # the damping ratio (truth often 0): within 0.1% of damping, or its one-sided bound above the truth


def check_fit(res, truth):
    """The acceptance criteria above; returns the rows (name, estimate, truth, % error, stderr multiple)."""
    rows = []
    for n, v, se in zip(res.names, res.values, res.stderr):
        t = float(np.asarray(mj.get_value(truth, n)).flat[0])
        if n == "antenna.zeta":
            if n in res.bounds:  # at 0: the one-sided bound must hold the truth
                assert res.bounds[n]["upper_95"] is not None and t <= res.bounds[n]["upper_95"] + 1e-12, (n, t, res.bounds[n])
            else:
                assert abs(v - t) < ZETA_ABS and abs(v - t) < 3 * se, (n, v, t, se)
            continue
        rows.append((n, float(v), t, 100 * (v / t - 1), abs(v - t) / se if se > 0 else math.inf))
    assert res.reduced_chi2 < 1.2, (res.reduced_chi2, rows)
    for n, v, t, pct, k in rows:
        se = float(res.stderr[res.names.index(n)])
        if n in FRICTION_LEVELS:
            if not np.isfinite(se):
                continue  # not bounded by the data (e.g. the wheel's V_f^S below the minimum push)
            assert abs(pct) < 5, (n, v, t, pct)
        else:
            assert abs(pct) < 1, (n, v, t, pct)
        assert k < 3, (n, v, t, se)
    return rows


def test_the_log_is_labelled_and_at_the_paper_configuration(log):
    assert log.synthetic and "independent" in log.meta["generator"] and log.meta["seed"] == "2024"
    import json

    sim = json.loads(log.meta["simulation"])
    assert sim["friction"] == "exact" and sim["n_modes"] == 4 and sim["rtol"] <= 1e-9 and sim["stick_slip_events"] > 0
    rec = json.loads(log.meta["params"])
    assert rec["wheel_motor.A"] == pytest.approx(TRUTH["wheel_motor.A"])
    t, g = log.channel("gamma_c")
    assert t[-1] >= 8.0
    # the rest period at the end: the references stand still, the rod rings down
    tr, ref = log.channel("theta_a_ref")
    assert np.ptp(ref[tr > 6.5]) == 0.0 and np.nanstd(g[t > 6.5]) > 0.3e-3


def test_fit_of_an_independent_implementations_log(log):
    res = idn.fit([log], mj.default_params(), free=idn.DEFAULT_FREE)
    assert list(res.names) == [mj._params.resolve_name(n) for n in idn.DEFAULT_FREE]
    check_fit(res, truth_params())


@pytest.fixture(scope="module")
def log_at_limits():
    """An 8 s experiment at the robot's limits drawn by mrhs_jax.ExcitationSpace.at_limits()
    (seed 5: 8 platform moves reversing, an antenna multisine, both at 0.8-1.0 of their
    acceleration bounds), made by the independent model at the same truth."""
    p = truth_params()
    ref = mj.ExcitationSpace.at_limits(duration=(8.0, 8.0)).sample(p, 5).reference
    return independent_log(p, ref, seed=7)


def test_fit_of_an_independent_log_at_the_robots_limits(log_at_limits):
    """The default fit of an aggressive excitation the project did not design: every
    estimate within the acceptance above, and the convergence check passed (the wheel's
    V_f^S is not bounded by this log: its minimum push exceeds it)."""
    p = truth_params()
    use = mj.MotionLimits().usage(p, mj.ExcitationSpace.at_limits(duration=(8.0, 8.0)).sample(p, 5).reference)
    assert float(use["p_b_dd"]) > 0.8 and float(use["theta_a_dd"]) > 0.8
    res = idn.fit([log_at_limits], mj.default_params())
    check_fit(res, p)
    assert res.misfit["passed"] and res.convergence["passed"], (res.misfit, res.convergence)
