"""An independent NumPy/SciPy implementation of the closed loop, for tests and benchmarks.

Written from the paper's equations with the corrections of docs/model.md, not from
mrhs_jax's code: the mass matrix of [theta_w, theta_a, phi] is assembled row by row from
(11)-(13), (26), (33), (35)/(36) and solved with numpy.linalg.solve; the plant is
integrated with scipy's solve_ivp between the 10 ms ticks. Smooth friction only (the
same formula as mrhs_jax._friction), so that it is comparable at any tolerance.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from mrhs_jax._modal import modal_constants


class NumpyMRHS:
    def __init__(self, params, smoothing=(5.0, 100.0), quantization=True):
        p = params
        self.n = p.n_modes
        f = lambda x: float(np.asarray(x))  # noqa: E731
        self.M_b, self.R, self.e, self.vphi = f(p.platform.M_b), f(p.platform.R), f(p.platform.e), f(p.platform.varphi)
        self.d, self.alpha, self.g = f(p.platform.d), f(p.platform.alpha), f(p.platform.g)
        self.L, self.rho, self.EI, self.J_a = f(p.antenna.L), f(p.antenna.rho), f(p.antenna.E) * f(p.antenna.I), f(p.antenna.J_a)
        self.zeta = np.asarray(p.antenna.zeta, dtype=float)
        c = modal_constants(self.n)
        sq = np.sqrt(self.rho * self.L)
        self.omega = c["beta_L"] ** 2 / self.L**2 * np.sqrt(self.EI / self.rho)
        self.S0, self.S1 = sq * c["I0"], sq * self.L * c["I1"]
        self.psiL, self.psidd0 = c["chi_1"] / sq, c["chi_dd0"] / (self.L**2 * sq)
        self.mot = []
        for mot, ctl in ((p.wheel_motor, p.wheel_control), (p.antenna_motor, p.antenna_control)):
            cu = 1.0 / f(mot.rad_per_count) if p.angle_unit == "counts" else 180.0 / np.pi
            self.mot.append(dict(A=f(mot.A), B=f(mot.B), VfS=f(mot.VfS), VfK=f(mot.VfK), kt=f(mot.k_t), rpc=f(mot.rad_per_count), c=cu,
                                 delay=int(round(mot.delay / p.Ts)), Kc=f(ctl.Kc), ff=f(ctl.Vf_ff), vmin=f(ctl.Vf_min), emin=f(ctl.e_min) * cu,
                                 vsat=f(ctl.V_sat)))
        self.Ts = p.Ts
        self.paper_load = p.wheel_load == "paper"
        self.vs = smoothing
        self.c_hump = [self.hump(0), self.hump(1)]
        self.quant = quantization
        self.nfev = 0
        self.S00, self.S01, self.S11 = float(self.S0 @ self.S0), float(self.S0 @ self.S1), float(self.S1 @ self.S1)

    def hump(self, j):
        """The hump height c: max over s of VfK tanh s + c f(s) + (B/A) v_s s equals VfS, found
        here independently (bounded scalar maximisation and bisection in c, not Newton)."""
        from scipy.optimize import brentq, minimize_scalar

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

    def rhs(self, t, y, V):
        self.nfev += 1
        n = self.n
        th_w, th_a = float(y[0]), float(y[1])
        phi, thd_w, thd_a, phid = y[2 : 2 + n], float(y[2 + n]), float(y[3 + n]), y[4 + n :]
        a = th_w + self.vphi
        sa, ca = math.sin(a), math.cos(a)
        dp, dh, ddp, ddh = -self.R - self.e * sa, self.e * ca, -self.e * ca, -self.e * sa
        s, c = math.sin(th_a), math.cos(th_a)
        rho, L, g = self.rho, self.L, self.g
        Mt = self.M_b + rho * L
        a1 = rho * L**2 / 2
        iw, iwd = float(self.S0 @ phi), float(self.S0 @ phid)
        Asn, Acs = a1 * s + iw * c, a1 * c - iw * s
        p0, h0 = ddp * thd_w**2, ddh * thd_w**2
        k = n + 2
        # rows of F_a, F_r, Gamma_a over the unknowns x = [th_w_dd, th_a_dd, phi_dd]
        Fa = np.empty(k)
        Fa[0], Fa[1], Fa[2:] = Mt * dp, -Asn, -s * self.S0  # (11)
        Fr = np.empty(k)
        Fr[0], Fr[1], Fr[2:] = Mt * dh, Acs, c * self.S0  # (12), corrected sign
        Ga = np.empty(k)
        Ga[0], Ga[1], Ga[2:] = -Asn * dp + Acs * dh, rho * L**3 / 3, self.S1  # (13) - J_a th_dd, (36)
        Fa0 = Mt * p0 - Acs * thd_a**2 - 2 * iwd * thd_a * c
        Fr0 = Mt * h0 + g * Mt - Asn * thd_a**2 - 2 * iwd * thd_a * s
        Ga0 = g * a1 * c - Asn * p0 + Acs * h0
        if self.paper_load:
            Gw, Gw0 = -self.R / 4 * Fa, -self.R / 4 * Fa0
        else:
            Gw, Gw0 = (dp * Fa + dh * Fr) / 4, (dp * Fa0 + dh * Fr0) / 4
        Mm = np.empty((k, k))
        rhs = np.empty(k)
        for j, (G, G0, vel) in enumerate(((Gw, Gw0, thd_w), (Ga, Ga0, thd_a))):
            m = self.mot[j]
            Mm[j] = G / m["kt"]
            Mm[j, j] += m["c"] / m["A"]
            rhs[j] = V[j] - self.friction(m["c"] * vel, j) - G0 / m["kt"] - m["B"] * m["c"] * vel / m["A"]
        # (26): phi_dd + S1 th_a_dd + S0 (-s p_dd + c h_dd) = -w^2 phi - g c S0 - 2 zeta w phid
        Mm[2:, 2:] = np.eye(n)
        Mm[2:, 1] = self.S1
        Mm[2:, 0] = self.S0 * (-s * dp + c * dh)
        rhs[2:] = -self.omega**2 * phi - g * c * self.S0 - 2 * self.zeta * self.omega * phid - self.S0 * (-s * p0 + c * h0)
        x = np.linalg.solve(Mm, rhs)
        return np.concatenate([y[k:], x])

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

    def command(self, j, ref, theta):
        m = self.mot[j]
        counts = theta / m["rpc"]
        meas = (np.round(counts) if self.quant else counts) * m["rpc"] * m["c"]
        e = ref * m["c"] - meas
        u = 0.0 if abs(e) <= m["emin"] else np.sign(e) * max(m["Kc"] * abs(e) + m["ff"], m["vmin"])
        return float(np.clip(u, -m["vsat"], m["vsat"]))

    def simulate(self, ref_t, ref_w, ref_a, method="DOP853", rtol=1e-9, atol=1e-12, fast=False, dense=False):
        """Closed loop at the ticks; with `dense`, also ``out["dense"]``: a list of
        (t0, solve_ivp dense solution over [0, Ts], V) per tick."""
        n = self.n
        dense_out = []
        phi0 = -self.g * np.cos(ref_a[0]) * self.S0 / self.omega**2
        y = np.concatenate([[ref_w[0], ref_a[0]], phi0, np.zeros(n + 2)])
        bufs = [[0.0] * self.mot[0]["delay"], [0.0] * self.mot[1]["delay"]]
        out = []
        for k in range(len(ref_t)):
            V = []
            for j in range(2):
                u = self.command(j, (ref_w, ref_a)[j][k], y[j])
                if bufs[j]:
                    bufs[j].append(u)
                    V.append(bufs[j].pop(0))
                else:
                    V.append(u)
            out.append(np.concatenate([y, V]))
            sol = solve_ivp(self.rhs_fast if fast else self.rhs, (0.0, self.Ts), y, method=method, rtol=rtol, atol=atol, args=(np.array(V),),
                            dense_output=dense)
            if dense:
                dense_out.append((ref_t[k], sol.sol, np.array(V)))
            y = sol.y[:, -1]
        out = np.array(out)
        phi = out[:, 2 : 2 + n]
        return dict(theta_w=out[:, 0], theta_a=out[:, 1], phi=phi, w_tip=phi @ self.psiL, gamma_c=-self.EI * (phi @ self.psidd0),
                    V_w=out[:, -2], V_a=out[:, -1], state=out[:, :-2], dense=dense_out)

    def base_moment(self, y, V):
        """The base moment by the moment balance of the rod, N m (MODEL.md section 2)."""
        n = self.n
        yd = self.rhs(0.0, y, V)
        th_w, th_a, thd_w = y[0], y[1], y[2 + n]
        thdd_w, thdd_a, phidd = yd[2 + n], yd[3 + n], yd[4 + n :]
        a = th_w + self.vphi
        p_dd = (-self.R - self.e * math.sin(a)) * thdd_w - self.e * math.cos(a) * thd_w**2
        h_dd = self.e * math.cos(a) * thdd_w - self.e * math.sin(a) * thd_w**2
        normal = -p_dd * math.sin(th_a) + (h_dd + self.g) * math.cos(th_a)
        return float(phidd @ self.S1) + self.rho * self.L**3 / 3 * thdd_a + self.rho * self.L**2 / 2 * normal

    def positions(self, y):
        """Platform (1)-(2) and tip (4)-(5), (31) positions in m: p_b, h_b, p_t, h_t."""
        th_w, th_a, phi = y[0], y[1], y[2 : 2 + self.n]
        p_b = -th_w * self.R + self.e * math.cos(th_w + self.vphi)
        h_b = self.R + self.e * math.sin(th_w + self.vphi)
        w = float(phi @ self.psiL)
        pa, ha = p_b + self.d * math.cos(self.alpha), h_b + self.d * math.sin(self.alpha)
        return p_b, h_b, pa + self.L * math.cos(th_a) - w * math.sin(th_a), ha + self.L * math.sin(th_a) + w * math.cos(th_a)
