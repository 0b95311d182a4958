"""The stages' contracts (what each needs from the logs, refused with the log named), the
driver's records, the shared damping ratio, and the JSON form of a result."""

import json
import sys

import numpy as np
import pytest

import identification as idn
import mrhs_jax as mj
from identification._progress import QUIET
from identification._stages import FitProblem

QUIET_SENSORS = idn.SensorModel(ft_noise=0.0, ft_offset=3e-4, ft_drop=0.0, mocap_noise=0.0, mocap_drop=0.0)


@pytest.fixture(scope="module")
def short_log(params_one_mode):
    return idn.synthesize(params_one_mode, mj.reference_preset(params_one_mode, "paper-like", duration=0.5), seed=2, sensors=QUIET_SENSORS, friction="smooth")


def _without(log, names, path):
    return idn.ExperimentLog(t=log.t, data={k: v for k, v in log.data.items() if k not in names}, meta=dict(log.meta), path=path)


def _problem(logs, free=("EI", "antenna_motor.A"), exact=()):
    return FitProblem(logs=list(logs), exact_logs=list(exact), free=tuple(free), method="lm", sim=idn.SimOptions(), channels=None, sigma=None,
                      fit_kw={}, progress=QUIET, Ts=0.01)


def test_replays_refuse_a_log_without_voltages(short_log):
    bad = _without(short_log, {"V_w", "V_a"}, "lab/run3.csv")
    for stage in (idn.SmoothReplay(), idn.ObserverReplay(), idn.ExactFrictionReplay()):
        with pytest.raises(idn.FitError, match=f"{type(stage).__name__} cannot run: lab/run3.csv: no V_w and no V_a column"):
            stage.check(_problem([short_log, bad]))
        stage.check(_problem([short_log]))  # the complete log passes
    # the exact-only logs are the exact stage's too
    with pytest.raises(idn.FitError, match="lab/run3.csv"):
        idn.ExactFrictionReplay().check(_problem([short_log], exact=[bad]))
    assert idn.SmoothReplay().needs(_problem([short_log], exact=[bad])) == []


def test_a_voltage_missing_on_some_ticks_is_named(short_log):
    data = dict(short_log.data)
    v = data["V_a"].copy()
    ticks = np.isfinite(v)
    v[np.nonzero(ticks)[0][[3, 7]]] = np.nan
    data["V_a"] = v
    lg = idn.ExperimentLog(t=short_log.t, data=data, meta=dict(short_log.meta), path="lab/gaps.csv")
    (msg,) = idn.SmoothReplay().needs(_problem([lg]))
    assert msg.startswith("lab/gaps.csv: V_a is missing on 2 of ")


def test_observer_needs_the_encoders_and_spectral_start_a_ring_down(short_log):
    noenc = _without(short_log, {"theta_a"}, "lab/noenc.csv")
    (msg,) = idn.ObserverReplay().needs(_problem([noenc]))
    assert msg == "lab/noenc.csv: no theta_a column (the encoder angles)"
    assert idn.ObserverReplay.optional and idn.SpectralStart.optional and not idn.ExactFrictionReplay.optional
    (msg,) = idn.SpectralStart().needs(_problem([short_log]))
    assert "no ring-down" in msg and short_log.path in msg
    assert idn.SpectralStart().needs(_problem([short_log], free=("rho",))) == ["antenna.EI is not free"]
    noft = _without(short_log, {"gamma_c"}, "lab/noft.csv")
    assert idn.SpectralStart().needs(_problem([noft])) == ["lab/noft.csv: no gamma_c column (the FT sensor)"]


