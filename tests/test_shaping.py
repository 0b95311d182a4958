"""Vibration-free moves: the ZV/ZVD shapers against their closed forms and the residual
they must cancel, the limits, and a shaped move beating the quintic with exact friction."""

import math

import numpy as np
import pytest

import mrhs_jax as mj

pytestmark = pytest.mark.slow  # minutes of compilation and simulation: CI runs it; `-m "not slow"` skips it


@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.2])
def test_zv_zvd_closed_forms_and_zero_residual(zeta):
    w = 63.3
    wd = w * math.sqrt(1 - zeta**2)
    K = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    zv, zvd = mj.zv_shaper(w, zeta), mj.zvd_shaper(w, zeta)
    np.testing.assert_allclose(zv.amplitudes, [1 / (1 + K), K / (1 + K)], rtol=1e-14)
    np.testing.assert_allclose(zv.times, [0.0, math.pi / wd], rtol=1e-14)
    np.testing.assert_allclose(zvd.amplitudes, np.array([1, 2 * K, K * K]) / (1 + K) ** 2, rtol=1e-14)
    np.testing.assert_allclose(zvd.times, [0.0, math.pi / wd, 2 * math.pi / wd], rtol=1e-14)
    for s in (zv, zvd):
        assert sum(s.amplitudes) == pytest.approx(1.0, abs=1e-14)
        # residual vibration of a damped mode after the impulses: sum A_i e^{zeta w t_i} e^{i wd t_i} = 0
        z = sum(a * np.exp(zeta * w * t) * np.exp(1j * wd * t) for a, t in zip(s.amplitudes, s.times))
        assert abs(z) < 1e-12
    # ZVD also zeroes the derivative in the frequency (robustness to a wrong omega)
    dz = sum(a * t * np.exp(zeta * w * t) * np.exp(1j * wd * t) for a, t in zip(zvd.amplitudes, zvd.times))
    assert abs(dz) < 1e-14
    dz_zv = sum(a * t * np.exp(zeta * w * t) * np.exp(1j * wd * t) for a, t in zip(zv.amplitudes, zv.times))
    assert abs(dz_zv) > 1e-3


def test_shaped_quintic_keeps_end_points_and_time(params_one_mode):
    mv = mj.Move(theta_0=0.0, theta_1=math.radians(10), dp=0.02, duration=0.5, settle=0.5)
    sh = mj.first_mode_shaper(params_one_mode, mj.zvd_shaper)
    assert sh.length == pytest.approx(2 * math.pi / float(mj.modes(params_one_mode).omega[0]), rel=1e-12)
    ref = mj.shaped_quintic(params_one_mode, mv, sh)
    t, th, p = np.asarray(ref.t), np.asarray(ref.theta_a), np.asarray(ref.p_b)
    assert th[0] == 0.0 and p[0] == 0.0
    after = t >= mv.duration - 1e-12
    np.testing.assert_allclose(th[after], math.radians(10), rtol=1e-13)
    np.testing.assert_allclose(p[after], 0.02, rtol=1e-13)
    assert np.all(np.abs(th[~after] - math.radians(10)) > 0)  # still moving just before T
    # the quintic's peak speed 15/8 (x1 - x0) / T, by the limits' finite differences
    q = mj.quintic_move(params_one_mode, mv)
    use = mj.MotionLimits().usage(params_one_mode, q)
    vmax = 15 / 8 * math.radians(10) / mv.duration
    assert float(use["theta_a_d"]) * mj.MotionLimits().bounds(params_one_mode)["theta_a_d"] == pytest.approx(vmax, rel=2e-3)
    with pytest.raises(mj.ShapingError):
        mj.shaped_quintic(params_one_mode, mj.Move(theta_1=0.1, duration=0.05), sh)


