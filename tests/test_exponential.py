"""The default solver mrhs_jax.ModalRK4 (exponential RK4, modes exact): known answers, order,
energy, dense output and events, accuracy of the closed loop at the default step, transforms."""

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import mrhs_jax as mj
from mrhs_jax._exponential import ModalRK4, phi_functions

# A toy plant in the solver's layout: q = [x, phi_1, phi_2], y = [q, q_d]; x is a non-modal row.
OM = jnp.array([63.3, 2176.6])
ZE = jnp.array([0.02, 0.001])


def _solve(field, solver, y0, t1, n, **kw):
    return diffrax.diffeqsolve(diffrax.ODETerm(field), solver, 0.0, t1, t1 / n, y0, saveat=diffrax.SaveAt(t1=True),
                               stepsize_controller=diffrax.ConstantStepSize(), max_steps=n + 1, **kw)


def _damped(x0, v0, w, z, t):
    """Closed form of x'' + 2 z w x' + w^2 x = 0."""
    wd, s = w * np.sqrt(1 - z * z), -z * w
    a, b = x0, (v0 - s * x0) / wd
    x = np.exp(s * t) * (a * np.cos(wd * t) + b * np.sin(wd * t))
    v = np.exp(s * t) * ((s * a + wd * b) * np.cos(wd * t) + (s * b - wd * a) * np.sin(wd * t))
    return x, v


def test_phi_functions_against_quadrature():
    z = np.array([1e-9j, 0.5 + 0.3j, 0.999j, 1.001j, 5.4j, -0.3 + 21.8j, -2.0 + 0.0j])
    ph = phi_functions(jnp.asarray(z), 3)
    xg, wg = np.polynomial.legendre.leggauss(400)
    s, w = 0.5 * (xg + 1.0), 0.5 * wg
    for k in range(4):
        ref = np.exp(z) if k == 0 else np.array([np.sum(w * np.exp((1 - s) * zz) * s ** (k - 1)) / math.factorial(k - 1) for zz in z])
        np.testing.assert_allclose(np.asarray(ph[k]), ref, rtol=1e-12)
    # finite derivative at z = 0 (both branches guarded)
    g = jax.grad(lambda x: phi_functions(jax.lax.complex(x, 0.0), 3)[3].real)(0.0)
    assert float(g) == pytest.approx(1.0 / 24.0, rel=1e-12)


def test_free_modes_are_propagated_exactly():
    """No coupling: any step reproduces the closed-form damped oscillation (omega_2 h = 21.8 here)."""

    def field(t, y, args):
        q, qd = y[:3], y[3:]
        return jnp.concatenate([qd, jnp.zeros(1), -(OM**2) * q[1:] - 2 * ZE * OM * qd[1:]])

    y0 = jnp.array([0.1, 1e-3, 2e-4, 0.5, 0.3, -0.2])
    y = np.asarray(_solve(field, ModalRK4(OM, ZE), y0, 1.0, 100).ys[-1])
    for i in range(2):
        x, v = _damped(float(y0[1 + i]), float(y0[4 + i]), float(OM[i]), float(ZE[i]), 1.0)
        assert abs(y[1 + i] - x) < 1e-12 * abs(float(y0[1 + i])) + 1e-12 * abs(float(y0[4 + i])) / float(OM[i])
        assert abs(y[4 + i] - v) < 1e-11 * abs(v)
    assert y[0] == pytest.approx(0.1 + 0.5, abs=1e-15) and y[3] == pytest.approx(0.5, abs=1e-15)


def _coupled(t, y, args):
    """Nonlinear coupling between a slow pendulum-like row and the modes: the slow row sees the
    first mode, both modes are forced by the slow row (N smooth in time)."""
    x, p, xd, pd = y[0], y[1:3], y[3], y[4:]
    xdd = -4.0 * jnp.sin(x) + 30.0 * OM[0] * p[0] * jnp.cos(x)
    pdd = -(OM**2) * p - 2 * ZE * OM * pd + jnp.array([2.0, 5.0]) * jnp.cos(3.0 * x) * (1 + xd**2) - jnp.array([0.3, 0.02]) * xdd
    return jnp.concatenate([jnp.stack([xd]), pd, jnp.stack([xdd]), pdd])


