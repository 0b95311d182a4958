"""mrhs_jax.simulate against the independent NumPy/SciPy implementation (tests/numpy_model.py)."""

import numpy as np
import pytest
from numpy_model import NumpyMRHS

import mrhs_jax as mj


@pytest.mark.parametrize("overrides", [{}, {"model": {"wheel_load": "virtual_work", "n_modes": 2}, "antenna_motor": {"k_t": 1.3e-3},
                                            "antenna": {"zeta": 0.01}, "platform": {"e": 0.004}}])
def test_closed_loop_matches_numpy_scipy(overrides):
    p = mj.load_params({"model": {"n_modes": 2}, **overrides})
    ref = mj.reference_preset(p, "validation", duration=1.5)
    r = mj.simulate(p, ref, friction="smooth", quantization=False, substeps=40)
    nm = NumpyMRHS(p, quantization=False)
    o = nm.simulate(np.asarray(ref.t), np.asarray(ref.theta_w), np.asarray(ref.theta_a), rtol=1e-10, atol=1e-13, fast=False)
    for c, tol in (("theta_w", 1e-7), ("theta_a", 1e-6), ("w_tip", 1e-5), ("gamma_c", 1e-4), ("V_w", 1e-6), ("V_a", 1e-5)):
        a, b = np.asarray(getattr(r, c)), o[c]
        err = np.max(np.abs(a - b)) / np.max(np.abs(b))
        assert err < tol, (c, err)