def test_basis_frequencies_and_coefficients(params_one_mode):
    mv = mj.Move(theta_0=0.0, theta_1=math.radians(10), dp=0.02, duration=0.5)
    b = mj.ShapedMoveBasis(antenna=mj.ChannelBasis(n_envelope=3, n_modes=2, n_slow=2), platform=mj.ChannelBasis(n_modes=1, n_slow=3))
    om = b.frequencies(params_one_mode)  # a one-mode model still gives the second frequency
    # clamped-free beam: omega_2 / omega_1 = (4.694091 / 1.875104)^2
    assert om[1] / om[0] == pytest.approx((4.694091133 / 1.875104069) ** 2, rel=1e-7)
    assert om[0] == pytest.approx(float(mj.modes(params_one_mode).omega[0]), rel=1e-12)
    assert b.sizes(mv) == (2 * 3 * 2 + 2, 2 * 3 + 3)
    # a platform move: the antenna's correction stays (it may cancel the ring), in radians
    assert mj.ShapedMoveBasis().sizes(mj.Move(dp=0.1, duration=1.0)) == (12, 6)
    assert mj.ShapedMoveBasis().sizes(mj.Move(theta_1=0.1, duration=1.0)) == (12, 0)
    c = np.full(b.n_coefficients(mv), 0.01)
    ref = mj.shaped_reference(params_one_mode, mv, c, b)
    th, p = np.asarray(ref.theta_a), np.asarray(ref.p_b)
    assert th[0] == 0.0 and th[-1] == pytest.approx(math.radians(10), abs=1e-15)
    assert p[0] == 0.0 and p[-1] == pytest.approx(0.02, abs=1e-15)
    assert np.max(np.abs(th - np.asarray(mj.quintic_move(params_one_mode, mv).theta_a))) > 1e-4  # the correction is there
    with pytest.raises(mj.ShapingError, match="coefficients"):
        mj.shaped_reference(params_one_mode, mv, np.zeros(3), b)
    with pytest.raises(mj.ShapingError):
        mj.ChannelBasis(n_envelope=0)


@pytest.mark.parametrize("loop", [mj.SimOptions(friction="exact", quantization=True), mj.SimOptions(friction="smooth", quantization=False)],
                         ids=["exact", "smooth"])
def test_shaped_move_beats_quintic_with_exact_friction(params_one_mode, loop):
    mv = mj.Move(theta_0=0.0, theta_1=math.radians(10), duration=0.5, settle=0.5)
    # a one-mode model: the basis at its one frequency (the default adds the second mode's)
    sm = mj.shape_move(params_one_mode, mv, loop=loop, basis=mj.ShapedMoveBasis(antenna=mj.ChannelBasis(n_modes=1)), steps=4)
    assert sm.history[-1] < 0.1 * sm.history[0]  # the optimised objective
    assert all(v <= 1.0 + 1e-9 for v in sm.limits_usage.values())
    q = mj.residual_vibration(params_one_mode, mj.quintic_move(params_one_mode, mv), mv, friction="exact", quantization=True)
    s = mj.residual_vibration(params_one_mode, sm.reference, mv, friction="exact", quantization=True)
    assert s["w_tip_rms"] < 0.3 * q["w_tip_rms"]
    assert s["gamma_c_rms"] < 0.5 * q["gamma_c_rms"]
    if loop.friction == "exact":
        # the loop optimised is the one checked: its numbers are the check's
        assert sm.after["w_tip_rms"] == pytest.approx(s["w_tip_rms"], rel=1e-9)
        assert sm.after["gamma_c_rms"] == pytest.approx(s["gamma_c_rms"], rel=1e-9)
        assert sm.before["w_tip_rms"] == pytest.approx(q["w_tip_rms"], rel=1e-9)
    th = np.asarray(sm.reference.theta_a)
    assert th[0] == 0.0 and th[-1] == pytest.approx(math.radians(10), abs=1e-15)


def _wheel_step(params, counts, horizon):
    """The wheel's reference stepped by `counts` encoder counts at t = 0.1 s and held; nothing else moves."""
    from mrhs_jax._reference import Reference

    t = np.asarray(mj._shaping.tick_times(params, horizon))
    thw = np.where(t >= 0.1 - 1e-9, counts * float(params.wheel_motor.rad_per_count), 0.0)
    z = np.zeros_like(t)
    return Reference(t=t, p_b=z, theta_w=thw, theta_a=z)


