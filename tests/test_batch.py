"""Batches, sharding, chunking, Monte Carlo and sensitivities."""

import os
import re
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

import mrhs_jax as mj
from mrhs_jax._batch import batch_params, batch_simulate, monte_carlo, sensitivities


@pytest.fixture(scope="module")
def five_plant_batch(params_one_mode):
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=0.8)
    pb = batch_params(params_one_mode, {"EI": jnp.array([0.07, 0.08671, 0.1, 0.12, 0.09]), "antenna_motor.k_t": jnp.array([8e-4, 1e-3, 1.2e-3, 1e-3, 9e-4])})
    return params_one_mode, ref, pb


@pytest.mark.parametrize("friction", ["smooth", "exact"])
def test_batch_equals_loop(five_plant_batch, friction):
    p, ref, pb = five_plant_batch
    res = batch_simulate(pb, ref, friction=friction, chunk_size=8)
    for i in range(5):
        q = p.replace(EI=float(pb.antenna.E[i] * pb.antenna.I[i]), **{"antenna_motor.k_t": float(pb.antenna_motor.k_t[i])})
        one = mj.simulate(q, ref, friction=friction)
        # vmap fuses the arithmetic differently: equal to rounding, amplified near zero crossings
        for c in ("gamma_c_balance", "theta_a", "p_t"):
            a, b = np.asarray(getattr(res, c)[i]), np.asarray(getattr(one, c))
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.max(np.abs(b)))
    assert res.theta_a.shape == (5, ref.t.shape[0])


def test_chunking_does_not_change_results(five_plant_batch):
    p, ref, pb = five_plant_batch
    a = batch_simulate(pb, ref, friction="smooth", chunk_size=2)  # 3 chunks, the last padded
    b = batch_simulate(pb, ref, friction="smooth", chunk_size=5)
    np.testing.assert_array_equal(np.asarray(a.p_t), np.asarray(b.p_t))
    np.testing.assert_array_equal(np.asarray(a.gamma_c), np.asarray(b.gamma_c))


