"""The spectral start of the rod: EI from the FT sensor's spectrum.

A time-domain fit of a ringing rod has a local minimum per slipped cycle of the ringing;
the frequency of the first mode, read from the spectrum of the FT sensor's Gamma_c, puts
EI on the right cycle before any time-domain step (:func:`spectral_stiffness`, the
:class:`~identification.SpectralStart` stage): from the first-mode line of a ring-down
where the logs have one, else from the shape of the spectrum during the motion
(:func:`motion_stiffness`), which does not depend on the phase of the ringing either.
"""

from __future__ import annotations

import math

import numpy as np

import mrhs_jax as mj
from mrhs_jax import get_value, set_value

from ._data import K_FINE, _on_ticks, lacks_encoders, lacks_voltages
from ._progress import as_progress
from ._residuals import DEFAULT_SIM, SimOptions, observer_replay_loss, simulate_log


def spectrum(t, x):
    """``(f, |X(f)|)``: the magnitude spectrum of `x(t)` (Hz; uniform samples) without its slow part.

    NaNs filled by linear interpolation; the slow part (a 0.2 s moving average) removed;
    Hann window; FFT zero-padded to 8 times the length. ``(None, None)`` for fewer than 16
    finite samples.
    """
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    ok = np.isfinite(x)
    if ok.sum() < 16:
        return None, None
    x = np.interp(t, t[ok], x[ok])
    dt = float(np.median(np.diff(t)))
    k = max(1, int(round(0.2 / dt)))
    x = x - np.convolve(x, np.ones(k) / k, mode="same")
    x = x * np.hanning(x.size)
    nfft = 1 << int(math.ceil(math.log2(8 * x.size)))
    return np.fft.rfftfreq(nfft, dt), np.abs(np.fft.rfft(x, nfft))


def ring_frequency(t, x, band=(3.0, 60.0)) -> float:
    """The frequency (Hz) of the strongest spectral line of `x(t)` in `band`.

    The spectrum of :func:`spectrum`; parabolic interpolation of the log magnitude around
    the peak bin.
    """
    f, X = spectrum(t, x)
    if f is None:
        return math.nan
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


MIN_MOTION_S = 2.0  # s of FT samples that the motion method needs (10 cycles of a 5 Hz first mode)
COARSE_RATIOS = np.linspace(0.6, 1.4, 33)  # first-mode frequency / the start's, scanned by motion_stiffness
FINE_POINTS = 11  # the second scan: this many ratios across two steps of the first around its best
CYCLE_SPAN, CYCLE_STEP = 0.05, 0.0025  # the time-domain scan: ratios within +-5% of the spectrum's, 0.25% apart


def ft_span(log) -> float:
    """The time (s) from the first to the last finite sample of the log's ``gamma_c``."""
    t, y = log.channel("gamma_c")
    t = np.asarray(t)[np.isfinite(y)]
    return float(t[-1] - t[0]) if t.size else 0.0


def _band(params):
    f1 = float(mj.modes(params).omega[0]) / (2 * math.pi)
    return (0.6 * f1, 1.4 * f1)


def _shape(f, X, band):
    """The log magnitude in `band`, its mean removed (the spectrum's shape, not its level)."""
    sel = (f >= band[0]) & (f <= band[1])
    lx = np.log(X[sel] + 1e-300)
    return lx - lx.mean()


def _lowest(points) -> float:
    """The abscissa of the lowest of `points` ``[(x, y), ...]`` (x evenly spaced), refined by
    the parabola through it and its neighbours."""
    i = int(np.argmin([y for _, y in points]))
    x = points[i][0]
    if 0 < i < len(points) - 1:
        (a, fa), (b, fb), (c, fc) = points[i - 1 : i + 2]
        den = fa - 2 * fb + fc
        if den > 0:
            x = b + 0.5 * (b - a) * (fa - fc) / den
    return x


