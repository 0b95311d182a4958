"""Each channel of a log against the others (identification/_plausibility.py) and the
linear beam's range (mrhs_jax._params.SMALL_DEFLECTION): what a unit mistake on one
channel alone, or a rod outside the small deflections, gives. The corpus
(tests/support/bad_input_corpus.py, ``log/one-channel-*``, ``params/rod-*``, ``cli/sweep-*``)
holds a case for each through the file readers; these are the other routes and the
details of the messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import identification as idn
import mrhs_jax as mj
from identification._logdata import LogError

LOG = Path(__file__).resolve().parents[1] / "data" / "logs" / "paper_like_synthetic.csv"


@pytest.fixture(scope="module")
def shipped():
    return idn.read_log(LOG)


def _table(log, **scale):
    """The log as a DataFrame-like dict in SI, some channels scaled."""
    return {"t": log.t, **{k: v * scale.get(k, 1.0) for k, v in log.data.items()}}


def _units(log):
    return {"t": "s", **{k: {"angle": "rad", "length": "m", "torque": "N m", "voltage": "cu"}[d]
                         for k, d in ((k, idn._logdata.CHANNELS[k][0]) for k in log.data)}}


def test_a_table_goes_through_the_same_relations(shipped):
    """The DataFrame route: the shipped log in SI is read; h_b alone in metres under 'mm'
    is refused naming h_b and eq. (2), gamma_c in N m under 'mN m' naming gamma_c."""
    assert idn.log_from_dataframe(_table(shipped), units=_units(shipped)).data["h_b"].size == shipped.t.size
    with pytest.raises(LogError, match=r"^table: column h_b: by eq\. \(2\) .* moves with it 0\.000997 times as much; read in m it fits"):
        idn.log_from_dataframe(_table(shipped), units=_units(shipped) | {"h_b": "mm"}, source="table")
    units = _units(shipped) | {"gamma_c": "mN m"}
    with pytest.raises(LogError, match=r"column gamma_c: the rigid rod's base moment.* read in N m it fits"):
        idn.log_from_dataframe(_table(shipped), units=units)


def test_a_confirmed_channel_is_not_blamed(shipped):
    """p_b is held by the wheel's rolled distance (the reader's travel check), so p_b against
    a p_b_ref ten times too large names p_b_ref's unit, not p_b's."""
    with pytest.raises(LogError, match=r"columns p_b and p_b_ref: .* follows it 0\.101 times as much; check the units of p_b and p_b_ref"):
        idn.log_from_dataframe(_table(shipped, p_b_ref=10.0), units=_units(shipped))


def test_a_wrong_wheel_resolution_is_named(shipped):
    """theta_w read with twice its encoder's resolution: h_b no longer follows e sin(theta_w
    + varphi); the message names the resolution among what to check."""
    with pytest.raises(LogError, match=r"column h_b: .*wheel_motor\.deg_per_count"):
        idn.log_from_dataframe(_table(shipped, theta_w=2.0), units=_units(shipped))


def test_voltages_beyond_saturation_and_the_logs_own_saturation(shipped):
    """V_w ten times: refused naming V_sat; the same log with the drive's own V_sat in its
    '# control:' read."""
    with pytest.raises(LogError, match=r"column V_w: the applied voltage reaches 14897 cu, 4\.18 times .*wheel_control\.V_sat = 3567\.2 cu"):
        idn.log_from_dataframe(_table(shipped, V_w=10.0), units=_units(shipped))
    lg = idn.log_from_dataframe(_table(shipped, V_w=10.0), units=_units(shipped), meta={"control": {"wheel_control.V_sat": 20000.0}})
    assert np.nanmax(np.abs(lg.data["V_w"])) > 14000


def test_the_rods_static_sag_bounds_the_parameters(tmp_path):
    """A rod whose own weight sags it beyond L/10 (rho g L^4 / (8 EI)) is refused by
    load_params with the number, and so by check_params (another route: a sweep's run),
    naming the source; the shipped rod sags 3.78 mm, 0.008 L."""
    p = mj.default_params()
    a = p.antenna
    sag = float(a.rho) * 9.81 * float(a.L) ** 4 / (8 * float(a.EI))
    assert sag == pytest.approx(3.7835e-3, rel=1e-4)
    f = tmp_path / "soft.toml"
    f.write_text("[antenna]\nE = 5e9\n")
    with pytest.raises(mj.ParameterError, match=rf"{f}: the rod sags 87\.0\d mm .*0\.184 of its length L = 474 mm"):
        mj.load_params(f)
    with pytest.raises(mj.ParameterError, match=r"^run 3: the rod sags"):
        mj.check_params(p, "run 3", {"antenna.L": 1.2})
    assert float(mj.check_params(p, "run 1", {"EI": 0.09}).antenna.EI) == pytest.approx(0.09, rel=1e-12)
    with pytest.raises(mj.ParameterError, match=r"run 2: platform\.e = 0\.03 m must be smaller than platform\.R"):
        mj.check_params(p, "run 2", {"platform.e": 0.03})


def test_a_response_outside_the_small_deflections_is_warned():
    from mrhs_jax._params import small_deflection_warning

    p = mj.default_params()
    assert small_deflection_warning(p, np.array([0.0, 0.04, -0.047])) is None
    w = small_deflection_warning(p, np.array([0.0, 0.03, -0.06]))
    assert "|w(L)| = 60 mm, 0.127 of the rod's length L = 474 mm" in w
