"""Identification on short synthetic logs: recovery, gradients, uncertainty, identifiability."""

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idn
import mrhs_jax as mj
from identification._data import prepare
from identification._freeset import FreeSet
from identification._lm import LMResult, SolveResult
from identification._residuals import SimOptions, residual_vector

QUIET = idn.SensorModel(ft_noise=0.0, ft_offset=3e-4, ft_drop=0.0, mocap_noise=0.0, mocap_drop=0.0)


@pytest.fixture(scope="module")
def clean_log(params_one_mode):
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=1.5)
    # smooth friction: the fitted model reproduces it exactly (recovery to 1e-6)
    return idn.synthesize(params_one_mode, ref, seed=3, sensors=QUIET, friction="smooth")


def _off(p, names, factor):
    for n in names:
        p = mj.set_value(p, n, mj.get_value(p, n) * factor)
    return p


def test_noise_free_recovery_to_high_precision(params_one_mode, clean_log):
    # noise-free FT and motion capture (the encoders are left out: they are quantised)
    names = ["EI", "rho"]
    start = _off(params_one_mode, names, 1.1)
    res = idn.fit([clean_log], start, free=names, strategy=idn.Strategy.replay(), channels=["gamma_c", "p_t", "h_t"], max_steps=40)
    assert res.converged
    for n, v in zip(res.names, res.values):
        truth = float(mj.get_value(params_one_mode, n))
        assert abs(v / truth - 1) < 1e-6, (n, v, truth)
    assert res.loss < 1e-6
    js = res.to_json(params_one_mode)
    e = js["parameters"]["antenna.EI"]
    assert set(e) >= {"value", "stderr", "unit", "initial"} and e["unit"] == "N m^2"
    assert e["initial"] == pytest.approx(1.1 * 0.08671)
    assert js["converged"] is True and js["iterations"] > 0
    assert js["rmse"][0]["gamma_c"]["unit"] == "N m" and js["rmse"][0]["p_t"]["unit"] == "mm"
    assert js["rmse"][0]["gamma_c"]["rmse"] < 1e-8  # the FT offset is eliminated


def test_logs_of_one_duration_have_one_shape_whatever_their_sensors_dropped(params_one_mode):
    """Two synthetic logs of one preset differ in how many motion-capture and FT samples
    their sensor models dropped; prepared, every channel is padded (masked) to K_FINE
    samples per tick (identification._data.channel_size), so both have the same shapes
    and share one compiled program. The padding's residuals are exactly zero and its
    samples are not counted."""
    import jax

    from identification import _data as D
    from identification import _residuals as R

    ref = mj.reference_preset(params_one_mode, "paper-like", duration=0.6)
    logs = [idn.synthesize(params_one_mode, ref, seed=s) for s in (1, 2)]
    d1, d2 = (D.prepare(lg, params_one_mode, loop="replay") for lg in logs)
    counts = [{c: int(np.sum(np.asarray(ch.mask))) for c, ch in d.channels.items()} for d in (d1, d2)]
    assert counts[0] != counts[1]  # the sensors dropped different samples ...
    shapes = [[a.shape for a in jax.tree_util.tree_leaves(d)] for d in (d1, d2)]
    assert shapes[0] == shapes[1] and jax.tree_util.tree_structure(d1) == jax.tree_util.tree_structure(d2)  # ... one shape
    ticks = d1.reference.t.shape[0]
    assert all(ch.y.shape == (D.K_FINE * ticks,) for ch in d1.channels.values())
    assert D.n_samples((d1,)) == sum(counts[0].values())
    assert D.channel_size(D.K_FINE * ticks + 1, ticks) % D.SAMPLE_BLOCK == 0 and D.channel_size(5, ticks) == D.K_FINE * ticks
    fs = FreeSet.build(params_one_mode, ["EI"])
    r = np.asarray(R._RES(jnp.zeros(1), (fs, params_one_mode, (d1,), SimOptions(loop="replay"), diffrax.ForwardMode())))
    mask = np.concatenate([np.asarray(d1.channels[c].mask) for c in sorted(d1.channels)])
    assert r.shape == mask.shape and np.all(r[mask == 0] == 0.0) and np.count_nonzero(r[mask > 0]) > 0.9 * D.n_samples((d1,))


