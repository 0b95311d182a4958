"""The coupled plant: wheel motor, antenna motor and n modal coordinates (MODEL.md section 3).

State coordinates q = [theta_w (rad), theta_a (rad), phi_1 .. phi_n (kg^(1/2) m)].
The platform follows the wheel through (1)-(2): p_b_dd = p' theta_w_dd + p'' theta_w_d^2.

Motor model (33) with the load as a disturbance, written in the motor-model angle unit u
(theta_m = c theta, c in u/rad; MODEL.md section 3):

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


def accelerations(params: Params, m: Modes, q, qd, V, Vf, stuck):
    """Solve the coupled system for q_dd.

    **Arguments:** `q`, `qd` state and rates; `V` applied voltages (cu) ``(2,)``
    [wheel, antenna]; `Vf` friction voltages (cu) ``(2,)`` (ignored for a stuck motor);
    `stuck` booleans ``(2,)``.

    **Returns:** ``(qdd, Loads)``.
    """
    k = q.shape[0]
    zero = jnp.zeros(k, dtype=q.dtype)
    f = lambda a: _residual(params, m, q, qd, a, V, Vf, stuck)[0]  # noqa: E731
    r0 = f(zero)
    M = jax.jacfwd(f)(zero)
    qdd = jnp.linalg.solve(M, -r0)
    _, (g_w, g_a, forces) = _residual(params, m, q, qd, qdd, V, Vf, stuck)
    wm, am = params.wheel_motor, params.antenna_motor
    v_req = jnp.stack([V[0] - g_w / wm.k_t, V[1] - g_a / am.k_t])
    return qdd, Loads(gamma_w=g_w, gamma_a=g_a, v_required=v_req, forces=forces)


def motor_velocities(params: Params, qd):
    """Motor velocities in u/s: [wheel, antenna]."""
    return jnp.stack([qd[0] * params.motor_unit_per_rad(params.wheel_motor), qd[1] * params.motor_unit_per_rad(params.antenna_motor)])


def mechanical_energy(params: Params, m: Modes, y):
    """T + V of the platform, rod and modes, plus the motors' rotor energy (J).

    The rotor inertia per motor at the output shaft is J = c k_t / A (MODEL.md section 3);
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
