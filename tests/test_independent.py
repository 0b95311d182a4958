"""mrhs_jax.simulate against the independent NumPy/SciPy implementation (tests/support/numpy_model.py)."""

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


# ---------------------------------------------------------------------------------------
# The independent reference itself: modal constants, exact stick-slip by events, convergence
# ---------------------------------------------------------------------------------------

from numpy_model import modal_constants_np  # noqa: E402


def test_independent_modal_constants_are_the_known_answers():
    c = modal_constants_np(8)
    np.testing.assert_allclose(c["beta_L"][:4], [1.87510407, 4.69409113, 7.85475744, 10.99554073], atol=5e-9)
    np.testing.assert_allclose(c["I0"][:4] ** 2, [0.6131, 0.1883, 0.0647, 0.0331], atol=5e-5)  # effective mass fractions
    # closed forms of the clamped-free mode with int chi^2 = 1: int chi = 2 sigma / bL, int xi chi = 2 / bL^2
    b = c["beta_L"]
    sigma = (np.cosh(b) + np.cos(b)) / (np.sinh(b) + np.sin(b))
    np.testing.assert_allclose(c["I0"], 2 * sigma / b, rtol=1e-12)
    np.testing.assert_allclose(c["I1"], 2 / b**2, rtol=1e-12)
    np.testing.assert_allclose(np.abs(c["chi_1"]), 2.0, rtol=1e-12)  # clamped-free tip value, int chi^2 = 1
    # against the package's constants (computed another way: Newton roots, Gauss-Legendre)
    from mrhs_jax._modal import modal_constants

    m = modal_constants(8)
    for k in c:
        np.testing.assert_allclose(c[k], m[k], rtol=1e-11, atol=1e-12, err_msg=k)


@pytest.fixture(scope="module")
def ring_exact():
    p = mj.default_params()
    ref = mj.reference_preset(p, "ring", duration=1.1)
    args = (np.asarray(ref.t), np.asarray(ref.theta_w), np.asarray(ref.theta_a))
    nm = NumpyMRHS(p)
    return nm, nm.simulate_exact(*args, rtol=1e-9, atol=1e-12), nm.simulate_exact(*args, rtol=1e-11, atol=1e-14)


def test_exact_reference_events_lie_on_the_switching_conditions(ring_exact):
    nm, o, _ = ring_exact
    assert len(o["events"]) >= 6  # the antenna sticks and slips after the step
    for t, j, old, new, g in o["events"]:
        scale = 1e3 if old != 0 else nm.mot[j]["VfS"]  # velocity (u/s; ~1e3 while moving) or holding voltage (cu)
        assert abs(g) < 1e-9 * scale, (t, j, old, new, g)
        assert new != old
    # at every tick a stuck motor is held: |V - Gamma^u / k_t| <= V_f^S
    n = nm.n
    for y, V, st in zip(o["state"], np.stack([o["V_w"], o["V_a"]], 1), o["stuck"]):
        mode = tuple(0 if s else 1 for s in st)  # the slipping direction does not change a stuck motor's test
        _, _, v_req = nm.solve(y, V, (nm.mot[0]["VfK"] * mode[0], nm.mot[1]["VfK"] * mode[1]), st)
        for j in range(2):
            if st[j]:
                assert abs(v_req[j]) <= nm.mot[j]["VfS"] * (1 + 1e-9) and y[n + 2 + j] == 0.0


def test_exact_reference_converges_in_rtol(ring_exact):
    # rtol 1e-9 against 1e-11: the same switches, and differences 1000 x below the accuracy
    # thresholds of tests/test_accuracy.py (0.02 mN m, 0.01 mm, 0.001 deg)
    _, a, b = ring_exact
    assert [e[1:4] for e in a["events"]] == [e[1:4] for e in b["events"]]
    np.testing.assert_allclose([e[0] for e in a["events"]], [e[0] for e in b["events"]], atol=1e-8)
    assert np.array_equal(a["enc_a"], b["enc_a"]) and np.array_equal(a["stuck"], b["stuck"])
    assert np.sqrt(np.mean((a["gamma_c_balance"] - b["gamma_c_balance"]) ** 2)) < 2e-8
    for c in ("p_b", "p_t", "h_t"):
        assert np.max(np.abs(a[c] - b[c])) < 1e-8, c
    assert np.max(np.abs(a["theta_a"] - b["theta_a"])) < np.radians(1e-6)