def test_residual_vibration_says_which_motor_still_slips_after_the_move(params_one_mode):
    # Table II's wheel loop: a lurch from rest (about 3 counts) overshoots the dead band
    # (+-1 count), so a 1.05-count error starts a hunt that is still going when the run ends
    # (benchmarks/trials/wheel_hunting.py: 28 reversals in 2.9 s); with a dead band of
    # 2 counts the same error is inside the band and the wheel never slips
    mv = mj.Move(dp=1e-3, duration=0.2, settle=1.0)
    ref = _wheel_step(params_one_mode, 1.05, 1.2)
    d = mj.residual_vibration(params_one_mode, ref, mv, friction="exact", quantization=True)
    t = np.asarray(d["run"].t)
    assert d["last_slip_s"]["wheel"] == pytest.approx(float(t[-1]))
    late = mj.moving_after_move(d, mv, params_one_mode)
    assert late["wheel"] == pytest.approx(float(t[-1]) - 0.2)
    reversals = np.sum(np.diff(np.sign(np.diff(np.asarray(d["run"].theta_w))[np.abs(np.diff(np.asarray(d["run"].theta_w))) > 1e-9])) != 0)
    assert reversals >= 6  # a hunt, not one slow slide
    wide = params_one_mode.replace(**{"wheel_control.e_min": 2.0 * float(params_one_mode.wheel_motor.rad_per_count)})
    d2 = mj.residual_vibration(wide, ref, mv, friction="exact", quantization=True)
    assert d2["last_slip_s"]["wheel"] is None and "wheel" not in mj.moving_after_move(d2, mv, wide)
    # the smooth law has no rest: nothing to say
    d3 = mj.residual_vibration(params_one_mode, ref, mv, friction="smooth", quantization=False)
    assert "last_slip_s" not in d3 and mj.moving_after_move(d3, mv, params_one_mode) == {}


def test_cli_shape_warns_where_a_motor_still_slips_after_the_move(params_one_mode, capsys):
    from mrhs_cli._design import _say_moving_after

    mv = mj.Move(dp=1e-3, duration=0.5, settle=1.0)
    rows = {"quintic": {"last_slip_s": {"wheel": 1.5, "antenna": 0.51}},  # the wheel to the run's last tick
            "shaped": {"last_slip_s": {"wheel": 0.9, "antenna": None}}}
    _say_moving_after(params_one_mode, mv, rows)
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3  # the antenna's last slip one tick after T is the stop, not a hunt
    assert out[0].startswith("warning: a motor still slips after the move") and "lurches" in out[0]
    assert out[1] == "  quintic: the wheel motor still slips when the run ends, 1.00 s after the move"
    assert out[2] == "  shaped: the wheel motor last slips at t = 0.90 s, 0.40 s after the move"
    _say_moving_after(params_one_mode, mv, {"shaped": {"last_slip_s": {"wheel": None, "antenna": 0.4}}})
    assert capsys.readouterr().out == ""


def test_cli_shape_warns_where_the_shaped_reference_is_not_better(capsys):
    from mrhs_cli._design import _say_if_not_better

    rows = {"quintic": {"w_tip_rms": 2.0, "gamma_c_rms": 4.0}, "shaped": {"w_tip_rms": 2.0, "gamma_c_rms": 4.0},
            "ZVD": {"w_tip_rms": 1.0, "gamma_c_rms": 4.0}}
    _say_if_not_better([2.0, 2.0, 2.0], rows)  # every step rejected: the quintic, and ZVD below it
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and "no Levenberg-Marquardt step" in out[0]
    assert out[1].startswith("warning: the ZVD reference leaves less vibration than the shaped one") and "1.25 against 2" in out[1]
    rows["shaped"] = {"w_tip_rms": 0.2, "gamma_c_rms": 0.4}
    _say_if_not_better([2.0, 0.02], rows)
    assert capsys.readouterr().out == ""


def test_shape_move_of_a_failing_loop_raises(params_one_mode):
    mv = mj.Move(theta_0=0.0, theta_1=math.radians(10), duration=0.3, settle=0.2)
    stiff = params_one_mode.replace(**{"antenna_motor.A": 1e9})  # unstable at the default step
    with pytest.raises(mj.SimulationError, match=r"^shape_move: the closed loop on the quintic failed: "):
        mj.shape_move(stiff, mv, basis=mj.ShapedMoveBasis(antenna=mj.ChannelBasis(n_modes=1)), steps=1)


def test_shape_move_says_when_the_antenna_cannot_help(params_one_mode):
    # a platform move that keeps the antenna's angle: the antenna rests stuck, a small
    # correction leaves its error below breakaway (40 counts), so its terms' Jacobian is zero
    import io

    buf = io.StringIO()
    mv = mj.Move(dp=0.01, duration=0.4, settle=0.4)
    basis = mj.ShapedMoveBasis(antenna=mj.ChannelBasis(n_modes=1))
    sm = mj.shape_move(params_one_mode, mv, basis=basis, steps=1, progress=buf)
    text = buf.getvalue()
    assert "its first call compiles it" in text and "step  0" in text
    assert "the antenna's terms do not move the residuals" in text
    assert np.all(sm.coefficients[: basis.antenna.size] == 0.0)  # the antenna's terms never moved
