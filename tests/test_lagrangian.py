"""The equations of motion derived by autodiff against the (corrected) printed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrhs_jax as mj
from mrhs_jax._lagrangian import printed_equations_as_printed


def _state(seed, n=4, w_scale=1.0):
    k = jax.random.split(jax.random.PRNGKey(seed), 3)
    sc = jnp.concatenate([jnp.array([0.1, 0.03, 1.0]), w_scale * 1e-3 * jnp.ones(n)])
    Q = jax.random.normal(k[0], (n + 3,)) * sc
    Qd = jax.random.normal(k[1], (n + 3,)) * jnp.concatenate([jnp.array([0.3, 0.05, 2.0]), w_scale * 0.05 * jnp.ones(n)])
    Qdd = jax.random.normal(k[2], (n + 3,)) * jnp.concatenate([jnp.array([1.0, 1.0, 20.0]), w_scale * 5.0 * jnp.ones(n)])
    return Q, Qd, Qdd


@pytest.fixture(scope="module")
def params_and_modes():
    p = mj.default_params().replace(**{"antenna.J_a": 2e-5})
    return p, mj.modes(p)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_derived_equals_corrected_printed(params_and_modes, seed):
    p, m = params_and_modes
    Q, Qd, Qdd = _state(seed)
    E = mj.generalized_forces(p, m, Q, Qd, Qdd, full=False)
    P = mj.printed_equations_corrected(p, m, Q, Qd, Qdd)
    scale = jnp.abs(P) + jnp.abs(E) + 1e-12
    np.testing.assert_allclose(E, P, atol=1e-12 * float(jnp.max(scale)))


def test_printed_11_12_misprints_are_real(params_and_modes):
    """The printed (11)-(12) differ from the derivation exactly by the corrected terms."""
    p, m = params_and_modes
    Q, Qd, Qdd = _state(3)
    E = mj.generalized_forces(p, m, Q, Qd, Qdd, full=False)
    Pr = printed_equations_as_printed(p, m, Q, Qd, Qdd)
    th, thd = Q[2], Qd[2]
    iwd, iwdd = m.S0 @ Qd[3:], m.S0 @ Qdd[3:]
    np.testing.assert_allclose(E[0] - Pr[0], -iwd * thd * jnp.cos(th), rtol=1e-9)  # Coriolis factor 2 in (11)
    np.testing.assert_allclose(E[1] - Pr[1], 2 * iwdd * jnp.cos(th) - iwd * thd * jnp.sin(th), rtol=1e-9)  # (12)
    np.testing.assert_allclose(E[2:], Pr[2:], rtol=1e-12, atol=1e-15)  # (13) and (26) as printed hold


def test_modal_rows_are_eq26(params_and_modes):
    p, m = params_and_modes
    Q, Qd, Qdd = _state(4)
    E = mj.generalized_forces(p, m, Q, Qd, Qdd, full=False)
    u = mj.u_vector(Q[2], Qdd[2], Qdd[0], Qdd[1])
    np.testing.assert_allclose(E[3:], Qdd[3:] + mj.W_matrix(m) @ Q[3:] - mj.P_matrix(p, m) @ u, rtol=1e-11, atol=1e-14)


def test_full_kinetics_differs_at_second_order_and_by_centrifugal_term(params_and_modes):
    p, m = params_and_modes
    diffs = []
    for eps in (1e-1, 1e-2):
        Q, Qd, Qdd = _state(5, w_scale=eps)
        Ef = mj.generalized_forces(p, m, Q, Qd, Qdd, full=True)
        E1 = mj.generalized_forces(p, m, Q, Qd, Qdd, full=False)
        # beam rows: the full energy adds the centrifugal -theta_d^2 w of the rotating frame
        np.testing.assert_allclose(Ef[3:] - E1[3:], -Qd[2] ** 2 * Q[3:], rtol=1e-6, atol=1e-13 * float(jnp.max(jnp.abs(E1))))
        diffs.append(float(jnp.max(jnp.abs(Ef[:3] - E1[:3]))))
    # (11)-(13): what the first-order analysis drops is O(w^2): 10x smaller w, 100x smaller
    assert diffs[0] / diffs[1] == pytest.approx(100.0, rel=0.05)


def test_gravity_equilibrium_from_lagrangian(params_and_modes):
    """At rest, the modal rows vanish at the static state W phi = P u(0)."""
    p, m = params_and_modes
    th = 0.35
    phi = mj.static_modal_state(p, th, m)
    Q = jnp.concatenate([jnp.array([0.0, 0.02, th]), phi])
    E = mj.generalized_forces(p, m, Q, jnp.zeros(7), jnp.zeros(7))
    np.testing.assert_allclose(E[3:], 0.0, atol=1e-15)
    # the vertical reaction carries the weight of robot and rod: F_r = g (M_b + rho L)
    np.testing.assert_allclose(E[1], 9.81 * (3.5 + 5.3e-3 * 0.474), rtol=1e-12)