def test_logs_of_durations_in_one_bucket_share_one_shape(params_one_mode, monkeypatch):
    """A log's ticks are padded to their bucket (identification._data.tick_bucket: eight
    sizes per octave), so logs of different durations in one bucket share the compiled
    programs. The simulation is causal: the residuals on the log's own samples are those
    of the log unpadded (to rounding), the padding's exactly zero; simulate_log returns
    the log's own ticks, and a failure on the padding alone is not the log's."""
    import jax

    from identification import _data as D
    from identification import _residuals as R

    logs = [idn.synthesize(params_one_mode, mj.reference_preset(params_one_mode, "paper-like", duration=dur), seed=s) for dur, s in ((0.6, 1), (0.62, 2))]
    own = [lg.ticks(params_one_mode.Ts).size for lg in logs]
    d1, d2 = (D.prepare(lg, params_one_mode, loop="replay") for lg in logs)
    assert own[0] != own[1] and D.tick_bucket(own[0]) == D.tick_bucket(own[1]) == d1.reference.t.shape[0] > max(own)
    avals = lambda d: [(a.shape, a.dtype, a.weak_type) for a in jax.tree_util.tree_leaves(d)]  # noqa: E731
    assert avals(d1) == avals(d2)
    # a log fitted alone has the key of a stacked log's part: fits of one log and of several share programs
    part = D.stack_data((d1, d2)).parts()[1]
    assert avals(part) == avals(d2) and jax.tree_util.tree_structure(part) == jax.tree_util.tree_structure(d2)
    assert D.tick_bucket(1001) == 1024 and D.tick_bucket(801) == 832 and D.tick_bucket(1024) == 1024
    assert all(1 <= D.tick_bucket(n) / n <= 1.125 for n in range(17, 5000))
    np.testing.assert_array_equal(np.asarray(d1.reference.theta_a)[own[0]:], float(d1.reference.theta_a[own[0] - 1]))  # held
    monkeypatch.setattr(D, "TICK_STEPS_PER_OCTAVE", 0)
    u1 = D.prepare(logs[0], params_one_mode, loop="replay")
    assert u1.reference.t.shape[0] == own[0]
    fs = FreeSet.build(params_one_mode, ["EI", "wheel_motor.A"])
    args = lambda d: (fs, params_one_mode, (d,), SimOptions(loop="replay"), diffrax.ForwardMode())  # noqa: E731
    z = jnp.asarray([0.02, -0.01])
    rp, ru = np.asarray(R._RES(z, args(d1))), np.asarray(R._RES(z, args(u1)))
    a = b = 0
    for c in sorted(d1.channels):
        n_p, n_u = d1.channels[c].y.shape[0], u1.channels[c].y.shape[0]
        m = int(np.sum(np.asarray(u1.channels[c].mask)))
        np.testing.assert_allclose(rp[a:a + m], ru[b:b + m], rtol=1e-12, atol=1e-12)  # in units of sigma
        assert np.all(rp[a + m:a + n_p] == 0.0) and np.count_nonzero(ru[b:b + m]) > 0.9 * m
        a, b = a + n_p, b + n_u
    assert (a, b) == (rp.size, ru.size)
    monkeypatch.undo()
    sim, d = idn.simulate_log(params_one_mode, logs[0], SimOptions(loop="closed", friction="smooth"))
    assert sim.t.shape == sim.theta_a.shape == (D.K_FINE * own[0],) and d.reference.t.shape[0] == D.tick_bucket(own[0]) and int(sim.status) == 0
    full = R._simulate_log(params_one_mode, d, SimOptions(loop="closed", friction="smooth"), None)
    np.testing.assert_array_equal(np.asarray(full.theta_a)[: D.K_FINE * own[0]], sim.theta_a)
    n = D.K_FINE * own[0]
    bad = lambda i: eqx.tree_at(lambda r: (r.status, r.fail_index), full, (jnp.asarray(1), jnp.asarray(i)))  # noqa: E731
    assert int(R._own_ticks(bad(n + 3), n).status) == 0 and int(R._own_ticks(bad(n + 3), n).fail_index) == -1
    assert int(R._own_ticks(bad(n - 1), n).status) == 1 and int(R._own_ticks(bad(n - 1), n).fail_index) == n - 1


