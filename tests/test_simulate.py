"""The closed-loop simulator: statics, friction, units, energy, variants, spectrum, transforms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from diffeqsolve_segment import diffeqsolve_stepping

import mrhs_jax as mj
from mrhs_jax import _simulate


class Constant(mj.AbstractCompensator):
    """Open loop: a constant command whatever the error."""

    V: float

    def __call__(self, error, ctrl, unit_per_rad):
        return self.V + 0.0 * error


def _still(params, duration=0.3, theta_a=0.0):
    t = np.array([0.0, duration])
    return mj.reference_from_arrays(params, t, p_b=np.zeros(2), theta_a=np.full(2, theta_a))


def test_rest_does_not_drift(params):
    ref = mj.reference_preset(params, "rest", duration=2.0)
    r = mj.simulate(params, ref)
    assert r.friction == "exact" and int(r.status) == 0
    np.testing.assert_array_equal(np.asarray(r.theta_w), float(ref.theta_w[0]))
    np.testing.assert_array_equal(np.asarray(r.theta_a), 0.0)
    sag = float(mj.tip_deflection(mj.modes(params), mj.static_modal_state(params, 0.0)))
    np.testing.assert_allclose(r.w_tip, sag, rtol=1e-9)
    np.testing.assert_allclose(r.gamma_c_balance, 5.3e-3 * 9.81 * 0.474**2 / 2, rtol=1e-9)
    assert np.all(np.asarray(r.stuck))
    np.testing.assert_array_equal(np.asarray(r.V_w), 0.0)


@pytest.mark.parametrize("V, moves", [(330.0, False), (350.0, True), (-339.0, False), (-345.0, True)])
def test_wheel_motor_sticks_below_VfS_and_breaks_away_above(params_one_mode, V, moves):
    r = mj.simulate(params_one_mode, _still(params_one_mode), compensator=(Constant(V), Constant(0.0)))
    dth = float(r.theta_w[-1] - r.theta_w[0])
    if moves:
        assert abs(dth) > 1e-3 and np.sign(dth) == np.sign(V)
    else:
        assert dth == 0.0 and np.all(np.asarray(r.stuck)[:, 0])


@pytest.mark.parametrize("V, moves", [(23.7, False), (24.0, True), (-12.0, False), (-12.3, True)])
def test_antenna_stiction_includes_the_rod_weight(params_one_mode, V, moves):
    # at theta_a = 0 the rod's weight needs 5.84 mN m / k_t = 5.84 cu: the motor holds for
    # -18 + 5.84 <= V <= 18 + 5.84 and breaks away outside
    r = mj.simulate(params_one_mode, _still(params_one_mode), compensator=(Constant(0.0), Constant(V)))
    dth = float(r.theta_a[-1] - r.theta_a[0])
    assert (abs(dth) > 1e-4) == moves
    if moves:
        assert np.sign(dth) == np.sign(V)


def _sweep(params, amp_deg=5.0, f=0.5, duration=2.0):
    t = np.arange(0.0, duration + 1e-9, params.Ts)
    th = np.radians(amp_deg) * np.sin(2 * np.pi * f * t) * np.clip(t / 0.5, 0, 1)
    return mj.reference_from_arrays(params, t, p_b=np.zeros_like(t), theta_a=th)


def test_antenna_follows_sweep_in_counts_and_sticks_in_degrees(params_one_mode):
    ref = _sweep(params_one_mode)
    r = mj.simulate(params_one_mode, ref)
    err = np.degrees(np.sqrt(np.mean((np.asarray(r.theta_a) - np.asarray(ref.theta_a)) ** 2)))
    assert err < 0.5 and np.ptp(np.degrees(np.asarray(r.theta_a))) > 8.0
    pdeg = mj.with_options(params_one_mode, angle_unit="degrees")
    rd = mj.simulate(pdeg, ref)
    # in degrees, breakaway needs V_f^S / K_c = 40 degrees of error: a 5 degree sweep never moves it
    assert float(np.max(np.abs(np.asarray(rd.theta_a)))) == 0.0


def test_smooth_friction_function():
    v = jnp.linspace(-50, 50, 20001)
    f = mj.smooth_friction(v, 340.0, 18.6, 1.0)
    assert float(jnp.max(f)) == pytest.approx(340.0, rel=2e-4)
    np.testing.assert_allclose(mj.smooth_friction(jnp.array([40.0, -40.0]), 340.0, 18.6, 1.0), [18.6, -18.6], rtol=1e-12)
    assert float(mj.smooth_friction(0.0, 340.0, 18.6, 1.0)) == 0.0


@pytest.mark.parametrize("VfS,VfK,b,v_s", [(340.0, 18.6, 42.857 / 8.698, 5.0), (18.0, 0.0, 200.0 / 11956.0, 100.0), (340.0, 18.6, 0.0, 1.0)])
def test_smooth_friction_hump_includes_the_viscous_term(VfS, VfK, b, v_s):
    """The voltage a steady motion at v needs, V_f(v) + (B/A) v, peaks at V_f^S (near v_s)."""
    v = jnp.linspace(0.0, 3.0 * v_s, 300001)
    G = mj.smooth_friction(v, VfS, VfK, v_s, b) + b * v
    i = int(jnp.argmax(G))
    assert 0.8 * v_s < float(v[i]) < 1.3 * v_s
    assert float(G[i]) == pytest.approx(VfS, rel=1e-8)


def test_smooth_wheel_breaks_away_at_the_minimum_push(params_one_mode):
    """The wheel controller's minimum push (350 cu) is 10 cu above V_f^S: the exact motor breaks
    away at once. The smooth one must too (with the hump at V_f^S alone, the viscous term B/A v_s
    = 24.6 cu would have held it creeping below v_s = 5 counts/s)."""
    ref = _still(params_one_mode, 0.5)
    comp = (Constant(350.0), Constant(0.0))
    ex = mj.simulate(params_one_mode, ref, compensator=comp)
    c = float(params_one_mode.motor_unit_per_rad(params_one_mode.wheel_motor))
    v_ex = float(ex.theta_w_d[-1]) * c
    assert v_ex > 60.0  # counts/s: A (350 - V_f^K) / B = 67 at steady state
    delays = []
    for v_s in (5.0, 1.0):
        sm = mj.simulate(params_one_mode, ref, friction="smooth", smoothing=(v_s, 100.0), compensator=comp, substeps=64)
        assert float(sm.theta_w_d[-1]) * c == pytest.approx(v_ex, rel=0.02)
        # the smooth motor crosses the hump in a finite time: a delay of the whole motion
        delays.append(float(ex.theta_w[-1] - sm.theta_w[-1]) / float(ex.theta_w_d[-1]))
    # measured 34 ms and 7 ms; the crossing time scales as v_s / sqrt(margin): it falls with v_s
    assert 0.0 < delays[1] < 0.012 and delays[1] < delays[0] < 0.05


@pytest.mark.parametrize("V", [400.0, 300.0])
def test_smooth_friction_converges_to_exact(params_one_mode, V):
    ref = _still(params_one_mode, 0.4)
    comp = (Constant(V), Constant(0.0))
    exact = np.asarray(mj.simulate(params_one_mode, ref, compensator=comp).theta_w)
    errs = []
    for vs in (4.0, 1.0, 0.25):
        sm = mj.simulate(params_one_mode, ref, friction="smooth", smoothing=(vs, 100.0), compensator=comp, substeps=160)
        assert sm.friction == "smooth"
        errs.append(float(np.max(np.abs(np.asarray(sm.theta_w) - exact))))
    # first-order convergence in the smoothing scale (creep below V_f^S is ~ v_s)
    assert errs[2] < errs[1] < errs[0] and errs[0] / errs[2] > 4.0
    assert errs[2] < 0.1 * 0.0209  # a tenth of an encoder count of the wheel


def test_conservative_part_keeps_its_energy(params_one_mode):
    """Motors removed (B = 0, no friction, no command), zeta = 0, virtual-work wheel load, g = 0."""
    p = mj.with_options(params_one_mode, wheel_load="virtual_work").replace(
        **{"platform.g": 0.0, "wheel_motor.B": 0.0, "antenna_motor.B": 0.0, "wheel_motor.VfS": 0.0, "wheel_motor.VfK": 0.0,
           "antenna_motor.VfS": 0.0, "antenna_motor.VfK": 0.0, "wheel_control.Kc": 0.0, "wheel_control.Vf_ff": 0.0,
           "wheel_control.Vf_min": 0.0, "antenna_control.Kc": 0.0, "antenna_control.Vf_ff": 0.0, "antenna_control.Vf_min": 0.0})
    q0, qd0 = jnp.array([0.3, 0.2, 2e-4]), jnp.array([3.0, 1.5, 0.05])
    r = mj.simulate(p, _still(p, 1.0), friction="smooth", initial_state=(q0, qd0), substeps=40)
    m = mj.modes(p)
    E = np.asarray(jax.vmap(lambda y: mj.mechanical_energy(p, m, y))(r.state()))
    assert np.ptp(np.asarray(r.theta_w)) > 0.5 and np.ptp(np.asarray(r.theta_a)) > 0.5  # it really moved
    assert np.ptp(E) / E[0] < 1e-7
    # with the paper's wheel load (no cam torque) the same system is not conservative
    rp = mj.simulate(mj.with_options(p, wheel_load="paper"), _still(p, 1.0), friction="smooth", initial_state=(q0, qd0), substeps=40)
    Ep = np.asarray(jax.vmap(lambda y: mj.mechanical_energy(p, m, y))(rp.state()))
    assert np.ptp(Ep) / Ep[0] > 1e-4


def test_wheel_load_variants_differ_by_the_cam_torque(params_one_mode):
    m = mj.modes(params_one_mode)
    pv = mj.with_options(params_one_mode, wheel_load="virtual_work")
    from mrhs_jax._dynamics import accelerations

    rng = np.random.default_rng(0)
    for _ in range(3):
        q = jnp.asarray(np.concatenate([rng.normal(size=2), 1e-5 * rng.normal(size=1)]))
        qd = jnp.asarray(rng.normal(size=3))
        V, Vf, st = jnp.array([800.0, 10.0]), jnp.array([18.6, 0.0]), jnp.array([False, False])
        _, lp = accelerations(params_one_mode, m, q, qd, V, Vf, jnp.array([True, True]))
        _, lv = accelerations(pv, m, q, qd, V, Vf, jnp.array([True, True]))
        # motors held: the same motion, so the same F_a, F_r; the loads differ by
        # (F_a (-e sin) + F_r e cos) / 4, the cam torque of the eccentric wheel
        np.testing.assert_allclose(lp.forces, lv.forces, rtol=1e-12)
        F_a, F_r = lp.forces[0], lp.forces[1]
        th = q[0] + params_one_mode.platform.varphi
        e = params_one_mode.platform.e
        np.testing.assert_allclose(lv.gamma_w - lp.gamma_w, (-F_a * e * jnp.sin(th) + F_r * e * jnp.cos(th)) / 4, rtol=1e-10)
        del st
    # at rest the cam torque is M g e cos(theta_w + varphi) / 4, up to 43 mN m per wheel
    assert float(3.5 * 9.81 * 0.005 / 4) == pytest.approx(0.0429, abs=1e-4)
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=6.0)
    rp, rv = mj.simulate(params_one_mode, ref), mj.simulate(pv, ref)
    # the cam torque shows in the wheel command: the virtual-work run needs more voltage
    # on the way up the cam and less on the way down
    dV = np.asarray(rv.V_w) - np.asarray(rp.V_w)
    assert np.sqrt(np.mean(dV**2)) > 30.0
    np.testing.assert_allclose(np.asarray(rv.p_b)[-1], np.asarray(rp.p_b)[-1], atol=5e-3)


def test_first_mode_in_gamma_c_spectrum(params_one_mode):
    ref = mj.reference_preset(params_one_mode, "ring", duration=8.0)
    r = mj.simulate(params_one_mode, ref, output_substeps=4)
    t = np.asarray(r.fine.t)
    g = np.asarray(r.fine.gamma_c_balance)
    sel = t > 1.0
    from mrhs_jax._plotting import spectrum

    f, X = spectrum(t[sel], g[sel])
    # refine the peak by zero padding
    x = (g[sel] - g[sel].mean()) * np.hanning(sel.sum())
    n = 16 * x.size
    F = np.abs(np.fft.rfft(x, n))
    ff = np.fft.rfftfreq(n, t[1] - t[0])
    peak = ff[np.argmax(F * (ff > 2.0))]
    assert peak == pytest.approx(10.07, abs=0.1)
    assert f[np.argmax(X * (f > 2))] == pytest.approx(10.07, abs=0.5)


def test_gradients_through_simulate_match_finite_differences(params_one_mode):
    ref = _sweep(params_one_mode, amp_deg=3.0, f=1.0, duration=0.4)

    def loss(x):
        p = params_one_mode.replace(EI=x[0], rho=x[1], **{"antenna_motor.A": x[2]})
        r = mj.simulate(p, ref, friction="smooth", quantization=False)
        return jnp.mean(r.gamma_c_balance**2) * 1e4 + jnp.mean((r.theta_a - r.theta_a_ref) ** 2) * 1e3

    x0 = jnp.array([0.08671, 5.3e-3, 11956.0])
    g = jax.grad(loss)(x0)
    fd = []
    for i in range(3):
        h = 1e-5 * x0[i]
        e = jnp.zeros(3).at[i].set(h)
        fd.append((loss(x0 + e) - loss(x0 - e)) / (2 * h))
    np.testing.assert_allclose(g, np.array(fd), rtol=1e-4)
    assert np.all(np.abs(np.asarray(g)) > 0)


def test_vmap_matches_loop_and_no_retrace(params_one_mode):
    ref = _sweep(params_one_mode, duration=0.5)
    EIs = jnp.array([0.07, 0.08671, 0.11])

    def run(EI):
        return mj.simulate(params_one_mode.replace(EI=EI), ref, friction="smooth").gamma_c_balance

    batch = jax.vmap(run)(EIs)
    loop = jnp.stack([run(e) for e in EIs])
    np.testing.assert_allclose(batch, loop, rtol=1e-10, atol=1e-15)
    assert not np.allclose(batch[0], batch[2])
    before = _simulate.TRACE_COUNT[0]
    mj.simulate(params_one_mode.replace(EI=0.09), ref, friction="smooth")
    mj.simulate(params_one_mode.replace(EI=0.095, rho=6e-3), ref, friction="smooth")
    assert _simulate.TRACE_COUNT[0] - before <= 1  # equal structure: one trace at most


def test_exact_friction_vmaps(params_one_mode):
    ref = _sweep(params_one_mode, duration=0.5)
    run = lambda A: mj.simulate(params_one_mode.replace(**{"antenna_motor.A": A}), ref, check=False).theta_a
    As = jnp.array([10000.0, 12000.0])
    np.testing.assert_allclose(jax.vmap(run)(As), jnp.stack([run(a) for a in As]), rtol=1e-12, atol=1e-15)


def test_failure_time_is_that_of_the_first_bad_sample(params):
    """The error names the time and index of the first bad sample of the fine output (the
    result's slicing is a compiled program of its own; the message is built beside it)."""
    ref = mj.reference_preset(params, "paper-like", duration=1.0)
    kw = dict(friction="smooth", substeps=4, solver=mj.RK4(), output_substeps=2)  # 2 steps per half period: omega_4 h = 5.4, unstable
    r = mj.simulate(params, ref, check=False, **kw)
    i = int(r.fail_index)
    assert i > 0 and int(r.status) == 1
    f = r.fine
    ok = np.isfinite(np.asarray(f.theta_w)) & np.isfinite(np.asarray(f.theta_a)) & np.all(np.isfinite(np.asarray(f.phi)), axis=1)
    assert ok[:i].all() and not ok[i]
    with pytest.raises(mj.SimulationError, match=rf"non-finite state at t = {float(r.fine.t[i]):.4f} s \(sample {i}\)"):
        mj.simulate(params, ref, **kw)


def test_raise_if_failed_checks_on_the_host(params, params_one_mode):
    """A run made with check=False, here returned by a jitted function, is checked on the
    host with simulate's own message; a good run passes through; a batch lists its failed
    members."""
    ref = mj.reference_preset(params, "paper-like", duration=1.0)
    kw = dict(friction="smooth", substeps=4, solver=mj.RK4(), output_substeps=2)  # unstable, as above
    r = jax.jit(lambda p: mj.simulate(p, ref, check=False, **kw))(params)
    i = int(r.fail_index)
    assert i > 0
    with pytest.raises(mj.SimulationError, match=rf"^simulation failed: non-finite state at t = {float(r.fine.t[i]):.4f} s \(sample {i}\)$"):
        r.raise_if_failed()
    ref1 = mj.reference_preset(params_one_mode, "paper-like", duration=0.3)
    good = mj.simulate(params_one_mode, ref1, friction="smooth", check=False)
    assert good.raise_if_failed() is good
    pb = mj.batch_params(params_one_mode, {"antenna_motor.A": [11956.0, 1e9, 11000.0]})  # the second: a stiff motor, unstable at this step
    b = mj.batch_simulate(pb, ref1, friction="smooth", raise_on_failure=False)
    assert np.asarray(b.status).tolist() == [0, 1, 0]
    j = int(b.fail_index[1])
    assert not np.isfinite(np.asarray(b.theta_a[1][j])) and np.all(np.isfinite(np.asarray(b.theta_a[1][:j])))
    with pytest.raises(mj.SimulationError, match=rf"^1 of 3 batch runs failed \(member 1: non-finite state at t = {float(b.t[1][j]):.4f} s \(sample {j}\)\)$"):
        b.raise_if_failed("batch run")


def test_check_false_programs_hold_no_host_callback(params_one_mode):
    """simulate's run-time check under a transform (equinox.error_if) is a host callback, which
    JAX's persistent compilation cache does not store; with check=False the program, the
    gradient's included, holds none (the advice of simulate's docstring for cached programs)."""
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=0.2)

    def loss(x, check):
        return jnp.mean(mj.simulate(params_one_mode.replace(EI=x), ref, friction="smooth", check=check).gamma_c_balance ** 2)

    assert "callback" in jax.jit(lambda x: loss(x, True)).lower(0.08671).as_text()
    assert "callback" not in jax.jit(jax.grad(lambda x: loss(x, False))).lower(0.08671).as_text()


