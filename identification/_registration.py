"""The motion capture's clock and frame, registered against the encoders before the fit.

The platform's marker moves by the platform's kinematics, eq. (1)-(2) of the paper, from
the wheel's encoder alone: p_b = -theta_w R + e cos(theta_w + varphi), h_b = R + e sin(...).
No plant parameter enters, so the motion capture's delay tau (its clock against the
encoders'), its frame's offset (dx, dz) and in-plane rotation psi follow from the data alone,
by least squares of

    p_b^mocap(t) = cos psi P(t - tau) - sin psi H(t - tau) + dx,
    h_b^mocap(t) = sin psi P(t - tau) + cos psi H(t - tau) + dz,

(P, H) the kinematics of the encoder readings interpolated linearly between ticks, over the
samples where the wheel moves (at rest an encoder's quantisation error is a constant offset
for as long as it stays there; moving, it is close to white): a grid over the delay (1 ms
steps, +-100 ms), then Gauss-Newton on the four.

What it is used for: the fit's advice. A term that the fit's :class:`~identification.RigModel`
leaves out (by default the motion capture's delay and rotation: estimated with the plant they
cost its precision, docs/identification.md "The rig's terms") but the registration finds is
named in a warning with the option that adds it. Why not map the channels by it and fit as
if the rig had no effects: on the independent paper-like log (six noise seeds) its delay
came out 0.14-0.23 ms late with a standard error of 0.13 ms (the linear interpolation of a
1.2-degree encoder between ticks), and the antenna motor's time constant, 1/B = 5 ms, is
itself resolved only to about that, so the registration's own error would bias A and B by
several per cent.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

MAX_DELAY = 0.1  # s
MIN_TRAVEL = 0.005  # m: the platform must move at least this far for the frame to be registered
MOCAP = ("p_b", "h_b", "p_t", "h_t")


@dataclasses.dataclass(frozen=True)
class Registration:
    """The registration of one log: `delay` (s), `dx`, `dz` (m), `rotation` (rad), each with
    its standard error (`stderr`, same order), the RMS of the residuals (m) and the number
    of samples used; or `skipped` with the reason."""

    delay: float = 0.0
    dx: float = 0.0
    dz: float = 0.0
    rotation: float = 0.0
    stderr: tuple = (math.inf, math.inf, math.inf, math.inf)
    rms: float = math.nan
    samples: int = 0
    skipped: str = ""

    def report(self) -> dict:
        names = ("mocap_delay", "mocap_x", "mocap_z", "mocap_rotation")
        units = ("s", "m", "m", "rad")
        vals = (self.delay, self.dx, self.dz, self.rotation)
        return {n: {"value": float(v), "stderr": float(s), "unit": u, "bounded": bool(np.isfinite(s)), "by": "registration against the encoders"}
                for n, v, s, u in zip(names, vals, self.stderr, units)}


def _kinematics(params, th):
    pl = params.platform
    R, e, vphi = float(pl.R), float(pl.e), float(pl.varphi)
    return -th * R + e * np.cos(th + vphi), R + e * np.sin(th + vphi)


def register_mocap(log, params) -> Registration:
    """The :class:`Registration` of `log`'s motion capture against its wheel encoder (module
    docstring); skipped (with the reason) without ``p_b``, ``h_b`` or ``theta_w``, or where
    the platform moves less than :data:`MIN_TRAVEL`."""
    need = [c for c in ("p_b", "h_b", "theta_w") if c not in log.data]
    if need:
        return Registration(skipped=f"no {', '.join(need)} in the log")
    tw, thw = log.channel("theta_w")
    tb, pb = log.channel("p_b")
    th_, hb = log.channel("h_b")
    common = np.intersect1d(np.round(tb, 9), np.round(th_, 9))
    ib = np.searchsorted(np.round(tb, 9), common)
    ih = np.searchsorted(np.round(th_, 9), common)
    t, pm, hm = tb[ib], pb[ib], hb[ih]
    P, H = _kinematics(params, thw)
    if np.ptp(P) < MIN_TRAVEL:
        return Registration(skipped=f"the platform moves {np.ptp(P) * 1e3:.2g} mm (under {MIN_TRAVEL * 1e3:g} mm): the frame cannot be registered")
    # samples where the wheel moves: its encoder changed within a tick of the sample
    moving_tick = np.zeros(thw.size, bool)
    d = np.diff(thw) != 0
    moving_tick[:-1] |= d
    moving_tick[1:] |= d

    def at(tt):
        th = np.interp(tt, tw, thw)
        return _kinematics(params, th)

    def resid(n, tt, pmm, hmm):
        tau, dx, dz, psi = n
        Pq, Hq = at(tt - tau)
        c, s = math.cos(psi), math.sin(psi)
        return np.concatenate([c * Pq - s * Hq + dx - pmm, s * Pq + c * Hq + dz - hmm])

    for _ in range(2):  # the moving samples at the delay found (a late stream's motion is seen late)
        tau_guess = 0.0 if _ == 0 else n[0]
        mv = np.interp(t - tau_guess, tw, moving_tick.astype(float)) > 0.5
        mv &= (t - tau_guess >= tw[0]) & (t - tau_guess <= tw[-1])
        if mv.sum() < 20:
            return Registration(skipped=f"only {int(mv.sum())} motion-capture samples while the wheel moves")
        tt, pmm, hmm = t[mv], pm[mv], hm[mv]
        grid = np.arange(-MAX_DELAY, MAX_DELAY + 1e-12, 0.001)
        costs = []
        for tau in grid:
            r = resid((tau, 0.0, 0.0, 0.0), tt, pmm, hmm)
            k = tt.size
            r[:k] -= r[:k].mean()
            r[k:] -= r[k:].mean()
            costs.append(r @ r)
        n = np.array([grid[int(np.argmin(costs))], 0.0, 0.0, 0.0])
        r0 = resid(n, tt, pmm, hmm)
        n[1], n[2] = -r0[:tt.size].mean(), -r0[tt.size:].mean()
        for _k in range(8):
            r = resid(n, tt, pmm, hmm)
            J = np.empty((r.size, 4))
            for j, h in enumerate((1e-5, 1e-6, 1e-6, 1e-7)):
                e = np.zeros(4)
                e[j] = h
                J[:, j] = (resid(n + e, tt, pmm, hmm) - resid(n - e, tt, pmm, hmm)) / (2 * h)
            step = np.linalg.lstsq(J, -r, rcond=None)[0]
            n = n + step
            if np.all(np.abs(step) < np.array([1e-7, 1e-8, 1e-8, 1e-8])):
                break
    r = resid(n, tt, pmm, hmm)
    s2 = float(r @ r) / max(r.size - 4, 1)
    try:
        cov = np.linalg.inv(J.T @ J) * s2
        se = tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(cov))
    except np.linalg.LinAlgError:
        se = (math.inf,) * 4
    if abs(n[0]) >= MAX_DELAY:
        return Registration(skipped=f"the delay found ({n[0] * 1e3:.0f} ms) is at the edge of the search range +-{MAX_DELAY * 1e3:g} ms")
    return Registration(delay=float(n[0]), dx=float(n[1]), dz=float(n[2]), rotation=float(n[3]), stderr=se, rms=math.sqrt(s2),
                        samples=int(tt.size))


# what the registration must find before a term is added (or, with a rig model the user
# chose, named): beyond 3 standard errors and beyond what a fit without the term absorbs
# (a fraction of a millisecond of delay moves the antenna motor's A and B by about one
# standard error on the paper-like log: docs/identification.md, "The rig's terms")
DELAY_NOTICE = 0.5e-3  # s
ROTATION_NOTICE = 1.0e-3  # rad
OFFSET_NOTICE = 0.3e-3  # m


def registration_advice(log, params, rig) -> tuple[Registration, list[tuple[str, str]]]:
    """The registration of `log` and what it finds that `rig` (the fit's
    :class:`~identification.RigModel`) leaves out: ``(term, warning)`` pairs, each warning
    naming the option that adds the term."""
    reg = register_mocap(log, params)
    if reg.skipped:
        return reg, []
    out = []
    se = reg.stderr
    if not rig.mocap_delay and abs(reg.delay) > max(3 * se[0], DELAY_NOTICE):
        out.append(("mocap_delay", f"{log.path}: the motion capture looks {reg.delay * 1e3:+.2f} +- {se[0] * 1e3:.2f} ms late against the encoders (registration of "
                   "the platform's marker by its kinematics, eq. (1)-(2)); a delay trades against the motors' lag: fit with --rig default,mocap_delay (or --extend auto)"))
    if not rig.mocap_rotation and abs(reg.rotation) > max(3 * se[3], ROTATION_NOTICE):
        out.append(("mocap_rotation", f"{log.path}: the motion capture's frame looks rotated by {math.degrees(reg.rotation):+.3f} +- {math.degrees(se[3]):.3f} deg "
                   "against the model's (registration of the platform's marker): fit with --rig default,mocap_rotation (or --extend auto)"))
    if not rig.mocap_offset and max(abs(reg.dx) - 3 * se[1], abs(reg.dz) - 3 * se[2]) > OFFSET_NOTICE:
        out.append(("mocap_offset", f"{log.path}: the motion capture's frame looks offset by ({reg.dx * 1e3:+.2f}, {reg.dz * 1e3:+.2f}) mm from the model's "
                   "(registration of the platform's marker): fit with --rig default,mocap_offset (or --extend auto)"))
    return reg, out


__all__ = ["Registration", "register_mocap", "registration_advice"]
