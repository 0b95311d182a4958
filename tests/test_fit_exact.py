"""Stage 3 of the fit: the replay with exact stick-slip friction, V_f^S by profile scans.

A short log made with EXACT friction (as a robot behaves). Known answers: the antenna's
breakaway level is bounded on both sides by the data (its controller's push rises with the
error, 0.45 cu per count), the wheel's only from above (its controller pushes 0 or at least
V_f^min = 350 cu, never between)."""

import json
import math

import numpy as np
import pytest

import identification as idn
import mrhs_jax as mj
from identification import SimOptions, profile_scan
from identification._residuals import replay_residuals

QUIET = idn.SensorModel(ft_noise=0.0, ft_offset=3e-4, ft_drop=0.0, mocap_noise=0.0, mocap_drop=0.0)


@pytest.fixture(scope="module")
def exact_log(params_one_mode):
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=2.0)
    return idn.synthesize(params_one_mode, ref, seed=3, sensors=QUIET, friction="exact")


def test_profile_scans_bound_the_static_friction_levels(params_one_mode, exact_log):
    opts = SimOptions(friction="exact", loop="replay")
    wheel = profile_scan([exact_log], params_one_mode, "wheel_motor.VfS", opts)
    lo, hi = wheel["interval"]
    # nothing below: the loss is flat down to the scan's edge (70% of 340 cu)
    assert lo is None
    # above: a push of 350 cu minus the wheel's load must break away
    assert hi is not None and 340.0 < hi < 380.0
    antenna = mj.set_value(params_one_mode, "antenna_motor.VfS", 18.0 * 1.08)
    prof = profile_scan([exact_log], antenna, "antenna_motor.VfS", opts)
    lo, hi = prof["interval"]
    assert lo is not None and hi is not None and lo < 18.0 < hi
    assert prof["value"] == pytest.approx(18.0, rel=0.03)
    # piecewise constant: many grid points share a loss exactly
    L = np.asarray(prof["loss"])
    assert np.sum(np.abs(np.diff(L)) < 1e-9 * L.max()) >= 3
    # points inside a known plateau are not replayed, and take the loss a replay gives them
    assert 0 < prof["replays"] < len(prof["grid"])
    for v, loss in list(zip(prof["grid"], prof["loss"]))[::4]:
        r = replay_residuals([exact_log], mj.set_value(antenna, "antenna_motor.VfS", v), ["antenna_motor.VfS"], opts)
        assert 0.5 * float(r @ r) == pytest.approx(loss, rel=1e-12, abs=1e-12), v


def test_batched_scan_equals_one_replay_at_a_time(params_one_mode, exact_log, monkeypatch):
    """The scan's grid replayed in vmapped batches (the default) gives the grid, losses and
    estimate of the scan that replays one point at a time."""
    from identification import _profile

    opts = SimOptions(friction="exact", loop="replay")
    antenna = mj.set_value(params_one_mode, "antenna_motor.VfS", 18.0 * 1.08)
    assert _profile.SCAN_BATCH > 1
    batched = profile_scan([exact_log], antenna, "antenna_motor.VfS", opts)
    # the batched program not ready yet (compiling in the background): one point at a time
    waiting = profile_scan([exact_log], antenna, "antenna_motor.VfS", opts, batch_ready=lambda: False)
    monkeypatch.setattr(_profile, "SCAN_BATCH", 0)
    alone = profile_scan([exact_log], antenna, "antenna_motor.VfS", opts)
    assert waiting["grid"] == alone["grid"] and waiting["loss"] == alone["loss"] and waiting["replays"] == alone["replays"]
    np.testing.assert_allclose(batched["grid"], alone["grid"], rtol=1e-12)
    np.testing.assert_allclose(batched["loss"], alone["loss"], rtol=1e-12, atol=1e-12)
    assert batched["value"] == pytest.approx(alone["value"], rel=1e-12)
    assert batched["interval"] == pytest.approx(alone["interval"], rel=1e-12)
    assert batched["interval_2sigma"] == pytest.approx(alone["interval_2sigma"], rel=1e-12)
    # the batches replay more points than the bisection (a batch's slots are filled), none twice
    assert alone["replays"] <= batched["replays"] <= len(batched["grid"])


