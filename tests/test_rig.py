"""The rig's nuisance terms (identification/_rig.py) and the motion capture's registration
(identification/_registration.py), on logs made by the independent model
(tests/support/independent_log.py) with known clocks, frames and drift (RigEffects)."""

import dataclasses
import math

import numpy as np
import pytest
from independent_log import RigEffects, independent_log
from test_fit_independent import check_fit, truth_params

import identification as idn
import mrhs_jax as mj
from identification._data import n_nuisance, prepare
from identification._registration import register_mocap, registration_advice
from identification._residuals import SimOptions, _simulate_log, _weigh
from identification._rig import TERMS, RigModel, term_values, weigh_with_rig

RIG = RigEffects(mocap_delay=0.02, ft_delay=0.012, mocap_offset=(0.003, -0.002), mocap_rotation=0.01, ft_drift=3e-4, mocap_phase=0.003)


@pytest.fixture(scope="module")
def rig_log():
    p = truth_params()
    return independent_log(p, mj.reference_preset(p, "paper-like"), seed=11, rig=RIG)


@pytest.fixture(scope="module")
def clean_log():
    p = truth_params()
    return independent_log(p, mj.reference_preset(p, "paper-like"), seed=11)


def test_parse_names_terms_sets_and_refuses_the_unknown():
    assert RigModel.parse("none") == RigModel()
    assert RigModel.parse("all").terms == TERMS
    assert RigModel.parse("default") == RigModel.default()
    m = RigModel.parse("default,rig.mocap_delay")
    assert m.mocap_delay and set(RigModel.default().terms) < set(m.terms)
    with pytest.raises(ValueError, match="unknown rig term.*'ft_dirft'"):
        RigModel.parse("ft_dirft")
    with pytest.raises(ValueError, match="twice"):
        RigModel.parse("ft_drift,rig.ft_drift")
    with pytest.raises(ValueError):
        RigModel.parse("none,ft_drift")


def test_the_cli_names_the_same_terms():
    from mrhs_cli._ident import RIG_TERMS

    # the terms are the compared fields (from_registration says how the default adds some)
    assert RIG_TERMS == TERMS == tuple(f.name for f in dataclasses.fields(RigModel) if f.compare)


def test_degrees_of_freedom_count_each_solved_value(clean_log):
    p = truth_params()
    chans = set(clean_log.data)
    assert RigModel().n_terms(chans) == 1  # the FT offset
    assert RigModel.all().n_terms(chans) == 3 + 4  # offset, drift, delay; delay, (dx, dz), rotation
    d = prepare(dataclasses.replace(clean_log, rig=RigModel.default()), p, loop="replay")
    assert n_nuisance([d]) == 3 + 2


def test_the_inner_solve_recovers_the_rigs_effects_at_the_truth(rig_log, clean_log):
    """At the true plant, every term the log carries comes back within a few of its standard
    errors (FT drift 0.3 mN m, delays 12 and 20 ms, frame offset (3, -2) mm, rotation 10 mrad),
    and the weighted residuals are at the noise; without the terms they are far beyond."""
    p = truth_params()
    opts = SimOptions(friction="exact", loop="replay")
    lg = dataclasses.replace(rig_log, rig=RigModel.all())
    d = prepare(lg, p, loop="replay")
    sim = _simulate_log(p, d, opts, None)
    _, terms = weigh_with_rig(sim, d.channels, d.rig, d.step)
    got = term_values(d.rig, terms)
    assert got["ft_drift"] == pytest.approx(RIG.ft_drift, abs=0.04e-3)
    assert got["ft_delay"] == pytest.approx(RIG.ft_delay, abs=0.3e-3)
    assert got["mocap_delay"] == pytest.approx(RIG.mocap_delay, abs=0.3e-3)
    assert got["mocap_x"] == pytest.approx(RIG.mocap_offset[0], abs=0.05e-3)
    assert got["mocap_z"] == pytest.approx(RIG.mocap_offset[1], abs=0.05e-3)
    assert got["mocap_rotation"] == pytest.approx(RIG.mocap_rotation, abs=0.2e-3)
    r = _weigh(sim, d.channels, d.rig, d.step)
    chi2 = {c: float(np.sum(np.asarray(v) ** 2) / np.sum(np.asarray(d.channels[c].mask))) for c, v in r.items()}
    assert all(0.8 < x < 1.2 for x in chi2.values()), chi2
    d0 = prepare(dataclasses.replace(rig_log, rig=RigModel()), p, loop="replay")
    r0 = _weigh(_simulate_log(p, d0, opts, None), d0.channels, d0.rig, d0.step)
    assert all(float(np.sum(np.asarray(v) ** 2) / np.sum(np.asarray(d0.channels[c].mask))) > 10 for c, v in r0.items()), "the effects must show"


