"""The log format: round trip, labelling, and errors that name file, line and column."""

import json

import numpy as np
import pytest

import mrhs_jax as mj
from identification import LogError, read_log, synthesize, write_log


@pytest.fixture(scope="module")
def short_log(params_one_mode):
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=1.0)
    return synthesize(params_one_mode, ref, seed=7)


def test_synthetic_log_is_labelled_and_round_trips(tmp_path, short_log, params_one_mode):
    f = write_log(tmp_path / "log.csv", short_log, params=params_one_mode)
    text = f.read_text()
    assert "# synthetic: true" in text and "# seed: 7" in text and "SYNTHETIC DATA" in text
    assert "t [s],theta_w [count],theta_a [count],gamma_c [N m],p_b [mm]" in text
    before = f.read_bytes()
    back = read_log(f, params_one_mode)
    assert f.read_bytes() == before  # the reader never modifies its input
    assert back.synthetic and back.meta["seed"] == "7"
    rec = json.loads(back.meta["params"])
    assert rec["antenna.E"] == 1.15e11 and rec["n_modes"] == 1
    for k, v in short_log.data.items():
        np.testing.assert_array_equal(np.isfinite(back.data[k]), np.isfinite(v))
        np.testing.assert_allclose(back.data[k][np.isfinite(v)], v[np.isfinite(v)], rtol=1e-10, atol=1e-12)
    # channels at different rates: encoders every 10 ms, motion capture at 120 Hz
    t_enc, _ = back.channel("theta_a")
    t_moc, _ = back.channel("p_b")
    assert np.allclose(np.diff(t_enc), 0.01) and np.median(np.diff(t_moc)) == pytest.approx(1 / 120, rel=1e-6)
    # encoders read whole counts
    counts = back.data["theta_a"][np.isfinite(back.data["theta_a"])] / float(params_one_mode.antenna_motor.rad_per_count)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)


def _write(tmp_path, text, name="bad.csv"):
    f = tmp_path / name
    f.write_text(text)
    return f


@pytest.mark.parametrize(
    "text, words",
    [
        ("t [s],theta_a [count]\n0.0,1\n0.01,2\n0.01,3\n", [":4:", "column 1 (t)", "does not increase"]),
        ("t [s],thetaa [count]\n0.0,1\n", [":1:", "column 2", "'thetaa'", "not a known channel"]),
        ("t [s],theta_a\n0.0,1\n", [":1:", "column 2", "has no unit"]),
        ("t [s],gamma_c [furlong]\n0.0,1\n", [":1:", "column 2 (gamma_c)", "unknown unit"]),
        ("t [s],gamma_c [mm]\n0.0,1\n", [":1:", "column 2 (gamma_c)", "length", "torque"]),
        ("t [s],theta_a [rad]\n0.0,0.1\n0.01,45.0\n", [":3:", "column 2 (theta_a)", "45 rad", "degrees", "'theta_a [deg]'"]),
        ("t [s],p_t [m]\n0.0,474.0\n", [":2:", "p_t", "mm"]),
        ("t [s],theta_a [count]\n0.0,1,2\n", [":2:", "3 values", "2 columns"]),
        ("t [s],theta_a [count]\n0.0,abc\n", [":2:", "column 2 (theta_a)", "'abc' is not a number"]),
        ("# only comments\n", ["no header line"]),
        ("theta_a [count],t [s]\n1,0.0\n", [":1:", "first column must be the time"]),
    ],
)
def test_malformed_logs_name_file_line_column(tmp_path, text, words):
    f = _write(tmp_path, text)
    with pytest.raises(LogError) as exc:
        read_log(f)
    msg = str(exc.value)
    assert str(f) in msg
    for w in words:
        assert w in msg, (w, msg)


def test_missing_samples_and_missing_channel(tmp_path):
    f = _write(tmp_path, "t [s],theta_a [deg],gamma_c [mN m]\n0.0,1.0,\n0.01,nan,5.8\n0.02,1.2,5.9\n")
    lg = read_log(f)
    t, x = lg.channel("gamma_c")
    np.testing.assert_allclose(t, [0.01, 0.02])
    np.testing.assert_allclose(x, [5.8e-3, 5.9e-3])
    np.testing.assert_allclose(lg.channel("theta_a")[1], np.radians([1.0, 1.2]))
    with pytest.raises(LogError, match="no channel 'p_b'"):
        lg.channel("p_b")
    with pytest.raises(LogError, match="theta_a_ref"):
        lg.ticks(0.01)


