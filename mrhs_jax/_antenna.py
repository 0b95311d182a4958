"""The antenna alone, driven by a prescribed base motion: (26) integrated with diffrax."""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp

from ._modal import (
    coupling_torque_balance,
    coupling_torque_printed,
    modal_forcing,
    modes,
    static_modal_state,
    tip_deflection,
)
from ._params import Params, with_n_modes


def antenna_response(
    params: Params,
    ts,
    theta_a,
    theta_a_dd,
    p_b_dd,
    h_b_dd,
    n_modes: int | None = 4,
    *,
    rtol: float = 1e-9,
    atol: float = 1e-12,
    max_steps: int = 1_000_000,
    phi0=None,
    phi_d0=None,
):
    """Response of the rod to a prescribed motion of its base, eq. (26).

    The inputs are sampled at `ts` and linearly interpolated between samples; the
    adaptive solver (Tsit5) steps exactly onto every sample. The initial state is the
    static equilibrium under gravity at ``theta_a[0]`` (phi solving W phi = P u(0), at
    rest), unless `phi0`, `phi_d0` are given.

    **Arguments:**

    - `params`: a :class:`Params`; `n_modes` overrides ``params.n_modes`` (None keeps it).
    - `ts`: sample times in s, shape ``(K,)``, increasing.
    - `theta_a`: antenna angle in rad, ``(K,)``; `theta_a_dd` its second derivative in rad/s^2.
    - `p_b_dd`, `h_b_dd`: platform accelerations in m/s^2, ``(K,)``.

    **Returns:** a dict of arrays at `ts`: ``w_tip`` (m, eq. (31)), ``gamma_c`` (N m, eq. (30)
    as printed), ``gamma_c_balance`` (N m, exact moment balance), ``phi`` (``(K, n)``,
    kg^(1/2) m) and ``phi_d``. Differentiable with respect to `params` (and the inputs).
    """
    if n_modes is not None and n_modes != params.n_modes:
        params = with_n_modes(params, n_modes)
    ts = jnp.asarray(ts, dtype=jnp.float64)
    inputs = jnp.stack([jnp.asarray(v, dtype=jnp.float64) * jnp.ones_like(ts) for v in (theta_a, theta_a_dd, p_b_dd, h_b_dd)], axis=1)
    interp = diffrax.LinearInterpolation(ts=ts, ys=inputs)
    m = modes(params)
    n = params.n_modes
    damping = 2.0 * m.zeta * m.omega

    def field(t, y, args):
        phi, phi_d = y[:n], y[n:]
        th, thdd, pdd, hdd = interp.evaluate(t)
        f = modal_forcing(params, m, th, thdd, pdd, hdd)
        return jnp.concatenate([phi_d, f - m.omega**2 * phi - damping * phi_d])

    p0 = static_modal_state(params, inputs[0, 0], m) if phi0 is None else jnp.asarray(phi0)
    v0 = jnp.zeros(n) if phi_d0 is None else jnp.asarray(phi_d0)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        diffrax.Tsit5(),
        t0=ts[0],
        t1=ts[-1],
        dt0=None,
        y0=jnp.concatenate([p0, v0]),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol, step_ts=ts),
        max_steps=max_steps,
    )
    phi, phi_d = sol.ys[:, :n], sol.ys[:, n:]

    def outputs(y, u):
        ph, phd = y[:n], y[n:]
        th, thdd, pdd, hdd = u
        phdd = modal_forcing(params, m, th, thdd, pdd, hdd) - m.omega**2 * ph - damping * phd
        return (
            tip_deflection(m, ph),
            coupling_torque_printed(params, m, ph),
            coupling_torque_balance(params, m, phdd, th, thdd, pdd, hdd),
        )

    w_tip, gamma_c, gamma_b = jax.vmap(outputs)(sol.ys, inputs)
    return dict(w_tip=w_tip, gamma_c=gamma_c, gamma_c_balance=gamma_b, phi=phi, phi_d=phi_d)