def test_failures_say_what_and_when(params):
    ref = mj.reference_preset(params, "paper-like", duration=1.0)
    with pytest.raises(mj.SimulationError, match=r"non-finite state at t = [0-9.]+ s"):
        mj.simulate(params, ref, friction="smooth", substeps=4, solver=mj.RK4())  # omega_4 h = 5.4: unstable
    t = np.array([0.0, 0.1])
    with pytest.raises(mj.ReferenceError, match="top speed"):
        mj.reference_from_arrays(params, t, p_b=np.array([0.0, 0.2]), theta_a=np.zeros(2))


def test_fine_output_and_tick_output_agree(params_one_mode):
    ref = _sweep(params_one_mode, duration=0.3)
    r1 = mj.simulate(params_one_mode, ref, friction="smooth")
    r4 = mj.simulate(params_one_mode, ref, friction="smooth", output_substeps=4)
    assert r4.fine.t.shape[0] == 4 * r1.t.shape[0]
    np.testing.assert_allclose(r4.fine.theta_a[::4], r4.theta_a)
    np.testing.assert_allclose(r4.theta_a, r1.theta_a, atol=1e-9)


def test_default_step_is_accurate_with_one_mode(params_one_mode):
    # regression: 8 steps per period (the old floor) put the tip 1.2 mm off after 2 s
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=2.0)
    fine = mj.simulate(params_one_mode, ref, friction="smooth", substeps=64, quantization=False)
    r = mj.simulate(params_one_mode, ref, friction="smooth", quantization=False)
    assert mj.default_substeps(1, friction="smooth") >= 16
    assert float(np.max(np.abs(np.asarray(r.h_t) - np.asarray(fine.h_t)))) < 1e-5  # m; sensor noise is 2e-4
    assert float(np.max(np.abs(np.asarray(r.gamma_c_balance) - np.asarray(fine.gamma_c_balance)))) < 1e-5  # N m; noise 1e-4