def test_the_tip_is_about_the_rods_length_from_the_axle(tmp_path, params_one_mode):
    """The motion capture's platform and tip in the right units, millimetres or metres, read
    alike; the same numbers in metres under a 'mm' header are refused with the hint
    (tests/support/bad_input_corpus.py), and so is another robot's rod unless its parameters are
    given."""
    rows = [(0.0, 0.0, 22.2, 616.1, 82.2), (0.01, 0.1, 22.2, 616.2, 82.3), (0.02, 0.2, 22.3, 616.4, 82.1)]
    mm = _write(tmp_path, "t [s],p_b [mm],h_b [mm],p_t [mm],h_t [mm]\n" + "".join(",".join(map(str, r)) + "\n" for r in rows), "mm.csv")
    m = _write(tmp_path, "t [s],p_b [m],h_b [m],p_t [m],h_t [m]\n" + "".join(",".join(str(x if j == 0 else x / 1e3) for j, x in enumerate(r)) + "\n"
                                                                          for r in rows), "m.csv")
    a, b = read_log(mm, params_one_mode), read_log(m, params_one_mode)
    for k in ("p_b", "h_b", "p_t", "h_t"):
        np.testing.assert_allclose(a.data[k], b.data[k], rtol=1e-12)
    # a rod three times as long (the tip three times as far from the axle): refused with the
    # shipped parameters, read with the robot's own
    far = [(t, pb, hb, 3 * (pt - 142.3) + 142.3, 3 * (ht - 86.1) + 86.1) for t, pb, hb, pt, ht in rows]
    f = _write(tmp_path, "t [s],p_b [mm],h_b [mm],p_t [mm],h_t [mm]\n" + "".join(",".join(map(str, r)) + "\n" for r in far), "far.csv")
    with pytest.raises(LogError, match="pass the robot's own"):
        read_log(f, params_one_mode)
    assert read_log(f, mj.set_value(params_one_mode, "antenna.L", 3 * 0.474)).data["p_t"].size == 3


def test_the_platform_travels_as_the_wheel_rolls(tmp_path, params_one_mode):
    """p_b against the wheel encoder (eq. (1)): a platform rolled 200 mm read alike in
    millimetres and metres; the same metres under a 'mm' header refused with the hint; a
    wrong encoder resolution refused naming it; a short roll (under 20 mm) not judged."""
    R = float(params_one_mode.platform.R)
    th = np.linspace(0.0, -0.2 / R, 5)  # rad: 200 mm forwards
    pb = -th * R + float(params_one_mode.platform.e) * np.cos(th + float(params_one_mode.platform.varphi))  # m, eq. (1)
    def log(unit, scale, th_unit="rad", th_scale=1.0, name="x.csv"):
        w = [round(x * th_scale) if th_unit == "count" else x * th_scale for x in th]  # whole counts
        rows = "".join(f"{0.01 * k:.2f},{w[k]:.12g},{pb[k] * scale:.12g}\n" for k in range(5))
        return _write(tmp_path, f"t [s],theta_w [{th_unit}],p_b [{unit}]\n" + rows, name)
    a, b = read_log(log("mm", 1e3, name="mm.csv"), params_one_mode), read_log(log("m", 1.0, name="m.csv"), params_one_mode)
    np.testing.assert_allclose(a.data["p_b"], b.data["p_b"], rtol=1e-12)
    with pytest.raises(LogError, match=r"columns theta_w and p_b: .* rolls the platform 200 mm .* p_b spans 0\.1956 mm; read in m it fits: write its unit in the header as 'p_b \[m\]'"):
        read_log(log("mm", 1.0, name="m_under_mm.csv"), params_one_mode)
    # theta_w in counts read with 10x the resolution of the log's encoder
    counts = log("mm", 1e3, th_unit="count", th_scale=1.0 / float(params_one_mode.wheel_motor.rad_per_count), name="counts.csv")
    assert read_log(counts, params_one_mode).data["theta_w"].size == 5
    with pytest.raises(LogError, match=r"encoder's resolution in the parameters \(wheel_motor.deg_per_count\)"):
        read_log(counts, mj.set_value(params_one_mode, "wheel_motor.deg_per_count", 10 * float(mj.get_value(params_one_mode, "wheel_motor.deg_per_count"))))
    th = th / 20  # 10 mm of roll: not compared
    assert read_log(log("mm", 1.0, name="short.csv"), params_one_mode).data["p_b"].size == 5


def test_references_off_the_control_grid_say_why(tmp_path):
    """References every 10 s (milliseconds under an 's' header) or every 20 ms: refused by
    the fit's tick grid with the likely cause."""
    rows = "".join(f"{k * 10},{k},0.0\n" for k in range(5))
    lg = read_log(_write(tmp_path, "t [s],theta_a [count],theta_a_ref [rad]\n" + rows, "ms.csv"))
    with pytest.raises(LogError, match=r"look like milliseconds, write the header as 't \[ms\]'"):
        lg.ticks(0.01)
    assert read_log(_write(tmp_path, "t [ms],theta_a [count],theta_a_ref [rad]\n" + rows, "ms2.csv")).ticks(0.01).size == 5
    rows = "".join(f"{k * 0.02},{k},0.0\n" for k in range(5))
    with pytest.raises(LogError, match=r"logged every 20 ms: log them at every control tick \(10 ms\)"):
        read_log(_write(tmp_path, "t [s],theta_a [count],theta_a_ref [rad]\n" + rows, "t20.csv")).ticks(0.01)


def test_a_log_is_written_whole_or_not_at_all(tmp_path, short_log, params_one_mode, monkeypatch):
    """write_log (mrhs synth's writer) writes beside the target and renames when complete:
    a failure while writing leaves neither a partial log nor its temporary file, and an
    existing file at the target stays as it was."""
    from identification import _log

    target = tmp_path / "log.csv"
    target.write_text("the previous log\n")

    def broken(fh, *a):
        fh.write("# half a log\n")
        raise OSError("disk full")

    monkeypatch.setattr(_log, "_write_rows", broken)
    with pytest.raises(OSError, match="disk full"):
        write_log(target, short_log, params=params_one_mode)
    assert target.read_text() == "the previous log\n" and sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]
    monkeypatch.undo()
    write_log(target, short_log, params=params_one_mode)
    assert read_log(target, params_one_mode).synthetic and sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]
