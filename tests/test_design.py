"""Optimal experiment design: the information against finite differences of the
simulation, the objective's gradient against central differences, the squashing that
keeps every limit, the design improving over its start, and the command lines."""

import json

import numpy as np
import pytest

import identification as idn
import mrhs_jax as mj
from mrhs_cli import main

pytestmark = pytest.mark.slow  # minutes of compilation and simulation: CI runs it; `-m "not slow"` skips it

# one compiled objective for the gradient, design and command-line tests: the closed loop
# (one simulation; the replay adds a second), the defaults of `mrhs design` but 1 s long
EXC = idn.MultisineExcitation(duration=1.0, rest=0.3)
NAMES = ("antenna.EI", "antenna_motor.A", "antenna_motor.B", "wheel_motor.A")
LOOP = idn.SimOptions(loop="closed", quantization=None)
C0 = np.array([0.3, -0.2, 0.5, 0.4, -0.3, 0.2, 0.6, -0.4, 0.3, 0.5, -0.2, 0.4])


def test_squashing_keeps_every_limit(params_one_mode):
    lim = mj.MotionLimits()
    for scale in (0.01, 1.0, 1e3):
        c = scale * np.asarray(EXC.initial(__import__("jax").random.PRNGKey(3)))
        ref = EXC.reference(params_one_mode, c, lim)
        use = {k: float(v) for k, v in lim.usage(params_one_mode, ref).items()}
        assert max(use.values()) <= 1.0 + 1e-9
        if scale == 1e3:
            assert max(use.values()) > 0.8  # large coefficients reach a limit
        t = np.asarray(ref.t)
        rest = t >= EXC.duration - EXC.rest
        assert np.all(np.asarray(ref.theta_a)[rest] == 0.0) and np.all(np.asarray(ref.p_b)[rest] == 0.0)
        assert ref.theta_a[0] == 0.0 and ref.p_b[0] == 0.0


@pytest.mark.parametrize("q", [8.0, 400.0])
def test_worst_determined_is_a_soft_maximum_of_the_variances(q):
    """WorstDetermined on a known F: between -log max var - log(n)/q and -log max var, its
    gradient in F equal to central differences; a name outside F refused."""
    import jax

    rng = np.random.default_rng(4)
    names = ("a", "b", "c", "d")
    A = rng.standard_normal((4, 4))
    F = A @ A.T + 0.5 * np.eye(4)
    var = np.diag(np.linalg.inv(F))
    crit = idn.WorstDetermined(of=("a", "c", "d"), sharpness=q)
    v = float(crit(F, names))
    worst = np.max(var[[0, 2, 3]])
    assert -np.log(worst) - np.log(3) / q - 1e-12 <= v <= -np.log(worst) + 1e-12
    g = np.asarray(jax.grad(lambda F: crit(F, names))(F))
    D = rng.standard_normal((4, 4))
    D = D + D.T
    h = 1e-6
    fd = (float(crit(F + h * D, names)) - float(crit(F - h * D, names))) / (2 * h)
    assert np.sum(g * D) == pytest.approx(fd, rel=1e-6)
    assert float(idn.DOptimal()(F, names)) == pytest.approx(np.linalg.slogdet(F)[1], rel=1e-12)
    with pytest.raises(ValueError, match="not among the designed"):
        idn.WorstDetermined(of=("a", "e"))(F, names)


def test_information_of_the_exact_law(params_one_mode):
    """friction="exact" on the loop object: F through the stick-slip events, symmetric and
    positive definite, and not the smooth law's; a friction law it does not know refused."""
    ref = EXC.reference(params_one_mode, C0)
    names = ["antenna_motor.A", "wheel_motor.A"]
    F_s = idn.fisher_information(params_one_mode, ref, names, loop=idn.SimOptions(loop="closed", quantization=None))
    F_e = idn.fisher_information(params_one_mode, ref, names, loop=idn.SimOptions(loop="closed", friction="exact", quantization=None))
    assert np.all(np.isfinite(F_e)) and np.allclose(F_e, F_e.T, rtol=1e-12) and np.all(np.linalg.eigvalsh(F_e) > 0)
    assert not np.allclose(F_e, F_s, rtol=1e-3)
    with pytest.raises(ValueError, match="'smooth' or 'exact'"):
        idn.SimOptions(loop="replay", friction="coulomb")