def test_cycle_rescan_runs_without_a_ring_down_or_on_a_misfit(short_log, params_one_mode):
    assert idn.CycleRescan().needs(_problem([short_log], free=("rho",))) == ["antenna.EI is not free"]
    novolt = _without(short_log, {"V_w", "V_a"}, "lab/run3.csv")
    (msg,) = idn.CycleRescan().needs(_problem([novolt]))
    assert msg.startswith("lab/run3.csv: no V_w and no V_a column")
    assert idn.CycleRescan().needs(_problem([short_log])) == []  # 0.5 s of motion, no ring-down
    ring = idn.synthesize(params_one_mode, mj.reference_preset(params_one_mode, "ring", duration=1.5), seed=3, sensors=QUIET_SENSORS, friction="smooth")
    ring.path = "lab/ring.csv"
    (msg,) = idn.CycleRescan().needs(_problem([short_log, ring]))
    assert msg.startswith("lab/ring.csv: a ring-down") and msg.endswith("passes the misfit test")
    # with a ring-down it runs when the kept estimate fails the misfit test (unless told not to)
    assert idn.CycleRescan().needs(_problem([short_log, ring]), misfit_passed=False) == []
    assert idn.CycleRescan(on_misfit=False).needs(_problem([short_log, ring]), misfit_passed=False) != []


def test_the_driver_refuses_before_any_work(short_log, params_one_mode):
    bad = _without(short_log, {"V_w", "V_a"}, "lab/run3.csv")
    # the default strategy: the optional observer is skipped, the exact stage refuses
    with pytest.raises(idn.FitError, match="ExactFrictionReplay cannot run: lab/run3.csv"):
        idn.fit([bad], params_one_mode, free=["antenna_motor.A"], strategy=idn.Strategy.default())
    with pytest.raises(idn.FitError, match="no stage that fits"):
        idn.fit([short_log], params_one_mode, free=["rho"], strategy=idn.Strategy((idn.SpectralStart(),)))
    with pytest.raises(idn.FitError, match="exact-only logs are fitted by ExactFrictionReplay"):
        idn.fit([short_log], params_one_mode, free=["rho"], strategy=idn.Strategy.replay(), exact_only=[_without(short_log, set(), "lab/brk.csv")])
    with pytest.raises(idn.FitError, match="every log is exact-only"):
        idn.fit([short_log], params_one_mode, free=["rho"], exact_only=[short_log])


def test_default_strategy_is_a_chain_of_stages_and_its_fallbacks_are_objects():
    """The main path a chain of stages; the retry, the rescan and the rescue each a Fallback
    holding its own chain (no nested strategies whose own fallbacks are not followed)."""
    s = idn.Strategy.default()
    assert [type(x).__name__ for x in s.stages] == ["SpectralStart", "ObserverReplay", "ExactFrictionReplay"]
    assert [type(f) for f in s.fallbacks] == [idn.Retry, idn.Rescan, idn.Rescue]
    retry, rescan, rescue = (s.fallback(k) for k in (idn.Retry, idn.Rescan, idn.Rescue))
    assert [type(x).__name__ for x in retry.stages] == ["ClosedLoopFit", "ObserverReplay", "ExactFrictionReplay"]
    assert retry.stages[0].steps == 10 and (retry.path, rescan.path, rescue.path) == (2, 3, 4)
    assert [type(x).__name__ for x in rescan.cycle.then] == ["ExactFrictionReplay"] and rescan.cycle.friction == "exact"
    s1 = idn.Strategy.default(closed_loop_steps=5)
    r1 = s1.fallback(idn.Retry)
    assert s1.stages[1] == idn.ClosedLoopFit(5) and [type(x).__name__ for x in r1.stages] == ["ObserverReplay", "ExactFrictionReplay"]
    assert r1.stages[0].steps == 15
    smooth = idn.Strategy.default(exact=False)
    assert isinstance(smooth.stages[-1], idn.SmoothReplay)
    assert isinstance(smooth.fallback(idn.Rescan).cycle.then[-1], idn.SmoothReplay) and smooth.fallback(idn.Rescan).cycle.friction == "smooth"
    assert idn.Strategy.default(rescan=False).fallback(idn.Rescan) is None
    # the rescue, where everything before missed: the exact law's observer at 3x the gains, at
    # the gains, then the exact replay
    assert [type(x).__name__ for x in rescue.stages] == ["ObserverReplay", "ObserverReplay", "ExactFrictionReplay"]
    assert rescue.stages[:2] == (idn.ObserverReplay(30, gain=3.0, friction="exact"), idn.ObserverReplay(30, friction="exact"))
    assert idn.Strategy.default(retry=False).fallback(idn.Rescue) is None and smooth.fallback(idn.Rescue) is None
    assert idn.Strategy.default(retry=False).fallbacks == (idn.Strategy.default().fallback(idn.Rescan),)