def test_replay_with_voltage_feedback(params_one_mode):
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=2.0)
    log = mj.simulate(params_one_mode, ref, friction="smooth")
    V = (log.V_w, log.V_a)
    plain = mj.simulate(params_one_mode, ref, friction="smooth", voltages=V)
    zero = mj.simulate(params_one_mode, ref, friction="smooth", voltages=V, voltage_feedback=(log.theta_w, log.theta_a, (0.0, 0.0)))
    np.testing.assert_array_equal(np.asarray(zero.theta_w), np.asarray(plain.theta_w))
    # with the antenna motor's gain 20% off, the corrected replay stays nearer the "measured" angle
    off = params_one_mode.replace(**{"antenna_motor.A": float(params_one_mode.antenna_motor.A) * 1.2})
    k = (float(params_one_mode.wheel_control.Kc * params_one_mode.motor_unit_per_rad(params_one_mode.wheel_motor)),
         float(params_one_mode.antenna_control.Kc * params_one_mode.motor_unit_per_rad(params_one_mode.antenna_motor)))
    drift = mj.simulate(off, ref, friction="smooth", voltages=V)
    held = mj.simulate(off, ref, friction="smooth", voltages=V, voltage_feedback=(log.theta_w, log.theta_a, k))
    err = lambda r: float(np.max(np.abs(np.asarray(r.theta_a) - np.asarray(log.theta_a))))  # noqa: E731
    assert err(held) < 0.5 * err(drift)
    with pytest.raises(ValueError, match="needs voltages"):
        mj.simulate(params_one_mode, ref, voltage_feedback=(log.theta_w, log.theta_a, k))


