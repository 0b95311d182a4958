"""The default integrator: an exponential Runge-Kutta scheme that propagates the rod's modes exactly.

The plant's state is y = [q, q_d] with q = [theta_w, theta_a, phi_1 .. phi_n]: the last n
coordinates of each half are modal. Each modal row of (26) is split as

    phi_i_dd = -omega_i^2 phi_i - 2 zeta_i omega_i phi_i_d + N_i(y),

with the linear part L_i = [[0, 1], [-omega_i^2, -2 zeta_i omega_i]] (the clamped-free
modes, docs/model.md) and N_i the rest: the coupling through the motors' and the
platform's accelerations (the S0, S1 terms) and gravity. Every other row has L = 0. The
whole field is f(y) = L y + N(y), and N is evaluated as f(y) - L y.

One step of length h is Krogstad's fourth-order exponential Runge-Kutta method
(ETDRK4-B; Krogstad, J. Comput. Phys. 203, 2005), with phi_k the entire functions
phi_0(z) = e^z, phi_k(z) = (phi_{k-1}(z) - 1/(k-1)!) / z, taken of hL / 2 or hL:

    u1 = phi_0(hL/2) y0 + h/2 phi_1(hL/2) N1,                       N1 = N(y0)
    u2 = u1 + h phi_2(hL/2) (N2 - N1),                               N2 = N(u1)
    u3 = phi_0(hL) y0 + h phi_1(hL) N1 + 2 h phi_2(hL) (N3 - N1),    N3 = N(u2)
    y1 = phi_0(hL) y0 + h [phi_1(hL) a0 + phi_2(hL) a1 + 2 phi_3(hL) a2],  N4 = N(u3)

with a0 = N1, a1 = -3 N1 + 2 N2 + 2 N3 - N4, a2 = 2 (N1 - N2 - N3 + N4): the update is the
exact variation-of-constants solution y(h) = e^{hL} y0 + int_0^h e^{(h-s)L} p(s/h) ds for
the quadratic p(sigma) = a0 + a1 sigma + a2 sigma^2 through the stage forcings. Order 4
(classical order; 3 in the stiff sense of Hochbruck and Ostermann); for L = 0 (the motor
rows) it is the classical RK4. The linear modal motion is exact for any h: with N = 0 a
step is the damped oscillation in closed form, and a constant N (the static sag under
gravity) is integrated exactly, so the step is bounded by the motors, the coupling N and
the control period, not by omega_n (docs/model.md, "Time integration").

Dense output (used by the stick-slip event location) is the same formula at t0 + theta h:
y(theta) = phi_0(theta hL) y0 + theta h [phi_1 a0 + theta phi_2 a1 + 2 theta^2 phi_3 a2] (theta hL),
i.e. the exact modal propagator driven by the stage forcing, accurate inside a step that
spans several periods of the upper modes (a Hermite cubic through the end points is not).

phi_k of a 2x2 block: for eigenvalues lambda = -zeta omega +- i omega_d (0 <= zeta < 1), any
function f of L is f(L) = (Re f(lambda) + zeta omega Im f(lambda) / omega_d) I + Im f(lambda) / omega_d L;
phi_k(z) is summed as its Taylor series for |z| < 1 and by the recurrence above beyond.
"""

from __future__ import annotations

import math
from typing import ClassVar

import equinox.internal as eqxi
import jax
import jax.numpy as jnp
from diffrax import RESULTS, ODETerm
from diffrax._local_interpolation import AbstractLocalInterpolation

from ._solver import AbstractPlantSolver

_TAYLOR_TERMS = 17


def phi_functions(z, kmax: int):
    """[phi_0(z), .., phi_kmax(z)] for complex `z` (any shape), to ~1e-14 relative.

    For |z| >= 1 upwards from phi_0 = exp: phi_k(z) = (phi_{k-1}(z) - 1/(k-1)!) / z; for
    |z| < 1 downwards from the Taylor series of phi_kmax (sum_j z^j / (j + kmax)!):
    phi_{k-1} = z phi_k + 1/(k-1)!, stable in that direction. Both branches are guarded,
    so gradients stay finite at z = 0.
    """
    small = jnp.abs(z) < 1.0
    zt = jnp.where(small, z, 0.0)
    zr = jnp.where(small, 1.0, z)
    up = [jnp.exp(zr)]
    for k in range(1, kmax + 1):
        up.append((up[-1] - 1.0 / math.factorial(k - 1)) / zr)
    down = [jnp.zeros_like(z)]
    for j in reversed(range(_TAYLOR_TERMS)):
        down[0] = down[0] * zt + 1.0 / math.factorial(j + kmax)
    for k in range(kmax, 0, -1):
        down.insert(0, zt * down[0] + 1.0 / math.factorial(k - 1))
    return [jnp.where(small, d, u) for d, u in zip(down, up)]