def test_fourth_order_on_a_coupled_problem():
    y0 = jnp.array([0.4, 1e-3, -1e-4, 0.0, 0.02, 0.05])
    ref = np.asarray(_solve(_coupled, mj.RK4(), y0, 1.0, 400000).ys[-1])  # omega_2 h = 5e-3
    errs = [np.abs(np.asarray(_solve(_coupled, ModalRK4(OM, ZE), y0, 1.0, n).ys[-1]) - ref).max() for n in (50, 100, 200)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    # omega_2 h = 43.5 .. 10.9: the step is far past RK4's stability edge (2.83)
    assert np.all((orders > 3.6) & (orders < 4.6)), (orders, errs)


def test_precomputed_nominal_step_is_the_same_method():
    """with_step(h) reuses the nominal step's propagators; a step of another length (after a
    stick-slip event diffrax divides the rest of the period into equal shorter steps)
    computes its own: the same result to rounding."""
    y0 = jnp.array([0.4, 1e-3, -1e-4, 0.0, 0.02, 0.05])
    plain = ModalRK4(OM, ZE)

    def solve(solver, t1):  # dt 0.01 s: 100 nominal steps to 1.0; 101 equal shorter ones to 1.0037 (diffrax spreads them)
        return np.asarray(diffrax.diffeqsolve(diffrax.ODETerm(_coupled), solver, 0.0, t1, 0.01, y0, saveat=diffrax.SaveAt(t1=True),
                                              stepsize_controller=diffrax.ConstantStepSize(), max_steps=200).ys[-1])

    for t1 in (1.0, 1.0037):
        np.testing.assert_allclose(solve(plain.with_step(0.01), t1), solve(plain, t1), rtol=1e-11, atol=1e-16)
    # the table holds the nominal step's coefficients, and they are used (a wrong table shows)
    wrong = eqx.tree_at(lambda s: s.h_nominal, plain.with_step(0.02), jnp.asarray(0.01))
    assert np.abs(np.asarray(_solve(_coupled, wrong, y0, 1.0, 100).ys[-1]) - _solve(_coupled, plain, y0, 1.0, 100).ys[-1]).max() > 1e-6
    with pytest.raises(ValueError, match="needs the modes"):
        ModalRK4().with_step(0.01)


def test_dense_output_locates_an_event_inside_a_long_step():
    """phi'' + w^2 phi = c: the event phi = 0 falls inside a step spanning several periods."""
    w, c = 2176.6, -3.0e3

    def field(t, y, args):
        return jnp.stack([y[2], y[3], jnp.asarray(1.0), -(w**2) * y[1] + c])

    phi0 = 1e-3  # phi(t) = c / w^2 + (phi0 - c / w^2) cos(w t): first zero at t* below
    a = c / w**2
    t_star = math.acos(-a / (phi0 - a)) / w
    ev = diffrax.Event(lambda t, y, args, **kw: y[1], root_finder=optx.Bisection(rtol=1e-13, atol=1e-15))
    y0 = jnp.array([0.0, phi0, 0.0, 0.0])
    h = 0.0017  # omega h = 3.7: 0.6 periods per step, the zero at 0.32 h
    sol = diffrax.diffeqsolve(diffrax.ODETerm(field), ModalRK4(jnp.array([w]), jnp.array([0.0])), 0.0, 2 * h, h, y0,
                              saveat=diffrax.SaveAt(t1=True), stepsize_controller=diffrax.ConstantStepSize(), max_steps=10, event=ev)
    assert float(sol.ts[-1]) == pytest.approx(t_star, abs=1e-12)
    assert float(sol.ys[-1][1]) == pytest.approx(0.0, abs=1e-15)


@pytest.fixture(scope="module")
def ring_reference(params):
    return mj.reference_preset(params, "ring", duration=2.0)


def _errors(r, fine):
    d = lambda ch: np.asarray(getattr(r, ch)) - np.asarray(getattr(fine, ch))  # noqa: E731
    return dict(gamma_c_rms=float(np.sqrt(np.mean(d("gamma_c_balance") ** 2))), p_b=float(np.abs(d("p_b")).max()),
                p_t=float(np.abs(d("p_t")).max()), h_t=float(np.abs(d("h_t")).max()), theta_a=float(np.abs(d("theta_a")).max()))


def _assert_goals(e):
    assert e["gamma_c_rms"] < 0.02e-3, e  # N m
    assert max(e["p_b"], e["p_t"], e["h_t"]) < 0.01e-3, e  # m
    assert np.degrees(e["theta_a"]) < 1e-3, e


def test_default_step_meets_the_accuracy_goals_n4_exact(params, ring_reference):
    """10 degree step and free ring, n = 4, exact stick-slip, at the default (8 steps per 10 ms)
    against RK4 at 400 steps per period (unquantised: no count flips)."""
    assert mj.default_substeps(4) == 8 and mj.default_substeps(8) == 8
    r = mj.simulate(params, ring_reference, quantization=False)
    fine = mj.simulate(params, ring_reference, quantization=False, solver=mj.RK4(), substeps=400)
    assert np.ptp(np.asarray(fine.gamma_c_balance)) > 5e-3  # the rod really rings (N m)
    assert np.any(np.asarray(fine.stuck)[:, 1]) and not np.all(np.asarray(fine.stuck)[:, 1])  # sticks and slips
    np.testing.assert_array_equal(np.asarray(r.stuck), np.asarray(fine.stuck))  # the same events, tick for tick
    _assert_goals(_errors(r, fine))
    # the RK4 default (22 steps, omega_4 h = 0.99) misses the Gamma_c goal on the same run
    rk = mj.simulate(params, ring_reference, quantization=False, solver=mj.RK4())
    assert _errors(rk, fine)["gamma_c_rms"] > 0.02e-3


def test_default_step_is_accurate_with_eight_modes():
    p8 = mj.default_params(n_modes=8)
    ref = mj.reference_preset(p8, "ring", duration=1.0)
    r = mj.simulate(p8, ref, quantization=False)
    fine = mj.simulate(p8, ref, quantization=False, solver=mj.RK4(), substeps=1000)  # omega_8 h = 0.13
    _assert_goals(_errors(r, fine))


def test_energy_is_conserved_at_a_coarse_step(params):
    """Conditions of mechanical_energy (no motors, no friction, zeta = 0, virtual-work load,
    g = 0), n = 4, 8 steps per 10 ms: omega_4 h = 2.7, near RK4's stability edge (2.83)."""
    zero = ("wheel_motor.B", "antenna_motor.B", "wheel_motor.VfS", "wheel_motor.VfK", "antenna_motor.VfS", "antenna_motor.VfK",
            "wheel_control.Kc", "wheel_control.Vf_ff", "wheel_control.Vf_min", "antenna_control.Kc", "antenna_control.Vf_ff",
            "antenna_control.Vf_min", "platform.g")
    p = mj.with_options(params, wheel_load="virtual_work").replace(**{k: 0.0 for k in zero})
    t = np.array([0.0, 1.0])
    ref = mj.reference_from_arrays(p, t, p_b=np.zeros(2), theta_a=np.zeros(2))
    q0 = jnp.array([0.3, 0.2, 2e-4, -3e-5, 1e-5, -4e-6])
    qd0 = jnp.array([3.0, 1.5, 0.05, 0.02, -0.01, 0.005])
    m = mj.modes(p)
    energy = lambda r: np.asarray(jax.vmap(lambda y: mj.mechanical_energy(p, m, y))(r.state()))  # noqa: E731
    r = mj.simulate(p, ref, friction="smooth", initial_state=(q0, qd0), substeps=8)
    E = energy(r)
    assert np.ptp(np.asarray(r.theta_a)) > 0.5
    # measured 2.4e-5, an oscillation about E0 (no drift): the explicit remainder's error
    # on the coupling of the modes through theta_a_dd
    assert np.ptp(E) / E[0] < 5e-5, np.ptp(E) / E[0]
    assert abs(E[-1] - E[0]) / E[0] < 5e-5
    # RK4 at this step damps the fourth mode (|R(2.7 i)| = 0.72 per step): it loses that
    # mode's share of the energy, about 1e-3 of E0
    Er = energy(mj.simulate(p, ref, friction="smooth", initial_state=(q0, qd0), substeps=8, solver=mj.RK4(), check=False))
    assert (not np.all(np.isfinite(Er))) or np.ptp(Er) / Er[0] > 10 * np.ptp(E) / E[0]


def test_order_on_the_closed_loop(params):
    """Unquantised smooth-friction run, n = 4: error in Gamma_c and theta_a vs the step, slope ~4."""
    ref = mj.reference_preset(params, "ring", duration=1.0)  # the step comes at 0.5 s
    fine = mj.simulate(params, ref, friction="smooth", quantization=False, solver=mj.RK4(), substeps=400)
    errs = []
    for k in (16, 32, 64):
        r = mj.simulate(params, ref, friction="smooth", quantization=False, substeps=k)
        errs.append(max(np.abs(np.asarray(r.theta_a) - np.asarray(fine.theta_a)).max() / 0.17,
                        np.abs(np.asarray(r.gamma_c_balance) - np.asarray(fine.gamma_c_balance)).max() / 0.01))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.3), (orders, errs)


