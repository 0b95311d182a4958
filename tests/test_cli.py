"""The mrhs command line as a user runs it."""

import json

import numpy as np
import pytest

import identification as idn
from mrhs_cli import main


def test_modes_json_for_shipped_parameters(capsys):
    assert main(["modes", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert round(rep["modes"][0]["f_Hz"], 3) == 10.074
    assert [round(m["mass_fraction"], 4) for m in rep["modes"]] == [0.6131, 0.1883, 0.0647, 0.0331]
    s = rep["static_at_theta_a_0"]
    assert round(s["tip_sag_closed_form_m"] * 1e3, 2) == -3.78 and round(s["base_torque_closed_form_N_m"] * 1e3, 2) == 5.84
    assert main(["modes", "--n", "2"]) == 0
    assert "63.13" in capsys.readouterr().out


def test_simulate_writes_csv_with_units_and_figure(tmp_path, capsys):
    ov = tmp_path / "ov.toml"
    ov.write_text("[model]\nn_modes = 1\n")
    out, fig = tmp_path / "run.csv", tmp_path / "run.png"
    assert main(["simulate", "--preset", "ring", "--duration", "0.6", "--params", str(ov), "--out", str(out), "--plot", str(fig)]) == 0
    lines = out.read_text().splitlines()
    header = next(ln for ln in lines if not ln.startswith("#"))
    assert header.startswith("t [s],theta_w [rad],theta_a [rad],p_b [m]") and "gamma_c [N m]" in header and "V_a [cu]" in header
    assert any("n_modes: 1" in ln for ln in lines if ln.startswith("#"))
    data = np.loadtxt(out, delimiter=",", comments="#", skiprows=sum(ln.startswith("#") for ln in lines) + 1)
    assert data.shape == (61, len(header.split(",")))
    assert np.max(data[:, 2]) > np.radians(9.0)  # the antenna stepped to 10 degrees
    assert fig.exists() and fig.stat().st_size > 10_000


def test_simulate_refuses_bad_reference_file(tmp_path, capsys):
    ref = tmp_path / "ref.csv"
    ref.write_text("t [s],p_b [m],theta_a [deg]\n0.0,0.0,0.0\n0.1,0.0,oops\n")
    out = tmp_path / "run.csv"
    assert main(["simulate", "--reference", str(ref), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{ref}:3: column 3 (theta_a): 'oops' is not a number" in err
    assert not out.exists()
    ref.write_text("t [s],p_b [m],theta_a [deg]\n0.0,0.0,0.0\n0.1,1.0,0.0\n")
    assert main(["simulate", "--reference", str(ref), "--out", str(out)]) == 2
    assert "top speed" in capsys.readouterr().err and not out.exists()


def test_sweep_and_sensitivity_commands(tmp_path, capsys):
    ov = tmp_path / "ov.toml"
    ov.write_text("[model]\nn_modes = 1\n")
    spec = tmp_path / "sweep.toml"
    spec.write_text('preset = "paper-like"\nduration = 0.4\nfriction = "smooth"\n[grid]\n"antenna.E" = [1.0e11, 1.3e11]\n"antenna_motor.k_t" = [8e-4, 1.2e-3]\n')
    assert main(["sweep", str(spec), "--params", str(ov), "--out", str(tmp_path / "sw")]) == 0
    lines = (tmp_path / "sw" / "sweep.csv").read_text().splitlines()
    assert lines[1].startswith("antenna.E [Pa],antenna_motor.k_t [N m/cu],theta_a_rmse [deg]")
    rows = np.array([[float(x) for x in ln.split(",")] for ln in lines[2:]])
    assert rows.shape[0] == 4 and np.all(rows[:, -1] == 0)  # all ran
    assert (tmp_path / "sw" / "sweep.png").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text('[grid]\n"antenna.E" = [-1.0]\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "antenna.E" in capsys.readouterr().err
    assert main(["sensitivity", "--params", str(ov), "--duration", "0.4", "--names", "EI,rho,antenna_motor.A", "--out", str(tmp_path / "se")]) == 0
    rank = (tmp_path / "se" / "ranking.csv").read_text().splitlines()
    assert rank[1] == "channel,rank,parameter,scaled_sensitivity [1]" and len(rank) == 2 + 8 * 3
    assert (tmp_path / "se" / "sensitivity.png").exists()


def test_montecarlo_from_a_fit_json(tmp_path, capsys):
    ov = tmp_path / "ov.toml"
    ov.write_text("[model]\nn_modes = 1\n")
    fj = {"parameters": {"antenna.EI": {"value": 0.0867, "stderr": 0.002, "unit": "N m^2", "initial": 0.1},
                         "antenna.rho": {"value": 5.3e-3, "stderr": 1e-4, "unit": "kg/m", "initial": 6e-3}},
          "correlation": {"names": ["antenna.EI", "antenna.rho"], "matrix": [[1.0, 0.3], [0.3, 1.0]]}}
    f = tmp_path / "fit.json"
    f.write_text(json.dumps(fj))
    out = tmp_path / "mc"
    assert main(["montecarlo", "--fit", str(f), "--params", str(ov), "--n", "6", "--duration", "0.3", "--friction", "smooth", "--out", str(out)]) == 0
    lines = (out / "bands.csv").read_text().splitlines()
    assert lines[1].startswith("t [s],p_t_p5 [mm],p_t_p50 [mm],p_t_p95 [mm]")
    vals = np.array([[float(x) for x in ln.split(",")] for ln in lines[2:]])
    assert vals.shape[0] == 31 and np.all(vals[:, 1] <= vals[:, 2] + 1e-12) and np.all(vals[:, 2] <= vals[:, 3] + 1e-12)
    assert (out / "bands.png").exists()
    fj["parameters"]["antenna.rho"]["stderr"] = float("inf")
    f.write_text(json.dumps(fj))
    assert main(["montecarlo", "--fit", str(f), "--out", str(out)]) == 2
    assert "not identifiable" in capsys.readouterr().err
    # held at its estimate on request; a NaN correlation (a profile-scanned V_f^S) taken as 0
    fj["correlation"]["matrix"] = [[1.0, float("nan")], [float("nan"), float("nan")]]
    f.write_text(json.dumps(fj))
    names, mean, cov = idn.covariance_from_fit(json.loads(f.read_text()), hold_unidentifiable=True)
    assert names == ["antenna.EI"] and cov.shape == (1, 1) and cov[0, 0] == pytest.approx(0.002**2)
    assert idn.unidentifiable_in_fit(fj) == {"antenna.rho": 5.3e-3}
    assert main(["montecarlo", "--fit", str(f), "--params", str(ov), "--n", "4", "--duration", "0.3", "--friction", "smooth",
                 "--hold-unidentifiable", "--out", str(out)]) == 0
    assert "held at its estimate" in capsys.readouterr().out