def test_exact_friction_event_times_differentiate_like_finite_differences(params_one_mode):
    """The stops and breakaways of the exact law move with the parameters; their times get
    their derivative from the implicit function theorem (mrhs_jax._stickslip._locate_event). On a
    replay of held voltages (no feedback, so no count flips) the trajectory is smooth in
    the parameters while the sequence of events stays the same: forward mode (the fit's
    Jacobians; the event segments are a while loop, so exact friction has no reverse
    mode) and central differences agree (without the implicit derivative a third of the
    outputs were off by up to 7e-6, ten times the tolerance)."""
    import diffrax

    ref = _sweep(params_one_mode, amp_deg=3.0, f=1.0, duration=0.6)
    r0 = mj.simulate(params_one_mode, ref, quantization=False)
    V = (np.asarray(r0.V_w), np.asarray(r0.V_a))
    assert np.any(np.diff(np.asarray(r0.stuck)[:, 1].astype(int)) != 0)  # the antenna sticks and slips

    def out(x, adjoint=None):
        p = params_one_mode.replace(**{"antenna_motor.B": x[0], "antenna_motor.VfK": x[1], "antenna_motor.VfS": x[2]})
        r = mj.simulate(p, ref, voltages=V, quantization=False, adjoint=adjoint, check=adjoint is None)
        return jnp.concatenate([r.theta_a[::5], 10.0 * r.gamma_c_balance[::5]])  # rad, N m x 10

    x0 = jnp.array([200.0, 7.0, 18.0])  # (the held voltages jump at the ticks: V_f^S decides breakaways there, not by events)
    J = np.asarray(jax.jacfwd(lambda x: out(x, diffrax.ForwardMode()))(x0))
    for i in range(3):
        h = 1e-6 * float(x0[i])
        e = jnp.zeros(3).at[i].set(h)
        fd = (np.asarray(out(x0 + e)) - np.asarray(out(x0 - e))) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())
    assert np.abs(J[:, 0]).max() > 0 and np.abs(J[:, 1]).max() > 0