def test_the_fallbacks_run_in_order_where_wanted_and_a_newcomers_is_one_class():
    """The driver asks each fallback in order with the paths so far: the retry where the main
    path missed, the rescue only where every path so far missed; a fallback of one's own is
    one class (here one that adds a path where the main one's loss is above 10)."""
    from types import SimpleNamespace as NS

    from identification._fit import run_fallbacks

    def path(n, loss, passed):
        return (n, NS(result=NS(loss=loss, misfit={"passed": passed})), {})

    ran = []

    class Fake(idn.Fallback):
        def __init__(self, n, loss, passed, want=None):
            self.n, self.loss, self.passed, self.want = n, loss, passed, want

        def wanted(self, paths):
            return self.want(paths)

        def run(self, problem, start, paths, records, method, initial):
            ran.append(self.n)
            return [path(self.n, self.loss, self.passed)]

    retry_when = idn.Retry().wanted
    rescue_when = idn.Rescue().wanted
    # the main path missed: the retry runs and passes, so the rescue does not
    out = run_fallbacks((Fake(2, 50.0, True, retry_when), Fake(4, 10.0, True, rescue_when)), [path(1, 100.0, False)], None, None, [], "lm", None)
    assert ran == [2] and [p[0] for p in out] == [1, 2] and min(out, key=lambda a: a[1].result.loss)[0] == 2
    # the retry misses too: the rescue runs from where every path missed
    ran.clear()
    out = run_fallbacks((Fake(2, 50.0, False, retry_when), Fake(4, 10.0, True, rescue_when)), [path(1, 100.0, False)], None, None, [], "lm", None)
    assert ran == [2, 4] and min(out, key=lambda a: a[1].result.loss)[0] == 4
    # the main path passed: neither
    ran.clear()
    assert run_fallbacks((Fake(2, 1.0, True, retry_when), Fake(4, 1.0, True, rescue_when)), [path(1, 5.0, True)], None, None, [], "lm", None) == [path(1, 5.0, True)]
    assert ran == []
    # one's own
    ran.clear()
    run_fallbacks((Fake(7, 1.0, True, lambda paths: paths[0][1].result.loss > 10),), [path(1, 12.0, True)], None, None, [], "lm", None)
    assert ran == [7]
    with pytest.raises(NotImplementedError):
        idn.Fallback().wanted([])


def test_the_exact_observer_holds_the_static_friction_levels(params_one_mode):
    """ObserverReplay(friction="exact"): the replay with stick-slip events, corrected
    towards the encoders; V_f^S held (zero gradient), the others fitted towards the truth."""
    from identification._stages import FitState

    log = idn.synthesize(params_one_mode, mj.reference_preset(params_one_mode, "paper-like", duration=2.0), seed=4, friction="exact")
    start = mj.set_value(mj.set_value(params_one_mode, "antenna_motor.A", 1.05 * 11956.0), "antenna_motor.VfS", 16.0)
    problem = _problem([log], free=("antenna_motor.A", "antenna_motor.VfS"))
    st = idn.ObserverReplay(10, friction="exact").run(problem, FitState(params=start), final=False)
    assert st.sim.friction == "exact" and st.sim.loop == "replay"
    assert float(mj.get_value(st.params, "antenna_motor.VfS")) == 16.0
    A = float(mj.get_value(st.params, "antenna_motor.A"))
    assert abs(A / 11956.0 - 1) < 0.01, A
    assert st.result.loss < st.result.initial_loss
    assert "exact friction" in idn.ObserverReplay(friction="exact").describe(st)
    with pytest.raises(ValueError, match="'smooth' or 'exact'"):
        idn.ObserverReplay(friction="coulomb")
    with pytest.raises(ValueError, match="positive multiple"):
        idn.ObserverReplay(gain=0.0)