def test_registration_finds_the_motion_captures_clock_and_frame(rig_log, clean_log):
    p = truth_params()
    reg = register_mocap(rig_log, p)
    assert not reg.skipped and reg.samples > 300
    # the registration's own bias (the interpolated 1.2-degree encoder: 0.14-0.23 ms late on six
    # seeds, docs/identification.md) is within 0.3 ms
    assert reg.delay == pytest.approx(RIG.mocap_delay, abs=0.4e-3)
    assert reg.rotation == pytest.approx(RIG.mocap_rotation, abs=0.3e-3)
    assert reg.dx == pytest.approx(RIG.mocap_offset[0], abs=0.1e-3) and reg.dz == pytest.approx(RIG.mocap_offset[1], abs=0.1e-3)
    assert all(0 < s < 1e-3 for s in reg.stderr)
    _, advice = registration_advice(rig_log, p, RigModel.default())
    assert [t for t, _ in advice] == ["mocap_delay", "mocap_rotation"], advice
    assert "--rig default,mocap_delay" in advice[0][1] and "--rig default,mocap_rotation" in advice[1][1] and "--extend auto" in advice[0][1]
    assert registration_advice(rig_log, p, RigModel.all())[1] == []
    assert registration_advice(clean_log, p, RigModel.default())[1] == [], "a clean rig gets no advice"


def test_the_default_rig_model_adds_what_the_registration_finds(rig_log, clean_log):
    """With the default rig model the registration's delay and rotation are estimated on the
    log that has them (a note, not a warning) and not on the clean one; a rig model named by
    the user is kept and the finding is a warning naming the option."""
    p0 = mj.default_params()
    kw = dict(free=["EI"], strategy=idn.Strategy.replay(spectral=False), max_steps=1, convergence=None)
    res = idn.fit([rig_log], p0, **kw)
    assert any("registration found rig.mocap_delay, rig.mocap_rotation: estimated with the plant" in n for n in res.notes), res.notes
    assert {"mocap_delay", "mocap_rotation"} <= set(res.rig[0]["terms"])
    assert not any("--rig default,mocap_delay" in w for w in res.warnings)
    assert RigModel.parse("default") == RigModel.default() and RigModel.parse("default").from_registration
    named = idn.fit([rig_log], p0, rig=RigModel(ft_drift=True, ft_delay=True, mocap_offset=True), **kw)
    assert "mocap_delay" not in named.rig[0]["terms"] and any("--rig default,mocap_delay" in w for w in named.warnings)
    clean = idn.fit([clean_log], p0, **kw)
    assert not any("registration found" in n for n in clean.notes) and "mocap_delay" not in clean.rig[0]["terms"]


def test_registration_is_skipped_with_the_reason(clean_log):
    p = truth_params()
    lg = dataclasses.replace(clean_log, data={k: v for k, v in clean_log.data.items() if k != "h_b"})
    assert "no h_b" in register_mocap(lg, p).skipped
    still = dataclasses.replace(clean_log, data={**clean_log.data, "theta_w": np.where(np.isfinite(clean_log.data["theta_w"]), 0.0, np.nan)})
    assert "platform moves" in register_mocap(still, p).skipped