@pytest.mark.parametrize("solver", [mj.ModalRK4(), mj.RK4()], ids=["ModalRK4", "RK4"])
def test_exact_friction_steps_are_those_of_diffeqsolve(params, solver):
    """The written-out event stepping (`mrhs_jax._stickslip._segment`) takes the steps, detects the
    events and ends the segments exactly as ``diffrax.diffeqsolve`` with a ``diffrax.Event``
    does: a 2 s ring (the antenna motor sticks and slips under the ringing rod, n = 4),
    quantised, every signal and the stick-slip timeline; RK4 bit for bit, ModalRK4 to
    rounding (its dense output is evaluated through diffrax's interpolation of the solve)."""
    ref = mj.reference_preset(params, "ring", duration=2.0)
    kw = dict(solver=solver, check=False)
    new = mj.simulate(params, ref, **kw)
    with diffeqsolve_stepping():  # tests/support/diffeqsolve_segment.py
        old = mj.simulate(params, ref, **kw)
    assert int(new.status) == 0 and int(old.status) == 0
    stuck = np.asarray(new.stuck)[:, 1]
    assert np.count_nonzero(np.diff(stuck.astype(int))) >= 4  # events happen
    np.testing.assert_array_equal(stuck, np.asarray(old.stuck)[:, 1])
    np.testing.assert_array_equal(np.asarray(new.enc_a), np.asarray(old.enc_a))
    tol = 0.0 if isinstance(solver, mj.RK4) else 1e-12
    for k in ("theta_w", "theta_a", "phi", "phi_d", "gamma_c_balance", "h_t"):
        a, b = np.asarray(getattr(new, k)), np.asarray(getattr(old, k))
        np.testing.assert_allclose(a, b, rtol=tol, atol=tol * np.abs(b).max(), err_msg=k)