def _fd_information(params, names, y, h=1e-5):
    """F assembled by hand from central differences (in log theta) of `y(params)` -> {channel: samples}."""
    sig = idn.default_sigma(params)
    sens = idn.SensorModel()
    w = {"gamma_c": (1 - sens.ft_drop) / sig["gamma_c"] ** 2}
    for c in ("p_b", "h_b", "p_t", "h_t"):
        w[c] = sens.mocap_rate * params.Ts * (1 - sens.mocap_drop) / sig[c] ** 2
    cols = []
    for n in names:
        v = float(mj.get_value(params, n))
        yp, ym = y(mj.set_value(params, n, v * np.exp(h))), y(mj.set_value(params, n, v * np.exp(-h)))
        cols.append({c: (yp[c] - ym[c]) / (2 * h) for c in w})
    F = np.zeros((len(names), len(names)))
    for c, wc in w.items():
        Jc = np.stack([col[c] for col in cols], axis=1)
        if c == "gamma_c":
            Jc = Jc - Jc.mean(axis=0)
        F += wc * Jc.T @ Jc
    return F


def _channels(r):
    return {c: np.asarray(getattr(r, "gamma_c_balance" if c == "gamma_c" else c)) for c in ("gamma_c", "p_b", "h_b", "p_t", "h_t")}


def test_information_of_a_failing_run_raises(params_one_mode):
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=0.3)
    stiff = params_one_mode.replace(**{"antenna_motor.A": 1e9})  # unstable at the default step
    with pytest.raises(mj.SimulationError, match=r"^fisher_information: the simulation of the experiment at the given parameters failed: non-finite state"):
        idn.fisher_information(stiff, ref, ["antenna.EI"], loop=idn.SimOptions(loop="closed", quantization=None))


def test_information_against_finite_differences(params_one_mode):
    """F of the closed loop from a central-difference Jacobian of mj.simulate, assembled by hand."""
    ref = EXC.reference(params_one_mode, C0)
    names = ["antenna.EI", "antenna_motor.B"]
    F = idn.fisher_information(params_one_mode, ref, names, loop=idn.SimOptions(loop="closed", quantization=None))
    F_fd = _fd_information(params_one_mode, names, lambda p: _channels(mj.simulate(p, ref, friction="smooth", quantization=False)))
    np.testing.assert_allclose(F, F_fd, rtol=1e-4)
    se = idn.predicted_stderr(F, names)
    np.testing.assert_allclose([se[n] for n in names], np.sqrt(np.diag(np.linalg.inv(F_fd))), rtol=1e-4)


def test_the_exact_replay_is_of_the_quantised_loops_voltages(params_one_mode):
    """SimOptions(loop="replay", friction="exact"): the information of replaying, with exact stick-slip, the
    voltages of the closed loop with quantised encoders (as a robot's log holds them),
    against central differences of that replay; unquantised on request, and then another F."""
    assert idn.SimOptions(loop="replay", friction="exact", quantization=None).quantised and not idn.SimOptions(loop="replay", quantization=None).quantised
    assert not idn.SimOptions(loop="replay", friction="exact", quantization=False).quantised and idn.SimOptions(loop="closed", quantization=True).quantised
    ref = EXC.reference(params_one_mode, C0)
    names = ["antenna_motor.A", "wheel_motor.A"]
    F = idn.fisher_information(params_one_mode, ref, names, loop=idn.SimOptions(loop="replay", friction="exact", quantization=None))
    run = mj.simulate(params_one_mode, ref, friction="exact", quantization=True)
    V = (run.V_w, run.V_a)
    F_fd = _fd_information(params_one_mode, names, lambda p: _channels(mj.simulate(p, ref, friction="exact", voltages=V)), h=1e-6)
    np.testing.assert_allclose(F, F_fd, rtol=1e-4)
    F_u = idn.fisher_information(params_one_mode, ref, names, loop=idn.SimOptions(loop="replay", friction="exact", quantization=False))
    assert not np.allclose(F_u, F, rtol=1e-2)