def test_exact_reference_agrees_with_the_smooth_path_where_no_motor_sticks():
    # the exact and smooth paths share the plant (NumpyMRHS.solve); with both motors
    # slipping, the exact law is V_f^K sign(v) and the smooth law tends to it for |v| >> v_s.
    # Open loop from a state moving fast in both motors, over 20 ms (no stop in that time):
    p = mj.default_params()
    nm = NumpyMRHS(p, smoothing=(1e-3, 1e-3))
    n = nm.n
    y0 = nm._initial([0.0], [0.2])
    y0[n + 2], y0[n + 3] = 3.0, 1.0  # rad/s: 143 and 8185 counts/s, far above v_s
    V = np.array([1500.0, 600.0])
    from scipy.integrate import solve_ivp

    ex = solve_ivp(nm.rhs_exact, (0, 0.02), y0, method="DOP853", rtol=1e-11, atol=1e-14, args=(V, (1, 1)))
    sm = solve_ivp(nm.rhs, (0, 0.02), y0, method="DOP853", rtol=1e-11, atol=1e-14, args=(V,))
    sf = solve_ivp(nm.rhs_fast, (0, 0.02), y0, method="DOP853", rtol=1e-11, atol=1e-14, args=(V,))
    assert np.min(ex.y[n + 2, :]) > 0 and np.min(ex.y[n + 3, :]) > 0  # never stops
    np.testing.assert_allclose(sm.y[:, -1], ex.y[:, -1], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(sf.y[:, -1], ex.y[:, -1], rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("overrides", [{}, {"model": {"wheel_load": "virtual_work", "n_modes": 3}, "antenna": {"zeta": 0.02}}])
def test_block_elimination_equals_the_full_mass_matrix_solve(overrides):
    # NumpyMRHS.solve (2x2 Schur complement) against solve_generic (the (n+2)x(n+2) matrix
    # assembled row by row, numpy.linalg.solve), random states, voltages and stuck flags
    nm = NumpyMRHS(mj.load_params(overrides))
    rng = np.random.default_rng(3)
    for _ in range(40):
        y = rng.standard_normal(2 * nm.n + 4)
        y[2 : 2 + nm.n] *= 1e-3
        y[nm.n + 4 :] *= 0.3
        V, Vf, stuck = 300 * rng.standard_normal(2), 20 * rng.standard_normal(2), tuple(rng.random(2) < 0.4)
        for a, b in zip(nm.solve(y, V, Vf, stuck), nm.solve_generic(y, V, Vf, stuck)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-11, atol=1e-13)
        if stuck[0]:
            assert nm.solve(y, V, Vf, stuck)[0][0] == 0.0


def test_reference_cache_returns_the_models_own_run_and_keys_on_its_constants(tmp_path, monkeypatch):
    import reference_cache

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("MRHS_JAX_CACHE", raising=False)
    p = mj.default_params(n_modes=1)
    ref = mj.reference_preset(p, "ring", duration=0.6)
    args = (np.asarray(ref.t), np.asarray(ref.theta_w), np.asarray(ref.theta_a))
    direct = NumpyMRHS(p).simulate_exact(*args, rtol=1e-7, atol=1e-10)
    nm = NumpyMRHS(p)
    first = reference_cache.run(nm, "simulate_exact", *args, rtol=1e-7, atol=1e-10)
    n1 = nm.nfev
    assert n1 > 0 and len(list((tmp_path / "mrhs-jax" / "test-references").glob("*.pkl"))) == 1
    again = reference_cache.run(nm, "simulate_exact", *args, rtol=1e-7, atol=1e-10)  # read back
    assert nm.nfev == 2 * n1  # counted as if it had run
    for k in ("enc_w", "enc_a", "gamma_c_balance", "V_a"):
        np.testing.assert_array_equal(first[k], direct[k], err_msg=k)
        np.testing.assert_array_equal(again[k], direct[k], err_msg=k)
    # another constant of the model, or another tolerance, is another entry
    other = NumpyMRHS(p.replace(EI=0.08671 * 1.01))
    assert reference_cache.key(other, "simulate_exact", args, {"rtol": 1e-7, "atol": 1e-10}) != reference_cache.key(nm, "simulate_exact", args, {"rtol": 1e-7, "atol": 1e-10})
    assert reference_cache.key(nm, "simulate_exact", args, {"rtol": 1e-8, "atol": 1e-10}) != reference_cache.key(nm, "simulate_exact", args, {"rtol": 1e-7, "atol": 1e-10})
    monkeypatch.setenv("MRHS_JAX_CACHE", "off")
    assert reference_cache.folder() is None
