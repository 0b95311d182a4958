"""The coupled plant: wheel motor, antenna motor and n modal coordinates (docs/model.md).

State coordinates q = [theta_w (rad), theta_a (rad), phi_1 .. phi_n (kg^(1/2) m)].
The platform follows the wheel through (1)-(2): p_b_dd = p' theta_w_dd + p'' theta_w_d^2.

Motor model (33) with the load as a disturbance, written in the motor-model angle unit u
(theta_m = c theta, c in u/rad; docs/model.md):

    theta_m_dd = A (V - V_f - Gamma^u / k_t) - B theta_m_d,

one row per motor, divided by A so that every row is in cu:

    (c theta_dd + B c theta_d) / A + Gamma^u / k_t + V_f - V = 0.

Loads: the antenna motor's is (36), Gamma_a^u = Gamma_a - J_a theta_a_dd, with Gamma_a the
theta_a row of the Lagrange equations (13). The wheel motor's (per wheel, four wheels
share the platform) is either ``paper``, eq. (35) signed consistently with (1):
Gamma_w^u = -F_a R / 4, or ``virtual_work``: Gamma_w^u = (F_a dp_b + F_r dh_b) / (4 dtheta_w),
which adds the cam torque of lifting the robot on eccentric wheels. F_a, F_r, Gamma_a come
from :func:`mrhs_jax._lagrangian.generalized_forces`. The modal rows are (26) (+ damping).

Every row is affine in the accelerations q_dd; the (n+2)x(n+2) system is assembled by
forward differentiation of the residual and solved at every evaluation (mass-matrix
form, nothing lagged). A stuck motor (exact friction) has its row replaced by
theta_dd = 0; the friction voltage needed to hold it, V - Gamma^u / k_t, is returned.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._kinematics import platform_derivatives, platform_position
from ._lagrangian import generalized_forces
from ._modal import Modes
from ._params import Params
from ._trig import sincos


class Loads(eqx.Module):
    """What the plant needs from, and gives to, the motors at one instant.

    - `gamma_w`: load torque on one wheel motor, N m; `gamma_a`: on the antenna motor, N m.
    - `v_required`: per motor, the friction voltage V - Gamma^u / k_t (cu) that holds it at
      rest (meaningful for a stuck motor), shape ``(2,)``.
    - `forces`: [F_a (N), F_r (N), Gamma_a (N m)] from (11)-(13).
    """

    gamma_w: jax.Array
    gamma_a: jax.Array
    v_required: jax.Array
    forces: jax.Array


def split_state(params: Params, y):
    k = params.n_modes + 2
    return y[:k], y[k:]


def full_coordinates(params: Params, q, qd, qdd):
    """Map (theta_w, theta_a, phi) and rates to Q = (p_b, h_b, theta_a, phi) and rates."""
    th_w = q[0]
    p, h = platform_position(params, th_w)
    dp, dh, ddp, ddh = platform_derivatives(params, th_w)
    Q = jnp.concatenate([jnp.stack([p, h]), q[1:]])
    Qd = jnp.concatenate([jnp.stack([dp * qd[0], dh * qd[0]]), qd[1:]])
    Qdd = jnp.concatenate([jnp.stack([dp * qdd[0] + ddp * qd[0] ** 2, dh * qdd[0] + ddh * qd[0] ** 2]), qdd[1:]])
    return Q, Qd, Qdd


def wheel_load(params: Params, q, E):
    """Load torque on each of the four wheel motors, N m, from the forces E = [F_a, F_r, ...]."""
    if params.wheel_load == "paper":
        return -E[0] * params.platform.R / 4.0  # (35), signed by dp_b/dtheta_w ~ -R in (1)
    dp, dh, _, _ = platform_derivatives(params, q[0])
    return (E[0] * dp + E[1] * dh) / 4.0


def _residual(params: Params, m: Modes, q, qd, qdd, V, Vf, stuck):
    wm, am = params.wheel_motor, params.antenna_motor
    c_w, c_a = params.motor_unit_per_rad(wm), params.motor_unit_per_rad(am)
    Q, Qd, Qdd = full_coordinates(params, q, qd, qdd)
    E = generalized_forces(params, m, Q, Qd, Qdd)
    g_w = wheel_load(params, q, E)
    g_a = E[2] - params.antenna.J_a * qdd[1]  # (36)
    row_w = (c_w * qdd[0] + wm.B * c_w * qd[0]) / wm.A + g_w / wm.k_t + Vf[0] - V[0]
    row_a = (c_a * qdd[1] + am.B * c_a * qd[1]) / am.A + g_a / am.k_t + Vf[1] - V[1]
    row_w = jnp.where(stuck[0], qdd[0], row_w)
    row_a = jnp.where(stuck[1], qdd[1], row_a)
    res = jnp.concatenate([jnp.stack([row_w, row_a]), E[3:]])
    return res, (g_w, g_a, E[:3])


def accelerations_generic(params: Params, m: Modes, q, qd, V, Vf, stuck):
    """Solve the coupled system for q_dd from the autodiff Lagrangian (any kinetics).

    The residual of every row is affine in q_dd; its matrix is obtained by forward
    differentiation and the (n+2)x(n+2) system solved by LU. This is the reference
    implementation; :func:`accelerations` is the fast path, checked against it.
    """
    k = q.shape[0]
    zero = jnp.zeros(k, dtype=q.dtype)
    f = lambda a: _residual(params, m, q, qd, a, V, Vf, stuck)[0]  # noqa: E731
    r0 = f(zero)
    M = jax.jacfwd(f)(zero)
    qdd = jnp.linalg.solve(M, -r0)
    _, (g_w, g_a, forces) = _residual(params, m, q, qd, qdd, V, Vf, stuck)
    return qdd, _loads(params, V, g_w, g_a, forces)


def _loads(params, V, g_w, g_a, forces):
    wm, am = params.wheel_motor, params.antenna_motor
    v_req = jnp.stack([V[0] - g_w / wm.k_t, V[1] - g_a / am.k_t])
    return Loads(gamma_w=g_w, gamma_a=g_a, v_required=v_req, forces=forces)


def _dot(a, b):
    """a . b over the (few) modes, unrolled into elementwise products: under vmap a
    ``dot_general`` of length n per batch member is a library call that XLA cannot fuse
    with its neighbours; the unrolled sum fuses (docs/performance.md)."""
    return sum(a[i] * b[i] for i in range(a.shape[0]))


def accelerations(params: Params, m: Modes, q, qd, V, Vf, stuck):
    """Solve the coupled system for q_dd.

    **Arguments:** `q`, `qd` state and rates; `V` applied voltages (cu) ``(2,)``
    [wheel, antenna]; `Vf` friction voltages (cu) ``(2,)`` (ignored for a stuck motor);
    `stuck` booleans ``(2,)``.

    **Returns:** ``(qdd, Loads)``.

    For the paper's first-order beam the rows are the corrected (11)-(13) and (26)
    (identical to the autodiff derivation, tests/test_lagrangian.py); the modal block of the
    mass matrix is the identity (24), so the modes are eliminated (Schur complement) and a
    2x2 system in [theta_w_dd, theta_a_dd] is solved in closed form: a few dozen flops
    instead of an LU, which is what makes the closed loop fast. ``antenna_kinetics =
    "full"`` uses :func:`accelerations_generic`.
    """
    if params.antenna_kinetics != "first_order":
        return accelerations_generic(params, m, q, qd, V, Vf, stuck)
    return _accelerations_first_order(params, m, q, qd, V, Vf, stuck)


# Jitted on its own so that it is traced once per argument structure, not at each of its
# dozens of call sites in a closed loop (the solver's stages, the event conditions, the
# event location's Newton iterations, the mode updates): the nested program is inlined by XLA, so
# the compiled closed loop and its results are unchanged, but tracing an exact-friction
# closed loop takes about half as long (docs/performance.md, "Fit").
@jax.jit
def _accelerations_first_order(params: Params, m: Modes, q, qd, V, Vf, stuck):
    pl, an = params.platform, params.antenna
    wm, am = params.wheel_motor, params.antenna_motor
    c_w, c_a = params.motor_unit_per_rad(wm), params.motor_unit_per_rad(am)
    th_w, th_a, phi = q[0], q[1], q[2:]
    thd_w, thd_a, phid = qd[0], qd[1], qd[2:]
    dp, dh, ddp, ddh = platform_derivatives(params, th_w)
    s, c = sincos(th_a)
    rho, L, g = an.rho, an.L, pl.g
    Mt = pl.M_b + rho * L
    a1 = rho * L**2 / 2.0
    iw, iwd = _dot(m.S0, phi), _dot(m.S0, phid)
    A_sn = a1 * s + iw * c  # (rho L^2/2 sin + int w cos)
    A_cs = a1 * c - iw * s  # (rho L^2/2 cos - int w sin)
    # platform accelerations: p_dd = dp x_w + p0, h_dd = dh x_w + h0
    p0, h0 = ddp * thd_w**2, ddh * thd_w**2
    # modal rows (26): phi_dd = F - S1 x_a - S0 (n_w x_w + n0), with n = -s p_dd + c h_dd
    n_w, n0 = -s * dp + c * dh, -s * p0 + c * h0
    F = -(m.omega**2) * phi - g * c * m.S0 - 2.0 * m.zeta * m.omega * phid
    # S0.phi_dd and S1.phi_dd as affine functions of (x_w, x_a)
    S00, S01, S11 = _dot(m.S0, m.S0), _dot(m.S0, m.S1), _dot(m.S1, m.S1)
    s0F, s1F = _dot(m.S0, F), _dot(m.S1, F)
    i0 = (s0F - S00 * n0, -S00 * n_w, -S01)  # S0.phi_dd = i0[0] + i0[1] x_w + i0[2] x_a
    i1 = (s1F - S01 * n0, -S01 * n_w, -S11)  # S1.phi_dd
    # (11), (12): F_a, F_r affine in (x_w, x_a)
    Fa = (Mt * p0 - s * i0[0] - A_cs * thd_a**2 - 2.0 * iwd * thd_a * c, Mt * dp - s * i0[1], -s * i0[2] - A_sn)
    Fr = (Mt * h0 + c * i0[0] + g * Mt - A_sn * thd_a**2 - 2.0 * iwd * thd_a * s, Mt * dh + c * i0[1], c * i0[2] + A_cs)
    # (13) minus J_a theta_dd, eq. (36)
    Ga = (i1[0] + g * a1 * c - A_sn * p0 + A_cs * h0, i1[1] - A_sn * dp + A_cs * dh, rho * L**3 / 3.0 + i1[2])
    if params.wheel_load == "paper":
        kp, kh = -pl.R / 4.0, 0.0
    else:
        kp, kh = dp / 4.0, dh / 4.0
    Gw = tuple(kp * a + kh * b for a, b in zip(Fa, Fr))
    # motor rows in cu: coefficient of x_w, of x_a, constant
    rw = (Gw[1] / wm.k_t + c_w / wm.A, Gw[2] / wm.k_t, Gw[0] / wm.k_t + wm.B * c_w * thd_w / wm.A + Vf[0] - V[0])
    ra = (Ga[1] / am.k_t, Ga[2] / am.k_t + c_a / am.A, Ga[0] / am.k_t + am.B * c_a * thd_a / am.A + Vf[1] - V[1])
    # a stuck motor's row becomes x_j = 0
    rw = tuple(jnp.where(stuck[0], v, r) for v, r in zip((1.0, 0.0, 0.0), rw))
    ra = tuple(jnp.where(stuck[1], v, r) for v, r in zip((0.0, 1.0, 0.0), ra))
    det = rw[0] * ra[1] - rw[1] * ra[0]
    x_w = (-rw[2] * ra[1] + ra[2] * rw[1]) / det
    x_a = (-ra[2] * rw[0] + rw[2] * ra[0]) / det
    phidd = F - m.S1 * x_a - m.S0 * (n_w * x_w + n0)
    qdd = jnp.concatenate([jnp.stack([x_w, x_a]), phidd])
    g_w = Gw[0] + Gw[1] * x_w + Gw[2] * x_a
    g_a = Ga[0] + Ga[1] * x_w + Ga[2] * x_a
    forces = jnp.stack([Fa[0] + Fa[1] * x_w + Fa[2] * x_a, Fr[0] + Fr[1] * x_w + Fr[2] * x_a, g_a + an.J_a * x_a])
    return qdd, _loads(params, V, g_w, g_a, forces)


def motor_velocities(params: Params, qd):
    """Motor velocities in u/s: [wheel, antenna]."""
    return jnp.stack([qd[0] * params.motor_unit_per_rad(params.wheel_motor), qd[1] * params.motor_unit_per_rad(params.antenna_motor)])


def mechanical_energy(params: Params, m: Modes, y):
    """T + V of the platform, rod and modes, plus the motors' rotor energy (J).

    The rotor inertia per motor at the output shaft is J = c k_t / A (docs/model.md);
    the four wheel motors turn together. This is conserved when the motors are removed
    (B = 0, V = 0, no friction), zeta = 0, ``wheel_load = "virtual_work"`` (the ``paper``
    load is not a Lagrangian force) and g = 0 (the paper applies gravity on w as the
    work (10), which has no potential once theta_a moves).
    """
    from ._lagrangian import kinetic_energy, potential_energy

    q, qd = split_state(params, y)
    Q, Qd, _ = full_coordinates(params, q, qd, jnp.zeros_like(q))
    wm, am = params.wheel_motor, params.antenna_motor
    J_w = params.motor_unit_per_rad(wm) * wm.k_t / wm.A
    J_m = params.motor_unit_per_rad(am) * am.k_t / am.A
    rotor = 0.5 * 4.0 * J_w * qd[0] ** 2 + 0.5 * (J_m - params.antenna.J_a) * qd[1] ** 2
    return kinetic_energy(params, m, Q, Qd) + potential_energy(params, m, Q) + rotor
