"""Reading a fit's file back: estimates and covariance, and the refusals of malformed contents."""

import json

import numpy as np
import pytest

import identification as idn


def _fit_json(**over):
    fj = {"parameters": {"antenna.EI": {"value": 0.0867, "stderr": 0.002, "unit": "N m^2"},
                         "wheel_motor.VfS": {"value": 340.0, "stderr": float("inf"), "unit": "cu"},
                         "antenna.rho": {"value": 5.3e-3, "stderr": 1e-5, "unit": "kg/m"}},
          "correlation": {"names": ["antenna.EI", "wheel_motor.VfS", "antenna.rho"],
                          "matrix": [[1.0, float("nan"), 0.5], [float("nan"), 1.0, float("nan")], [0.5, float("nan"), 1.0]]}}
    fj.update(over)
    return fj


def test_covariance_from_a_written_fit(tmp_path):
    f = tmp_path / "fit.json"
    f.write_text(json.dumps(_fit_json()))  # Infinity and NaN tokens, as mrhs fit writes them
    fj = idn.read_fit_json(f)
    with pytest.raises(idn.FitError, match="wheel_motor.VfS"):
        idn.covariance_from_fit(fj)
    names, mean, cov = idn.covariance_from_fit(fj, hold_unidentifiable=True)
    assert names == ["antenna.EI", "antenna.rho"]
    assert np.allclose(mean, [0.0867, 5.3e-3])
    assert np.allclose(cov, [[0.002**2, 0.5 * 0.002 * 1e-5], [0.5 * 0.002 * 1e-5, 1e-10]], rtol=1e-12)
    assert idn.unidentifiable_in_fit(fj) == {"wheel_motor.VfS": 340.0}


@pytest.mark.parametrize("bad, match", [
    ({"parameters": {}}, "non-empty"),
    ({"parameters": {"antenna.EI": {"value": "0.08"}}}, "antenna.EI needs numbers"),
    ({"parameters": {"antenna.EI": {"value": 0.08, "stderr": -1.0}}}, "must be finite"),
    ({"correlation": {"matrix": [[1.0]]}}, "3 x 3"),
    ({"correlation": []}, "3 x 3"),
])
def test_malformed_fit_json_is_refused_naming_the_entry(tmp_path, bad, match):
    f = tmp_path / "fit.json"
    f.write_text(json.dumps(_fit_json(**bad)))
    with pytest.raises(idn.FitError, match=match) as exc:
        idn.read_fit_json(f)
    assert str(f) in str(exc.value)


def test_unreadable_fit_json_names_the_file(tmp_path):
    f = tmp_path / "fit.json"
    f.write_text("{not json")
    with pytest.raises(idn.FitError, match="cannot read"):
        idn.read_fit_json(f)
    with pytest.raises(idn.FitError, match="not a fit.json"):
        f.write_text("[1, 2]")
        idn.read_fit_json(f)