def test_loss_gradient_matches_finite_differences(params_one_mode, clean_log):
    names = ["EI", "wheel_motor.A", "antenna_motor.B", "wheel_motor.VfK"]
    fs = FreeSet.build(params_one_mode, names)
    d = (prepare(clean_log, params_one_mode, loop="replay"),)
    args = (fs, params_one_mode, d, SimOptions(loop="replay"), None)
    z = jnp.array([0.05, -0.03, 0.02, 0.04])
    loss = lambda zz: 0.5 * jnp.sum(residual_vector(zz, args) ** 2)
    g = jax.grad(loss)(z)
    # the loss is ~1e7 here: below h ~ 1e-5 the differences drown in rounding
    h = 1e-4
    fd = np.array([(loss(z.at[i].add(h)) - loss(z.at[i].add(-h))) / (2 * h) for i in range(4)])
    np.testing.assert_allclose(np.asarray(g), fd, rtol=1e-4)
    # forward mode (what Levenberg-Marquardt uses) agrees with reverse mode
    import diffrax

    args_f = (fs, params_one_mode, d, SimOptions(loop="replay"), diffrax.ForwardMode())
    J = jax.jacfwd(residual_vector)(z, args_f)
    np.testing.assert_allclose(J.T @ residual_vector(z, args_f), np.asarray(g), rtol=1e-8)


def test_E_and_I_are_only_identifiable_as_EI(params_one_mode, clean_log):
    res = idn.fit([clean_log], params_one_mode, free=["antenna.E", "antenna.I", "rho"], strategy=idn.Strategy.replay(),
                  channels=["gamma_c", "p_t"], max_steps=5)
    assert any("antenna.E" in u and "antenna.I" in u and "EI" in u for u in res.unidentifiable)
    i = res.names.index("antenna.E")
    assert not np.isfinite(res.stderr[i])


def test_bounds_keep_parameters_physical(params_one_mode):
    fs = FreeSet.build(params_one_mode, ["EI", "antenna.zeta" if False else "rho", "wheel_motor.VfK"])
    for z in (jnp.array([-50.0, -50.0, -50.0]), jnp.array([50.0, 50.0, 50.0])):
        v = fs.values(params_one_mode, z)
        assert np.all(v > 0) and np.all(np.isfinite(v))
    with pytest.raises(idn.FitError, match="whole number of control periods"):
        FreeSet.build(params_one_mode, ["wheel_motor.L"])
    with pytest.raises(idn.FitError, match="positive initial value"):
        FreeSet.build(params_one_mode, ["antenna_motor.VfK"])  # 0 in Table II