def test_gradient_equals_finite_differences_and_forward_mode(params):
    ref = mj.reference_preset(params, "ring", duration=1.0)  # the step comes at 0.5 s

    def loss(x, adjoint=None):
        p = params.replace(EI=x[0], **{"antenna_motor.A": x[1]})
        r = mj.simulate(p, ref, friction="smooth", quantization=False, adjoint=adjoint)
        return jnp.mean(r.gamma_c_balance**2) * 1e4 + jnp.mean((r.theta_a - r.theta_a_ref) ** 2) * 1e3

    x0 = jnp.array([0.08671, 11956.0])
    g = np.asarray(jax.grad(loss)(x0))
    fwd = np.asarray(jax.jacfwd(lambda x: loss(x, diffrax.ForwardMode()))(x0))
    np.testing.assert_allclose(g, fwd, rtol=1e-9)
    fd = []
    for i in range(2):
        h = 1e-5 * float(x0[i])
        e = jnp.zeros(2).at[i].set(h)
        fd.append(float((loss(x0 + e) - loss(x0 - e)) / (2 * h)))
    np.testing.assert_allclose(g, fd, rtol=1e-5)
    assert np.all(np.abs(g) > 0)


def test_vmap_matches_loop_exact_friction(params, ring_reference):
    run = lambda EI: mj.simulate(params.replace(EI=EI), ring_reference, quantization=False).gamma_c_balance  # noqa: E731
    EIs = jnp.array([0.08, 0.095])
    batch = jax.vmap(run)(EIs)
    np.testing.assert_allclose(batch, jnp.stack([run(e) for e in EIs]), rtol=1e-11, atol=1e-16)
    assert not np.allclose(batch[0], batch[1])
