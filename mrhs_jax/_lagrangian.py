"""Equations of motion derived from the energies (7)-(10) by automatic differentiation.

Generalised coordinates Q = [p_b, h_b, theta_a, phi_1 .. phi_n] (m, m, rad, kg^(1/2) m),
with w(x, t) = psi(x)^T phi(t), (17). Substituting (3)-(5) and (17) into (7), and using
the orthonormality (24), the kinetic energy is an exact quadratic form in the modal
integrals S0 = rho int psi, S1 = rho int x psi:

    T = 1/2 (M_b + rho L)|r_b_d|^2 + 1/2 (J_a + rho L^3/3) theta_d^2 + theta_d S1.phi_d
        + 1/2 |phi_d|^2 + (rho L^2/2 theta_d + S0.phi_d)(r_b_d . n) - theta_d (S0.phi)(r_b_d . t)
        [+ 1/2 theta_d^2 |phi|^2]                                   (second order in w)

with t = [cos theta, sin theta], n = [-sin theta, cos theta]. The potential is (8)-(9),
V = 1/2 phi^T W phi + g M_b h_b + g rho (L h_b + L d sin alpha + L^2/2 sin theta), and (10)
adds the generalised force -g cos(theta) S0 on phi. Lagrange's equations

    E(Q, Q_d, Q_dd) = d/dt dT/dQ_d - dT/dQ + dV/dQ - Q_gravity = [F_a, F_r, Gamma_a, 0]

are obtained here with ``jax.grad`` and ``jax.jvp``; nothing is transcribed.

The paper's first-order analysis ("forces considered on the undeformed link") drops the
bracketed term: with ``antenna_kinetics = "first_order"`` (default) the phi equations are
exactly (26) and the p_b, h_b, theta_a equations exactly the corrected (11)-(13);
``"full"`` keeps it (a centrifugal -theta_d^2 w in (14) and O(w^2) terms in (13)).

Misprints found by this derivation (see docs/model.md and tests/test_lagrangian.py):
(11) and (12) print the Coriolis terms with factor 1, the derivation gives
2 rho int w_d dx theta_d cos/sin theta; (12) prints -rho int w_dd dx cos theta, the
derivation gives +rho int w_dd dx cos theta. (13) is correct to first order in w.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ._modal import Modes, P_matrix, u_vector
from ._params import Params


def _split(Q):
    return Q[0], Q[1], Q[2], Q[3:]


def kinetic_energy(params: Params, m: Modes, Q, Qd, *, full: bool | None = None):
    """Eq. (7) in modal coordinates, in J. ``full`` defaults to ``antenna_kinetics == "full"``."""
    full = params.antenna_kinetics == "full" if full is None else full
    a, pl = params.antenna, params.platform
    _, _, th, phi = _split(Q)
    pd, hd, thd, phid = _split(Qd)
    rho, L = a.rho, a.L
    c, s = jnp.cos(th), jnp.sin(th)
    rb_n = -pd * s + hd * c
    rb_t = pd * c + hd * s
    T = 0.5 * (pl.M_b + rho * L) * (pd**2 + hd**2)
    T += 0.5 * (a.J_a + rho * L**3 / 3.0) * thd**2
    T += thd * (m.S1 @ phid) + 0.5 * (phid @ phid)
    T += (rho * L**2 / 2.0 * thd + m.S0 @ phid) * rb_n
    T -= thd * (m.S0 @ phi) * rb_t
    if full:
        T += 0.5 * thd**2 * (phi @ phi)
    return T


def potential_energy(params: Params, m: Modes, Q):
    """Eqs. (8)-(9) in modal coordinates, in J: elastic 1/2 phi^T W phi plus gravity."""
    a, pl = params.antenna, params.platform
    _, h, th, phi = _split(Q)
    Ve = 0.5 * phi @ (m.omega**2 * phi)
    Vg = pl.g * pl.M_b * h + pl.g * a.rho * (a.L * h + a.L * pl.d * jnp.sin(pl.alpha) + a.L**2 / 2.0 * jnp.sin(th))
    return Ve + Vg


def applied_gravity_on_modes(params: Params, m: Modes, Q):
    """The last term of (10): generalised force -g cos(theta_a) S0 on phi (zeros elsewhere)."""
    th = Q[2]
    return jnp.concatenate([jnp.zeros(3), -params.platform.g * jnp.cos(th) * m.S0])


def generalized_forces(params: Params, m: Modes, Q, Qd, Qdd, *, full: bool | None = None, damping: bool = True):
    """Lagrange's equations of (6)-(10): the forces needed for the motion (Q, Qd, Qdd).

    **Returns:** ``E`` of shape ``(n + 3,)``: [F_a (N), F_r (N), Gamma_a (N m), 0 ... 0 for
    the modes]. Modal damping 2 zeta_i omega_i phi_d (an extension, off when zeta = 0) is
    added on the modal rows when ``damping``.
    """
    T = lambda q, qd: kinetic_energy(params, m, q, qd, full=full)  # noqa: E731
    dT_dqd = jax.grad(T, argnums=1)
    _, ddt_dT_dqd = jax.jvp(dT_dqd, (Q, Qd), (Qd, Qdd))
    E = ddt_dT_dqd - jax.grad(T, argnums=0)(Q, Qd) + jax.grad(lambda q: potential_energy(params, m, q))(Q)
    E = E - applied_gravity_on_modes(params, m, Q)
    if damping:
        E = E + jnp.concatenate([jnp.zeros(3), 2.0 * m.zeta * m.omega * Qd[3:]])
    return E


def printed_equations_corrected(params: Params, m: Modes, Q, Qd, Qdd):
    """Eqs. (11)-(13) and (26) as printed, with the misprints corrected (first order in w).

    Written out by hand from the paper (for the tests: the derivation must reproduce it).
    **Returns:** [F_a, F_r, Gamma_a, residual of (26)] like :func:`generalized_forces`.
    """
    a, pl = params.antenna, params.platform
    rho, L, g = a.rho, a.L, pl.g
    _, _, th, phi = _split(Q)
    _, _, thd, phid = _split(Qd)
    pdd, hdd, thdd, phidd = _split(Qdd)
    c, s = jnp.cos(th), jnp.sin(th)
    # rho int w dx = S0.phi, and likewise for w_d, w_dd; rho int x w_dd dx = S1.phi_dd
    iw, iwd, iwdd = m.S0 @ phi, m.S0 @ phid, m.S0 @ phidd
    M = pl.M_b + rho * L
    F_a = (M * pdd - iwdd * s - (rho * L**2 / 2 * s + iw * c) * thdd
           - (rho * L**2 / 2 * c - iw * s) * thd**2 - 2.0 * iwd * thd * c)  # (11): factor 2 corrected
    F_r = (M * hdd + iwdd * c + g * M  # (12): sign of the w_dd term corrected
           + (rho * L**2 / 2 * c - iw * s) * thdd
           - (rho * L**2 / 2 * s + iw * c) * thd**2 - 2.0 * iwd * thd * s)  # (12): factor 2 corrected
    G_a = ((a.J_a + rho * L**3 / 3) * thdd + m.S1 @ phidd + g * rho * L**2 / 2 * c
           - (rho * L**2 / 2 * s + iw * c) * pdd
           + (rho * L**2 / 2 * c - iw * s) * hdd)  # (13) as printed
    modal = phidd + m.omega**2 * phi - P_matrix(params, m) @ u_vector(th, thdd, pdd, hdd)  # (26)
    return jnp.concatenate([jnp.stack([F_a, F_r, G_a]), modal])


def printed_equations_as_printed(params: Params, m: Modes, Q, Qd, Qdd):
    """Eqs. (11)-(13) exactly as printed (misprints included), for the record and the tests."""
    _, _, th, phi = _split(Q)
    _, _, thd, phid = _split(Qd)
    _, _, _, phidd = _split(Qdd)
    c, s = jnp.cos(th), jnp.sin(th)
    E = printed_equations_corrected(params, m, Q, Qd, Qdd)
    iwd, iwdd = m.S0 @ phid, m.S0 @ phidd
    F_a = E[0] + iwd * thd * c  # printed: -1 * rho int w_d theta_d cos
    F_r = E[1] - 2.0 * iwdd * c + iwd * thd * s  # printed: -rho int w_dd cos, -1 * Coriolis
    return E.at[0].set(F_a).at[1].set(F_r)