def _coefficients(omega, zeta, h, kmax):
    """For f = phi_0..phi_kmax at hL: the pairs (alpha, beta) with f(hL) = alpha I + beta L, each ``(n,)``."""
    wd = omega * jnp.sqrt(1.0 - zeta**2)
    lam = jax.lax.complex(-zeta * omega, wd)
    fs = phi_functions(h * lam, kmax)
    return [(f.real + zeta * omega * f.imag / wd, f.imag / wd) for f in fs]


def _apply(coef, n, scale, v):
    """scale * f(hL) v for the state vector v ``(2k,)``: f = 1/k! scalar on the non-modal rows,
    the 2x2 block (alpha, beta) on each mode (its position and rate rows)."""
    (alpha, beta), omega, zeta, kfac = coef
    k = v.shape[0] // 2
    q, qd = v[:k], v[k:]
    p, pd = q[k - n :], qd[k - n :]
    new_p = alpha * p + beta * pd
    new_pd = alpha * pd + beta * (-(omega**2) * p - 2.0 * zeta * omega * pd)
    q = jnp.concatenate([q[: k - n] * kfac, new_p])
    qd = jnp.concatenate([qd[: k - n] * kfac, new_pd])
    return scale * jnp.concatenate([q, qd])


def _linear(omega, zeta, y):
    """L y: the modal rows' linear part (zero elsewhere)."""
    n = omega.shape[0]
    k = y.shape[0] // 2
    p, pd = y[k - n : k], y[2 * k - n :]
    z = jnp.zeros(k - n, y.dtype)
    return jnp.concatenate([z, pd, z, -(omega**2) * p - 2.0 * zeta * omega * pd])


def _propagate(omega, zeta, h, y0, a, theta=1.0):
    """phi_0(theta hL) y0 + theta h [phi_1 a0 + theta phi_2 a1 + 2 theta^2 phi_3 a2](theta hL)."""
    n = omega.shape[0]
    c = _coefficients(omega, zeta, theta * h, 3)
    f = lambda i: (c[i], omega, zeta, 1.0 / math.factorial(i))  # noqa: E731
    th = theta * h
    return (_apply(f(0), n, 1.0, y0) + _apply(f(1), n, th, a[0]) + _apply(f(2), n, th * theta, a[1])
            + _apply(f(3), n, 2.0 * th * theta**2, a[2]))


class _ModalInterpolation(AbstractLocalInterpolation):
    """Dense output of :class:`ModalRK4` over one step: the exact modal propagator driven by the
    stage forcing polynomial (see the module docstring)."""

    t0: jax.Array
    t1: jax.Array
    y0: jax.Array
    a: jax.Array  # (3, 2k): a0, a1, a2
    omega: jax.Array
    zeta: jax.Array

    def _at(self, t):
        h = self.t1 - self.t0
        theta = (t - self.t0) / h
        return _propagate(self.omega, self.zeta, h, self.y0, self.a, theta)

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is None:
            return self._at(t0)
        return self._at(t1) - self._at(t0)