def motion_stiffness(logs, params, options: SimOptions = DEFAULT_SIM, progress=None, ratios=COARSE_RATIOS, fine_points: int = FINE_POINTS):
    """Start EI from the shape of the FT spectrum during the motion (logs without a ring-down).

    The rod rings while the platform and the antenna move too, but there the first-mode
    line shares the band with the motion's own content, so the strongest line is not the
    mode's (a line of the motion stays put while the model's mode moves with EI). The
    whole spectrum's shape is compared instead: for the first-mode frequency scaled by r
    (EI by r^2, rho held), the model's closed-loop run on each log's samples gives its
    Gamma_c spectrum, and the misfit is the mean squared difference of the log magnitudes
    in (0.6, 1.4) times the start's first-mode frequency, the means removed (the level is
    rho's and the sensor's, not the frequency's). r is scanned over `ratios`, then over
    `fine_points` ratios across two steps around the best, and a parabola through the
    best three of those gives r. The misfit of a magnitude spectrum does not depend on
    the phase of the ringing, so it has no minimum per slipped cycle; but it places the
    frequency only within a few percent, about one cycle over a 6 s log. The cycle is then
    chosen by the observer replay's time-domain loss over ratios within CYCLE_SPAN of it
    (its lowest point; see the code). Needs at least MIN_MOTION_S of FT samples per log used.

    **Returns:** ``(params, info)``; params unchanged when no log has enough FT samples.
    """
    logs = [lg for lg in logs if "gamma_c" in lg.data]
    band = _band(params)
    use = []
    for lg in logs:
        if ft_span(lg) < MIN_MOTION_S:
            continue
        ticks = lg.ticks(params.Ts)
        t, y = lg.channel("gamma_c")
        ok = np.isfinite(y)
        f, X = spectrum(ticks, np.interp(ticks, t[ok], y[ok]))
        use.append((lg, _shape(f, X, band)))
    if not use:
        return params, {"used": False, "why": f"no log with {MIN_MOTION_S:g} s of gamma_c samples"}
    prog = as_progress(progress)
    EI0 = float(get_value(params, "antenna.EI"))

    def misfit(r):
        p = set_value(params, "antenna.EI", EI0 * r * r)
        total = 0.0
        for lg, shape in use:
            prog.doing(f"  spectrum: closed-loop run of the model at {r:.4f} times the first-mode frequency on {lg.path}")
            sim, _ = simulate_log(p, lg, options.with_(loop="closed"), channels=["gamma_c"])
            f, X = spectrum(np.asarray(sim.t)[::K_FINE], np.asarray(sim.gamma_c_balance)[::K_FINE])
            total += float(np.mean((_shape(f, X, band) - shape) ** 2))
        return total / len(use)

    coarse = [(float(r), misfit(float(r))) for r in ratios]
    r0 = min(coarse, key=lambda z: z[1])[0]
    step = float(np.max(np.diff(np.asarray(ratios)))) if len(ratios) > 1 else 0.05
    prog.line(f"  spectrum: coarse scan of {len(coarse)} frequency ratios, best {r0:.4f} (misfit {min(z[1] for z in coarse):.4g})")
    fine = [(float(r), misfit(float(r))) for r in np.linspace(r0 - step, r0 + step, fine_points)]
    r = _lowest(fine)
    prog.line(f"  spectrum: first-mode frequency {r:.4f} times the start's")
    info = {"used": True, "method": "motion spectrum", "ratio_spectrum": r, "coarse": coarse, "fine": fine}
    # The spectrum's shape puts the frequency within a few per cent (docs/identification.md),
    # not within one cycle of the ringing over a log of several seconds. The cycle is
    # chosen in the time domain: the observer replay's loss (the replay corrected towards
    # the logged angles, which follows the logged motion even with the motors' parameters
    # off) over ratios within CYCLE_SPAN of it, CYCLE_STEP apart; its lowest point, refined
    # by a parabola. Needs the logged voltages on every tick and both encoders (the
    # observer replay's needs); else the spectrum's ratio stays.
    replayable = [lg for lg, _ in use if lacks_voltages(lg, params.Ts) is None and lacks_encoders(lg) is None]
    if replayable:
        grid = r + np.arange(-CYCLE_SPAN, CYCLE_SPAN + 0.5 * CYCLE_STEP, CYCLE_STEP)
        cyc = []
        for k, rr in enumerate(grid):
            prog.doing(f"  spectrum: observer replay at ratio {rr:.4f} ({k + 1} of {grid.size})")
            cyc.append((float(rr), observer_replay_loss(replayable, set_value(params, "antenna.EI", EI0 * rr * rr), options=options)))
        r = _lowest(cyc)
        info["cycle"] = cyc
        prog.line(f"  spectrum: the observer replay's lowest loss at ratio {r:.4f} (of {grid.size} within +-{CYCLE_SPAN:.0%})")
    p = set_value(params, "antenna.EI", EI0 * r * r)
    prog.line(f"  spectrum: first-mode frequency {r:.4f} times the start's: EI {EI0:.5g} -> {EI0 * r * r:.5g} N m^2")
    info["ratio"] = r
    return p, info


def spectral_stiffness(logs, params, options: SimOptions = DEFAULT_SIM, progress=None, iterations: int = 4, tol: float = 2e-3, min_rest_s: float = 0.6):
    """Start EI from the rod's ringing: match the model's FT-sensor spectral line to the logs'.

    A time-domain fit of a ringing rod has a local minimum per slipped cycle; the
    frequency of the first mode, read from the spectrum of Gamma_c, puts EI (for the
    current rho) where the phase is right before any time-domain step. The line is read on
    a ring-down (:func:`ring_window`: references at rest after a motion); when no log has
    one, :func:`motion_stiffness` matches the spectrum's shape during the motion instead
    (``info["method"]`` says which ran). The model's line
    is read from its own closed-loop run on the same samples, so the coupling with the
    motor and the platform, and most of the estimator's bias, cancel. Fixed point
    EI <- EI (f_log / f_model)^2, searched in a band of +-40% around the model's first
    modal frequency (so a controller line elsewhere is not taken), at most `iterations`
    times, until the relative change is below `tol`; the iterate whose model line is
    nearest the log's is kept.

    **Returns:** ``(params, info)``; params unchanged when no log has an FT channel (or,
    without a ring-down, MIN_MOTION_S of its samples).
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
        # no ring-down: the shape of the spectrum during the motion
        return motion_stiffness(logs, params, options, progress)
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
            sim, _ = simulate_log(p, lg, options.with_(loop="closed"), channels=["gamma_c"])
            f_mod.append(ring_frequency(np.asarray(sim.t)[::K_FINE][win], np.asarray(sim.gamma_c_balance)[::K_FINE][win], band))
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
    return best[1], {"used": True, "method": "ring-down line", "history": hist}