def test_fit_cli_writes_json_and_report(tmp_path, params_one_mode, clean_log, capsys):
    from mrhs_cli import main

    f = idn.write_log(tmp_path / "log.csv", clean_log, params=params_one_mode)
    ov = tmp_path / "p.toml"
    ov.write_text("[model]\nn_modes = 1\n")
    out = tmp_path / "fit.json"
    rc = main(["fit", str(f), "--params", str(ov), "--free", "EI,rho", "--loop", "replay", "--max-steps", "20", "--out", str(out),
               "--report", str(tmp_path / "rep")])
    assert rc == 0
    assert "report: report.md and the plots of 1 log(s) ->" in capsys.readouterr().err  # the report's step has its progress line
    import json

    js = json.loads(out.read_text())
    assert js["parameters"]["antenna.rho"]["value"] == pytest.approx(5.3e-3, rel=1e-3)
    assert js["synthetic_logs"] == [True]
    rep = (tmp_path / "rep" / "report.md").read_text()
    assert "antenna.EI" in rep and "SYNTHETIC" in rep
    for png in ("trajectories_0.png", "residuals_0.png", "correlation.png"):
        assert (tmp_path / "rep" / png).stat().st_size > 5000


def test_adam_first_order_fit_descends(params_one_mode, clean_log):
    names = ["EI", "rho"]
    start = _off(params_one_mode, names, 1.1)
    res = idn.fit([clean_log], start, free=names, method="adam", strategy=idn.Strategy.replay(), channels=["gamma_c", "p_t", "h_t"],
                  max_steps=60, learning_rate=0.02)
    assert res.loss < res.initial_loss / 100
    for n, v in zip(res.names, res.values):
        assert abs(v / float(mj.get_value(params_one_mode, n)) - 1) < 0.01
    assert len([h for h in res.history if "step" in h]) == res.iterations


def test_misfit_test_is_statistical():
    """The bound is 1 + 3 sqrt(2/N): 1.1 passes with 100 residuals (bound 1.42), fails with
    10 000 (bound 1.042); the channels beyond their own bound are named, worst first."""
    from identification._uncertainty import chi2_bound, misfit_test, misfit_warning

    assert chi2_bound(100) == pytest.approx(1.0 + 3.0 * np.sqrt(0.02))
    chans = [{"log": "a.csv", "channel": "p_b", "n": 5000, "chi2": 1.0}, {"log": "a.csv", "channel": "gamma_c", "n": 5000, "chi2": 1.2}]
    assert misfit_test(1.1, 100, chans)["passed"] is True
    t = misfit_test(1.1, 10000, chans)
    assert t["passed"] is False and [e["channel"] for e in t["channels"]] == ["gamma_c"]
    w = misfit_warning(t)[0]
    assert "reduced chi-square 1.1" in w and "gamma_c in a.csv" in w and "p_b" not in w
    assert misfit_warning(misfit_test(1.01, 10000, chans)) == []


def test_estimates_the_logs_do_not_pin_down_are_named():
    """A fit whose misfit test passes but whose logs hold a parameter only to 27% (the antenna
    motor's A and B, 0.99 correlated, on an unseen experiment of benchmarks/trials/unseen.py)
    says so, with the pair; a precise fit, a V_f within 5%, an unbounded one and one at its
    bound of physics get no such warning."""
    from identification._uncertainty import precision_warning

    names = ["antenna.EI", "antenna_motor.A", "antenna_motor.B", "wheel_motor.VfS", "antenna_motor.VfS", "antenna.zeta"]
    values = np.array([0.0946, 13558.0, 280.8, 358.6, 18.9, 0.0186])
    stderr = np.array([0.0019 / 10, 3650.0, 77.0, 2.6, np.inf, 0.0005])
    C = np.eye(6)
    C[1, 2] = C[2, 1] = 0.993
    (w,) = precision_warning(names, values, stderr, C)
    assert "antenna_motor.A +- 27%" in w and "antenna_motor.B +- 27%" in w and "antenna_motor.A and antenna_motor.B (+0.993)" in w
    assert "antenna.EI" not in w and "_motor.VfS" not in w and "antenna.zeta" not in w and "mrhs design" in w
    assert precision_warning(names, values, np.array([1e-5, 50.0, 1.0, 2.6, np.inf, 0.0005]), C) == []
    # V_f at 6% and the damping at +-0.002 are named; the damping at its bound is not
    assert "wheel_motor.VfS +- 6%" in precision_warning(names, values, np.array([1e-5, 50.0, 1.0, 21.5, np.inf, 0.0005]), C)[0]
    z = np.array([1e-5, 50.0, 1.0, 2.6, np.inf, 0.002])
    assert "antenna.zeta +- 0.002" in precision_warning(names, values, z, C)[0]
    assert precision_warning(names, values, z, C, bounds={"antenna.zeta": {}}) == []