class ModalRK4(AbstractPlantSolver):
    """Krogstad's exponential RK4 with the rod's clamped-free modes propagated exactly (the default).

    Use it with ``diffrax.ConstantStepSize``. The state is y = [q, q_d] whose last n
    coordinates in each half are the modes; `omega` (rad/s) and `zeta` ``(n,)`` are those
    modes' frequencies and damping ratios (0 <= zeta < 1). :func:`mrhs_jax.simulate` fills
    them from the parameters (:meth:`for_plant`); ``ModalRK4()`` alone is the choice.
    Four evaluations of the field per step, like :class:`mrhs_jax.RK4`; order 4.
    """

    omega: jax.Array | None = None
    zeta: jax.Array | None = None
    h_nominal: jax.Array | None = None
    table: tuple | None = None  # _coefficients_for(h_nominal), computed once by with_step

    term_structure: ClassVar = ODETerm
    interpolation_cls: ClassVar = _ModalInterpolation

    def for_plant(self, params, m):
        """This solver with the modes of the plant (`m`: :class:`mrhs_jax.Modes`)."""
        del params
        return ModalRK4(omega=m.omega, zeta=m.zeta)

    def with_step(self, h):
        """This solver with the phi-functions of the nominal step `h` (s) computed once.

        A step of that length (to 1e-10 relative) reuses them instead of evaluating the
        complex exponentials and series again; any other step (after a stick-slip event
        the rest of the period is divided into equal, shorter steps) computes its own. The
        result is the same to rounding; a 10 s paper-like run costs about 1.5x less
        (docs/performance.md).
        """
        if self.omega is None:
            raise ValueError("ModalRK4 needs the modes: use ModalRK4().for_plant(params, modes(params))")
        h = jnp.asarray(h)
        return ModalRK4(omega=self.omega, zeta=self.zeta, h_nominal=h, table=self._coefficients_for(h))

    def default_substeps(self, n_modes: int, Ts: float = 0.01, friction: str = "exact") -> int:
        """Steps per control period: 8 with exact friction, 16 with smooth, independent of n_modes.

        Chosen by the convergence study in docs/performance.md ("Accuracy against the independent
        model"; `benchmarks/bench_step.py`): with exact friction the step is set by the stick-slip decisions of the
        antenna motor under the ringing rod (events are detected at the step ends): at 8
        steps the stick-slip timeline of the ring run matched a 400-step RK4 reference tick
        for tick for EI from 0.7 to 1.2 times Table III, at 4 and 6 it did not for some EI.
        With smooth friction the motor rows (classical RK4 here) need 16, as with RK4: the
        smooth law's slope at rest is about 20 times the wheel's viscous term B/A at
        v_s = 5 u/s.
        """
        del n_modes, Ts
        return 16 if friction == "smooth" else 8

    def order(self, terms):
        del terms
        return 4

    def init(self, terms, t0, t1, y0, args):
        del terms, t0, t1, y0, args
        return None

    def _coefficients_for(self, h):
        if self.omega is None:
            raise ValueError("ModalRK4 needs the modes: use ModalRK4().for_plant(params, modes(params))")
        return _coefficients(self.omega, self.zeta, 0.5 * h, 2), _coefficients(self.omega, self.zeta, h, 3)

    def _step(self, coefs, terms, t0, h, y0, args):
        om, ze = self.omega, self.zeta
        n = om.shape[0]
        half, full = coefs

        def N(t, y):
            return terms.vf(t, y, args) - _linear(om, ze, y)

        hf = lambda i: (half[i], om, ze, 1.0 / math.factorial(i))  # noqa: E731
        ff = lambda i: (full[i], om, ze, 1.0 / math.factorial(i))  # noqa: E731
        th = t0 + 0.5 * h
        N1 = N(t0, y0)
        e_half = _apply(hf(0), n, 1.0, y0)
        u1 = e_half + _apply(hf(1), n, 0.5 * h, N1)
        N2 = N(th, u1)
        u2 = u1 + _apply(hf(2), n, h, N2 - N1)
        N3 = N(th, u2)
        e_full = _apply(ff(0), n, 1.0, y0)
        u3 = e_full + _apply(ff(1), n, h, N1) + _apply(ff(2), n, 2.0 * h, N3 - N1)
        N4 = N(t0 + h, u3)
        a = jnp.stack([N1, -3.0 * N1 + 2.0 * (N2 + N3) - N4, 2.0 * (N1 - N2 - N3 + N4)])
        y1 = e_full + _apply(ff(1), n, h, a[0]) + _apply(ff(2), n, h, a[1]) + _apply(ff(3), n, 2.0 * h, a[2])
        return y1, a

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump
        h = t1 - t0
        if self.table is None:
            coefs = self._coefficients_for(h)
        else:
            nominal = jnp.abs(h - self.h_nominal) <= 1e-10 * self.h_nominal
            # under vmap a cond on a batched predicate computes both branches for every
            # member; the propagators of a shorter step are computed only when some member
            # of the batch takes one (each member still gets its own: the table, or its own)
            coefs = jax.lax.cond(eqxi.unvmap_any(~nominal),
                                 lambda: jax.tree_util.tree_map(lambda a, b: jnp.where(nominal, a, b), self.table, self._coefficients_for(h)),
                                 lambda: self.table)
        y1, a = self._step(coefs, terms, t0, h, y0, args)
        dense = dict(y0=y0, a=a, omega=self.omega, zeta=self.zeta)
        return y1, None, dense, None, RESULTS.successful

    def fixed_step(self, terms, t0, h, y0, args, state):
        """One step of the nominal length given to :meth:`with_step` (`h` is that length),
        its propagators reused without the length check of :meth:`step` (fixed-step loops)."""
        del h
        return self._step(self.table, terms, t0, self.h_nominal, y0, args)[0], state

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)
