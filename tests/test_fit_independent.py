"""The fit of a log made by the independent NumPy/SciPy implementation (tests/independent_log.py)."""

import pytest
from independent_log import independent_log

import identification as idn
import mrhs_jax as mj


@pytest.fixture(scope="module")
def truth():
    # parameter values that are in no file of the repository
    p = mj.default_params(n_modes=1)
    return p.replace(EI=0.08671 * 0.93, rho=5.3e-3 * 1.04, **{"antenna_motor.A": float(p.antenna_motor.A) * 1.06,
                                                                "antenna_motor.B": float(p.antenna_motor.B) * 0.95})


def test_fit_of_an_independent_implementations_log(truth):
    ref = mj.reference_preset(truth, "paper-like", duration=2.0)
    log = independent_log(truth, ref, seed=5)
    assert log.synthetic and "independent" in log.meta["generator"]
    names = ["EI", "rho", "antenna_motor.A", "antenna_motor.B"]
    res = idn.fit([log], mj.default_params(n_modes=1), free=names, strategy=idn.Strategy.replay(), max_steps=40)
    assert res.converged
    assert res.reduced_chi2 < 1.5  # the logs are reproduced within the sensor noise
    for n, v, se in zip(res.names, res.values, res.stderr):
        t = float(mj.get_value(truth, n))
        assert abs(v - t) < 4 * se, (n, v, t, se)
        assert abs(v / t - 1) < 0.02, (n, v, t)