def test_a_rigs_log_is_read_back_through_every_check(rig_log, tmp_path):
    """A lab's rig is not a unit mistake: the log with the motion capture 20 ms late, its
    frame 3 mm off and 0.57 deg rotated and the FT sensor 12 ms late and drifting, from a
    plant 5-10% off the tables, written and read back with the shipped parameters passes
    every relation of identification/_plausibility.py (h_b against the wheel, the tip at L
    and turning with theta_a, tracking, Gamma_c against the rod's moment, saturation)."""
    from identification._log import write_log

    f = tmp_path / "rig.csv"
    write_log(f, rig_log, params=truth_params())
    back = idn.read_log(f, mj.default_params())
    for k in ("h_b", "h_t", "gamma_c", "theta_a"):
        np.testing.assert_allclose(back.data[k], rig_log.data[k], rtol=1e-9, atol=1e-12, equal_nan=True)


def test_term_lines_read_in_a_labs_units():
    from identification._rig import term_line

    assert term_line("mocap_delay", {"value": 0.02003, "stderr": 5e-5, "unit": "s", "bounded": True}) == "rig.mocap_delay = 20.03 +- 0.05 ms"
    assert "not bounded" in term_line("mocap_rotation", {"value": 1e-3, "stderr": math.inf, "unit": "rad", "bounded": False})


@pytest.mark.slow
def test_the_default_fit_absorbs_the_ft_clock_drift_and_the_frame_offset():
    """The default command's fit of a log whose FT sensor is 15 ms late and drifts 0.4 mN m and
    whose motion capture frame is offset by (3, -2) mm: the plant within the independent-log
    criteria (tests/test_fit_independent.py), the terms within 3 standard errors."""
    p = truth_params()
    eff = RigEffects(ft_delay=0.015, mocap_offset=(0.003, -0.002), ft_drift=4e-4, mocap_phase=0.003)
    lg = independent_log(p, mj.reference_preset(p, "paper-like"), seed=2024, rig=eff)
    res = idn.fit([lg], mj.default_params())
    check_fit(res, p)
    assert res.misfit["passed"]
    terms = res.rig[0]["terms"]
    want = {"ft_delay": eff.ft_delay, "ft_drift": eff.ft_drift, "mocap_x": eff.mocap_offset[0], "mocap_z": eff.mocap_offset[1]}
    for n, v in want.items():
        # a delay within 0.3 ms more: the simulated torque is interpolated linearly between its
        # 2.5 ms samples (measured: 14.85 +- 0.063 ms for 15 ms)
        slack = 0.3e-3 if n.endswith("delay") else 0.0
        assert terms[n]["bounded"] and abs(terms[n]["value"] - v) < 3 * terms[n]["stderr"] + slack, (n, terms[n], v)
    js = res.to_json()
    assert js["rig"][0]["terms"]["ft_delay"]["unit"] == "s" and js["n_nuisance"] == 5


def test_the_likelihood_ratios_bound():
    from scipy.stats import chi2

    from identification._fit import chi2_quantile_99

    for k in range(1, 12):
        assert chi2_quantile_99(k) == pytest.approx(chi2.ppf(0.99, k), rel=0.01)


@pytest.mark.slow
def test_extend_auto_adds_what_the_registration_found_and_keeps_it_by_the_likelihood_ratio(rig_log):
    """The log whose motion capture is 20 ms late and 0.57 deg rotated misses with the default
    rig model's terms named by the user (flagged, the advice named); `extend="auto"` fits again with rig.mocap_delay and
    rig.mocap_rotation, keeps that fit (the likelihood ratio far beyond its bound) and says so;
    the terms come back near the rig's."""
    p0 = mj.default_params()
    named = RigModel.parse("default,ft_drift")  # the default's terms, named: kept as named
    assert not named.from_registration and named == RigModel.default()
    res = idn.fit([rig_log], p0, extend="auto", rig=named)
    assert any(n.startswith("--extend auto: with rig.mocap_delay, rig.mocap_rotation") and "kept the extended fit" in n for n in res.notes), res.notes
    assert not any("(or --extend auto)" in w for w in res.warnings)
    terms = res.rig[0]["terms"]
    assert terms["mocap_delay"]["value"] == pytest.approx(RIG.mocap_delay, abs=1e-3)
    assert terms["mocap_rotation"]["value"] == pytest.approx(RIG.mocap_rotation, abs=1e-3)
    assert res.misfit["passed"], res.misfit
