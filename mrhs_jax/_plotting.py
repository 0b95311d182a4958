"""Figures in the layout of the paper's Figures 3-6 (matplotlib, optional dependency)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._errors import MissingDependencyError


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise MissingDependencyError("plots need matplotlib: pip install 'mrhs-jax[plot]'") from exc
    return plt


def save_figure(fig, path, dpi=100) -> Path:
    """Lay out, save and close a figure; returns the path."""
    plt = _plt()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def spectrum(t, x):
    """One-sided amplitude spectrum of x (mean removed, Hann window): (f in Hz, |X|)."""
    t = np.asarray(t)
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x)
    t, x = t[ok], x[ok]
    dt = float(np.median(np.diff(t)))
    w = np.hanning(x.size)
    X = np.fft.rfft((x - x.mean()) * w)
    f = np.fft.rfftfreq(x.size, dt)
    return f, 2.0 * np.abs(X) / w.sum()


def plot_simulation(sim, path, measured: dict | None = None, title: str = "") -> Path:
    """Save a 2x3 figure: p_b and h_b (Fig. 3), theta_a (Fig. 4), Gamma_c and its
    spectrum (Fig. 5), p_t and h_t (Fig. 6). `measured` maps channel names to
    ``(t, values)`` in SI units to overlay a log (dots)."""
    plt = _plt()
    fig, ax = plt.subplots(2, 3, figsize=(15, 7.5))
    t = np.asarray(sim.t)
    meas = measured or {}

    def panel(a, name, scale, unit, label, ref=None):
        a.plot(t, np.asarray(getattr(sim, name)) * scale, lw=1.2, label="simulation")
        if ref is not None:
            a.plot(t, np.asarray(ref) * scale, "k--", lw=0.8, label="reference")
        if name in meas:
            tm, xm = meas[name]
            a.plot(tm, np.asarray(xm) * scale, ".", ms=1.5, alpha=0.6, label="measured")
        a.set_ylabel(f"{label} [{unit}]")
        a.set_xlabel("t [s]")
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")

    panel(ax[0, 0], "p_b", 1e3, "mm", "p_b", sim.p_b_ref)
    panel(ax[1, 0], "h_b", 1e3, "mm", "h_b")
    panel(ax[0, 1], "theta_a", 180 / np.pi, "deg", "theta_a", sim.theta_a_ref)
    panel(ax[1, 1], "gamma_c_balance", 1e3, "mN m", "Gamma_c")
    ax[1, 1].plot(t, np.asarray(sim.gamma_c) * 1e3, lw=0.6, alpha=0.7, label="eq. (30) as printed")
    ax[1, 1].legend(fontsize=7, loc="lower left")
    panel(ax[0, 2], "p_t", 1e3, "mm", "p_t")
    panel(ax[1, 2], "h_t", 1e3, "mm", "h_t")
    # spectrum inset for Gamma_c (Fig. 5)
    ins = ax[1, 1].inset_axes([0.58, 0.58, 0.4, 0.38])
    f, X = spectrum(t, sim.gamma_c_balance)
    ins.semilogy(f, X * 1e3, lw=0.8, label="sim")
    if "gamma_c_balance" in meas:
        fm, Xm = spectrum(*meas["gamma_c_balance"])
        ins.semilogy(fm, Xm * 1e3, lw=0.8, label="meas")
    ins.set_xlim(0, 25)
    ins.set_xlabel("f [Hz]", fontsize=7)
    ins.tick_params(labelsize=6)
    ins.set_title("|FFT| [mN m]", fontsize=7)
    fig.suptitle(title or f"MRHS closed loop ({sim.friction} friction)")
    return save_figure(fig, path, dpi=110)
