"""An independent NumPy/SciPy implementation of the closed loop, for tests and benchmarks.

Written from the paper's equations with the corrections of docs/model.md and the
decisions of docs/model.md, not from mrhs_jax's code:

- the modal constants (roots of (21), the corrected mode shape (23) normalised by (24),
  its integrals) are computed here by ``scipy.optimize.brentq`` and adaptive
  ``scipy.integrate.quad`` (:func:`modal_constants_np`);
- the mass matrix of [theta_w, theta_a, phi] is assembled row by row from (11)-(13),
  (26), (33), (35)/(36) and solved with ``numpy.linalg.solve``;
- the plant is integrated with ``scipy.integrate.solve_ivp`` between the 10 ms ticks
  under the held voltages.

Two friction laws:

- smooth (:meth:`NumpyMRHS.simulate`): the same formula as the package's smooth law, so
  that it is comparable at any tolerance;
- exact stick-slip (:meth:`NumpyMRHS.simulate_exact`): a mode per motor (0 = stuck, +-1 =
  slipping that way). Terminal ``solve_ivp`` events stop a segment where a slipping
  motor's velocity reaches zero or a stuck motor's holding voltage |V - Gamma^u / k_t|
  reaches V_f^S; the mode is decided there by the holding-voltage test and integration
  resumes (docs/model.md).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq


@functools.lru_cache(maxsize=None)
def modal_constants_np(n: int) -> dict:
    """Dimensionless clamped-free constants of the first `n` modes, computed independently.

    chi_i(xi), xi = x / L, is the corrected (23), cosh z - cos z - sigma (sinh z - sin z)
    with z = beta_i L xi and sigma = (cosh bL + cos bL) / (sinh bL + sin bL), scaled so that
    int_0^1 chi^2 = 1 ((24) with psi = chi / sqrt(rho L)). The hyperbolic part is evaluated
    as ((1 - sigma) e^z + (1 + sigma) e^-z) / 2 with 1 - sigma from its own formula, so that
    nothing cancels for high modes. Integrals by adaptive quadrature (``quad``, epsabs 1e-14).

    **Returns:** dict of ``(n,)`` arrays: ``beta_L``, ``I0`` = int chi, ``I1`` = int xi chi,
    ``chi_1`` = chi(1), ``chi_dd0`` = chi''(0) (xi-derivatives).
    """
    out = {k: np.empty(n) for k in ("beta_L", "I0", "I1", "chi_1", "chi_dd0")}
    for i in range(n):
        # (21): 1 + cos z cosh z = 0, written cos z + 1 / cosh z = 0: one root in ((i) pi, (i+1) pi)
        bl = brentq(lambda z: math.cos(z) + 1.0 / math.cosh(z), i * math.pi + 1e-3, (i + 1) * math.pi, xtol=1e-15, rtol=8.9e-16)
        den = math.sinh(bl) + math.sin(bl)
        sigma = (math.cosh(bl) + math.cos(bl)) / den
        one_minus = (math.sin(bl) - math.cos(bl) - math.exp(-bl)) / den  # 1 - sigma

        def chi(xi, bl=bl, sigma=sigma, one_minus=one_minus):
            z = bl * xi
            return 0.5 * one_minus * math.exp(z) + 0.5 * (1.0 + sigma) * math.exp(-z) - math.cos(z) + sigma * math.sin(z)

        opts = dict(epsabs=1e-14, epsrel=1e-13, limit=400)
        norm = 1.0 / math.sqrt(quad(lambda x: chi(x) ** 2, 0.0, 1.0, **opts)[0])
        out["beta_L"][i] = bl
        out["I0"][i] = norm * quad(chi, 0.0, 1.0, **opts)[0]
        out["I1"][i] = norm * quad(lambda x: x * chi(x), 0.0, 1.0, **opts)[0]
        out["chi_1"][i] = norm * chi(1.0)
        out["chi_dd0"][i] = norm * 2.0 * bl**2  # d^2/dxi^2 of cosh z - cos z at 0; the sinh - sin part vanishes
    return out


class NumpyMRHS:
    """The closed loop of the MRHS in NumPy/SciPy.

    **Arguments:** `params` (an ``mrhs_jax.Params``: only its numbers and switches are
    read); `smoothing`: the smooth law's scales v_s (u/s), (wheel, antenna);
    `quantization`: the encoders read the nearest count (else the exact angle).
    """

    def __init__(self, params, smoothing=(5.0, 100.0), quantization=True):
        p = params
        self.n = p.n_modes
        f = lambda x: float(np.asarray(x))  # noqa: E731
        self.M_b, self.R, self.e, self.vphi = f(p.platform.M_b), f(p.platform.R), f(p.platform.e), f(p.platform.varphi)
        self.d, self.alpha, self.g = f(p.platform.d), f(p.platform.alpha), f(p.platform.g)
        self.L, self.rho, self.EI, self.J_a = f(p.antenna.L), f(p.antenna.rho), f(p.antenna.E) * f(p.antenna.I), f(p.antenna.J_a)
        self.zeta = np.asarray(p.antenna.zeta, dtype=float)
        c = modal_constants_np(self.n)
        sq = np.sqrt(self.rho * self.L)
        self.omega = c["beta_L"] ** 2 / self.L**2 * np.sqrt(self.EI / self.rho)
        self.S0, self.S1 = sq * c["I0"], sq * self.L * c["I1"]
        self.omega2, self.damp = self.omega**2, 2 * self.zeta * self.omega
        self.psiL, self.psidd0 = c["chi_1"] / sq, c["chi_dd0"] / (self.L**2 * sq)
        self.mot = []
        for mot, ctl in ((p.wheel_motor, p.wheel_control), (p.antenna_motor, p.antenna_control)):
            cu = 1.0 / f(mot.rad_per_count) if p.angle_unit == "counts" else 180.0 / np.pi
            self.mot.append(dict(A=f(mot.A), B=f(mot.B), VfS=f(mot.VfS), VfK=f(mot.VfK), kt=f(mot.k_t), rpc=f(mot.rad_per_count), c=cu,
                                 delay=int(round(mot.delay / p.Ts)), Kc=f(ctl.Kc), ff=f(ctl.Vf_ff), vmin=f(ctl.Vf_min), emin=f(ctl.e_min) * cu,
                                 vsat=f(ctl.V_sat)))
        self.Ts = p.Ts
        self.paper_load = p.wheel_load == "paper"
        if p.antenna_kinetics != "first_order":
            raise ValueError("the independent model implements the paper's first-order beam only")
        self.vs = smoothing
        self.c_hump = [self.hump(0), self.hump(1)]
        self.quant = quantization
        self.nfev = 0
        self.S00, self.S01, self.S11 = float(self.S0 @ self.S0), float(self.S0 @ self.S1), float(self.S1 @ self.S1)

    # ---------------------------------------------------------------- friction (smooth)
    def hump(self, j):
        """The hump height c: max over s of VfK tanh s + c f(s) + (B/A) v_s s equals VfS, found
        here independently (bounded scalar maximisation and bisection in c, not Newton)."""
        from scipy.optimize import minimize_scalar

        m = self.mot[j]
        beta = m["B"] / m["A"] * self.vs[j]

        def peak(c):
            r = minimize_scalar(lambda s: -(m["VfK"] * math.tanh(s) + c * s * math.exp(0.5 * (1 - s * s)) + beta * s), bounds=(0.3, 2.5),
                                method="bounded", options={"xatol": 1e-12})
            return -r.fun - m["VfS"]

        return brentq(peak, 0.0, 2.0 * m["VfS"], xtol=1e-13)

    def friction(self, v, j):
        m = self.mot[j]
        s = v / self.vs[j]
        return m["VfK"] * math.tanh(s) + self.c_hump[j] * s * math.exp(0.5 * (1 - s * s))

    # ---------------------------------------------------------------- the plant
    def solve_generic(self, y, V, Vf, stuck=(False, False)):
        """Accelerations and loads at state `y` under voltages `V` and friction voltages `Vf` (cu).

        The (n+2) rows over x = [theta_w_dd, theta_a_dd, phi_dd] are assembled from the
        corrected (11)-(13), (26) and the motor model (33) in cu,
        (c theta_dd + B c theta_d) / A + Gamma^u / k_t + V_f - V = 0, with Gamma^u from (35)
        or the virtual work (wheels) and (36) (antenna); a stuck motor's row is theta_dd = 0;
        the full matrix is solved by ``numpy.linalg.solve``. :meth:`solve` is the same
        system by block elimination (tested equal).

        **Returns:** ``(x, gamma_u, v_req)``: accelerations ``(n+2,)``; load torques Gamma^u
        (N m) on one wheel motor and on the antenna motor; the friction voltages that hold
        each motor at rest, V - Gamma^u / k_t (cu; the holding test of a stuck motor).
        """
        self.nfev += 1
        n = self.n
        th_w, th_a, thd_w, thd_a = float(y[0]), float(y[1]), float(y[2 + n]), float(y[3 + n])
        phi, phid = y[2 : 2 + n], y[4 + n :]
        a = th_w + self.vphi
        sa, ca = math.sin(a), math.cos(a)
        dp, dh, ddp, ddh = -self.R - self.e * sa, self.e * ca, -self.e * ca, -self.e * sa  # (1)-(2) differentiated
        s, c = math.sin(th_a), math.cos(th_a)
        rho, L, g = self.rho, self.L, self.g
        Mt = self.M_b + rho * L
        a1 = rho * L**2 / 2
        iw, iwd = float(self.S0 @ phi), float(self.S0 @ phid)  # rho int w dx, rho int w_d dx
        Asn, Acs = a1 * s + iw * c, a1 * c - iw * s
        p0, h0 = ddp * thd_w**2, ddh * thd_w**2  # p_dd = dp x_w + p0, h_dd = dh x_w + h0
        k = n + 2
        # rows of F_a, F_r, Gamma_a over the unknowns x, and their constant parts
        Fa = np.empty(k)
        Fa[0], Fa[1], Fa[2:] = Mt * dp, -Asn, -s * self.S0  # (11)
        Fr = np.empty(k)
        Fr[0], Fr[1], Fr[2:] = Mt * dh, Acs, c * self.S0  # (12), corrected sign
        Ga = np.empty(k)
        Ga[0], Ga[1], Ga[2:] = -Asn * dp + Acs * dh, rho * L**3 / 3, self.S1  # (13) - J_a th_dd, (36)
        Fa0 = Mt * p0 - Acs * thd_a**2 - 2 * iwd * thd_a * c  # (11), Coriolis factor 2
        Fr0 = Mt * h0 + g * Mt - Asn * thd_a**2 - 2 * iwd * thd_a * s  # (12)
        Ga0 = g * a1 * c - Asn * p0 + Acs * h0
        if self.paper_load:
            Gw, Gw0 = -self.R / 4 * Fa, -self.R / 4 * Fa0  # (35), signed by dp_b/dtheta_w ~ -R
        else:
            Gw, Gw0 = (dp * Fa + dh * Fr) / 4, (dp * Fa0 + dh * Fr0) / 4
        Mm = np.zeros((k, k))
        rhs = np.empty(k)
        for j, (G, G0, vel) in enumerate(((Gw, Gw0, thd_w), (Ga, Ga0, thd_a))):
            m = self.mot[j]
            if stuck[j]:
                Mm[j, j], rhs[j] = 1.0, 0.0
                continue
            Mm[j] = G / m["kt"]
            Mm[j, j] += m["c"] / m["A"]
            rhs[j] = V[j] - Vf[j] - G0 / m["kt"] - m["B"] * m["c"] * vel / m["A"]
        # (26) + damping: phi_dd + S1 th_a_dd + S0 (-s p_dd + c h_dd) = -w^2 phi - g c S0 - 2 zeta w phid
        Mm[2:, 2:] = np.eye(n)
        Mm[2:, 1] = self.S1
        Mm[2:, 0] = self.S0 * (-s * dp + c * dh)
        rhs[2:] = -self.omega**2 * phi - g * c * self.S0 - 2 * self.zeta * self.omega * phid - self.S0 * (-s * p0 + c * h0)
        x = np.linalg.solve(Mm, rhs)
        gamma_u = np.array([Gw @ x + Gw0, Ga @ x + Ga0])
        v_req = np.array([V[0] - gamma_u[0] / self.mot[0]["kt"], V[1] - gamma_u[1] / self.mot[1]["kt"]])
        return x, gamma_u, v_req

    def solve(self, y, V, Vf, stuck=(False, False)):
        """:meth:`solve_generic` by block elimination: the modal block of the mass matrix is
        the identity (24), and every modal coupling of (11)-(13) is a multiple of
        S0 = rho int psi or S1 = rho int x psi, so the Schur complement is a 2x2 system in
        [theta_w_dd, theta_a_dd] with the scalars S0.S0, S0.S1, S1.S1 (solved by Cramer's
        rule). Same arguments and returns."""
        self.nfev += 1
        n = self.n
        th_w, th_a, thd_w, thd_a = float(y[0]), float(y[1]), float(y[2 + n]), float(y[3 + n])
        phi, phid = y[2 : 2 + n], y[4 + n :]
        a = th_w + self.vphi
        sa, ca = math.sin(a), math.cos(a)
        dp, dh, ddp, ddh = -self.R - self.e * sa, self.e * ca, -self.e * ca, -self.e * sa
        s, c = math.sin(th_a), math.cos(th_a)
        rho, L, g = self.rho, self.L, self.g
        Mt, a1 = self.M_b + rho * L, rho * L**2 / 2
        iw, iwd = float(self.S0 @ phi), float(self.S0 @ phid)
        Asn, Acs = a1 * s + iw * c, a1 * c - iw * s
        p0, h0 = ddp * thd_w**2, ddh * thd_w**2
        nw, n0 = -s * dp + c * dh, -s * p0 + c * h0
        # modal rows: phi_dd = r2 - S0 nw x_w - S1 x_a, r2 = -w^2 phi - (g c + n0) S0 - 2 zeta w phid
        r2 = -self.omega2 * phi - (g * c + n0) * self.S0 - self.damp * phid
        q0, q1 = float(self.S0 @ r2), float(self.S1 @ r2)
        S00, S01, S11 = self.S00, self.S01, self.S11
        # rows (coef x_w, coef x_a, coef of S0.phi_dd, coef of S1.phi_dd, constant)
        Fa = (Mt * dp, -Asn, -s, 0.0, Mt * p0 - Acs * thd_a**2 - 2 * iwd * thd_a * c)
        Fr = (Mt * dh, Acs, c, 0.0, Mt * h0 + g * Mt - Asn * thd_a**2 - 2 * iwd * thd_a * s)
        Ga = (-Asn * dp + Acs * dh, rho * L**3 / 3, 0.0, 1.0, g * a1 * c - Asn * p0 + Acs * h0)
        if self.paper_load:
            Gw = tuple(-self.R / 4 * v for v in Fa)
        else:
            Gw = tuple((dp * u + dh * v) / 4 for u, v in zip(Fa, Fr))
        # S0.phi_dd = q0 - S00 nw x_w - S01 x_a; S1.phi_dd = q1 - S01 nw x_w - S11 x_a: each
        # load is then affine in (x_w, x_a): (coef x_w, coef x_a, constant)
        lin = [(G[0] - (G[2] * S00 + G[3] * S01) * nw, G[1] - G[2] * S01 - G[3] * S11, G[4] + G[2] * q0 + G[3] * q1) for G in (Gw, Ga)]
        rows = []
        for j, vel in ((0, thd_w), (1, thd_a)):
            m = self.mot[j]
            if stuck[j]:
                rows.append((1.0, 0.0, 0.0) if j == 0 else (0.0, 1.0, 0.0))
                continue
            lw, la, l0 = (v / m["kt"] for v in lin[j])
            if j == 0:
                lw += m["c"] / m["A"]
            else:
                la += m["c"] / m["A"]
            rows.append((lw, la, V[j] - Vf[j] - l0 - m["B"] * m["c"] * vel / m["A"]))
        (a00, a01, b0), (a10, a11, b1) = rows
        det = a00 * a11 - a01 * a10
        xw, xa = (b0 * a11 - a01 * b1) / det, (a00 * b1 - a10 * b0) / det
        x = np.empty(n + 2)
        x[0], x[1] = xw, xa
        x[2:] = r2 - self.S0 * (nw * xw) - self.S1 * xa
        gw = lin[0][0] * xw + lin[0][1] * xa + lin[0][2]
        ga = lin[1][0] * xw + lin[1][1] * xa + lin[1][2]
        return x, (gw, ga), (V[0] - gw / self.mot[0]["kt"], V[1] - ga / self.mot[1]["kt"])

    def velocities(self, y):
        """Motor velocities (u/s), [wheel, antenna]."""
        n = self.n
        return self.mot[0]["c"] * float(y[2 + n]), self.mot[1]["c"] * float(y[3 + n])

    def rhs(self, t, y, V):
        """dy/dt with the smooth friction law (mass matrix assembled and solved)."""
        vel = self.velocities(y)
        x, _, _ = self.solve(y, V, (self.friction(vel[0], 0), self.friction(vel[1], 1)))
        return np.concatenate([y[self.n + 2 :], x])

    def rhs_exact(self, t, y, V, mode):
        """dy/dt with exact stick-slip friction in the given modes (0 stuck, +-1 slipping)."""
        x, _, _ = self.solve(y, V, (self.mot[0]["VfK"] * mode[0], self.mot[1]["VfK"] * mode[1]), (mode[0] == 0, mode[1] == 0))
        return np.concatenate([y[self.n + 2 :], x])

    def rhs_fast(self, t, y, V):
        """The same equations, the modes eliminated by hand (2x2 solve): a lean baseline."""
        self.nfev += 1
        n = self.n
        th_w, th_a, thd_w, thd_a = float(y[0]), float(y[1]), float(y[2 + n]), float(y[3 + n])
        phi, phid = y[2 : 2 + n], y[4 + n :]
        a = th_w + self.vphi
        sa, ca = math.sin(a), math.cos(a)
        dp, dh, ddp, ddh = -self.R - self.e * sa, self.e * ca, -self.e * ca, -self.e * sa
        s, c = math.sin(th_a), math.cos(th_a)
        rho, L, g = self.rho, self.L, self.g
        Mt, a1 = self.M_b + rho * L, rho * L**2 / 2
        iw, iwd = float(self.S0 @ phi), float(self.S0 @ phid)
        Asn, Acs = a1 * s + iw * c, a1 * c - iw * s
        p0, h0 = ddp * thd_w**2, ddh * thd_w**2
        F = -self.omega**2 * phi - g * c * self.S0 - 2 * self.zeta * self.omega * phid
        nw, n0 = -s * dp + c * dh, -s * p0 + c * h0
        S00, S01, S11 = self.S00, self.S01, self.S11
        s0F, s1F = float(self.S0 @ F), float(self.S1 @ F)
        # S0.phi_dd = u0 + u1 x_w + u2 x_a; S1.phi_dd = v0 + v1 x_w + v2 x_a
        u0, u1, u2 = s0F - S00 * n0, -S00 * nw, -S01
        v0, v1, v2 = s1F - S01 * n0, -S01 * nw, -S11
        Fa = (Mt * p0 - s * u0 - Acs * thd_a**2 - 2 * iwd * thd_a * c, Mt * dp - s * u1, -s * u2 - Asn)
        Fr = (Mt * h0 + c * u0 + g * Mt - Asn * thd_a**2 - 2 * iwd * thd_a * s, Mt * dh + c * u1, c * u2 + Acs)
        Ga = (v0 + g * a1 * c - Asn * p0 + Acs * h0, v1 - Asn * dp + Acs * dh, rho * L**3 / 3 + v2)
        if self.paper_load:
            Gw = tuple(-self.R / 4 * x for x in Fa)
        else:
            Gw = tuple((dp * x + dh * z) / 4 for x, z in zip(Fa, Fr))
        mw, ma = self.mot
        vw, va = mw["c"] * thd_w, ma["c"] * thd_a
        r0 = Gw[0] / mw["kt"] + mw["B"] * vw / mw["A"] + self.friction(vw, 0) - V[0]
        a00, a01 = Gw[1] / mw["kt"] + mw["c"] / mw["A"], Gw[2] / mw["kt"]
        r1 = Ga[0] / ma["kt"] + ma["B"] * va / ma["A"] + self.friction(va, 1) - V[1]
        a10, a11 = Ga[1] / ma["kt"], Ga[2] / ma["kt"] + ma["c"] / ma["A"]
        det = a00 * a11 - a01 * a10
        xw = (-r0 * a11 + r1 * a01) / det
        xa = (-r1 * a00 + r0 * a10) / det
        phidd = F - self.S1 * xa - self.S0 * (nw * xw + n0)
        return np.concatenate([y[n + 2 :], [xw, xa], phidd])

    # ---------------------------------------------------------------- controllers
    def encoder(self, j, theta):
        """Motor j's encoder reading in counts (nearest count, or exact without quantisation)."""
        counts = theta / self.mot[j]["rpc"]
        return float(np.round(counts)) if self.quant else float(counts)

    def command(self, j, ref, theta):
        """docs/model.md: dead band, u = sign(e) max(K_c |e| + V_f^ff, V_f^min), saturation (cu)."""
        m = self.mot[j]
        meas = self.encoder(j, theta) * m["rpc"] * m["c"]
        e = ref * m["c"] - meas
        u = 0.0 if abs(e) <= m["emin"] else np.sign(e) * max(m["Kc"] * abs(e) + m["ff"], m["vmin"])
        return float(np.clip(u, -m["vsat"], m["vsat"]))

    def _initial(self, ref_w, ref_a):
        # rest on the first references, the rod in static equilibrium: W phi = P u(0), u(0) = [0, 0, 0, cos theta_a]
        phi0 = -self.g * np.cos(ref_a[0]) * self.S0 / self.omega**2
        return np.concatenate([[ref_w[0], ref_a[0]], phi0, np.zeros(self.n + 2)])

    def _voltages(self, bufs, k, ref_w, ref_a, y):
        """The controllers' commands at tick k pushed through the delay lines: the applied V."""
        V = []
        for j in range(2):
            u = self.command(j, (ref_w, ref_a)[j][k], y[j])
            if bufs[j]:
                bufs[j].append(u)
                V.append(bufs[j].pop(0))  # zero before the first command arrives
            else:
                V.append(u)
        return np.array(V)

    def simulate(self, ref_t, ref_w, ref_a, method="DOP853", rtol=1e-9, atol=1e-12, fast=False, dense=False):
        """Closed loop with the smooth friction law, at the ticks (see :meth:`outputs`).

        With `dense`, also ``out["dense"]``: a list of (t0, solve_ivp dense solution over
        [0, Ts], V) per tick."""
        dense_out = []
        y = self._initial(ref_w, ref_a)
        bufs = [[0.0] * self.mot[0]["delay"], [0.0] * self.mot[1]["delay"]]
        rows = []
        for k in range(len(ref_t)):
            enc = (self.encoder(0, y[0]), self.encoder(1, y[1]))
            V = self._voltages(bufs, k, ref_w, ref_a, y)
            vel = self.velocities(y)
            x, _, _ = self.solve(y, V, (self.friction(vel[0], 0), self.friction(vel[1], 1)))
            rows.append((y, V, x, (False, False), enc))
            sol = solve_ivp(self.rhs_fast if fast else self.rhs, (0.0, self.Ts), y, method=method, rtol=rtol, atol=atol, args=(V,),
                            dense_output=dense)
            if dense:
                dense_out.append((ref_t[k], sol.sol, V))
            y = sol.y[:, -1]
        out = self.outputs(ref_t, rows)
        out["dense"] = dense_out
        return out

    # ---------------------------------------------------------------- exact stick-slip
    def hold_margin(self, y, V, mode, j):
        """The event function of motor j: mode * velocity while slipping (zero: it stops);
        V_f^S - |V - Gamma^u / k_t| while stuck (zero: it breaks away). Both fall through zero."""
        if mode[j] != 0:
            return mode[j] * self.velocities(y)[j]
        _, _, v_req = self.solve(y, V, (self.mot[0]["VfK"] * mode[0], self.mot[1]["VfK"] * mode[1]), (mode[0] == 0, mode[1] == 0))
        return self.mot[j]["VfS"] - abs(v_req[j])

    def _event(self, j):
        def ev(t, y, V, mode):
            return self.hold_margin(y, V, mode, j)

        ev.terminal, ev.direction = True, -1
        return ev

    def decide(self, y, V, mode, j, breakaway=False):
        """The mode of motor j at rest (its velocity set to zero): stuck if the holding voltage
        |V - Gamma^u / k_t| (computed with j stuck, the other in its mode) is at most V_f^S, else
        slipping in its direction. `breakaway`: j's holding event fired, it slips."""
        y = y.copy()
        y[self.n + 2 + j] = 0.0
        trial = list(mode)
        trial[j] = 0
        _, _, v_req = self.solve(y, V, (self.mot[0]["VfK"] * trial[0], self.mot[1]["VfK"] * trial[1]), (trial[0] == 0, trial[1] == 0))
        trial[j] = 0 if (abs(v_req[j]) <= self.mot[j]["VfS"] and not breakaway) else int(np.sign(v_req[j]))
        return y, tuple(trial)

    def simulate_exact(self, ref_t, ref_w, ref_a, method="DOP853", rtol=1e-9, atol=1e-12, dense=False, max_events=50):
        """Closed loop with exact stick-slip friction located by events, at the ticks.

        **Arguments:** ticks `ref_t` (s) and references `ref_w`, `ref_a` (rad), ``(K,)``;
        `method`, `rtol`, `atol` of ``solve_ivp``; `dense`: also keep the dense solution of
        every segment; `max_events`: switches allowed per period before raising.

        Motors start stuck, at rest on the first references (rod in static equilibrium). At
        each tick the held voltages change and every stuck motor (and a slipping one at
        rest) is decided by the holding test; within the period, terminal events (direction
        -1 on :meth:`hold_margin`) stop the segment, the switching motor is decided
        (:meth:`decide`; both in turn if both fired, each with the other's mode held), and
        integration resumes.

        **Returns:** :meth:`outputs` plus ``events`` (list of (t, motor, old mode, new mode,
        event-function value at the located point)) and, with `dense`, ``dense``: a list of
        (t_start, t_end, dense solution of absolute time) per segment.
        """
        y = self._initial(ref_w, ref_a)
        mode = (0, 0)
        bufs = [[0.0] * self.mot[0]["delay"], [0.0] * self.mot[1]["delay"]]
        rows, events, segments = [], [], []
        for k in range(len(ref_t)):
            t0 = float(ref_t[k])
            enc = (self.encoder(0, y[0]), self.encoder(1, y[1]))
            V = self._voltages(bufs, k, ref_w, ref_a, y)
            for j in range(2):
                if mode[j] == 0 or mode[j] * self.velocities(y)[j] <= 0.0:
                    y, mode = self.decide(y, V, mode, j)
            x, _, _ = self.solve(y, V, (self.mot[0]["VfK"] * mode[0], self.mot[1]["VfK"] * mode[1]), (mode[0] == 0, mode[1] == 0))
            rows.append((y, V, x, (mode[0] == 0, mode[1] == 0), enc))
            t, t_end, nev = t0, t0 + self.Ts, 0
            while t_end - t > 1e-12 * self.Ts:
                evs = [self._event(0), self._event(1)]
                sol = solve_ivp(self.rhs_exact, (t, t_end), y, method=method, rtol=rtol, atol=atol, args=(V, mode), events=evs,
                                dense_output=dense)
                if sol.status == -1:
                    raise RuntimeError(f"solve_ivp failed at t = {t}: {sol.message}")
                if dense:
                    segments.append((t, float(sol.t[-1]), sol.sol))
                y, t = sol.y[:, -1].copy(), float(sol.t[-1])
                if sol.status == 1:  # an event stopped the segment
                    fired = [j for j in range(2) if sol.t_events[j].size]
                    for j in fired:
                        g = self.hold_margin(y, V, mode, j)
                        old = mode[j]
                        y, mode = self.decide(y, V, mode, j, breakaway=(old == 0))
                        events.append((t, j, old, mode[j], g))
                    nev += 1
                    if nev > max_events:
                        raise RuntimeError(f"more than {max_events} stick-slip events in the period at t = {t0:.3f} s")
        out = self.outputs(ref_t, rows)
        out["events"] = events
        out["dense"] = segments
        return out

    # ---------------------------------------------------------------- outputs
    def outputs(self, ref_t, rows):
        """The recorded signals at the ticks from rows (y, V, accelerations, stuck, encoders):
        t (s); theta_w, theta_a (rad) and rates; phi, phi_d ``(K, n)``; p_b, h_b, p_t, h_t
        (m, (1)-(5)); w_tip (m, (31)); gamma_c (N m, printed (30)); gamma_c_balance (N m,
        moment balance, docs/model.md); V_w, V_a (cu); stuck ``(K, 2)``; enc_w, enc_a (counts,
        the controllers' readings); state ``(K, 2n+4)``."""
        n = self.n
        Y = np.array([r[0] for r in rows])
        V = np.array([r[1] for r in rows])
        X = np.array([r[2] for r in rows])
        pos = np.array([self.positions(y) for y in Y])
        phi = Y[:, 2 : 2 + n]
        gb = np.array([self.moment_balance(y, x) for y, x in zip(Y, X)])
        return dict(t=np.asarray(ref_t, dtype=float), theta_w=Y[:, 0], theta_a=Y[:, 1], theta_w_d=Y[:, 2 + n], theta_a_d=Y[:, 3 + n],
                    phi=phi, phi_d=Y[:, 4 + n :], p_b=pos[:, 0], h_b=pos[:, 1], p_t=pos[:, 2], h_t=pos[:, 3], w_tip=phi @ self.psiL,
                    gamma_c=-self.EI * (phi @ self.psidd0), gamma_c_balance=gb, V_w=V[:, 0], V_a=V[:, 1],
                    stuck=np.array([r[3] for r in rows], dtype=bool), enc_w=np.array([r[4][0] for r in rows]),
                    enc_a=np.array([r[4][1] for r in rows]), state=Y)

    def moment_balance(self, y, x):
        """The base moment (N m) from the state and its accelerations x = [th_w_dd, th_a_dd, phi_dd]:
        rho int_0^L x (w_tt + x th_dd - p_dd sin th + (h_dd + g) cos th) dx (docs/model.md)."""
        n = self.n
        th_w, th_a, thd_w = y[0], y[1], y[2 + n]
        a = th_w + self.vphi
        p_dd = (-self.R - self.e * math.sin(a)) * x[0] - self.e * math.cos(a) * thd_w**2
        h_dd = self.e * math.cos(a) * x[0] - self.e * math.sin(a) * thd_w**2
        normal = -p_dd * math.sin(th_a) + (h_dd + self.g) * math.cos(th_a)
        return float(x[2:] @ self.S1) + self.rho * self.L**3 / 3 * x[1] + self.rho * self.L**2 / 2 * normal

    def base_moment(self, y, V, mode=None):
        """The base moment by the moment balance, N m, at state y under V (smooth friction, or
        exact friction in `mode`)."""
        yd = self.rhs(0.0, y, V) if mode is None else self.rhs_exact(0.0, y, V, mode)
        return self.moment_balance(y, yd[self.n + 2 :])

    def positions(self, y):
        """Platform (1)-(2) and tip (4)-(5), (31) positions in m: p_b, h_b, p_t, h_t."""
        th_w, th_a, phi = y[0], y[1], y[2 : 2 + self.n]
        p_b = -th_w * self.R + self.e * math.cos(th_w + self.vphi)
        h_b = self.R + self.e * math.sin(th_w + self.vphi)
        w = float(phi @ self.psiL)
        pa, ha = p_b + self.d * math.cos(self.alpha), h_b + self.d * math.sin(self.alpha)
        return p_b, h_b, pa + self.L * math.cos(th_a) - w * math.sin(th_a), ha + self.L * math.sin(th_a) + w * math.cos(th_a)