def test_ring_frequency_of_a_damped_sinusoid():
    from identification import ring_frequency

    t = np.arange(0.0, 5.0, 0.01)
    f = 9.81
    x = 3.0 + 0.1 * t + 0.02 * np.exp(-0.02 * 2 * np.pi * f * t) * np.sin(2 * np.pi * f * t + 0.3)
    x[::37] = np.nan  # dropped samples
    assert ring_frequency(t, x) == pytest.approx(f, abs=0.01)


def test_spectral_stiffness_puts_EI_where_the_ring_is(params_one_mode):
    from identification import spectral_stiffness

    ref = mj.reference_preset(params_one_mode, "paper-like")  # rings down after 6 s
    log = idn.synthesize(params_one_mode, ref, seed=4, friction="smooth")
    p, info = spectral_stiffness([log], _off(params_one_mode, ["EI"], 1.3))
    assert info["used"] and len(info["history"]) >= 2
    # from 30% off to within the noise of reading one line (0.25% in frequency)
    assert float(mj.get_value(p, "EI")) == pytest.approx(0.08671, rel=0.015)
    assert info["method"] == "ring-down line"


def test_without_a_ring_down_the_spectrum_during_motion_puts_EI_near_the_truth():
    """A log that ends while still moving (no ring-down): the shape of the Gamma_c spectrum
    during the motion, matched by a scan of the first-mode frequency, brings EI from 30%
    off (14% in frequency) to within 3% in frequency; the n = 4 model, exact friction."""
    import math

    from identification import motion_stiffness, spectral_stiffness

    truth = mj.default_params()
    log = idn.synthesize(truth, mj.reference_preset(truth, "paper-like", duration=4.0), seed=4, friction="exact")
    start = _off(truth, ["EI"], 1.3)
    p, info = spectral_stiffness([log], start)
    assert info["used"] and info["method"] == "motion spectrum"
    f1 = lambda q: float(mj.modes(q).omega[0]) / (2 * math.pi)  # noqa: E731
    assert abs(f1(start) / f1(truth) - 1) > 0.13
    assert f1(p) == pytest.approx(f1(truth), rel=0.03)
    assert [r for r, _ in info["coarse"]][0] == pytest.approx(0.6) and len(info["fine"]) == 11
    assert "cycle" in info and len(info["cycle"]) == 41
    # without the voltages (no observer replay) the spectrum's frequency stays
    novolt = idn.ExperimentLog(t=log.t, data={k: v for k, v in log.data.items() if k != "V_a"}, meta=dict(log.meta), path="lab/novolt.csv")
    p3, info3 = motion_stiffness([novolt], start)
    assert info3["used"] and "cycle" not in info3 and info3["ratio"] == info3["ratio_spectrum"] == info["ratio_spectrum"]
    # under MIN_MOTION_S of FT samples it says so and changes nothing
    short = idn.synthesize(truth, mj.reference_preset(truth, "paper-like", duration=1.5), seed=4, friction="smooth")
    p2, info2 = motion_stiffness([short], truth)
    assert not info2["used"] and "2 s of gamma_c samples" in info2["why"] and p2 is truth


