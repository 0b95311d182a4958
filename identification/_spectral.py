"""The spectral start of the rod: EI from the first-mode line of a ring-down.

A time-domain fit of a ringing rod has a local minimum per slipped cycle of the ringing;
the frequency of the first mode, read from the spectrum of the FT sensor's Gamma_c in a
ring-down, puts EI on the right cycle before any time-domain step
(:func:`spectral_stiffness`, the :class:`~identification.SpectralStart` stage).
"""

from __future__ import annotations

import math

import numpy as np

import mrhs_jax as mj
from mrhs_jax._params import get_value, set_value

from ._data import K_FINE, _on_ticks
from ._progress import as_progress
from ._residuals import DEFAULT_SIM, SimOptions, simulate_log


def ring_frequency(t, x, band=(3.0, 60.0)) -> float:
    """The frequency (Hz) of the strongest spectral line of `x(t)` in `band`.

    Uniform samples; NaNs filled by linear interpolation; the slow part (a 0.2 s moving
    average) removed; Hann window, zero-padded FFT, parabolic interpolation of the log
    magnitude around the peak bin.
    """
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    ok = np.isfinite(x)
    if ok.sum() < 16:
        return math.nan
    x = np.interp(t, t[ok], x[ok])
    dt = float(np.median(np.diff(t)))
    k = max(1, int(round(0.2 / dt)))
    x = x - np.convolve(x, np.ones(k) / k, mode="same")
    x = x * np.hanning(x.size)
    nfft = 1 << int(math.ceil(math.log2(8 * x.size)))
    X = np.abs(np.fft.rfft(x, nfft))
    f = np.fft.rfftfreq(nfft, dt)
    sel = np.nonzero((f >= band[0]) & (f <= band[1]))[0]
    i = sel[np.argmax(X[sel])]
    if 0 < i < X.size - 1:
        a, b, c = np.log(X[i - 1 : i + 2] + 1e-300)
        den = a - 2 * b + c
        i = i + (0.5 * (a - c) / den if den < 0 else 0.0)
    return float(i * (f[1] - f[0]))


def ring_window(log, ticks, min_s: float = 0.6):
    """The ticks of the longest stretch, after some motion, over which both references are
    constant for at least `min_s` (a ring-down of the rod), as a slice; None if none."""
    ra = _on_ticks(log, "theta_a_ref", ticks)
    rw = _on_ticks(log, "theta_w_ref", ticks) if "theta_w_ref" in log.data else _on_ticks(log, "p_b_ref", ticks)
    still = (np.abs(np.diff(ra)) < 1e-12) & (np.abs(np.diff(rw)) < 1e-12)
    best, start = None, None
    for i, q in enumerate(np.append(still, False)):
        if q and start is None:
            start = i
        elif not q and start is not None:
            if start > 0 and (best is None or i - start > best[1] - best[0]):
                best = (start, i)
            start = None
    dt = float(np.median(np.diff(ticks)))
    if best is None or (best[1] - best[0]) * dt < min_s:
        return None
    return slice(best[0] + 1, best[1] + 1)


def spectral_stiffness(logs, params, options: SimOptions = DEFAULT_SIM, progress=None, iterations: int = 4, tol: float = 2e-3, min_rest_s: float = 0.6):
    """Start EI from the rod's ringing: match the model's FT-sensor spectral line to the logs'.

    A time-domain fit of a ringing rod has a local minimum per slipped cycle; the
    frequency of the first mode, read from the spectrum of Gamma_c, puts EI (for the
    current rho) where the phase is right before any time-domain step. The line is read on
    a ring-down (:func:`ring_window`: references at rest after a motion). The model's line
    is read from its own closed-loop run on the same samples, so the coupling with the
    motor and the platform, and most of the estimator's bias, cancel. Fixed point
    EI <- EI (f_log / f_model)^2, searched in a band of +-40% around the model's first
    modal frequency (so a controller line elsewhere is not taken), at most `iterations`
    times, until the relative change is below `tol`; the iterate whose model line is
    nearest the log's is kept.

    **Returns:** ``(params, info)``; params unchanged when no log has an FT channel.
    """
    logs = [lg for lg in logs if "gamma_c" in lg.data]
    if not logs:
        return params, {"used": False, "why": "no gamma_c channel"}
    f1 = float(mj.modes(params).omega[0]) / (2 * math.pi)
    band = (0.6 * f1, 1.4 * f1)
    f_log, use, windows = [], [], []
    for lg in logs:
        ticks = lg.ticks(params.Ts)
        win = ring_window(lg, ticks, min_rest_s)
        if win is None:
            continue
        t, y = lg.channel("gamma_c")
        ok = np.isfinite(y)
        yy = np.interp(ticks, t[ok], y[ok])
        f_log.append(ring_frequency(ticks[win], yy[win], band))
        use.append(lg)
        windows.append(win)
    if not use:
        return params, {"used": False, "why": f"no ring-down (references at rest for {min_rest_s:g} s after a motion) in the logs"}
    logs = use
    f_log = float(np.nanmean(f_log))
    p = params
    hist = []
    best = (math.inf, params)
    prog = as_progress(progress)
    for it in range(iterations):
        f_mod = []
        for lg, win in zip(logs, windows):
            prog.doing(f"  ring: closed-loop run {it + 1} of the model on {lg.path}")
            sim, d = simulate_log(p, lg, options.with_(loop="closed"), channels=["gamma_c"])
            f_mod.append(ring_frequency(np.asarray(d.reference.t)[win], np.asarray(sim.gamma_c_balance)[::K_FINE][win], band))
        f_m = float(np.nanmean(f_mod))
        if not (math.isfinite(f_log) and math.isfinite(f_m)):
            return params, {"used": False, "why": "no spectral line found"}
        if abs(f_m / f_log - 1) < best[0]:
            best = (abs(f_m / f_log - 1), p)
        ratio = min(max(f_log / f_m, 0.7), 1.4)
        EI = float(get_value(p, "antenna.EI"))
        hist.append({"f_log_Hz": f_log, "f_model_Hz": f_m, "EI": EI})
        prog.line(f"  ring: log {f_log:.3f} Hz, model {f_m:.3f} Hz at EI {EI:.5g} N m^2")
        if abs(ratio - 1.0) < tol:
            break
        p = set_value(p, "antenna.EI", EI * ratio**2)
    return best[1], {"used": True, "history": hist}