def test_sharded_over_two_host_devices_equals_unsharded():
    code = textwrap.dedent("""
        import jax, numpy as np, jax.numpy as jnp
        import mrhs_jax as mj
        from mrhs_jax._batch import batch_params, batch_simulate
        mj.enable_compilation_cache()  # as the suite's own process does (tests/conftest.py)
        assert len(jax.devices()) == 2, jax.devices()
        p = mj.default_params(n_modes=1)
        ref = mj.reference_preset(p, "paper-like", duration=0.5)
        pb = batch_params(p, {"rho": jnp.linspace(4.5e-3, 6e-3, 5)})
        for friction in ("smooth", "exact"):
            a = batch_simulate(pb, ref, friction=friction, chunk_size=4)
            b = batch_simulate(pb, ref, friction=friction, chunk_size=4, devices=jax.devices()[:1])
            np.testing.assert_allclose(np.asarray(a.gamma_c_balance), np.asarray(b.gamma_c_balance), rtol=1e-12, atol=1e-15)
            np.testing.assert_array_equal(np.asarray(a.enc_w), np.asarray(b.enc_w))
            # chunks of 4 over 2 devices: 2 members per device, the last chunk padded
            assert a.theta_w.shape == (5, ref.t.shape[0]) and np.all(np.asarray(a.status) == 0)
        print("SHARDED-OK", np.asarray(a.gamma_c_balance).shape)
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SHARDED-OK (5," in out.stdout


def test_use_cpu_cores_gives_host_devices_and_refuses_when_too_late():
    code = textwrap.dedent("""
        import jax
        import mrhs_jax as mj
        assert mj.use_cpu_cores(3) == 3
        assert len(jax.devices()) == 3, jax.devices()
        assert mj.use_cpu_cores(3) == 3  # asking again for the same is fine
        try:
            mj.use_cpu_cores(2)
        except RuntimeError as exc:
            assert "before the first JAX computation" in str(exc)
            print("CORES-OK")
    """)
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "CORES-OK" in out.stdout


def test_failures_in_a_batch_are_reported(five_plant_batch):
    p, ref, _ = five_plant_batch
    # member 1 has a negative stiffness (set past the checks): its state turns non-finite
    pb = batch_params(p, {"antenna.E": jnp.array([1.15e11, -1.15e11, 1.2e11])})
    with pytest.raises(mj.SimulationError, match=r"1 of 3 simulations failed \(member 1: non-finite state"):
        batch_simulate(pb, ref, friction="smooth")
    res = batch_simulate(pb, ref, friction="smooth", raise_on_failure=False)
    assert list(np.asarray(res.status)) == [0, 1, 0]


def test_monte_carlo_zero_covariance_collapses_onto_nominal(five_plant_batch):
    p, ref, _ = five_plant_batch
    mc = monte_carlo(p, ref, ["EI", "rho"], [0.08671, 5.3e-3], np.zeros((2, 2)), 6, friction="smooth")
    nominal = mj.simulate(p, ref, friction="smooth")
    for band in mc["bands"]["p_t"]:
        np.testing.assert_allclose(band, nominal.p_t, rtol=1e-12, atol=1e-15)
    mc2 = monte_carlo(p, ref, ["EI"], [0.08671], np.array([[0.005**2]]), 16, friction="smooth", seed=1)
    lo, mid, hi = mc2["bands"]["gamma_c_balance"]
    assert np.all(lo <= mid + 1e-15) and np.all(mid <= hi + 1e-15) and np.max(hi - lo) > 0


def test_sensitivities_of_a_failing_run_raise(params_one_mode):
    # a stiff antenna motor: the run is unstable at the default step; the message is the run's own
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=0.3)
    stiff = params_one_mode.replace(**{"antenna_motor.A": 1e9})
    with pytest.raises(mj.SimulationError) as run:
        mj.simulate(stiff, ref, friction="smooth", quantization=False)
    when = str(run.value).removeprefix("simulation failed: ").removesuffix("; no result returned")
    assert when.startswith("non-finite state at t = ")
    with pytest.raises(mj.SimulationError, match=rf"^sensitivities: the simulation at the given parameters failed: {re.escape(when)}$"):
        sensitivities(stiff, ref, ["EI"])


def test_sensitivities_match_finite_differences(params_one_mode):
    # without the dead band and the minimum push (and unquantised) the loop is smooth, so finite
    # differences are a fair judge; with it, a perturbed run can switch the dead band at
    # some tick, which no derivative sees
    params_one_mode = params_one_mode.replace(**{"wheel_control.e_min": 0.0, "antenna_control.e_min": 0.0, "wheel_control.Vf_min": 0.0, "wheel_control.Vf_ff": 0.0})
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=0.6)
    names = ["EI", "antenna_motor.A", "wheel_motor.B"]
    # p_t rather than p_b: the platform is at rest for the first second of the preset, so
    # p_b is a creep of nanometres against the friction's slope at rest, whose RMS (the
    # scale of the scaled sensitivity) is so small that finite differences drown in rounding
    out = sensitivities(params_one_mode, ref, names, channels=("theta_a", "gamma_c_balance", "p_t"))
    for c in ("theta_a", "gamma_c_balance", "p_t"):
        y = out["outputs"][c]
        scale = np.sqrt(np.mean((y - y.mean()) ** 2))
        for j, n in enumerate(names):
            th = float(mj.get_value(params_one_mode, n))
            h = 1e-5  # the closed loop is stiff: the FD error falls as h^2 down to here (checked)

            def run(f):
                r = mj.simulate(params_one_mode.replace(**{n: th * f}), ref, friction="smooth", quantization=False)
                return np.asarray(getattr(r, c))

            fd = (run(np.exp(h)) - run(np.exp(-h))) / (2 * h) / scale
            # FD noise is relative to the channel's largest sensitivity, not to this parameter's
            np.testing.assert_allclose(out["S"][c][:, j], fd, rtol=1e-3, atol=3e-4 * np.max(np.abs(out["S"][c])))
    # the antenna gain matters more to theta_a than the wheel's pole does
    rank = [n for n, _ in out["ranking"]["theta_a"]]
    assert rank.index("antenna_motor.A") < rank.index("wheel_motor.B")


def test_memory_map_check_warns_once_near_the_limit(monkeypatch):
    from mrhs_jax import _devices

    if not os.path.exists("/proc/self/maps") or not os.path.exists("/proc/sys/vm/max_map_count"):
        pytest.skip("Linux /proc only")
    monkeypatch.setattr(_devices, "_WARNED", [False])
    assert _devices.check_memory_maps(fraction=2.0) is False  # far from the limit: silent
    with pytest.warns(RuntimeWarning, match="vm.max_map_count"):
        assert _devices.check_memory_maps(fraction=0.0) is True
    assert _devices.check_memory_maps(fraction=0.0) is False  # once per process