def test_damping_is_one_shared_ratio(params):
    from identification._freeset import FreeSet

    fs = FreeSet.build(params, ["antenna.zeta"])  # 4 modes, zeta = 0 in the paper
    assert fs.kind == ("damping",) and fs.initial == (0.0,)
    p = fs.to_params(params, np.array([1.5]))
    np.testing.assert_allclose(np.asarray(p.antenna.zeta), [0.015] * params.n_modes, rtol=1e-12)
    assert float(fs.to_params(params, np.array([-3.0])).antenna.zeta[0]) == 0.0  # never negative
    mixed = mj.set_value(params, "antenna.zeta", np.array([0.01, 0.02, 0.01, 0.01]))
    with pytest.raises(idn.FitError, match="differs between the modes"):
        FreeSet.build(mixed, ["antenna.zeta"])


def test_result_json_is_plain(params_one_mode):
    from identification._result import plain

    obj = {"a": np.bool_(True), "b": [np.float64(1.5), np.int64(3)], "c": (np.arange(2),), "d": {"e": np.array([[1.0]])}}
    out = plain(obj)
    assert json.loads(json.dumps(out)) == {"a": True, "b": [1.5, 3], "c": [[0, 1]], "d": {"e": [[1.0]]}}
    assert type(out["a"]) is bool


def test_a_damped_rods_ratio_is_recovered(params_one_mode):
    """A short log of a damped rod (zeta = 1%, a ring-down after an antenna step; FT and
    motion-capture noise as shipped), fitted from the undamped rod: zeta within 10% and 3
    standard errors of the truth."""
    truth = mj.set_value(params_one_mode, "antenna.zeta", 0.01)
    log = idn.synthesize(truth, mj.reference_preset(truth, "ring", duration=2.0), seed=8, friction="smooth")
    res = idn.fit([log], params_one_mode, free=["antenna.zeta", "EI"], strategy=idn.Strategy((idn.SmoothReplay(),), closed_loop_rmse=False), max_steps=30)
    i = res.names.index("antenna.zeta")
    z, se = float(res.values[i]), float(res.stderr[i])
    assert 0 < se < 0.001
    assert abs(z - 0.01) < 0.1 * 0.01 and abs(z - 0.01) < 3 * se, (z, se)
    assert res.misfit["passed"], res.misfit
    js = json.loads(json.dumps(res.to_json(truth)))
    assert js["parameters"]["antenna.zeta"]["reference"] == 0.01 and js["stages"][0]["stage"] == "SmoothReplay"


def test_an_undamped_rods_ratio_is_a_one_sided_bound(params_one_mode, capsys):
    """The same log of an undamped rod: zeta ends at its bound 0, where a standard error
    means nothing; the fit reports the one-sided 95% bound instead (the loss scanned up to
    its rise of 1.353, the others held), in the result, fit.json and the summary: a ring of
    2 s at the shipped noise excludes a damping ratio of a few 1e-5. (With this noise seed
    the estimate is clamped at 0; with seed 8 it ends at 5.0e-5 +- 2.5e-5, off the bound,
    and is reported as an estimate with its standard error.)"""
    log = idn.synthesize(params_one_mode, mj.reference_preset(params_one_mode, "ring", duration=2.0), seed=4, friction="smooth")
    res = idn.fit([log], params_one_mode, free=["antenna.zeta", "EI"], strategy=idn.Strategy((idn.SmoothReplay(),), closed_loop_rmse=False), max_steps=30)
    i = res.names.index("antenna.zeta")
    assert float(res.values[i]) == 0.0
    b = res.bounds["antenna.zeta"]
    assert b["at"] == 0.0 and 5e-6 < b["upper_95"] < 2e-4 and b["conditional"]
    js = json.loads(json.dumps(res.to_json()))
    assert js["parameters"]["antenna.zeta"]["upper_95"] == pytest.approx(b["upper_95"]) and js["parameters"]["antenna.zeta"]["at_bound"] == 0.0
    assert "antenna.EI" not in res.bounds
    from identification._bounds import bound_text

    assert bound_text("antenna.zeta", b, "1").startswith(f"antenna.zeta < {b['upper_95']:.3g} 1 (95%, one-sided")


