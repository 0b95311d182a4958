"""A breakaway test: the experiment that identifies the wheel's static friction level.

Known answers: under the paper's controller the wheel's push jumps from 0 to at least
V_f^min = 350 cu > V_f^S = 340 cu, so a closed-loop log only bounds V_f^S from above
(tests/test_fit_exact.py). With the minimum push off (the ``breakaway`` preset's
controller), the push rises by K_c = 40 cu per count of error while the platform creeps,
the wheel breaks away when it exceeds V_f^S plus the load, and the exact-friction replay
bounds V_f^S on both sides. The controller constants travel in the log (``# control:``)
and the fit uses them.
"""

import json

import numpy as np
import pytest

import identification as idn
import mrhs_jax as mj
from identification import SimOptions, profile_scan
from identification._data import prepare

pytestmark = pytest.mark.slow  # minutes of compilation and simulation: CI runs it; `-m "not slow"` skips it

QUIET = idn.SensorModel(ft_noise=0.0, ft_offset=3e-4, ft_drop=0.0, mocap_noise=0.0, mocap_drop=0.0)


@pytest.fixture(scope="module")
def breakaway_log(params_one_mode, tmp_path_factory):
    p = mj.with_control(params_one_mode, mj.preset_control("breakaway"))
    ref = mj.reference_preset(p, "breakaway", duration=3.2)
    log = idn.synthesize(p, ref, seed=5, sensors=QUIET, friction="exact")
    f = idn.write_log(tmp_path_factory.mktemp("brk") / "breakaway.csv", log, params=p)
    return idn.read_log(f, params_one_mode)


def test_the_log_carries_the_experiments_controller(params_one_mode, breakaway_log):
    rec = json.loads(breakaway_log.meta["control"])
    assert rec["wheel_control.Vf_min"] == 0.0 and rec["wheel_control.Kc"] == 40.0
    # the fit's parameters say 350 cu (Table II); the prepared log says what the experiment ran
    assert float(params_one_mode.wheel_control.Vf_min) == 350.0
    d = prepare(breakaway_log, params_one_mode, loop="closed")
    assert float(d.control[0].Vf_min) == 0.0 and float(d.control[1].Kc) == 0.45


def test_the_push_rises_slowly_through_the_breakaway_level(params_one_mode, breakaway_log):
    t, V = breakaway_log.channel("V_w")
    _, th = breakaway_log.channel("theta_w")
    counts = np.round(th / float(params_one_mode.wheel_motor.rad_per_count))
    first = int(np.argmax(counts != counts[0]))
    assert first > 0, "the wheel never moved"
    # before the first breakaway the push grows in steps far below V_f^S (no 350 cu jump) ...
    pre = np.abs(V[:first])
    steps = np.diff(pre[pre > 0])
    assert pre.max() > 300.0 and np.max(steps) < 10.0
    # ... and the wheel breaks away once it is within a few cu of V_f^S = 340 cu (plus its load)
    assert 330.0 < pre.max() < 360.0


def test_the_exact_replay_bounds_the_wheels_static_friction(params_one_mode, breakaway_log):
    opts = SimOptions(friction="exact", loop="replay")
    start = mj.set_value(params_one_mode, "wheel_motor.VfS", 340.0 * 1.06)
    prof = profile_scan([breakaway_log], start, "wheel_motor.VfS", opts)
    lo, hi = prof["interval"]
    assert lo is not None and hi is not None, prof["interval"]
    assert lo < 340.0 < hi and (hi - lo) < 0.03 * 340.0
    assert prof["value"] == pytest.approx(340.0, rel=0.01)


def test_bad_control_lines_name_the_file(params_one_mode, breakaway_log, tmp_path):
    for text, words in (("not json", "not valid JSON"), ('{"wheel_motor.A": 1}', "not a controller constant"),
                        ('{"wheel_control.Vf_min": -1}', "outside physics"), ('{"wheel_control.Kc": {"value": 40, "unit": "m"}}', "unit")):
        lg = idn.ExperimentLog(t=breakaway_log.t, data=breakaway_log.data, meta={**breakaway_log.meta, "control": text}, path="lab/run7.csv")
        with pytest.raises(idn.LogError, match="lab/run7.csv") as exc:
            prepare(lg, params_one_mode, loop="closed")
        assert words in str(exc.value)


def test_synth_cli_marks_the_breakaway_log(tmp_path, capsys):
    from mrhs_cli import main

    out = tmp_path / "brk.csv"
    assert main(["synth", "--preset", "breakaway", "--duration", "1.0", "--seed", "4", "--out", str(out)]) == 0
    log = idn.read_log(out)
    assert json.loads(log.meta["control"])["wheel_control.Vf_min"] == 0.0
    assert log.meta["fit"] == "exact-only" and log.synthetic
    assert "wheel_control.Vf_min = 0 cu" in log.meta["label"]
    # --control overrides the preset's own and is checked
    assert main(["synth", "--preset", "breakaway", "--duration", "0.5", "--seed", "4", "--control", '{"wheel_control.Vf_min": 100}',
                 "--out", str(out)]) == 0
    assert json.loads(idn.read_log(out).meta["control"])["wheel_control.Vf_min"] == 100.0
    assert main(["synth", "--preset", "breakaway", "--seed", "4", "--control", "{bad", "--out", str(out)]) == 2
    assert "--control: not valid JSON" in capsys.readouterr().err


def test_fit_with_an_exact_only_breakaway_log_identifies_the_wheel(params_one_mode, breakaway_log):
    """The closed-loop log alone leaves the wheel's V_f^S unbounded below; with the
    breakaway log (stage 3 only) the fit bounds it and recovers it."""
    paper = idn.synthesize(params_one_mode, mj.reference_preset(params_one_mode, "paper-like", duration=2.0), seed=6, sensors=QUIET, friction="exact")
    assert idn.exact_only_log(breakaway_log) is False  # written by synthesize(), not by the CLI: not marked ...
    start = mj.set_value(mj.set_value(params_one_mode, "wheel_motor.VfS", 340.0 * 0.8), "wheel_motor.A", 8.698 * 1.1)
    free = ["wheel_motor.A", "wheel_motor.VfS"]
    r = idn.fit([paper, breakaway_log], start, free=free, exact_only=[breakaway_log], strategy=idn.Strategy.default(closed_loop_steps=3, observer_steps=3),
                max_steps=20)  # ... so named here
    assert r.friction == "exact"
    A, VfS = (float(v) for v in r.values)
    assert VfS == pytest.approx(340.0, rel=0.01) and np.isfinite(r.stderr[1]) and r.stderr[1] < 0.02 * 340.0
    assert A == pytest.approx(8.698, rel=0.01)
    assert len(r.rmse) == 2  # the report covers both logs
    with pytest.raises(idn.FitError, match="exact-only"):
        idn.fit([breakaway_log], start, free=free, exact_only=[breakaway_log])