def test_without_a_ring_down_the_cycle_is_chosen_in_the_time_domain():
    """A 6 s log from parameters 8-18% off Tables II-III (robustness trial 5's), fitted from
    the tables: the spectrum's shape alone leaves the first-mode frequency about one cycle
    of the ringing off (2.2%, where the time-domain fit then stopped: reduced chi-square
    2.03); the observer replay's scan around it finds the frequency to 0.3%."""
    import math

    from identification import spectral_stiffness

    table = mj.default_params()
    factors = dict(zip(idn.DEFAULT_FREE, (0.919, 1.183, 1.131, 1.142, 1.093, 0.867, 1.160, 1.080, 0.910)))
    truth = table
    for n, x in factors.items():
        truth = mj.set_value(truth, n, float(mj.get_value(table, n)) * x)
    log = idn.synthesize(truth, mj.reference_preset(truth, "paper-like", duration=6.0), seed=105, friction="exact")
    p, info = spectral_stiffness([log], table)
    f1 = lambda q: float(mj.modes(q).omega[0]) / (2 * math.pi)  # noqa: E731
    spectrum_only = info["ratio_spectrum"] * f1(table) / f1(truth)
    assert abs(spectrum_only - 1) > 0.015
    assert f1(p) == pytest.approx(f1(truth), rel=0.003)


def test_cycle_rescan_finds_the_frequency_at_the_other_estimates():
    """CycleRescan's scan (the exact replay's loss) at estimates whose first-mode frequency
    is 2% off (the others at the truth) on a 4 s log without a ring-down: its candidate
    within 0.3% in frequency; at the truth it proposes nothing farther. (The observer
    replay's smooth-friction loss on this log is lowest 0.75% off the truth.)"""
    import math

    from identification._progress import QUIET
    from identification._stages import FitProblem

    truth = mj.default_params()
    log = idn.synthesize(truth, mj.reference_preset(truth, "paper-like", duration=4.0), seed=4, friction="exact")
    problem = FitProblem(logs=[log], exact_logs=[], free=("EI",), method="lm", sim=idn.SimOptions(), channels=None, sigma=None,
                         fit_kw={}, progress=QUIET, Ts=0.01)
    assert idn.CycleRescan().needs(problem) == []
    f1 = lambda q: float(mj.modes(q).omega[0]) / (2 * math.pi)  # noqa: E731
    off = mj.set_value(truth, "EI", float(mj.get_value(truth, "EI")) * 1.02**2)
    cand, info = idn.CycleRescan().candidate(problem, off)
    assert len(info["scan"]) == 25 and info["loss_lowest"] < info["loss_here"]
    assert f1(cand) == pytest.approx(f1(truth), rel=0.003)
    cand2, info2 = idn.CycleRescan().candidate(problem, truth)
    assert cand2 is None or f1(cand2) == pytest.approx(f1(truth), rel=0.003)


