"""The rig's nuisance terms: what a lab's sensors add to the plant's signals, estimated per log.

A real rig records the plant through sensors with their own clocks and frames. Besides the
FT sensor's constant offset (always free, as before), a fit can absorb, per log:

======================  =====================================================  ==============
name                    measurement model (sim: the simulated signal)            unit
======================  =====================================================  ==============
``rig.ft_drift``        gamma_c = sim + c0 + c1 (t - t_mid) / (t_span / 2)       N m (c1)
``rig.ft_delay``        gamma_c(t) = sim(t - tau_f)                              s
``rig.mocap_delay``     p, h (t) = sim(t - tau_m), one delay for the four        s
``rig.mocap_offset``    p = sim_p + dx, h = sim_h + dz (the frame's origin)      m (dx, dz)
``rig.mocap_rotation``  (p, h) = R(psi) (sim_p, sim_h) (the frame's in-plane    rad
                        rotation, about the model's origin)
======================  =====================================================  ==============

A delay is positive when the stream is late against the encoders and references (its
sample stamped t shows the plant at t - tau); it is searched within +-:data:`MAX_DELAY`
(a grid at the simulation's fine step, then Gauss-Newton: sub-tick).

**How they enter the fit (variable projection).** The terms are not free parameters of
the optimiser: for each trial of the plant parameters, the residual function solves for
the terms of each log that minimise that log's weighted residuals (the linear ones exactly,
the delays and the rotation by :data:`INNER_STEPS` Gauss-Newton steps from the grid's
best delay), and returns the residuals at that solution. The derivative through the solve
is the projected Jacobian of Golub and Pereyra, so the plant parameters' covariance is the
marginal one (the terms' uncertainty included), and the optimiser's dimension does not grow
with the number of logs. A weak Gaussian prior (:data:`PRIOR`) keeps the inner solve
well posed on a log that does not bind a term (a platform that never moves says nothing of
the frame's rotation); a term whose standard error is more than half its prior's is
reported as not bounded by the data.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

MAX_DELAY = 0.1  # s: the delays' search range (+-)
INNER_STEPS = 4  # Gauss-Newton steps of the inner solve after the delay grid
# the prior's standard deviation per term (SI): wide against what a rig does, so that it
# only acts where the data are silent
PRIOR = {"ft_offset": 1.0, "ft_drift": 0.1, "ft_delay": 0.2, "mocap_delay": 0.2, "mocap_x": 1.0, "mocap_z": 1.0, "mocap_rotation": 0.5}
MOCAP = ("p_b", "h_b", "p_t", "h_t")
_PAIR = {"p_b": ("p_b", "h_b"), "h_b": ("p_b", "h_b"), "p_t": ("p_t", "h_t"), "h_t": ("p_t", "h_t")}
TERMS = ("ft_drift", "ft_delay", "mocap_delay", "mocap_offset", "mocap_rotation")
UNITS = {"ft_drift": "N m", "ft_delay": "s", "mocap_delay": "s", "mocap_x": "m", "mocap_z": "m", "mocap_rotation": "rad"}


@dataclasses.dataclass(frozen=True)
class RigModel:
    """Which nuisance terms of a rig the fit estimates per log (module docstring).

    Each field names a term (``rig.<field>``); True: estimated; `from_registration`: the
    terms the motion capture's registration finds are added before the fit (the
    default's; a model built by name, :meth:`parse`, is kept as named). :meth:`default` is the
    fit's default, :meth:`none` today's plain model (the FT offset alone), :meth:`all`
    every term; :meth:`parse` reads the CLI's ``--rig`` list. Hashable: part of the
    compiled residuals' key (a log prepared with another rig model compiles its own).
    """

    ft_drift: bool = False
    ft_delay: bool = False
    mocap_delay: bool = False
    mocap_offset: bool = False
    mocap_rotation: bool = False
    # the terms the motion capture's registration finds are added before the fit (the
    # default's: identification/_registration.py); not part of the compiled key, which
    # depends only on the terms estimated
    from_registration: bool = dataclasses.field(default=False, compare=False)

    @classmethod
    def none(cls) -> "RigModel":
        return cls()

    @classmethod
    def all(cls) -> "RigModel":
        return cls(**{t: True for t in TERMS})

    @classmethod
    def default(cls) -> "RigModel":
        """The fit's default: the FT drift and delay and the motion capture's frame offset,
        and the motion capture's delay and rotation on a log whose registration finds them
        (`from_registration`; identification/_registration.py). The first three cost the
        plant's precision little on a clean log; the delay and the rotation cost it much
        (they trade against the motors' lag and the rod's geometry: docs/identification.md,
        "The rig's terms"), so they are estimated only where the data show them."""
        return cls(ft_drift=True, ft_delay=True, mocap_offset=True, from_registration=True)

    @classmethod
    def parse(cls, text: str) -> "RigModel":
        """A comma-separated list of terms (with or without the ``rig.`` prefix) and the
        sets ``default`` and ``all`` (their union: ``default,mocap_delay``, kept as named), or
        ``default`` alone (:meth:`default`, the registration's additions included) or ``none``
        alone; a ValueError names an unknown term or a term named twice."""
        names = [n.strip().removeprefix("rig.") for n in text.split(",") if n.strip()]
        if names == ["none"]:
            return cls.none()
        if names == ["default"]:
            return cls.default()  # with the registration's additions, as when --rig is not given
        sets = {"default": cls.default().terms, "all": TERMS}
        bad = [n for n in names if n not in TERMS and n not in sets]
        if bad or not names:
            raise ValueError(f"unknown rig term(s) {', '.join(map(repr, bad)) or '(none given)'}: the terms are "
                             f"{', '.join('rig.' + t for t in TERMS)}, or default, all (with terms: default,mocap_delay), or none alone")
        if len(set(names)) < len(names):
            raise ValueError(f"a rig term named twice in {text!r}")
        on = set()
        for n in names:
            on |= set(sets.get(n, (n,)))
        return cls(**{n: True for n in on})

    @property
    def terms(self) -> tuple[str, ...]:
        return tuple(t for t in TERMS if getattr(self, t))

    @property
    def ft_terms(self) -> bool:
        return self.ft_drift or self.ft_delay

    @property
    def mocap_terms(self) -> bool:
        return self.mocap_delay or self.mocap_offset or self.mocap_rotation

    def describe(self) -> str:
        return ", ".join("rig." + t for t in self.terms) or "none (the FT offset alone)"

    def n_terms(self, channels) -> int:
        """The number of values this model estimates on a log with `channels` (the FT
        offset included: the degrees of freedom it takes)."""
        n = 0
        if "gamma_c" in channels:
            n += 1 + self.ft_drift + self.ft_delay
        if any(c in channels for c in MOCAP):
            n += self.mocap_delay + 2 * self.mocap_offset + self.mocap_rotation
        return n


NO_RIG = RigModel()


# --------------------------------------------------------------------------------------
# the inner solve (traced inside the residual programs)
# --------------------------------------------------------------------------------------

def _at(x, pos):
    """`x` (the fine grid) linearly interpolated at fractional indices `pos` (clipped)."""
    pos = jnp.clip(pos, 0.0, x.shape[0] - 1.000001)
    i0 = jnp.floor(pos).astype(jnp.int32)
    w = pos - i0
    return (1 - w) * x[i0] + w * x[i0 + 1]


def _pos(ch):
    return ch.i0 + ch.w


def _ft_model(n, x, ch, h, rig: RigModel):
    """Predicted gamma_c at the samples for the terms n = (offset, drift, delay)."""
    pos = _pos(ch)
    if rig.ft_delay:
        pred = _at(x, pos - n[2] / h)
    else:
        pred = (1 - ch.w) * x[ch.i0] + ch.w * x[ch.i0 + 1]
    return pred + n[0] + (n[1] * _unit_time(ch) if rig.ft_drift else 0.0)


def _unit_time(ch):
    """The samples' time scaled to [-1, 1] over the channel's own samples."""
    pos = _pos(ch)
    m = ch.mask > 0
    lo = jnp.min(jnp.where(m, pos, jnp.inf))
    hi = jnp.max(jnp.where(m, pos, -jnp.inf))
    return (2 * pos - lo - hi) / jnp.maximum(hi - lo, 1.0)


def _gauss_newton(resid, n0, prior, steps):
    """`steps` Gauss-Newton steps on ``|resid(n)|^2 + |n / prior|^2`` from `n0` (small n: the
    Jacobian by forward mode, one tangent per term)."""
    inv = 1.0 / prior

    def step(n, _):
        r = resid(n)
        J = jax.jacfwd(resid)(n)
        A = J.T @ J + jnp.diag(inv**2)
        g = J.T @ r + inv**2 * n
        return n - jnp.linalg.solve(A, g), None

    n, _ = jax.lax.scan(step, n0, None, length=steps)
    return n


def _delay_grid(h):
    k = int(np.ceil(MAX_DELAY / h))
    return jnp.arange(-k, k + 1) * h


def ft_solve(x, ch, h, rig: RigModel):
    """The FT terms (offset, drift, delay) that best fit channel `ch` to the simulated
    torque `x` (fine grid, step `h` s): the delay from a grid over +-MAX_DELAY (offset and
    drift eliminated at each point), then Gauss-Newton on all three."""
    sig = ch.sigma
    resid = lambda n: (_ft_model(n, x, ch, h, rig) - ch.y) * ch.mask / sig  # noqa: E731
    prior = jnp.array([PRIOR["ft_offset"], PRIOR["ft_drift"], PRIOR["ft_delay"]])
    n0 = jnp.zeros(3)
    if rig.ft_delay:
        grid = _delay_grid(h)

        def cost(tau):
            r = resid(jnp.array([0.0, 0.0, tau]))
            B = jnp.stack([ch.mask, _unit_time(ch) * ch.mask], axis=1) / sig
            coef = jnp.linalg.lstsq(B, -r)[0]
            e = r + B @ coef
            return e @ e

        tau0 = jax.lax.stop_gradient(grid[jnp.argmin(jax.vmap(cost)(grid))])
        n0 = n0.at[2].set(tau0)
    return _gauss_newton(resid, n0, prior, INNER_STEPS if rig.ft_delay else 1), resid


def _mocap_model(n, sim, channels, h, rig: RigModel):
    """Predicted motion-capture channels for the terms n = (delay, dx, dz, rotation)."""
    out = {}
    c, s = jnp.cos(n[3]), jnp.sin(n[3])
    for name, ch in channels.items():
        pos = _pos(ch) - (n[0] / h if rig.mocap_delay else 0.0)
        pn, hn = _PAIR[name]
        if rig.mocap_delay or rig.mocap_rotation:
            p, z = _at(getattr(sim, pn), pos), _at(getattr(sim, hn), pos)
        else:
            x = getattr(sim, name)
            p = z = (1 - ch.w) * x[ch.i0] + ch.w * x[ch.i0 + 1]
        if rig.mocap_rotation:
            v = c * p - s * z if name.startswith("p") else s * p + c * z
        else:
            v = p if name.startswith("p") else z
        if rig.mocap_offset:
            v = v + (n[1] if name.startswith("p") else n[2])
        out[name] = v
    return out


def mocap_solve(sim, channels, h, rig: RigModel):
    """The motion capture's terms (delay, dx, dz, rotation) that best fit its `channels`."""
    names = sorted(channels)

    def resid(n):
        pred = _mocap_model(n, sim, channels, h, rig)
        return jnp.concatenate([(pred[c] - channels[c].y) * channels[c].mask / channels[c].sigma for c in names])

    prior = jnp.array([PRIOR["mocap_delay"], PRIOR["mocap_x"], PRIOR["mocap_z"], PRIOR["mocap_rotation"]])
    n0 = jnp.zeros(4)
    if rig.mocap_delay:
        grid = _delay_grid(h)

        def cost(tau):
            e = 0.0
            for c in names:
                ch = channels[c]
                pred = _at(getattr(sim, c), _pos(ch) - tau / h)
                r = (pred - ch.y) * ch.mask
                if rig.mocap_offset:
                    r = (r - jnp.sum(r) / jnp.maximum(jnp.sum(ch.mask), 1.0)) * ch.mask
                e = e + jnp.sum((r / ch.sigma) ** 2)
            return e

        tau0 = jax.lax.stop_gradient(grid[jnp.argmin(jax.vmap(cost)(grid))])
        n0 = n0.at[0].set(tau0)
    steps = INNER_STEPS if (rig.mocap_delay or rig.mocap_rotation) else 1
    return _gauss_newton(resid, n0, prior, steps), resid, names


def weigh_with_rig(sim, channels, rig: RigModel, h):
    """The weighted residuals per channel with the rig's terms solved for (module
    docstring), and the terms: ``(residuals, {"ft": n_ft or None, "mocap": n_m or None})``."""
    out, terms = {}, {"ft": None, "mocap": None}
    if "gamma_c" in channels and rig.ft_terms:
        n, resid = ft_solve(sim.gamma_c_balance, channels["gamma_c"], h, rig)
        out["gamma_c"] = resid(n)
        terms["ft"] = n
    moc = {c: channels[c] for c in MOCAP if c in channels}
    if moc and rig.mocap_terms:
        n, resid, names = mocap_solve(sim, moc, h, rig)
        r = resid(n)
        k = 0
        for c in names:
            m = int(moc[c].y.shape[0])
            out[c] = r[k:k + m]
            k += m
        terms["mocap"] = n
    return out, terms


def term_values(rig: RigModel, terms) -> dict[str, float]:
    """The named terms' values (SI) from the inner solve's vectors (host floats)."""
    out = {}
    ft, moc = terms.get("ft"), terms.get("mocap")
    if ft is not None:
        if rig.ft_drift:
            out["ft_drift"] = 2.0 * float(ft[1])  # c1 spans half the log: the drift over the whole log
        if rig.ft_delay:
            out["ft_delay"] = float(ft[2])
    if moc is not None:
        if rig.mocap_delay:
            out["mocap_delay"] = float(moc[0])
        if rig.mocap_offset:
            out["mocap_x"], out["mocap_z"] = float(moc[1]), float(moc[2])
        if rig.mocap_rotation:
            out["mocap_rotation"] = float(moc[3])
    return out


def rig_solution(sim, channels, rig: RigModel, step):
    """The terms of one log and the Gauss-Newton information of the inner problem at them
    (J^T J of the weighted residuals, the prior left out): ``{"ft": (n, H) | None,
    "mocap": (n, H) | None}`` (traced; :func:`rig_report` reads them on the host)."""
    out = {"ft": None, "mocap": None}
    if "gamma_c" in channels and rig.ft_terms:
        n, resid = ft_solve(sim.gamma_c_balance, channels["gamma_c"], step, rig)
        J = jax.jacfwd(resid)(n)
        out["ft"] = (n, J.T @ J)
    moc = {c: channels[c] for c in MOCAP if c in channels}
    if moc and rig.mocap_terms:
        n, resid, _ = mocap_solve(sim, moc, step, rig)
        J = jax.jacfwd(resid)(n)
        out["mocap"] = (n, J.T @ J)
    return out


# the inner vectors' entries: (name, index, scale to the reported value)
_FT_ENTRIES = (("ft_offset", 0, 1.0, None), ("ft_drift", 1, 2.0, "ft_drift"), ("ft_delay", 2, 1.0, "ft_delay"))
_MOCAP_ENTRIES = (("mocap_delay", 0, 1.0, "mocap_delay"), ("mocap_x", 1, 1.0, "mocap_offset"), ("mocap_z", 2, 1.0, "mocap_offset"),
                  ("mocap_rotation", 3, 1.0, "mocap_rotation"))
UNITS["ft_offset"] = "N m"
PRIOR_OF = {"ft_offset": PRIOR["ft_offset"], "ft_drift": 2.0 * PRIOR["ft_drift"], "ft_delay": PRIOR["ft_delay"], "mocap_delay": PRIOR["mocap_delay"],
            "mocap_x": PRIOR["mocap_x"], "mocap_z": PRIOR["mocap_z"], "mocap_rotation": PRIOR["mocap_rotation"]}


def _entries(rig: RigModel, group: str):
    table = _FT_ENTRIES if group == "ft" else _MOCAP_ENTRIES
    return [(name, i, f) for name, i, f, flag in table if flag is None or getattr(rig, flag)]


def rig_report(rig: RigModel, solutions: list, path: str, s2: float, propagated: list | None = None) -> dict:
    """One log's terms as the report gives them: ``{"log", "model", "terms": {name:
    {"value", "stderr", "unit", "bounded"}}}``. `solutions`: :func:`rig_solution`'s at the
    estimates (host arrays); `s2`: the reduced chi-square the standard errors scale with
    (as the plant's); `propagated`: per group, the covariance the plant's uncertainty adds
    to the inner vector (``G Cov G^T``, G = d n / d z by finite differences) or None. A term
    whose standard error is above half its prior's width is not bounded by the data."""
    terms = {}
    for group in ("ft", "mocap"):
        sol = solutions.get(group)
        if sol is None:
            continue
        n, H = (np.asarray(a, dtype=float) for a in sol)
        idx = [i for _, i, _ in _entries(rig, group)]
        Hs = H[np.ix_(idx, idx)]
        try:
            cov = np.linalg.pinv(Hs, rcond=1e-12) * max(float(s2), 0.0)
        except np.linalg.LinAlgError:
            cov = np.full((len(idx), len(idx)), np.inf)
        extra = (propagated or {}).get(group)
        if extra is not None:
            cov = cov + np.asarray(extra)[np.ix_(idx, idx)]
        for k, (name, i, f) in enumerate(_entries(rig, group)):
            se = f * math.sqrt(max(cov[k, k], 0.0)) if np.isfinite(cov[k, k]) else math.inf
            bounded = bool(np.isfinite(se) and se < 0.5 * PRIOR_OF[name] and Hs[k, k] > 0)
            terms[name] = {"value": f * float(n[i]), "stderr": float(se) if bounded else math.inf, "unit": UNITS[name], "bounded": bounded}
    return {"log": path, "model": rig.describe(), "terms": terms}


def term_line(name: str, entry: dict) -> str:
    """``rig.mocap_delay = 20.03 +- 0.05 ms`` in the units a lab reads (ms, mm, deg, mN m)."""
    show = {"s": ("ms", 1e3), "m": ("mm", 1e3), "rad": ("deg", 180.0 / math.pi), "N m": ("mN m", 1e3)}
    u, f = show[entry["unit"]]
    v = entry["value"] * f
    if not entry["bounded"]:
        return f"rig.{name} = {v:.4g} {u} (not bounded by this log)"
    return f"rig.{name} = {v:.4g} +- {entry['stderr'] * f:.2g} {u}"