def test_exact_polish_recovers_the_antenna_motor(params_one_mode, exact_log):
    start = mj.set_value(mj.set_value(params_one_mode, "antenna_motor.A", 11956.0 * 1.03), "antenna_motor.VfS", 18.0 * 0.92)
    r = idn.exact_polish([exact_log], start, free=["antenna_motor.A", "antenna_motor.VfS"], rounds=2)
    assert r.friction == "exact"
    A, VfS = (float(v) for v in r.values)
    assert A == pytest.approx(11956.0, rel=2e-3)
    assert VfS == pytest.approx(18.0, rel=0.03)
    assert np.isfinite(r.stderr).all() and r.stderr[1] > 0
    # the estimate is the middle of its profile's lowest plateau (the same replay throughout)
    prof = r.profiles["antenna_motor.VfS"]
    g, L = np.asarray(prof["grid"]), np.asarray(prof["loss"])
    # (equal replays: the scan's own test, 1e-12 relative, absolute below a loss of 1; a
    # point replayed in a batch and one replayed alone differ by rounding)
    on = g[np.abs(L - L.min()) <= 1e-12 * max(L.min(), 1.0)]
    assert VfS == pytest.approx(math.sqrt(on.min() * on.max()), rel=1e-9)
    js = r.to_json(params_one_mode)
    assert js["friction"] == "exact" and "antenna_motor.VfS" in js["profiles"]
    assert js["parameters"]["antenna_motor.VfS"]["unit"] == "cu"


def test_plateau_middle():
    from identification._profile import plateau_middle

    prof = {"grid": [16.0, 17.0, 17.5, 18.0, 19.0, 20.0], "loss": [30.0, 10.0, 10.0, 10.0, 10.0, 25.0]}
    # anywhere on the lowest plateau (17-19): its geometric middle
    for v in (17.0, 17.4, 19.0):
        assert plateau_middle(prof, v, 0.01) == pytest.approx(math.sqrt(17.0 * 19.0))
    # not on the lowest plateau: left alone
    assert plateau_middle(prof, 16.1, 0.01) is None
    assert plateau_middle(prof, 20.0, 0.01) is None


def test_a_plateau_the_scan_puts_lower_is_refitted_to_convergence(params_one_mode, exact_log, monkeypatch):
    """A V_f^S plateau that the linearised profile puts lower than the current one by more
    than 2 sigma is refitted for `steps` LM steps, not POLISH_ROUND: the others may have
    far to go (robustness trial 11: the wheel's A and B 9%, V_f^K 20%; four steps ended
    above the current loss, twelve at the truth), and so is one that reaches the scan's
    edge (unbounded) where the current value is not on it (twenty starts, start 19). The
    rounds' scans are made to show such a plateau above 1.03 times the current value; the
    refits are the real ones."""
    from identification import _exact, _profile

    real_scan, real_fit = _exact.profile_scan, _exact.fit_stage
    name = "antenna_motor.VfS"

    def scan(logs, base, n, *a, **kw):
        prof = real_scan(logs, base, n, *a, **kw)
        if not kw.get("extend") and kw.get("coarse") != _profile.SCAN_FINAL:  # the rounds' scans (the start and final ones real)
            cur = float(mj.get_value(base, n))
            low = min(prof["loss"]) - 100.0
            prof["loss"] = [low if g > 1.03 * cur else L for g, L in zip(prof["grid"], prof["loss"])]
            # that plateau reaches the scan's edge: unbounded above, yet not where the fit is
            prof["interval"] = (prof["interval"][0], None)
        return prof

    refits = []

    def fit(logs, p, **kw):
        if kw.get("fixed") and kw.get("progress") is None:  # a candidate's refit (the stage's own LM runs report progress)
            refits.append((float(mj.get_value(p, name)), kw["max_steps"]))
        return real_fit(logs, p, **kw)

    monkeypatch.setattr(_exact, "profile_scan", scan)
    monkeypatch.setattr(_exact, "fit_stage", fit)
    r = idn.exact_polish([exact_log], params_one_mode, free=["antenna_motor.A", name], rounds=1, steps=7, propagate=False)
    est = float(r.values[1])
    faked = [(v, k) for v, k in refits if v > 1.03 * 18.0 * 1.001]
    assert faked and all(k == 7 for _, k in faked), refits
    assert all(k == _profile.POLISH_ROUND for v, k in refits if v <= 1.03 * 18.0), refits
    # the real refit there is worse than the truth's plateau: not taken
    assert est == pytest.approx(18.0, rel=0.03)