def test_several_logs_stack_into_one_simulation(params_one_mode, monkeypatch):
    """Logs of one kind are padded and stacked (one compiled simulation over the logs at once):
    the same residuals as one simulation per log, the padding not counted."""
    import diffrax
    import jax.numpy as jnp

    from identification import _data as D
    from identification import _residuals as R

    logs = [idn.synthesize(params_one_mode, mj.reference_preset(params_one_mode, "paper-like", duration=0.8), seed=1),
            idn.synthesize(params_one_mode, mj.reference_preset(params_one_mode, "validation", duration=0.5), seed=2)]
    fs = FreeSet.build(params_one_mode, ["EI", "wheel_motor.A", "antenna_motor.B"])
    opts = SimOptions(loop="replay")
    tup = tuple(D.prepare(lg, params_one_mode, loop="replay") for lg in logs)
    st = D.stack_data(tup)
    assert isinstance(st, D._Stacked) and st.n_logs == 2
    z = jnp.asarray([0.01, -0.02, 0.03])
    r1, J1 = (np.asarray(a) for a in R._RJ(z, (fs, params_one_mode, tup, opts, diffrax.ForwardMode())))
    r2, J2 = (np.asarray(a) for a in R._RJ(z, (fs, params_one_mode, st, opts, diffrax.ForwardMode())))
    assert r2.size > r1.size  # the shorter log is padded ...
    # ... and the padding is not counted
    assert D.n_samples(st) == D.n_samples(tup) == int(sum(np.sum(np.asarray(ch.mask)) for d in tup for ch in d.channels.values()))
    keep = np.abs(r2) > 0
    np.testing.assert_allclose(np.sort(r2[keep]), np.sort(r1[np.abs(r1) > 0]), rtol=1e-12, atol=1e-12)  # in units of sigma
    # as the fit calls it: one call per log of one program (the logs padded alike), in threads
    monkeypatch.setattr(R, "LOG_THREADS", 2)
    r3, J3 = R.by_log(R._RJ, z, (fs, params_one_mode, st, opts, diffrax.ForwardMode()))
    np.testing.assert_allclose(r3, r2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(J3, J2, rtol=1e-10, atol=1e-12 * np.abs(J2).max())
    assert [p.reference.t.shape for p in st.parts()] == [st.d.reference.t.shape[1:]] * 2
    # to rounding relative to the largest entry (an entry near zero is a cancellation)
    g1, A1 = J1.T @ r1, J1.T @ J1
    np.testing.assert_allclose(J2.T @ r2, g1, rtol=1e-10, atol=1e-12 * np.abs(g1).max())
    np.testing.assert_allclose(J2.T @ J2, A1, rtol=1e-10, atol=1e-12 * np.abs(A1).max())


def test_fit_stage_holds_the_fixed_names(params_one_mode, clean_log):
    """fit_stage(free=..., fixed=...): the held parameter stays, the others are fitted."""
    start = mj.set_value(mj.set_value(params_one_mode, "antenna_motor.A", 11956.0 * 1.1), "antenna_motor.B", 200.0 * 1.05)
    r = idn.fit_stage([clean_log], start, free=["antenna_motor.A", "antenna_motor.B"], fixed=["antenna_motor.B"],
                      options=SimOptions(loop="replay"), max_steps=20, final=True, report=False)
    assert r.names == ["antenna_motor.A"]
    assert float(r.params.antenna_motor.B) == 200.0 * 1.05
    assert float(r.params.antenna_motor.A) != 11956.0 * 1.1 and np.isfinite(r.stderr).all()
    with pytest.raises(idn.FitError, match="not among the free"):
        idn.fit_stage([clean_log], start, free=["antenna_motor.A"], fixed=["antenna_motor.B"], options=SimOptions(loop="replay"))


def test_the_convergence_check_catches_a_too_coarse_step(params_one_mode):
    """The fit's check of its own simulation (identification.ConvergenceCheck): with smooth
    friction the motor rows need 16 steps per period (mrhs_jax.ModalRK4.default_substeps);
    a fit at 8 steps passes nothing silently: the loss at the estimates moves by hundreds
    at 16 steps and the warning names the remedy; at the default 16 the check passes (32
    steps move the estimates by less than 0.1 of their standard errors)."""
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=1.5)
    log = idn.synthesize(params_one_mode, ref, seed=3, friction="smooth")
    kw = dict(free=["EI", "rho", "wheel_motor.A"], strategy=idn.Strategy.replay(spectral=False), max_steps=20)
    ok = idn.fit([log], params_one_mode, **kw)
    c = ok.convergence
    assert c["passed"] and (c["substeps"], c["fine_substeps"]) == (16, 32)
    assert abs(c["loss_change"]) < 0.5 and c["largest_shift_in_stderr"] < 0.1
    assert set(c["shifts"]) == set(ok.names) and ok.to_json()["convergence"]["passed"] is True
    coarse = idn.fit([log], params_one_mode, sim=SimOptions(substeps=8), **kw)
    c = coarse.convergence
    assert not c["passed"] and (c["substeps"], c["fine_substeps"]) == (8, 16) and abs(c["loss_change"]) > 10
    assert any("too coarse" in w and "--substeps 16" in w for w in coarse.warnings), coarse.warnings
    # off on request
    assert idn.fit([log], params_one_mode, convergence=None, **kw).convergence == {}


