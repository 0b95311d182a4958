"""Controllers as objects: a newcomer's controller is one class (state, FT reading, both
motors at once); the loop saturates and delays whatever it commands; gradients flow
through a controller's constants; the in-loop sensors; the drives (closed loop, replay,
observer) as objects, the same runs as their shorthands."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrhs_jax as mj


def _still(params, duration=0.3):
    t = np.array([0.0, duration])
    return mj.reference_from_arrays(params, t, p_b=np.zeros(2), theta_a=np.zeros(2))


class Burst(mj.AbstractController):
    """Pushes the antenna with `V` cu for the first `n` ticks, then nothing: a tick counter as state."""

    V: float
    n: int = eqx.field(static=True)

    def init(self, params, observation):
        return jnp.asarray(0, jnp.int32)

    def __call__(self, params, observation, state, setpoint):
        v = jnp.where(state < self.n, self.V, 0.0)
        return jnp.stack([0.0 * v, v]), state + 1


class TorqueFeedback(mj.AbstractController):
    """Commands the antenna motor in proportion to the FT sensor's reading."""

    gain: float  # cu per N m

    def init(self, params, observation):
        return ()

    def __call__(self, params, observation, state, setpoint):
        return jnp.stack([jnp.zeros(()), self.gain * observation.gamma_c]), state


def test_a_controller_with_state_is_one_class(params_one_mode):
    ref = _still(params_one_mode)
    r = mj.simulate(params_one_mode, ref, controller=Burst(V=60.0, n=5))
    L = params_one_mode.delay_ticks(params_one_mode.antenna_motor)
    V_a = np.asarray(r.V_a)
    # the loop's delay of Table II: the first command arrives L ticks later, held one period each
    np.testing.assert_array_equal(V_a[:L], 0.0)
    np.testing.assert_array_equal(V_a[L : L + 5], 60.0)
    np.testing.assert_array_equal(V_a[L + 5 :], 0.0)
    assert float(r.theta_a[-1]) > 1e-4  # 60 cu breaks the antenna away (V_f^S 18 cu + the rod's weight)


def test_the_loop_saturates_what_a_controller_commands(params_one_mode):
    r = mj.simulate(params_one_mode, _still(params_one_mode), controller=Burst(V=1e6, n=3))
    assert float(np.max(np.asarray(r.V_a))) == float(params_one_mode.antenna_control.V_sat)


def test_a_controller_reads_the_ft_sensor_with_its_offset(params_one_mode):
    ref = _still(params_one_mode, 0.2)
    offset = 2e-3  # N m
    gain = 1000.0  # cu / N m
    base = mj.simulate(params_one_mode, ref, controller=TorqueFeedback(gain=0.0))
    r = mj.simulate(params_one_mode, ref, controller=TorqueFeedback(gain=gain), sensors=mj.Sensors(ft_offset=offset))
    L = params_one_mode.delay_ticks(params_one_mode.antenna_motor)
    # at the first tick the rod hangs in static equilibrium: the command is gain (Gamma_c + offset)
    want = gain * (float(base.gamma_c[0]) + offset)
    assert float(r.V_a[L]) == pytest.approx(want, rel=1e-12)
    # every applied command is the gain times the reading L ticks earlier (while it is within saturation)
    np.testing.assert_allclose(np.asarray(r.V_a)[L:], gain * (np.asarray(r.gamma_c)[:-L] + offset), rtol=1e-12)


def test_the_ft_sensors_noise_is_seeded_and_in_the_loop(params_one_mode):
    ref = _still(params_one_mode, 0.2)
    runs = [mj.simulate(params_one_mode, ref, controller=TorqueFeedback(gain=1000.0), sensors=mj.Sensors(ft_noise=1e-3, seed=s)) for s in (1, 1, 2)]
    V = [np.asarray(r.V_a) for r in runs]
    np.testing.assert_array_equal(V[0], V[1])
    assert not np.array_equal(V[0], V[2])
    L = params_one_mode.delay_ticks(params_one_mode.antenna_motor)
    noise = V[0][L:] / 1000.0 - np.asarray(runs[0].gamma_c)[:-L]
    assert 0.5e-3 < float(np.std(noise)) < 2e-3  # about the 1 mN m asked for


def test_table_ii_controller_is_the_default(params):
    ref = mj.reference_preset(params, "ring", duration=1.0)
    a = mj.simulate(params, ref)
    b = mj.simulate(params, ref, controller=mj.TableIIController(mj.DeadbandCompensator(), mj.DeadbandCompensator()))
    for s in ("theta_w", "theta_a", "gamma_c", "V_a", "enc_a"):
        np.testing.assert_array_equal(np.asarray(getattr(a, s)), np.asarray(getattr(b, s)))