def test_the_exact_stage_frees_the_damping_ratio(params_one_mode):
    """ExactFrictionReplay with antenna.zeta free (one ratio for every mode) ends with a
    result (it crashed converting the per-mode start to a number: the robustness trial's
    damped log)."""
    truth = mj.set_value(params_one_mode, "antenna.zeta", 0.01)
    log = idn.synthesize(truth, mj.reference_preset(truth, "ring", duration=1.0), seed=9, friction="exact")
    res = idn.fit([log], params_one_mode, free=["antenna.zeta", "EI"], strategy=idn.Strategy((idn.ExactFrictionReplay(rounds=1, steps=6),), closed_loop_rmse=False),
                  max_steps=6)
    i = res.names.index("antenna.zeta")
    assert res.friction == "exact" and float(res.initial[i]) == 0.0
    assert abs(float(res.values[i]) - 0.01) < 0.2 * 0.01, res.values


def test_progress_accepts_true_false_a_stream_and_refuses_anything_else(capsys):
    import io

    from identification._progress import Progress, as_progress

    assert as_progress(None) is QUIET and as_progress(False) is QUIET
    assert isinstance(as_progress(True), Progress) and as_progress(True).stream is sys.stderr
    buf = io.StringIO()
    as_progress(buf).line("hello")
    assert buf.getvalue().endswith("hello\n")
    with pytest.raises(TypeError, match="progress"):
        as_progress(3)


class _Traces(list):
    """mrhs_jax._simulate.TRACE_COUNT that also counts the closed loops traced in the main thread."""

    def __init__(self):
        super().__init__([0])
        self.main = 0

    def __setitem__(self, i, v):
        import threading

        super().__setitem__(i, v)
        self.main += threading.current_thread() is threading.main_thread()


def _count_traces(monkeypatch, params_one_mode):
    """The closed loops traced from here on counted (and those of the main thread); no
    program read back traced from an earlier run; and the short exact-friction log the
    compilation-ahead tests fit."""
    from mrhs_jax import _programs, _simulate

    traces = _Traces()
    monkeypatch.setattr(_simulate, "TRACE_COUNT", traces)
    monkeypatch.setattr(_programs, "_FOLDER", [None])
    truth = params_one_mode.replace(**{"antenna.EI": 0.95 * params_one_mode.antenna.EI})
    return traces, idn.synthesize(truth, mj.reference_preset(truth, "paper-like", duration=0.6), seed=4, friction="exact")


def test_the_first_fitting_stage_is_compiled_ahead_while_the_start_stages_run(params_one_mode, monkeypatch):
    """Where start stages (SpectralStart, here a stand-in that fits nothing) run before the
    first fitting stage, that stage's programs (ObserverReplay's residuals and Jacobian)
    compile in the background beside them: on empty caches ObserverReplay traces no
    closed loop in the main thread, and the estimates are those of the same fit without a
    start stage, whose ObserverReplay compiles its own."""
    import io

    import jax

    from identification import _stages

    class Start(idn.Stage):
        """A start stage that changes nothing."""

        fits = False

        def run(self, problem, state, final):
            return state

    traces, log = _count_traces(monkeypatch, params_one_mode)
    traced = []
    real = _stages.fit_stage

    def counting(*a, **kw):
        before = traces.main
        out = real(*a, **kw)
        traced.append(traces.main - before)
        return out

    monkeypatch.setattr(_stages, "fit_stage", counting)

    def run(stages):
        stream = io.StringIO()
        res = idn.fit([log], params_one_mode, free=["EI", "antenna_motor.A"], strategy=idn.Strategy(stages), max_steps=3, progress=idn.Progress(stream))
        return res, stream.getvalue()

    jax.clear_caches()
    res, text = run((Start(), idn.ObserverReplay(3)))
    assert traced == [0], text
    assert "ObserverReplay's programs compiled in the background" in text
    jax.clear_caches()
    traced.clear()
    off, text_off = run((idn.ObserverReplay(3),))
    assert "in the background" not in text_off and traced[0] > 0  # the control: it traces its own
    np.testing.assert_allclose(np.asarray(res.values), np.asarray(off.values), rtol=1e-12)
    assert res.loss == pytest.approx(off.loss, rel=1e-12)