def test_a_method_that_a_stage_cannot_honour_is_said(params_one_mode, clean_log):
    """--method reaches every stage that can take it and the others say so: optimistix's
    solve cannot hold parameters of the free set (the exact law's observer holds the V_f^S),
    so such a stage runs Levenberg-Marquardt and its result notes it, where it raised before;
    the exact stage runs the method asked for (it ran LM whatever the method before)."""
    from identification import fit_stage

    r = fit_stage([clean_log], params_one_mode, free=["EI", "rho"], fixed=["rho"], method="optimistix", options=SimOptions(loop="replay"),
                  max_steps=3, channels=["gamma_c", "p_t", "h_t"])
    assert r.method == "lm" and any("cannot hold antenna.rho" in n for n in r.notes), r.notes
    assert r.names == ["antenna.EI"]
    log = idn.synthesize(params_one_mode, mj.reference_preset(params_one_mode, "paper-like", duration=0.8), seed=5)
    res = idn.fit([log], params_one_mode, free=["EI", "wheel_motor.A"], method="adam", max_steps=2, convergence=None,
                  strategy=idn.Strategy((idn.ExactFrictionReplay(rounds=1, steps=2, propagate=False, fallback=None, ahead=False),), closed_loop_rmse=False))
    # the exact stage honours a method that holds entries: Adam's iterations (with their step)
    assert res.friction == "exact" and res.method.startswith("adam: ")
    assert len([h for h in res.history if "step" in h]) == 2, res.history


def test_a_newcomers_solver_fits_a_log(params_one_mode, clean_log):
    """A steepest descent with step halving in one class, given to a fit stage as its method:
    it runs on the stage's compiled programs and its result carries its name."""

    @dataclasses.dataclass(frozen=True)
    class State:
        z: np.ndarray
        loss: float
        k: int
        history: list

    class Halving(idn.AbstractLeastSquaresSolver):
        name = "halving"

        def init(self, problem, z0, active):
            r = problem.residuals(np.array(z0, float))
            return State(np.array(z0, float), 0.5 * float(r @ r), 0, [{"iteration": 0, "loss": 0.5 * float(r @ r)}])

        def step(self, problem, s):
            r, J = problem.residuals_and_jacobian(s.z)
            h = np.linalg.lstsq(J, -r, rcond=None)[0]
            t, lt, zt = 1.0, s.loss, s.z
            while t > 1e-6:
                zt = s.z + t * h
                rt = problem.residuals(zt)
                lt = 0.5 * float(rt @ rt)
                if lt < s.loss:
                    break
                t *= 0.5
            return State(zt if lt < s.loss else s.z, min(lt, s.loss), s.k + 1, s.history + [{"iteration": s.k + 1, "loss": min(lt, s.loss)}])

        def terminate(self, problem, s):
            return (s.k >= 4, SolveResult.MAX_STEPS if s.k >= 4 else None)

        def postprocess(self, problem, s, result):
            r, J = problem.residuals_and_jacobian(s.z)
            return LMResult(s.z, s.loss, True, s.k, s.k, r, J, "four steps", s.history, result)

    start = mj.set_value(params_one_mode, "antenna.EI", float(mj.get_value(params_one_mode, "antenna.EI")) * 1.05)
    r = idn.fit_stage([clean_log], start, free=["EI", "rho"], fixed=["rho"], method=Halving(), options=idn.SimOptions(loop="replay"),
                      channels=["gamma_c", "p_t", "h_t"])
    assert r.method == "halving" and r.iterations == 4
    assert r.loss < r.initial_loss / 10
    assert float(r.values[0]) == pytest.approx(float(mj.get_value(params_one_mode, "antenna.EI")), rel=0.01)
