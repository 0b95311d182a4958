"""An independent judge of the modal model: a finite-element Euler-Bernoulli cantilever.

Hermite cubic elements with consistent mass, clamped at x = 0, written from the textbook
(not from mrhs_jax), integrated in time by the Newmark average-acceleration scheme.
Equation (14) in the moving frame: rho w_tt + EI w'''' = -rho (x theta_dd - p_dd sin theta
+ (h_dd + g) cos theta).
"""

import numpy as np
import scipy.linalg as sla


class FEBeam:
    def __init__(self, EI, rho, L, n_el=16):
        self.EI, self.rho, self.L, self.n = EI, rho, L, n_el
        h = L / n_el
        self.h = h
        ke = EI / h**3 * np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                                   [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]])
        me = rho * h / 420 * np.array([[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                                       [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]])
        nd = 2 * (n_el + 1)
        K = np.zeros((nd, nd))
        M = np.zeros((nd, nd))
        # load vectors for a uniform load (per unit q) and a load linear in x (q = x)
        f1 = np.zeros(nd)
        fx = np.zeros(nd)
        # moment vectors: int x N dx (for rho int x w_tt)
        mx = np.zeros(nd)
        xg, wg = np.polynomial.legendre.leggauss(6)
        for e in range(n_el):
            idx = slice(2 * e, 2 * e + 4)
            K[idx, idx] += ke
            M[idx, idx] += me
            for xi, w in zip(xg, wg):
                s = 0.5 * (xi + 1)
                N = np.array([1 - 3 * s**2 + 2 * s**3, h * (s - 2 * s**2 + s**3), 3 * s**2 - 2 * s**3, h * (-s**2 + s**3)])
                x = (e + s) * h
                f1[idx] += 0.5 * h * w * N
                fx[idx] += 0.5 * h * w * N * x
                mx[idx] += 0.5 * h * w * N * x
        free = slice(2, nd)  # clamp w(0) = w'(0) = 0
        self.K, self.M = K[free, free], M[free, free]
        self.f1, self.fx, self.mx = f1[free], fx[free], mx[free]

    def frequencies(self, k):
        w2 = sla.eigh(self.K, self.M, eigvals_only=True)
        return np.sqrt(w2[:k])

    def load(self, th, thdd, pdd, hdd, g):
        return -self.rho * (self.fx * thdd + self.f1 * (-pdd * np.sin(th) + (hdd + g) * np.cos(th)))

    def static(self, th, g):
        return np.linalg.solve(self.K, self.load(th, 0.0, 0.0, 0.0, g))

    def respond(self, ts, th, thdd, pdd, hdd, g, dt):
        """Newmark average acceleration on a fine grid; inputs linear between samples."""
        tf = np.arange(ts[0], ts[-1] + 0.5 * dt, dt)
        ins = [np.interp(tf, ts, v) for v in (th, thdd, pdd, hdd)]
        u = self.static(ins[0][0], g)
        v = np.zeros_like(u)
        a = np.linalg.solve(self.M, self.load(ins[0][0], ins[1][0], ins[2][0], ins[3][0], g) - self.K @ u)
        beta, gam = 0.25, 0.5
        lu = sla.lu_factor(self.M + beta * dt**2 * self.K)
        tip = [u[-2]]
        torque = [self._torque(a, ins, 0, g)]
        for k in range(1, tf.size):
            f = self.load(ins[0][k], ins[1][k], ins[2][k], ins[3][k], g)
            pred = u + dt * v + (0.5 - beta) * dt**2 * a
            a_new = sla.lu_solve(lu, f - self.K @ pred)
            u = pred + beta * dt**2 * a_new
            v = v + dt * ((1 - gam) * a + gam * a_new)
            a = a_new
            tip.append(u[-2])
            torque.append(self._torque(a, ins, k, g))
        tip, torque = np.array(tip), np.array(torque)
        return np.interp(ts, tf, tip), np.interp(ts, tf, torque)

    def _torque(self, a, ins, k, g):
        th, thdd, pdd, hdd = (v[k] for v in ins)
        L, rho = self.L, self.rho
        return rho * (self.mx @ a) + rho * L**3 / 3 * thdd + rho * L**2 / 2 * (-pdd * np.sin(th) + (hdd + g) * np.cos(th))