def test_fit_cli_ends_with_the_exact_stage(tmp_path, params_one_mode, exact_log):
    """The whole pipeline (ObserverReplay, then ExactFrictionReplay) through the CLI, report included."""
    import json

    from mrhs_cli import main

    f = idn.write_log(tmp_path / "log.csv", exact_log, params=params_one_mode)
    ov = tmp_path / "p.toml"
    ov.write_text("[model]\nn_modes = 1\n")
    init = tmp_path / "init.toml"
    init.write_text("[antenna_motor]\nA = 12314.7\nVfS = 16.56\n")  # +3%, -8%
    out = tmp_path / "fit.json"
    rc = main(["fit", str(f), "--params", str(ov), "--init", str(init), "--free", "antenna_motor.A,antenna_motor.VfS", "--closed-loop-steps", "0",
               "--no-spectral-init", "--validate", str(f), "--out", str(out), "--report", str(tmp_path / "rep"), "--quiet"])
    assert rc == 0
    js = json.loads(out.read_text())
    assert idn.read_fit_json(out) == js and json.loads((tmp_path / "rep" / "fit.json").read_text()) == js
    assert [s["stage"] for s in js["stages"] if s["ran"]] == ["ObserverReplay", "ExactFrictionReplay"]
    assert js["misfit"]["passed"] is True and js["misfit"]["channels"] == []
    # validation: the closed loop (the paper's comparison) and the replay of the logged voltages
    for key in ("validation_rmse", "validation_replay_rmse"):
        row = js[key][0]
        assert row["log"] == str(f) and {"p_t", "gamma_c", "theta_a"} <= set(row)
        assert all(np.isfinite(v["rmse"]) for c, v in row.items() if c != "log")
    assert js["validation_replay_rmse"][0]["p_t"]["rmse"] < 0.5  # mm: the replay at the estimate follows its own log
    assert js["friction"] == "exact" and "ExactFrictionReplay lowered the loss" in " ".join(js["notes"]) and not any("lowered the loss" in w for w in js["warnings"])
    assert js["parameters"]["antenna_motor.A"]["value"] == pytest.approx(11956.0, rel=3e-3)
    assert js["parameters"]["antenna_motor.VfS"]["value"] == pytest.approx(18.0, rel=0.03)
    lo, hi = js["profiles"]["antenna_motor.VfS"]["interval"]
    assert lo < js["parameters"]["antenna_motor.VfS"]["value"] < hi
    rep = (tmp_path / "rep" / "report.md").read_text()
    assert "Profile scans" in rep and (tmp_path / "rep" / "profiles.png").stat().st_size > 5000


def _fit_cli(tmp_path, log_path, *extra):
    """`mrhs fit` on one log (one mode, the antenna motor's A and V_f^S free): its fit.json
    read back by identification.read_fit_json, and the printed output."""
    import contextlib
    import io

    from mrhs_cli import main

    ov = tmp_path / "p.toml"
    ov.write_text("[model]\nn_modes = 1\n")
    out = tmp_path / "fit.json"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["fit", str(log_path), "--params", str(ov), "--free", "antenna_motor.A,antenna_motor.VfS", "--no-spectral-init", "--out", str(out),
                   "--quiet", *extra])
    assert rc == 0
    text = out.read_text()
    assert not list(tmp_path.glob(".fit.json.*.part"))  # written whole: no temporary file left
    return idn.read_fit_json(out), text, buf.getvalue()


def test_fit_cli_retries_a_fit_that_misses(tmp_path, params_one_mode, exact_log):
    """A model mismatch (rho held 15% off) makes the first path miss by the misfit test:
    the retry runs (ClosedLoopFit first), then the rescue (the exact law's observer), every
    path is recorded, the miss is printed with its channels, and fit.json is written whole
    and read back."""
    f = idn.write_log(tmp_path / "log.csv", exact_log, params=params_one_mode)
    held = tmp_path / "held.toml"
    held.write_text("[antenna]\nrho = 6.095e-3\n")  # +15%, held (a held value comes from --params; --init refuses it)
    js, text, printed = _fit_cli(tmp_path, f, "--params", str(held))
    paths = {(s["path"], s["stage"]) for s in js["stages"] if s["ran"]}
    assert {(1, "ObserverReplay"), (1, "ExactFrictionReplay"), (2, "ClosedLoopFit"), (2, "ObserverReplay"), (2, "ExactFrictionReplay"),
            (4, "ObserverReplay"), (4, "ExactFrictionReplay")} <= paths  # the rescue runs where both paths missed
    assert any("another path" in w for w in js["notes"])
    mf = js["misfit"]
    assert mf["passed"] is False and mf["reduced_chi2"] > mf["bound"] == pytest.approx(1 + 3 * np.sqrt(2 / mf["n_residuals"]))
    assert mf["channels"] and all(e["chi2"] > e["bound"] for e in mf["channels"])
    assert "misfit test" in printed and "MISSES" in printed and mf["channels"][0]["channel"] in printed
    assert json.loads(text) == js


