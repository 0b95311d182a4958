"""Stage 3 of the fit: the replay with exact stick-slip friction, V_f^S by profile scans.

A short log made with EXACT friction (as a robot behaves). Known answers: the antenna's
breakaway level is bounded on both sides by the data (its controller's push rises with the
error, 0.45 cu per count), the wheel's only from above (its controller pushes 0 or at least
V_f^min = 350 cu, never between)."""

import numpy as np
import pytest

import identification as idn
import mrhs_jax as mj
from identification._fit import FitOptions, profile_scan

QUIET = idn.SensorModel(ft_noise=0.0, ft_offset=3e-4, ft_drop=0.0, mocap_noise=0.0, mocap_drop=0.0)


@pytest.fixture(scope="module")
def exact_log(params1):
    ref = mj.reference_preset(params1, "paper-like", duration=2.0)
    return idn.synthesize(params1, ref, seed=3, sensors=QUIET, friction="exact")


def test_profile_scans_bound_the_static_friction_levels(params1, exact_log):
    opts = FitOptions(friction="exact", loop="replay")
    wheel = profile_scan([exact_log], params1, "wheel_motor.VfS", opts)
    lo, hi = wheel["interval"]
    # nothing below: the loss is flat down to the scan's edge (70% of 340 cu)
    assert lo is None
    # above: a push of 350 cu minus the wheel's load must break away
    assert hi is not None and 340.0 < hi < 380.0
    antenna = mj.set_value(params1, "antenna_motor.VfS", 18.0 * 1.08)
    prof = profile_scan([exact_log], antenna, "antenna_motor.VfS", opts)
    lo, hi = prof["interval"]
    assert lo is not None and hi is not None and lo < 18.0 < hi
    assert prof["value"] == pytest.approx(18.0, rel=0.03)
    # piecewise constant: many grid points share a loss exactly
    L = np.asarray(prof["loss"])
    assert np.sum(np.abs(np.diff(L)) < 1e-9 * L.max()) >= 3


def test_exact_polish_recovers_the_antenna_motor(params1, exact_log):
    start = mj.set_value(mj.set_value(params1, "antenna_motor.A", 11956.0 * 1.03), "antenna_motor.VfS", 18.0 * 0.92)
    r = idn.exact_polish([exact_log], start, free=["antenna_motor.A", "antenna_motor.VfS"], options=FitOptions(polish_rounds=2))
    assert r.friction == "exact"
    A, VfS = (float(v) for v in r.values)
    assert A == pytest.approx(11956.0, rel=2e-3)
    assert VfS == pytest.approx(18.0, rel=0.03)
    assert np.isfinite(r.stderr).all() and r.stderr[1] > 0
    js = r.to_json(params1)
    assert js["friction"] == "exact" and "antenna_motor.VfS" in js["profiles"]
    assert js["parameters"]["antenna_motor.VfS"]["unit"] == "cu"


def test_fit_cli_ends_with_the_exact_stage(tmp_path, params1, exact_log):
    """The whole pipeline (stage 2a, then stage 3) through the CLI, report included."""
    import json

    from mrhs_cli import main

    f = idn.write_log(tmp_path / "log.csv", exact_log, params=params1)
    ov = tmp_path / "p.toml"
    ov.write_text("[model]\nn_modes = 1\n")
    init = tmp_path / "init.toml"
    init.write_text("[antenna_motor]\nA = 12314.7\nVfS = 16.56\n")  # +3%, -8%
    out = tmp_path / "fit.json"
    rc = main(["fit", str(f), "--params", str(ov), "--init", str(init), "--free", "antenna_motor.A,antenna_motor.VfS", "--stage1-steps", "0",
               "--no-spectral-init", "--validate", str(f), "--out", str(out), "--report", str(tmp_path / "rep"), "--quiet"])
    assert rc == 0
    js = json.loads(out.read_text())
    # validation: the closed loop (the paper's comparison) and the replay of the logged voltages
    for key in ("validation_rmse", "validation_replay_rmse"):
        row = js[key][0]
        assert row["log"] == str(f) and {"p_t", "gamma_c", "theta_a"} <= set(row)
        assert all(np.isfinite(v["rmse"]) for c, v in row.items() if c != "log")
    assert js["validation_replay_rmse"][0]["p_t"]["rmse"] < 0.5  # mm: the replay at the estimate follows its own log
    assert js["friction"] == "exact" and "stage 3" in " ".join(js["warnings"])
    assert js["parameters"]["antenna_motor.A"]["value"] == pytest.approx(11956.0, rel=3e-3)
    assert js["parameters"]["antenna_motor.VfS"]["value"] == pytest.approx(18.0, rel=0.03)
    lo, hi = js["profiles"]["antenna_motor.VfS"]["interval"]
    assert lo < js["parameters"]["antenna_motor.VfS"]["value"] < hi
    rep = (tmp_path / "rep" / "report.md").read_text()
    assert "Profile scans" in rep and (tmp_path / "rep" / "profiles.png").stat().st_size > 5000