def test_gradient_through_a_controllers_constant_matches_finite_differences(params_one_mode):
    ref = mj.reference_preset(params_one_mode, "ring", duration=1.0)

    class Pd(mj.AbstractController):
        """Table II's wheel law, and on the antenna a proportional-derivative law on the encoder with a state (the last reading)."""

        kp: jax.Array
        kd: jax.Array

        def init(self, params, observation):
            return observation.enc_a

        def __call__(self, params, observation, state, setpoint):
            am = params.antenna_motor
            c = params.motor_unit_per_rad(am)
            e = setpoint.theta_a * c - observation.enc_a * am.rad_per_count * c
            de = -(observation.enc_a - state) * am.rad_per_count * c / params.Ts
            wheel = mj.TableIIController()(params, observation, (), setpoint)[0][0]
            return jnp.stack([wheel, self.kp * e + self.kd * de]), observation.enc_a

    def loss(kp):
        r = mj.simulate(params_one_mode, ref, controller=Pd(kp=kp, kd=jnp.asarray(2.0)), friction="smooth", quantization=False, check=False)
        return jnp.sum((r.theta_a - r.theta_a_ref) ** 2)

    kp = jnp.asarray(20.0)
    g = float(jax.grad(loss)(kp))
    h = 1e-3
    fd = (float(loss(kp + h)) - float(loss(kp - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-5)
    assert abs(g) > 0


def test_bad_controller_arguments_are_refused(params_one_mode):
    ref = _still(params_one_mode)
    with pytest.raises(ValueError, match="not both"):
        mj.simulate(params_one_mode, ref, controller=mj.TableIIController(), compensator=(mj.DeadbandCompensator(), mj.DeadbandCompensator()))
    with pytest.raises(TypeError, match="AbstractController"):
        mj.simulate(params_one_mode, ref, controller=lambda *a: None)
    with pytest.raises(TypeError, match="pair"):
        mj.simulate(params_one_mode, ref, compensator=(mj.DeadbandCompensator(),))
    with pytest.raises(ValueError, match="not both"):
        mj.simulate(params_one_mode, ref, sensors=mj.Sensors(), quantization=False)
    with pytest.raises(ValueError, match=">= 0"):
        mj.Sensors(ft_noise=-1.0)
    with pytest.raises(ValueError, match="finite"):
        mj.Sensors(ft_offset=float("nan"))
    with pytest.raises(TypeError):
        class Incomplete(mj.AbstractController):  # no __call__: cannot be made
            def init(self, params, observation):
                return ()
        Incomplete()


def test_the_api_docs_controller_example_runs(params_one_mode):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "api.md").read_text()
    block = next(b for b in re.findall(r"```python\n(.*?)```", text, flags=re.S) if "class Damping" in b)
    ns = {"mj": mj, "p": params_one_mode, "ref": mj.reference_preset(params_one_mode, "ring", duration=0.6)}
    exec(block, ns)
    run = ns["run"]
    assert int(run.status) == 0
    plain = mj.simulate(params_one_mode, ns["ref"])
    assert not np.array_equal(np.asarray(run.V_a), np.asarray(plain.V_a))  # the damping term acts


def test_the_fit_runs_a_logs_controller_in_the_closed_loop(params_one_mode):
    import identification as idn

    ref = _still(params_one_mode, 0.3)
    log = idn.synthesize(params_one_mode, ref, seed=0)
    sim, _ = idn.simulate_log(params_one_mode, log, idn.SimOptions(loop="closed", friction="exact", controller=Burst(V=60.0, n=5)))
    L = params_one_mode.delay_ticks(params_one_mode.antenna_motor)
    from identification._data import K_FINE

    V_a = np.asarray(sim.V_a)[::K_FINE]  # the fine grid's samples at the ticks
    np.testing.assert_array_equal(V_a[L : L + 5], 60.0)
    np.testing.assert_array_equal(V_a[L + 5 :], 0.0)


def test_drives_are_the_shorthands(params_one_mode):
    ref = mj.reference_preset(params_one_mode, "ring", duration=0.5)
    closed = mj.simulate(params_one_mode, ref)
    V = (np.asarray(closed.V_w), np.asarray(closed.V_a))
    meas = (np.asarray(closed.theta_w), np.asarray(closed.theta_a) + 1e-3)
    pairs = [
        (mj.simulate(params_one_mode, ref, drive=mj.ClosedLoop()), closed),
        (mj.simulate(params_one_mode, ref, drive=mj.Replay(np.stack(V, axis=1))), mj.simulate(params_one_mode, ref, voltages=V)),
        (mj.simulate(params_one_mode, ref, drive=mj.Observer(V, meas, (30.0, 800.0))), mj.simulate(params_one_mode, ref, voltages=V, voltage_feedback=(*meas, (30.0, 800.0)))),
    ]
    for a, b in pairs:
        for s in ("theta_w", "theta_a", "phi", "V_w", "V_a"):
            np.testing.assert_array_equal(np.asarray(getattr(a, s)), np.asarray(getattr(b, s)))
    # the replay of the closed loop's own voltages is the closed loop
    np.testing.assert_array_equal(np.asarray(pairs[1][0].theta_a), np.asarray(closed.theta_a))


def test_bad_drives_are_refused(params_one_mode):
    ref = _still(params_one_mode)
    K = int(ref.t.shape[0])
    with pytest.raises(ValueError, match=f"{K} samples"):
        mj.simulate(params_one_mode, ref, drive=mj.Replay(np.zeros((K + 1, 2))))
    with pytest.raises(ValueError, match="two arrays"):
        mj.Replay((np.zeros(K), np.zeros(K - 1)))
    with pytest.raises(ValueError, match="gains"):
        mj.simulate(params_one_mode, ref, drive=mj.Observer(np.zeros((K, 2)), np.zeros((K, 2)), (1.0, 2.0, 3.0)))
    with pytest.raises(ValueError, match="not both"):
        mj.simulate(params_one_mode, ref, drive=mj.ClosedLoop(), voltages=(np.zeros(K), np.zeros(K)))
    with pytest.raises(ValueError, match="replay"):
        mj.simulate(params_one_mode, ref, controller=mj.TableIIController(), voltages=(np.zeros(K), np.zeros(K)))
    with pytest.raises(TypeError, match="AbstractDrive"):
        mj.simulate(params_one_mode, ref, drive="closed")
    with pytest.raises(TypeError, match="AbstractController"):
        mj.ClosedLoop(controller=mj.DeadbandCompensator())


def test_friction_laws_are_the_shorthands(params_one_mode):
    ref = mj.reference_preset(params_one_mode, "ring", duration=0.5)
    pairs = [
        (mj.simulate(params_one_mode, ref, friction=mj.ExactFriction()), mj.simulate(params_one_mode, ref, friction="exact")),
        (mj.simulate(params_one_mode, ref, friction=mj.SmoothFriction((3.0, 50.0))), mj.simulate(params_one_mode, ref, friction="smooth", smoothing=(3.0, 50.0))),
    ]
    for a, b in pairs:
        assert a.friction == b.friction
        for s in ("theta_a", "phi", "V_a", "gamma_c"):
            np.testing.assert_array_equal(np.asarray(getattr(a, s)), np.asarray(getattr(b, s)))
    assert pairs[1][0].friction == "smooth"
    # one allowed switch per period is too few for the ring's stick-slip: the run says so
    with pytest.raises(mj.SimulationError, match="too many stick-slip events"):
        mj.simulate(params_one_mode, mj.reference_preset(params_one_mode, "paper-like", duration=3.0), friction=mj.ExactFriction(max_events=1))


def test_bad_friction_laws_are_refused(params_one_mode):
    ref = _still(params_one_mode)
    with pytest.raises(ValueError, match="belong to the friction object"):
        mj.simulate(params_one_mode, ref, friction=mj.SmoothFriction(), smoothing=(1.0, 1.0))
    with pytest.raises(ValueError, match="friction must be"):
        mj.simulate(params_one_mode, ref, friction="coulomb")
    for bad in [(0.0, 1.0), (1.0,), (float("nan"), 1.0), (-1.0, 2.0)]:
        with pytest.raises(ValueError, match="smoothing velocities"):
            mj.SmoothFriction(bad)
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="max_events"):
            mj.ExactFriction(max_events=bad)


def test_a_controllers_mistakes_are_named_before_the_run(params_one_mode):
    ref = _still(params_one_mode)

    class OneCommand(mj.AbstractController):
        def init(self, params, observation):
            return ()

        def __call__(self, params, observation, state, setpoint):
            return jnp.zeros(3), state

    class GrowingState(mj.AbstractController):
        def init(self, params, observation):
            return jnp.zeros(1)

        def __call__(self, params, observation, state, setpoint):
            return jnp.zeros(2), jnp.zeros(2)

    class NoPair(mj.AbstractController):
        def init(self, params, observation):
            return ()

        def __call__(self, params, observation, state, setpoint):
            return jnp.zeros(2)

    class Broken(mj.AbstractController):
        def init(self, params, observation):
            return ()

        def __call__(self, params, observation, state, setpoint):
            return observation.no_such_reading, state

    for c, what in [(OneCommand(), "shape \\(2,\\)"), (GrowingState(), "structure, shapes and dtypes"), (NoPair(), "\\(commands, state\\)"),
                    (Broken(), "Broken.*no_such_reading")]:
        with pytest.raises(TypeError, match=what):
            mj.simulate(params_one_mode, ref, controller=c)