def test_fit_cli_without_voltages_fits_the_closed_loop(tmp_path, params_one_mode, exact_log):
    lg = idn.ExperimentLog(t=exact_log.t, data={k: v for k, v in exact_log.data.items() if k not in ("V_w", "V_a")}, meta=dict(exact_log.meta),
                           path="novolt.csv")
    f = idn.write_log(tmp_path / "novolt.csv", lg, params=params_one_mode)
    js, _, printed = _fit_cli(tmp_path, f, "--init", str(_init(tmp_path)), "--max-steps", "8")
    ran = [s["stage"] for s in js["stages"] if s["ran"]]
    assert ran == ["ClosedLoopFit"] and js["friction"] == "smooth"
    # from 3% off: nearer the truth (the smooth law's closed loop on a stick-slip log is biased, so no tighter claim)
    assert abs(js["parameters"]["antenna_motor.A"]["value"] - 11956.0) < abs(12314.7 - 11956.0)
    assert "misfit test" in printed


def test_fit_cli_smooth_replay_paths(tmp_path, params_one_mode, exact_log):
    """--no-exact-stage (ObserverReplay, then SmoothReplay) and --loop replay
    (SmoothReplay alone): smooth-friction estimates, the stages recorded."""
    f = idn.write_log(tmp_path / "log.csv", exact_log, params=params_one_mode)
    js, _, _ = _fit_cli(tmp_path, f, "--init", str(_init(tmp_path)), "--no-exact-stage", "--no-retry")
    assert [s["stage"] for s in js["stages"] if s["ran"]] == ["ObserverReplay", "SmoothReplay"] and js["friction"] == "smooth"
    js2, _, _ = _fit_cli(tmp_path, f, "--init", str(_init(tmp_path)), "--loop", "replay")
    assert [s["stage"] for s in js2["stages"] if s["ran"]] == ["SmoothReplay"] and js2["friction"] == "smooth"
    # the same replay from the same start: the same minimum, each path stopping within its
    # tolerance of it (measured 0.21% apart with the rod's damping free, ten parameters)
    assert js2["parameters"]["antenna_motor.A"]["value"] == pytest.approx(js["parameters"]["antenna_motor.A"]["value"], rel=5e-3)


def _init(tmp_path):
    init = tmp_path / "init.toml"
    init.write_text("[antenna_motor]\nA = 12314.7\nVfS = 16.56\n")  # +3%, -8%
    return init


def test_a_shorter_log_padded_to_a_longer_ones_shapes_has_the_same_rmse(params_one_mode, exact_log):
    """`mrhs fit --validate`: a validation log no longer than a fitted one is padded to its
    shapes (identification._data.pad_like), so its closed loop runs the program compiled
    for the fit; the padding is masked out and the loop is causal, so the RMSE per channel
    is that of the unpadded log, over its own samples."""
    from identification._data import n_samples, pad_like, prepare
    from identification._log import MEASURED
    from identification._residuals import channel_rmse

    short = idn.synthesize(params_one_mode, mj.reference_preset(params_one_mode, "paper-like", duration=1.5), seed=4, sensors=QUIET, friction="exact")
    like = [prepare(exact_log, params_one_mode, channels=list(MEASURED), loop="closed")]
    d = prepare(short, params_one_mode, channels=list(MEASURED), loop="closed")
    padded = pad_like(d, like)
    assert padded.reference.t.shape == like[0].reference.t.shape
    assert all(padded.channels[c].y.shape == like[0].channels[c].y.shape for c in d.channels)
    assert n_samples((padded,)) == n_samples((d,)) == sum(short.channel(c)[0].size for c in d.channels)
    np.testing.assert_array_equal(padded.reference.t[: d.reference.t.shape[0]], d.reference.t)
    assert pad_like(like[0], [d]) is like[0]  # longer than every shape offered: itself
    assert pad_like(d, [prepare(exact_log, params_one_mode, channels=["theta_a"], loop="closed")]) is d  # other channels: itself
    opts = SimOptions(loop="closed", friction="exact")
    # simulated 5% off the log's parameters: RMSE well above rounding
    off = mj.set_value(mj.set_value(params_one_mode, "antenna.EI", 1.05 * float(mj.get_value(params_one_mode, "antenna.EI"))),
                       "antenna_motor.A", 0.95 * float(mj.get_value(params_one_mode, "antenna_motor.A")))
    plain, = channel_rmse(off, [d], [short], opts)
    reused, = channel_rmse(off, [d], [short], opts, like=like)
    assert plain["gamma_c"]["rmse"] > 0.1 * plain["gamma_c"]["noise"] and plain["theta_a"]["rmse"] > 0.1 * plain["theta_a"]["noise"]
    assert set(plain) == set(reused)
    for c, v in plain.items():
        if c != "log":
            assert reused[c]["samples"] == v["samples"]
            assert reused[c]["rmse"] == pytest.approx(v["rmse"], rel=1e-12, abs=1e-15)