def test_objective_gradient_against_central_differences(params_one_mode):
    c = C0
    v, g = idn.design_objective(params_one_mode, c, NAMES, excitation=EXC, loop=LOOP, gradient=True)
    assert np.isfinite(v) and np.all(np.isfinite(g))
    rng = np.random.default_rng(0)
    h = 1e-4
    for d in (np.eye(12)[7], rng.standard_normal(12)):
        fp = idn.design_objective(params_one_mode, c + h * d, NAMES, excitation=EXC, loop=LOOP, gradient=True)[0]
        fm = idn.design_objective(params_one_mode, c - h * d, NAMES, excitation=EXC, loop=LOOP, gradient=True)[0]
        assert g @ d == pytest.approx((fp - fm) / (2 * h), rel=2e-4, abs=1e-6)


def test_design_improves_its_objective(params_one_mode):
    res = idn.design_experiment(params_one_mode, NAMES, excitation=EXC, loop=LOOP, starts=1, steps=4, learning_rate=0.2)
    h = res.history[0]
    assert max(h) > h[0] + 0.05
    assert res.log_det == pytest.approx(max(h), abs=1e-6)  # the best iterate is the one returned
    assert max(res.limits_usage.values()) <= 1.0 + 1e-9
    assert set(res.stderr) == set(NAMES) and "wheel_motor.VfS" in res.bounded_elsewhere
    # the check of its own simulation: the information again at twice the steps per period
    c = res.convergence
    assert c["fine_substeps"] == 2 * c["substeps"] and c["of"] in NAMES
    assert c["passed"] == (c["largest_stderr_change"] <= c["tolerance"]) and c["largest_stderr_change"] < 0.05


def test_cli_design_and_shape_write_readable_references(tmp_path, capsys):
    ov = tmp_path / "ov.toml"
    ov.write_text("[model]\nn_modes = 1\n")
    out = tmp_path / "design.csv"
    assert main(["--no-cache", "design", "--params", str(ov), "--duration", "1.0", "--rest", "0.3", "--starts", "1", "--steps", "1",
                 "--free", ",".join(NAMES), "--loop", "closed-loop", "--criterion", "worst", "--worst-of", "antenna.EI,wheel_motor.A",
                 "--out", str(out), "--report", str(tmp_path / "rep")]) == 0
    text = capsys.readouterr().out
    assert "paper-like" in text and "wheel_motor.VfS" in text and "-log max var" in text
    assert "convergence check (1 mode(s)): at 32 instead of 16 steps per period" in text  # the smooth law's 16
    rep = json.loads((tmp_path / "rep" / "design.json").read_text())
    assert rep["criterion"] == "worst" and np.isfinite(rep["criterion_value"]) and rep["convergence"]["fine_substeps"] == 32
    assert main(["--no-cache", "design", "--params", str(ov), "--free", "antenna.EI", "--criterion", "worst", "--worst-of", "antenna.rho",
                 "--out", str(tmp_path / "x.csv")]) == 2  # a parameter not designed for
    assert [ln for ln in out.read_text().splitlines() if not ln.startswith("#")][0] == "t [s],p_b [m],theta_a [deg]"
    p = mj.load_params(str(ov))
    ref = mj.read_reference_csv(p, out)
    assert ref.n_ticks == 101 and float(ref.t[-1]) == pytest.approx(1.0)
    assert (tmp_path / "rep" / "design.json").exists() and (tmp_path / "rep" / "design.png").stat().st_size > 10_000
    out2 = tmp_path / "shape.csv"
    assert main(["--no-cache", "shape", "--params", str(ov), "--theta1", "10", "--duration", "0.5", "--settle", "0.5",
                 "--steps", "2", "--out", str(out2), "--json", str(tmp_path / "shape.json")]) == 0
    text = capsys.readouterr().out
    assert "ZVD" in text and "shaped against quintic" in text and "convergence check: at 16 instead of 8 steps per period" in text
    conv = json.loads((tmp_path / "shape.json").read_text())["convergence"]
    assert conv["fine_substeps"] == 16 and conv["passed"] == (conv["largest_change"] <= conv["tolerance"])
    ref2 = mj.read_reference_csv(p, out2)
    assert float(ref2.theta_a[-1]) == pytest.approx(np.radians(10), abs=1e-9) and float(ref2.t[-1]) == pytest.approx(1.0)
    assert main(["--no-cache", "shape", "--duration", "0.5", "--out", str(out2)]) == 2  # a move that moves nothing