def test_compile_ahead_says_what_it_waits_for_when_closed():
    """A fit that ends (or fails) before a step whose programs compile in the background waits
    for them before it returns (identification/_ahead.py): a progress line says so."""
    import io
    import threading

    from identification._ahead import CompileAhead

    gate = threading.Event()
    ahead = CompileAhead([("k", "the probe's programs", lambda: gate.wait(10.0))])
    assert not ahead.done("k") and ahead.done("no such job")  # a step may ask instead of waiting
    threading.Timer(0.3, gate.set).start()
    stream = io.StringIO()
    prog = idn.Progress(stream)
    ahead.close(prog)
    assert ahead.done("k")
    assert gate.is_set() and "waiting for the probe's programs, compiling in the background" in stream.getvalue()
    again = io.StringIO()
    ahead.close(idn.Progress(again))  # every job done: nothing to say
    prog.close()
    assert "waiting" not in again.getvalue()


def test_the_exact_stage_is_compiled_ahead(params_one_mode, monkeypatch):
    """With ExactFrictionReplay after another stage, its programs compile in a background
    thread while the first stage runs (identification/_ahead.py), and so do those of the
    report's closed loop: on empty caches neither traces a closed loop in the main thread
    (the background thread did), and the estimates are those of a fit with `ahead` off."""
    import io
    import threading

    import jax

    from identification import _fit, _stages

    traces, log = _count_traces(monkeypatch, params_one_mode)
    traced = {}

    def counting(key, fn):
        def wrapped(*a, **kw):
            before = traces.main
            out = fn(*a, **kw)
            if threading.current_thread() is threading.main_thread():
                traced[key] = traces.main - before
            return out
        return wrapped

    monkeypatch.setattr(_stages, "exact_polish", counting("stage", _stages.exact_polish))
    monkeypatch.setattr(_fit, "channel_rmse", counting("rmse", _fit.channel_rmse))  # the report's closed loop

    def run(ahead):
        stream = io.StringIO()
        strategy = idn.Strategy((idn.ObserverReplay(3), idn.ExactFrictionReplay(rounds=1, steps=3, propagate=False, ahead=ahead)))
        before = traces[0]
        res = idn.fit([log], params_one_mode, free=["EI", "antenna_motor.A"], strategy=strategy, max_steps=3, progress=idn.Progress(stream))
        return res, traces[0] - before, stream.getvalue()

    jax.clear_caches()  # nothing compiled by the tests before
    res, in_fit, text = run(True)
    assert in_fit >= 3  # closed loops were traced in this fit (by the stage before, and ahead) ...
    assert traced == {"stage": 0, "rmse": 0}, (traced, text)  # ... none by ExactFrictionReplay or the report in the main thread
    assert "ExactFrictionReplay's programs compiled in the background" in text
    assert "the closed-loop simulation's programs compiled in the background" in text
    jax.clear_caches()
    off, _, text_off = run(False)
    assert "in the background" not in text_off
    assert traced["stage"] > 0 and traced["rmse"] > 0  # the control: without, they trace their own
    np.testing.assert_allclose(np.asarray(res.values), np.asarray(off.values), rtol=1e-12)
    assert res.loss == pytest.approx(off.loss, rel=1e-12)