def test_two_events_in_one_step_are_both_seen_and_the_earlier_taken():
    """Where both motors' conditions change sign in one solver step, the segment reports both
    and the event locator takes the earlier root (diffeqsolve reports only the first in tree
    order, the wheel's: an antenna stop earlier in the step was applied late, at the wheel's
    reversal, and on an excitation at the robot's limits that put theta_a 0.16 counts off in
    one tick, docs/performance.md "Accuracy")."""
    import diffrax

    from mrhs_jax import _simulate

    term = diffrax.ODETerm(lambda t, y, args: jnp.array([-1.0, -1.0]))
    conds = [lambda t, y, args, **kw: y[0] - 0.45, lambda t, y, args, **kw: y[1] - 0.48]  # roots at 0.55 and 0.52
    t_prev, t1, y1, interp, fired = _simulate._segment(term, mj.RK4(), conds, 0.0, 1.0, 0.1, jnp.array([1.0, 1.0]), None)
    assert (float(t_prev), float(t1)) == pytest.approx((0.5, 0.6))
    assert [bool(f) for f in fired] == [True, True]
    t_ev, y_ev, triggered = _simulate._locate_event(lambda plant: conds, jnp.asarray(0.0), interp, t_prev, t1, y1, fired, None)
    assert float(t_ev) == pytest.approx(0.52, abs=1e-12)
    np.testing.assert_allclose(np.asarray(y_ev), [0.48, 0.48], atol=1e-12)
    assert [bool(x) for x in triggered] == [False, True]  # the antenna's, not the wheel's
