"""Fitting the plant to logs by gradients of the residuals through the simulator.

The loss (docs/identification.md) is the maximum-likelihood weighted least squares

    L(theta) = 1/2 sum_logs sum_channels sum_samples ((sim_c(t_i; theta) - meas_c(t_i)) / sigma_c)^2,

with sigma_c the channel's noise level (:data:`DEFAULT_SIGMA`, overridable per fit):
the encoder quantisation count/sqrt(12), the FT sensor noise, the motion-capture noise.
Per channel it is N_c RMSE_c^2 / sigma_c^2, so the paper's metric (per-channel RMSE)
enters scaled by the sensor's own accuracy. The FT sensor's constant offset is a free
constant per log, eliminated in closed form (the residual's mean is removed).

Free parameters are chosen by name; the optimiser works on unconstrained z with
theta = theta_0 exp(z) for the positive parameters (so it never leaves physics) and a
logistic map on bounded ones. Optimisers: optimistix Levenberg-Marquardt on the residual
vector (Jacobians by forward-mode differentiation through diffrax), or an optax
first-order method (Adam) on the scalar loss (reverse mode).

The simulation that is fitted: ``loop="replay"`` (default when the log holds the applied
voltages) drives the plant with the recorded voltages, so the fit does not depend on
the encoder count flips of a simulated controller; ``loop="closed"`` runs the
controllers from the logged references. Smooth friction (gradients), initial state at
rest on the first encoder readings with the rod in static equilibrium.
"""

from __future__ import annotations

import dataclasses
import math
import time

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

import mrhs_jax as mj
from mrhs_jax import MRHSError
from mrhs_jax._params import SPEC, VIRTUAL, get_value, resolve_name, set_value, unit_of

from ._lm import levenberg_marquardt
from ._log import MEASURED, ExperimentLog, LogError

DEFAULT_FREE = (
    "antenna.EI", "antenna.rho",
    "wheel_motor.A", "wheel_motor.B", "wheel_motor.VfS", "wheel_motor.VfK",
    "antenna_motor.A", "antenna_motor.B", "antenna_motor.VfS",
)


def default_sigma(params) -> dict[str, float]:
    """Noise level per channel (SI): encoders count/sqrt(12); FT 0.1 mN m; motion capture 0.2 mm."""
    return {
        "theta_w": float(params.wheel_motor.rad_per_count) / math.sqrt(12.0),
        "theta_a": float(params.antenna_motor.rad_per_count) / math.sqrt(12.0),
        "gamma_c": 1.0e-4,
        "p_b": 2.0e-4, "h_b": 2.0e-4, "p_t": 2.0e-4, "h_t": 2.0e-4,
    }


def default_channels(log: ExperimentLog) -> list[str]:
    """The channels fitted unless named: every measured channel, except an encoder whose
    motion the motion capture also records (theta_w when p_b is logged, theta_a when p_t
    or h_t is). An encoder's quantisation error is not white noise: while a shaft is at
    rest it is a constant offset of up to half a count for as long as it stays there, and
    weighting it as count/sqrt(12) white noise biased the wheel's A and B by 1.4% on the
    shipped log (0.4% without the encoders; docs/identification in the README)."""
    chans = [c for c in MEASURED if c in log.data]
    if "p_b" in log.data:
        chans = [c for c in chans if c != "theta_w"]
    if "p_t" in log.data or "h_t" in log.data:
        chans = [c for c in chans if c != "theta_a"]
    return chans


# report units: the paper's (mm, degrees, N m)
REPORT_UNITS = {"theta_w": ("deg", 180 / math.pi), "theta_a": ("deg", 180 / math.pi), "gamma_c": ("N m", 1.0),
                "p_b": ("mm", 1e3), "h_b": ("mm", 1e3), "p_t": ("mm", 1e3), "h_t": ("mm", 1e3)}


class FitError(MRHSError, ValueError):
    """A fit cannot run as asked (unknown or inseparable parameters, logs lacking what a stage needs)."""


# --------------------------------------------------------------------------------------
# Data prepared for JAX
# --------------------------------------------------------------------------------------


class _Channel(eqx.Module):
    i0: jax.Array  # index into the fine simulation grid
    w: jax.Array  # linear-interpolation weight
    y: jax.Array  # measured values (0 where missing)
    mask: jax.Array  # 1 where present
    sigma: float = eqx.field(static=True)
    offset_free: bool = eqx.field(static=True)


class _LogData(eqx.Module):
    reference: mj.Reference
    voltages: jax.Array | None
    meas: jax.Array | None  # encoder angles on the ticks (rad), for the corrected replay
    fb_gain: jax.Array | None  # factor on the controllers' gains: 0 = plain replay (same compiled code)
    control: tuple  # (wheel, antenna) Control of this experiment: the log's "# control:" line over the parameters'
    q0: jax.Array
    channels: dict
    n_samples: int = eqx.field(static=True)


K_FINE = 4  # simulation samples per control period for channels off the tick grid


def prepare(log: ExperimentLog, params, *, channels=None, sigma=None, loop: str = "auto", feedback_gain: float = 1.0) -> _LogData:
    """Turn a log into fixed-shape arrays for the residuals.

    The controller constants are the experiment's: a ``# control: {json}`` metadata line
    (names and values as :func:`mrhs_jax.with_control` takes them) sets them for this
    log; the others are those of `params`.
    """
    Ts = params.Ts
    params = log_control(log, params)
    ticks = log.ticks(Ts)
    th_a_ref = log.channel("theta_a_ref")[1]
    if "theta_w_ref" in log.data:
        ref = mj.reference_from_arrays(params, ticks, theta_a=th_a_ref, theta_w=log.channel("theta_w_ref")[1], check=False)
    elif "p_b_ref" in log.data:
        ref = mj.reference_from_arrays(params, ticks, theta_a=th_a_ref, p_b=log.channel("p_b_ref")[1], check=False)
    else:
        raise LogError(f"{log.path}: the log needs theta_w_ref or p_b_ref (the platform reference)")
    has_v = all(n in log.data and np.all(np.isfinite(_on_ticks(log, n, ticks))) for n in ("V_w", "V_a"))
    if loop == "auto":
        loop = "closed"
    meas = fb_gain = None
    if loop in ("replay", "feedback"):
        if not has_v:
            raise LogError(f"{log.path}: loop '{loop}' needs the applied voltages V_w and V_a on every tick")
        V = jnp.stack([jnp.asarray(_on_ticks(log, "V_w", ticks)), jnp.asarray(_on_ticks(log, "V_a", ticks))], axis=1)
        has_enc = all(n in log.data for n in ("theta_w", "theta_a"))
        if loop == "feedback" and not has_enc:
            raise LogError(f"{log.path}: loop 'feedback' needs the encoder channels theta_w and theta_a")
        if has_enc:
            # the plain replay carries them too, with gain 0: one compiled residual for both
            cols = []
            for n in ("theta_w", "theta_a"):
                x = _on_ticks(log, n, ticks)
                ok = np.isfinite(x)
                cols.append(np.interp(ticks, ticks[ok], x[ok]))
            meas = jnp.asarray(np.stack(cols, axis=1))
            fb_gain = jnp.asarray(feedback_gain if loop == "feedback" else 0.0)
    elif loop == "closed":
        V = None
    else:
        raise FitError(f"loop must be 'auto', 'replay', 'feedback' or 'closed', got {loop!r}")
    # initial state: first encoder readings (else the references), at rest, rod in equilibrium
    th_w0 = _first(log, "theta_w", float(ref.theta_w[0]))
    th_a0 = _first(log, "theta_a", float(ref.theta_a[0]))
    m = mj.modes(params)
    phi0 = mj.static_modal_state(params, th_a0, m)
    q0 = jnp.concatenate([jnp.array([th_w0, th_a0]), phi0])
    sig = {**default_sigma(params), **(sigma or {})}
    use = [c for c in (channels or default_channels(log)) if c in log.data]
    if not use:
        raise LogError(f"{log.path}: none of the channels {', '.join(channels or MEASURED)} is in the log")
    tf = ticks[0] + Ts / K_FINE * np.arange(ticks.size * K_FINE)
    chans = {}
    total = 0
    for c in use:
        t, y = log.channel(c)
        keep = (t >= tf[0]) & (t <= tf[-1])
        t, y = t[keep], y[keep]
        if t.size == 0:
            continue
        pos = (t - tf[0]) / (Ts / K_FINE)
        i0 = np.clip(np.floor(pos).astype(int), 0, tf.size - 2)
        w = pos - i0
        chans[c] = _Channel(i0=jnp.asarray(i0), w=jnp.asarray(w), y=jnp.asarray(y), mask=jnp.ones(t.size), sigma=float(sig[c]),
                            offset_free=(c == "gamma_c"))
        total += t.size
    return _LogData(reference=ref, voltages=V, meas=meas, fb_gain=fb_gain, control=(params.wheel_control, params.antenna_control), q0=q0,
                    channels=chans, n_samples=total)


class _Stacked(eqx.Module):
    """Several logs' data padded to one shape and stacked on a leading axis: the residuals
    run one compiled simulation over them in turn (``jax.lax.map``), so that a fit of
    several logs compiles the simulation once. Measured (two 10 s logs, exact friction,
    residuals and Jacobian): 14.1 s to compile against 22.3 s for one simulation per log,
    1.42 against 1.23 s to run; ``jax.vmap`` over the logs compiled no faster (29.9 s)
    and ran slower (1.58 s): its batched event loops run every member's branches."""

    d: _LogData
    n_logs: int = eqx.field(static=True)
    n_samples: int = eqx.field(static=True)


def _pad(a, n, mode):
    a = jnp.asarray(a)
    k = n - a.shape[0]
    if k == 0:
        return a
    tail = jnp.broadcast_to(a[-1:], (k,) + a.shape[1:]) if mode == "edge" else jnp.zeros((k,) + a.shape[1:], a.dtype)
    return jnp.concatenate([a, tail])


def stack_data(data):
    """One :class:`_Stacked` for several prepared logs of one kind (same channels, loop
    and voltages), else the tuple unchanged. Shorter logs are padded: references and
    measured angles held at their last value, voltages zero, samples masked out (their
    residuals are exactly zero and do not count in the degrees of freedom)."""
    data = tuple(data)
    if len(data) < 2:
        return data
    d0 = data[0]
    same = all(set(d.channels) == set(d0.channels) and (d.voltages is None) == (d0.voltages is None) and (d.meas is None) == (d0.meas is None)
               and (d.fb_gain is None) == (d0.fb_gain is None) and d.q0.shape == d0.q0.shape
               and all(d.channels[c].sigma == d0.channels[c].sigma and d.channels[c].offset_free == d0.channels[c].offset_free for c in d0.channels)
               for d in data)
    if not same:
        return data
    K = max(int(d.reference.t.shape[0]) for d in data)
    Ts = float(d0.reference.t[1] - d0.reference.t[0])

    def pad_ref(r):
        k = K - int(r.t.shape[0])
        t = jnp.concatenate([r.t, r.t[-1] + Ts * jnp.arange(1, k + 1)]) if k else r.t
        return mj.Reference(t=t, p_b=_pad(r.p_b, K, "edge"), theta_w=_pad(r.theta_w, K, "edge"), theta_a=_pad(r.theta_a, K, "edge"))

    padded = []
    for d in data:
        chans = {}
        for c, ch in d.channels.items():
            n = max(int(e.channels[c].y.shape[0]) for e in data)
            chans[c] = _Channel(i0=_pad(ch.i0, n, "zero"), w=_pad(ch.w, n, "zero"), y=_pad(ch.y, n, "zero"), mask=_pad(ch.mask, n, "zero"),
                                sigma=ch.sigma, offset_free=ch.offset_free)
        padded.append(_LogData(reference=pad_ref(d.reference), voltages=None if d.voltages is None else _pad(d.voltages, K, "zero"),
                               meas=None if d.meas is None else _pad(d.meas, K, "edge"), fb_gain=d.fb_gain, control=d.control, q0=d.q0,
                               channels=chans, n_samples=0))
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *padded)
    return _Stacked(d=stacked, n_logs=len(data), n_samples=sum(d.n_samples for d in data))


def _n_samples(data) -> int:
    """The number of residuals that count (padding excluded)."""
    return data.n_samples if isinstance(data, _Stacked) else sum(d.n_samples for d in data)


def prepare_all(logs, params, **kw):
    """:func:`prepare` for every log, stacked (:func:`stack_data`) where they allow."""
    return stack_data(prepare(lg, params, **kw) for lg in logs)


def log_control(log: ExperimentLog, params):
    """`params` with the controller constants of the log's ``# control:`` line, if any."""
    raw = log.meta.get("control")
    if not raw:
        return params
    import json

    where = f"{log.path}: metadata '# control:'"
    try:
        ov = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise LogError(f"{where}: not valid JSON ({exc}); write e.g. # control: {{\"wheel_control.Vf_min\": 0}}") from None
    try:
        return mj.with_control(params, ov, where=where)
    except mj.ParameterError as exc:
        raise LogError(str(exc)) from None


def _on_ticks(log, name, ticks):
    t, x = log.channel(name)
    out = np.full(ticks.size, np.nan)
    idx = np.searchsorted(np.round(t, 9), np.round(ticks, 9))
    idx = np.clip(idx, 0, t.size - 1)
    ok = np.abs(t[idx] - ticks) < 1e-9 if t.size else np.zeros(ticks.size, bool)
    out[ok] = x[idx[ok]]
    return out


def _first(log, name, default):
    if name not in log.data:
        return default
    t, x = log.channel(name)
    return float(x[0]) if x.size else default


# --------------------------------------------------------------------------------------
# Parameter transforms
# --------------------------------------------------------------------------------------


SEARCH_FACTOR = 4.0  # a positive parameter is searched within [initial / 4, initial * 4]
LOG_RANGE = math.log(SEARCH_FACTOR)


@dataclasses.dataclass(frozen=True)
class FreeSet:
    names: tuple[str, ...]
    # internal (SI) units; for reports only: the transforms read the start from the base
    # parameters (traced), so that stages with other starts share one compilation
    initial: tuple[float, ...] = dataclasses.field(compare=False)
    kind: tuple[str, ...] = ()  # "log" or "logistic" or "linear"
    bounds: tuple[tuple[float, float], ...] = ()

    @classmethod
    def build(cls, params, names):
        names = tuple(dict.fromkeys(resolve_name(n) for n in names))
        init, kinds, bounds = [], [], []
        for n in names:
            if n.endswith("_motor.L"):
                raise FitError(f"{n} is a whole number of control periods and cannot be fitted by gradients; compare fits at fixed delays")
            if n.endswith("deg_per_count") or "_control." in n:
                raise FitError(f"{n} is known to the experimenter (encoder or controller constant) and is not fitted")
            v = np.asarray(get_value(params, n), dtype=float)
            if v.ndim:
                raise FitError(f"{n} is an array ({v.size} values); fit it as a scalar by setting one value in the parameters")
            v = float(v)
            if n == "antenna.zeta":
                kind = "logistic"  # [0, 1)
            elif n in VIRTUAL or SPEC[n].lower == 0:
                kind = "log"  # positive: theta = theta_0 exp(z)
            else:
                kind = "linear"
            if kind == "log" and not v > 0:
                raise FitError(f"{n} starts at {v:g}: a positive parameter is fitted in log scale and needs a positive initial value")
            lo = SPEC[n].lower if n in SPEC else 0.0
            hi = SPEC[n].upper if n in SPEC else math.inf
            init.append(v)
            kinds.append(kind)
            bounds.append((lo, hi))
        return cls(names, tuple(init), tuple(kinds), tuple(bounds))

    def to_params(self, base, z):
        p = base
        for i, (n, k, (lo, hi)) in enumerate(zip(self.names, self.kind, self.bounds)):
            v0 = get_value(base, n)
            if k == "log":
                # within a factor SEARCH_FACTOR of the initial value: a Gauss-Newton step
                # from far away cannot throw the plant into a range where the fixed-step
                # integration is unstable
                val = v0 * jnp.exp(LOG_RANGE * jnp.tanh(z[i] / LOG_RANGE))
            elif k == "logistic":
                u0 = jnp.clip((v0 - lo) / (hi - lo), 1e-9, 1 - 1e-9)
                val = lo + (hi - lo) * jax.nn.sigmoid(z[i] + jnp.log(u0 / (1 - u0)))
            else:
                val = v0 + z[i] * jnp.maximum(jnp.abs(v0), 1.0)
            p = set_value(p, n, val)
        return p

    def values(self, base, z):
        p = self.to_params(base, z)
        return np.array([float(get_value(p, n)) for n in self.names])

    def at_bound(self, z) -> list[str]:
        """Parameters whose search came within 2% of the edge of its range."""
        return [n for n, k, zi in zip(self.names, self.kind, np.asarray(z)) if k == "log" and abs(np.tanh(zi / LOG_RANGE)) > 0.98]

    def dvalue_dz(self, base, z):
        """Diagonal of d theta / d z (for the covariance in theta)."""
        return np.asarray(jax.jacfwd(lambda zz: jnp.stack([get_value(self.to_params(base, zz), n) for n in self.names]))(jnp.asarray(z)))


# --------------------------------------------------------------------------------------
# Residuals and loss
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class FitOptions:
    friction: str = "smooth"
    smoothing: tuple[float, float] = (5.0, 100.0)
    substeps: int | None = None
    loop: str = "auto"
    quantization: bool = True
    stage1_steps: int = 0  # closed-loop LM steps first (0: none; the retry then runs them, retry_stage1_steps)
    retry_stage1_steps: int = 10
    spectral_init: bool = True
    stage1_quantization: bool = False  # stage 1 simulates unquantised encoders: smooth residuals (measured: more robust)
    feedback_steps: int = 8
    feedback_gain: float = 1.0
    retry: bool = True
    retry_feedback_steps: int = 15  # the retry (no stage 1) gives stage 2a longer
    exact_polish: bool = True  # stage 3: exact stick-slip replay, V_f^S by profile scans
    polish_rounds: int = 2  # scans (and candidate fits) again only while they improve
    polish_steps: int = 12
    polish_propagate: bool = True  # add the V_f^S uncertainty to the other standard errors (two refits per V_f^S)
    polish_start_steps: int = 0  # smooth replay steps before stage 3 (0: none, stage 3 starts from stage 2a)


def _simulate_log(p, d: _LogData, opts: FitOptions, adjoint):
    p = eqx.tree_at(lambda q: (q.wheel_control, q.antenna_control), p, d.control)  # the experiment's controllers
    V = None if d.voltages is None else (d.voltages[:, 0], d.voltages[:, 1])
    qd0 = jnp.zeros_like(d.q0)
    # rod in static equilibrium for the current parameters
    q0 = jnp.concatenate([d.q0[:2], mj.static_modal_state(p, d.q0[1])])
    fb = None
    if d.meas is not None and d.voltages is not None:
        # the controllers' own proportional gains, in cu/rad, times d.fb_gain (0: plain replay)
        k_w = p.wheel_control.Kc * p.motor_unit_per_rad(p.wheel_motor)
        k_a = p.antenna_control.Kc * p.motor_unit_per_rad(p.antenna_motor)
        fb = (d.meas[:, 0], d.meas[:, 1], d.fb_gain * jnp.stack([k_w, k_a]))
    return mj.simulate(p, d.reference, friction=opts.friction, smoothing=opts.smoothing, substeps=opts.substeps, output_substeps=K_FINE,
                       initial_state=(q0, qd0), voltages=V, voltage_feedback=fb, adjoint=adjoint, quantization=opts.quantization,
                       check=False).fine


def log_residuals(p, d: _LogData, opts: FitOptions, adjoint=None):
    """Weighted residuals of one log, as a dict channel -> array (NaN-free, fixed shape)."""
    sim = _simulate_log(p, d, opts, adjoint)
    out = {}
    for c, ch in d.channels.items():
        x = getattr(sim, "gamma_c_balance" if c == "gamma_c" else c)
        pred = (1 - ch.w) * x[ch.i0] + ch.w * x[ch.i0 + 1]
        r = (pred - ch.y) * ch.mask
        if ch.offset_free:
            r = r - jnp.sum(r) / jnp.sum(ch.mask) * ch.mask
        out[c] = r / ch.sigma
    return out, sim


def residual_vector(z, args):
    free, base, data, opts, adjoint = args
    p = free.to_params(base, z)
    if isinstance(data, _Stacked):
        def one(d):
            r, _ = log_residuals(p, d, opts, adjoint)
            return jnp.concatenate([r[c] for c in sorted(r)])

        r = jax.lax.map(one, data.d).reshape(-1)  # one compiled simulation, run log after log
    else:
        rs = []
        for d in data:
            r, _ = log_residuals(p, d, opts, adjoint)
            rs.extend(r[c] for c in sorted(r))
        r = jnp.concatenate(rs)
    # a simulation that fails (a step far outside the basin can make the fixed-step
    # integration unstable) gives a huge, finite residual: the optimiser rejects the step
    return jnp.where(jnp.isfinite(r), r, FAILED_RESIDUAL)


FAILED_RESIDUAL = 1.0e6

def residuals_and_jacobian(z, args):
    """The residual vector and its Jacobian d r / d z by forward mode (one ``jax.jvp``
    per free parameter, vmapped; the primal is computed once)."""
    f = lambda zz: residual_vector(zz, args)
    return jax.vmap(lambda t: jax.jvp(f, (z,), (t,)), out_axes=(None, 1))(jnp.eye(z.size, dtype=z.dtype))


# The two compiled programs of a stage (one compilation per problem: free set, loop,
# friction and log shapes), shared by its LM steps, covariance, profile scans and candidates
_RES = eqx.filter_jit(residual_vector)
_RJ = eqx.filter_jit(residuals_and_jacobian)


# --------------------------------------------------------------------------------------
# The fit
# --------------------------------------------------------------------------------------


@dataclasses.dataclass
class FitResult:
    names: list[str]
    values: np.ndarray
    initial: np.ndarray
    stderr: np.ndarray
    correlation: np.ndarray
    singular_values: np.ndarray
    unidentifiable: list[str]
    rmse: list[dict]
    loss: float
    initial_loss: float
    converged: bool
    iterations: int
    history: list[dict]
    params: object
    method: str
    elapsed_s: float
    n_residuals: int
    reduced_chi2: float
    warnings: list = dataclasses.field(default_factory=list)
    friction: str = "smooth"  # the friction law of the simulation that gave the estimates
    profiles: dict = dataclasses.field(default_factory=dict)  # parameter -> profile scan (exact stage)

    def to_json(self, reference_params=None) -> dict:
        pars = {}
        for i, n in enumerate(self.names):
            entry = {"value": float(self.values[i]), "stderr": float(self.stderr[i]), "unit": unit_of(n), "initial": float(self.initial[i])}
            if reference_params is not None:
                ref = float(get_value(reference_params, n))
                entry["reference"] = ref
                entry["relative_error"] = (float(self.values[i]) - ref) / ref if ref != 0 else None
                entry["error_in_stderr"] = (float(self.values[i]) - ref) / float(self.stderr[i]) if self.stderr[i] > 0 else None
            pars[n] = entry
        return {
            "parameters": pars,
            "rmse": self.rmse,
            "converged": bool(self.converged),
            "iterations": int(self.iterations),
            "loss": float(self.loss),
            "initial_loss": float(self.initial_loss),
            "reduced_chi2": float(self.reduced_chi2),
            "n_residuals": int(self.n_residuals),
            "method": self.method,
            "friction": self.friction,
            "profiles": self.profiles,
            "elapsed_s": float(self.elapsed_s),
            "correlation": {"names": self.names, "matrix": np.asarray(self.correlation).tolist()},
            "identifiability": {"singular_values": np.asarray(self.singular_values).tolist(), "not_separable": self.unidentifiable},
            "warnings": self.warnings,
            "history": self.history,
        }


class ScaledLevenbergMarquardt(optx.AbstractGaussNewton):
    """optimistix's Levenberg-Marquardt (damped Newton descent in a classical trust region)
    with the trust region enlarged whenever the model predicts the decrease well
    (ratio > 0.75, as in Nocedal and Wright) rather than only above 0.99."""

    rtol: float
    atol: float
    norm: object
    descent: optx.DampedNewtonDescent
    search: optx.ClassicalTrustRegion
    verbose: object

    def __init__(self, rtol, atol, verbose=False):
        self.rtol, self.atol = rtol, atol
        self.norm = optx.max_norm
        self.descent = optx.DampedNewtonDescent()
        self.search = optx.ClassicalTrustRegion(high_cutoff=0.75, low_cutoff=0.25, high_constant=2.0, low_constant=0.25)
        self.verbose = verbose if callable(verbose) else (lambda **kw: None)


_PROGRESS = {"show": None, "offset": 0}


def _emit(k, loss, step_size, accepted):
    show = _PROGRESS["show"]
    if show is not None:
        show(int(k) + _PROGRESS["offset"], loss, step_size, accepted)


def _verbose(**kw):
    jax.debug.callback(_emit, kw["num_steps"][1], kw["loss_last_accepted_step"][1], kw["step_size"][1], kw["accepted_steps"][1])


def _progress_printer(stream, what: str = "step"):
    """One line per iteration: loss, `what` (the trust-region step size of optimistix, or
    the damping of the host LM), accepted steps, elapsed time."""
    t0 = time.perf_counter()

    def show(step, loss, size, accepted):
        print(f"  iter {int(step):3d}  loss {float(loss):.6e}  {what} {float(size):.3e}  accepted {int(accepted):3d}  ({time.perf_counter() - t0:5.1f} s)",
              file=stream, flush=True)

    return show


def exact_only_log(log: ExperimentLog) -> bool:
    """True for a log marked ``# fit: exact-only`` (e.g. a breakaway test: the smooth
    friction law creeps where the robot sticks, so the log enters stage 3 only)."""
    return log.meta.get("fit", "").strip().lower() == "exact-only"


def fit(logs, params, *, free=DEFAULT_FREE, method: str = "lm", options: FitOptions = FitOptions(), progress=None, exact_only=(), **kw) -> FitResult:
    """Fit the free parameters to one or several logs; see :func:`_fit_pipeline`.

    `exact_only`: logs fitted only by stage 3 (the exact stick-slip replay), besides the
    logs marked ``# fit: exact-only``; e.g. a breakaway test, whose push rises slowly
    through V_f^S: the smooth law creeps there, and its stages would be biased by it
    (measured: a joint smooth fit with the shipped breakaway log ended 2000 times the
    noise level away). The other logs run every stage; the estimates and the report
    cover all.

    When the result is flagged (reduced chi-square above :data:`RETRY_CHI2`) and
    ``options.retry``, the fit is run again by the other path: with stage 1 (the closed
    loop, ``options.retry_stage1_steps``) when the first had none (the default), else
    without it (``options.retry_feedback_steps`` steps of the corrected replay), and the
    lower loss is kept; the other outcome is listed in ``warnings``. Measured
    (docs/identification.md): on the shipped logs both paths reach the noise level, the
    one without stage 1 in 15 s less; in session 2 (smooth-made logs) either path failed
    where the other did not, depending on the log.
    """
    t_fit = time.perf_counter()
    logs = list(logs)
    named = {id(lg) for lg in exact_only}
    given = {id(lg) for lg in logs}
    exact_logs = [lg for lg in logs if id(lg) in named or exact_only_log(lg)] + [lg for lg in exact_only if id(lg) not in given]
    exact_ids = {id(lg) for lg in exact_logs}
    logs = [lg for lg in logs if id(lg) not in exact_ids]
    if exact_logs and not (options.exact_polish and options.friction == "smooth" and options.loop == "auto"):
        raise FitError(f"{', '.join(lg.path for lg in exact_logs)}: exact-only logs are fitted by stage 3, which these options turn off "
                       "(exact_polish False, friction not 'smooth', or a forced loop)")
    if not logs:
        raise FitError("every log is exact-only: the smooth stages need at least one log (e.g. the paper-like experiment)")
    kw["exact_logs"] = exact_logs
    user_initial = np.array([float(get_value(params, n)) for n in dict.fromkeys(resolve_name(n) for n in free)])
    free_names = [resolve_name(n) for n in free]
    spectral = False
    if options.spectral_init and ("antenna.EI" in free_names or "antenna.E" in free_names):
        if progress is not None:
            print(" stage 0: EI from the rod's spectral line", file=progress, flush=True)
        params, info = spectral_stiffness(logs, params, options, progress=progress)
        spectral = info["used"]
    # stage 0 is done once: the retry starts from the same spectral start
    r = _fit_pipeline(logs, params, user_initial, spectral, free=free, method=method, options=options, progress=progress, **kw)
    if not (options.retry and r.reduced_chi2 > RETRY_CHI2 and options.loop == "auto"):
        r.elapsed_s = time.perf_counter() - t_fit  # the whole fit: stage 0, compilation and the report's simulation included
        return r
    if options.stage1_steps > 0:
        retry = dataclasses.replace(options, stage1_steps=0, feedback_steps=options.retry_feedback_steps)
        what = "without stage 1"
    else:
        retry = dataclasses.replace(options, stage1_steps=options.retry_stage1_steps)
        what = f"with stage 1 ({options.retry_stage1_steps} closed-loop steps)"
    if progress is not None:
        print(f" reduced chi-square {r.reduced_chi2:.3g}: trying again {what}", file=progress, flush=True)
    r2 = _fit_pipeline(logs, params, user_initial, spectral, free=free, method=method, options=retry, progress=progress, **kw)
    best, other = (r2, r) if r2.loss < r.loss else (r, r2)
    best.elapsed_s = time.perf_counter() - t_fit
    best.warnings = list(best.warnings) + [f"a second path ({other.method}) ended at reduced chi-square {other.reduced_chi2:.3g}; kept the lower"]
    best.history = [{"attempt": 1 if best is r else 2}] + best.history
    return best


RETRY_CHI2 = 2.0


def _since(t0) -> str:
    return f" (at {time.perf_counter() - t0:.0f} s)"


def _fit_pipeline(logs, params, user_initial, spectral: bool, *, free=DEFAULT_FREE, method: str = "lm", options: FitOptions = FitOptions(), progress=None,
                  exact_logs=(), **kw) -> FitResult:
    """Fit the free parameters to one or several logs (shared parameters), from `params`
    (after stage 0 of :func:`fit`, EI started from the rod's spectral line by
    :func:`spectral_stiffness`, which `spectral` says was used); `user_initial` are the
    initial values reported.

    With ``options.loop = "auto"`` (default) and the applied voltages in every log, the
    fit runs in stages: (1) a few
    Levenberg-Marquardt steps on the closed loop (``options.stage1_steps``, 0 to skip:
    the controllers keep the simulation near the data even far from the optimum; the
    simulated encoders are unquantised here so that the residuals are smooth), (2a) the
    replay of the logged voltages corrected towards the logged encoder angles
    (``options.feedback_steps``; ``voltage_feedback`` of :func:`mrhs_jax.simulate`: an
    output-error observer that stops an open-loop replay drifting away from the log),
    then (2) the plain replay to convergence (smooth in the parameters, exact
    gradients, no bias from the correction). Without voltages: the closed loop only.
    ``"closed"``, ``"replay"`` and ``"feedback"`` force one stage. See :func:`fit_stage`
    for the arguments.
    """
    t_pipe = time.perf_counter()
    has_v = all(all(n in lg.data for n in ("V_w", "V_a")) for lg in logs)
    if options.loop != "auto" or not has_v:
        opts = dataclasses.replace(options, loop="closed" if options.loop == "auto" else options.loop)
        r = fit_stage(logs, params, free=free, method=method, options=opts, progress=progress, **kw)
        r.initial = user_initial
        return r
    r1 = None
    if options.stage1_steps > 0:
        if progress is not None:
            print(f" stage 1: closed loop{_since(t_pipe)}", file=progress, flush=True)
        kw1 = dict(kw)
        kw1["max_steps"] = min(options.stage1_steps, kw.get("max_steps", 60))
        kw1["starts"] = kw.get("starts", 1)
        r1 = fit_stage(logs, params, free=free, method=method, options=dataclasses.replace(options, loop="closed", quantization=options.stage1_quantization),
                       progress=progress, final=False, **kw1)
        params = r1.params
    r_fb = None
    if options.feedback_steps > 0 and all(all(n in lg.data for n in ("theta_w", "theta_a")) for lg in logs):
        if progress is not None:
            print(f" stage 2a: replay corrected towards the logged encoder angles{_since(t_pipe)}", file=progress, flush=True)
        kwf = dict(kw)
        kwf.setdefault("round_steps", 8)
        kwf["max_steps"] = min(options.feedback_steps, kw.get("max_steps", 60))
        kwf["starts"] = 1 if r1 is not None else kw.get("starts", 1)
        r_fb = fit_stage(logs, params, free=free, method=method, options=dataclasses.replace(options, loop="feedback"), progress=progress, final=False, **kwf)
        params = r_fb.params
    kw2 = dict(kw)
    kw2["starts"] = 1 if (r1 is not None or r_fb is not None) else kw.get("starts", 1)
    kw2.setdefault("round_steps", 8)
    kw2.setdefault("round_rtol", 1e-6)
    polish = options.exact_polish and options.friction == "smooth"
    skip2 = polish and r_fb is not None and options.polish_start_steps == 0
    if progress is not None and not skip2:
        print(f" stage 2: replay of the logged voltages{_since(t_pipe)}", file=progress, flush=True)
    if skip2:
        # stage 3 starts from stage 2a: the smooth replay's own optimum is biased on a robot's
        # log (measured: it did not move from there), and is only computed if stage 3 fails
        L2 = replay_loss(logs, params, free=free, options=options, sigma=kw.get("sigma"), channels=kw.get("channels"))
        r2 = dataclasses.replace(r_fb, loss=L2, reduced_chi2=2.0 * L2 / max(r_fb.n_residuals - len(r_fb.names), 1), history=[], iterations=0,
                                 elapsed_s=0.0, initial_loss=r_fb.initial_loss)
    else:
        if polish:  # a start for stage 3: no covariance (it is stage 3's), a bounded number of steps
            kw2["max_steps"] = min(kw2.get("max_steps", 60), options.polish_start_steps)
        r2 = fit_stage(logs, params, free=free, method=method, options=dataclasses.replace(options, loop="replay"), progress=progress,
                       final=not polish, **kw2)
    r2.initial = user_initial
    if r_fb is not None:
        r2.initial_loss = r_fb.initial_loss
        r2.iterations = r_fb.iterations + r2.iterations
        r2.history = [{"stage": "2a", **h} for h in r_fb.history] + r2.history
        r2.elapsed_s = r_fb.elapsed_s + r2.elapsed_s
    if r1 is not None:
        r2.initial_loss = r1.initial_loss
        r2.iterations = r1.iterations + r2.iterations
        r2.history = [{"stage": 1, **h} for h in r1.history] + [{"stage": 2, **h} for h in r2.history]
        r2.elapsed_s = r1.elapsed_s + r2.elapsed_s
    parts = (["EI from the spectral line"] if spectral else []) + ([f"closed loop ({r1.iterations} steps)"] if r1 is not None else [])
    parts += [f"replay corrected towards the encoders ({r_fb.iterations} steps)"] if r_fb is not None else []
    r2.method = f"{method}: " + ", then ".join(parts + ([] if skip2 else ["replay of the logged voltages"]))
    if polish and exact_logs:
        # the smooth estimates' loss on every log, for the comparison with stage 3's
        L2 = replay_loss(logs + list(exact_logs), r2.params, free=free, options=options, sigma=kw.get("sigma"), channels=kw.get("channels"))
        n_all = _n_samples(prepare_all(logs + list(exact_logs), r2.params, channels=kw.get("channels"), sigma=kw.get("sigma"), loop="replay"))
        r2 = dataclasses.replace(r2, loss=L2, reduced_chi2=2.0 * L2 / max(n_all - len(r2.names), 1))
    all_logs = logs + list(exact_logs)
    if polish:
        if progress is not None:
            extra = f", with the exact-only log(s) {', '.join(lg.path for lg in exact_logs)}" if exact_logs else ""
            print(f" stage 3: replay with exact stick-slip friction (V_f^S by profile scans){extra}{_since(t_pipe)}", file=progress, flush=True)
        r3 = exact_polish(all_logs, r2.params, free=free, options=options, progress=progress, sigma=kw.get("sigma"), channels=kw.get("channels"),
                          report=False)
        r3.initial = user_initial
        r3.initial_loss = r2.initial_loss
        r3.elapsed_s += r2.elapsed_s
        r3.history = r2.history + [{"stage": 3, **h} for h in r3.history]
        if r3.loss < r2.loss:
            r3.iterations += r2.iterations
            r3.method = r2.method + ", then " + r3.method
            r3.warnings = [f"stage 3 (exact stick-slip) lowered the loss from {r2.loss:.6g} (smooth friction, reduced chi-square "
                           f"{r2.reduced_chi2:.3g}) to {r3.loss:.6g}: the estimates are the exact-friction ones"] + r3.warnings
            r2 = r3
        else:
            # the smooth-friction estimates stand: their covariance and report (stage 2 again, from its own estimate)
            t3 = r3.elapsed_s
            r2b = fit_stage(logs, r2.params, free=free, method=method, options=dataclasses.replace(options, loop="replay"), progress=progress, **kw2)
            r2b.initial, r2b.initial_loss = user_initial, r2.initial_loss
            r2b.iterations += r2.iterations
            r2b.history = r2.history + r2b.history
            r2b.method = r2.method
            r2b.elapsed_s += t3
            r2b.warnings = list(r2b.warnings) + [f"stage 3 (exact stick-slip replay) ended at a higher loss ({r3.loss:.6g} against "
                                                  f"{r2.loss:.6g}, reduced chi-square {r3.reduced_chi2:.3g}); kept the smooth-friction estimates"]
            if exact_logs:
                r2b.warnings.append(f"the exact-only log(s) {', '.join(lg.path for lg in exact_logs)} did not enter these estimates")
            r2 = r2b
    # the paper's comparison: the closed-loop simulation with the estimates against the logs
    if progress is not None:
        print(f" closed-loop simulation with the estimates against the logs{_since(t_pipe)}", file=progress, flush=True)
    closed = dataclasses.replace(options, loop="closed", friction=r2.friction)
    # every measured channel is reported, fitted or not
    data_c = [prepare(lg, r2.params, channels=list(MEASURED), sigma=kw.get("sigma"), loop="closed") for lg in all_logs]
    r2.rmse = channel_rmse(r2.params, data_c, all_logs, closed)
    return r2


# --------------------------------------------------------------------------------------
# Spectral start of the rod stiffness
# --------------------------------------------------------------------------------------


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


def spectral_stiffness(logs, params, options: FitOptions = FitOptions(), progress=None, iterations: int = 4, tol: float = 2e-3):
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
        win = ring_window(lg, ticks)
        if win is None:
            continue
        t, y = lg.channel("gamma_c")
        ok = np.isfinite(y)
        yy = np.interp(ticks, t[ok], y[ok])
        f_log.append(ring_frequency(ticks[win], yy[win], band))
        use.append(lg)
        windows.append(win)
    if not use:
        return params, {"used": False, "why": "no ring-down (references at rest for 0.6 s after a motion) in the logs"}
    logs = use
    f_log = float(np.nanmean(f_log))
    p = params
    hist = []
    best = (math.inf, params)
    for _ in range(iterations):
        f_mod = []
        for lg, win in zip(logs, windows):
            sim, d = simulate_log(p, lg, dataclasses.replace(options, loop="closed"), channels=["gamma_c"])
            f_mod.append(ring_frequency(np.asarray(d.reference.t)[win], np.asarray(sim.gamma_c_balance)[::K_FINE][win], band))
        f_m = float(np.nanmean(f_mod))
        if not (math.isfinite(f_log) and math.isfinite(f_m)):
            return params, {"used": False, "why": "no spectral line found"}
        if abs(f_m / f_log - 1) < best[0]:
            best = (abs(f_m / f_log - 1), p)
        ratio = min(max(f_log / f_m, 0.7), 1.4)
        EI = float(get_value(p, "antenna.EI"))
        hist.append({"f_log_Hz": f_log, "f_model_Hz": f_m, "EI": EI})
        if progress is not None:
            print(f"  ring: log {f_log:.3f} Hz, model {f_m:.3f} Hz at EI {EI:.5g} N m^2", file=progress, flush=True)
        if abs(ratio - 1.0) < tol:
            break
        p = set_value(p, "antenna.EI", EI * ratio**2)
    return best[1], {"used": True, "history": hist}


def _chi2_warning(s2: float) -> list[str]:
    if s2 <= 2.0:
        return []
    return [f"reduced chi-square {s2:.3g}: the model does not reproduce the logs within the noise levels (a local minimum, "
            "noise levels set too low, or a model mismatch); try other initial values (--init) or --starts"]


def fit_stage(logs, params, *, free=DEFAULT_FREE, fixed=(), method: str = "lm", options: FitOptions = FitOptions(), channels=None, sigma=None,
        max_steps: int = 60, rtol: float = 1e-6, atol: float = 1e-6, starts: int = 1, round_steps: int = 10, round_rtol: float = 1e-6, seed: int = 0, learning_rate: float = 0.02,
        progress=None, final: bool = True, report: bool = True) -> FitResult:
    """One fit of the free parameters to one or several logs (shared parameters).

    **Arguments:**

    - `logs`: :class:`ExperimentLog` s; `params`: initial and fixed values.
    - `free`: parameter names (dotted or aliases, ``"EI"`` included).
    - `fixed`: names among `free` held at their values in `params` (the compiled
      programs are those of `free`: stages that free and hold different subsets of one
      set share them); the result names only the others.
    - `method`: ``"lm"`` (Levenberg-Marquardt driven from the host around the compiled
      residuals and forward-mode Jacobian, :mod:`identification._lm`), ``"optimistix"``
      (optimistix's Levenberg-Marquardt, in restarted rounds of `round_steps`: the same
      algorithm family, more compilation) or ``"adam"`` (optax, reverse-mode gradients of
      the scalar loss, `learning_rate`).
    - `max_steps`: iterations; `rtol`: relative decrease of the loss (or step in z, a
      log scale) at which LM stops; `atol`: optimistix's absolute tolerance.
    - `options`: simulation options; `channels`, `sigma`: channels used and their noise.
    - `starts`: multi-start: also start from this many random points (+-30% log-normal).
    - `progress`: a stream (e.g. ``sys.stderr``) for one line per iteration, or None.
    - `final`: False for an intermediate stage: estimates only (no covariance, no report RMSE).
    - `report`: False: no per-channel RMSE (a caller that reports another simulation).

    **Returns:** a :class:`FitResult` with estimates, standard errors from the
    Gauss-Newton approximation, correlations, singular values of the scaled sensitivity
    Jacobian, and per-channel RMSE.
    """
    t_start = time.perf_counter()
    logs = list(logs)
    if not logs:
        raise FitError("no logs to fit")
    fs = FreeSet.build(params, free)
    held = {resolve_name(n) for n in fixed}
    unknown = held - set(fs.names)
    if unknown:
        raise FitError(f"fixed names {sorted(unknown)} are not among the free ones {list(fs.names)}")
    act = np.array([n not in held for n in fs.names])
    aidx = np.nonzero(act)[0]
    loop = "closed" if options.loop == "auto" else options.loop
    data = prepare_all(logs, params, channels=channels, sigma=sigma, loop=loop, feedback_gain=options.feedback_gain)
    if loop == "feedback":
        options = dataclasses.replace(options, loop="replay")  # the gain is in the data: shares the replay's compilation
    n_free = len(fs.names)
    fwd = diffrax.ForwardMode()
    args_fwd = (fs, params, data, options, fwd)
    args_rev = (fs, params, data, options, None)
    res = lambda z: np.asarray(_RES(jnp.asarray(z), args_fwd))
    rj = lambda z: tuple(map(np.asarray, _RJ(jnp.asarray(z), args_fwd)))
    history: list[dict] = []
    z0 = np.zeros(n_free)
    last = {}  # the residuals and Jacobian at the LM estimate (the covariance reuses them)

    def run_host_lm(zinit):
        show = _progress_printer(progress, "damping") if progress is not None else None
        out = levenberg_marquardt(res, rj, zinit, active=act, max_steps=max_steps, ftol=rtol, xtol=rtol, show=show)
        if out.history:
            last.setdefault("loss0", out.history[0]["loss"])
        history.extend(out.history[1:])
        last[tuple(out.z)] = (out.residuals, out.jacobian)
        if progress is not None and out.steps:
            print(f"  LM: {out.reason} after {out.steps} iterations ({out.accepted} accepted)", file=progress, flush=True)
        return out.z, out.loss, out.converged, out.steps

    def run_lm(zinit):
        """optimistix LM in rounds: the quantised closed loop makes the residuals piecewise
        smooth (an encoder count flips), which shrinks the trust region to nothing near
        a flip; each round restarts the trust region from the best point so far."""
        if not act.all():
            raise FitError("method 'optimistix' does not hold parameters of the free set; use method 'lm'")
        _PROGRESS["show"] = _progress_printer(progress) if progress is not None else None
        done = [0]
        # one solver (and one module-level progress hook): every stage and round with the
        # same shapes reuses the compiled solve
        solver = ScaledLevenbergMarquardt(rtol=rtol, atol=atol, verbose=_verbose)
        z = jnp.asarray(zinit)
        loss = 0.5 * float(np.sum(res(z) ** 2))
        ok = False
        while done[0] < max_steps:
            n = round_steps  # fixed (not cut to what is left): a new max_steps would recompile
            _PROGRESS["offset"] = done[0]
            sol = optx.least_squares(residual_vector, solver, z, args=args_fwd, max_steps=n, throw=False, options={"jac": "fwd"})
            steps = int(sol.stats["num_steps"])
            done[0] += max(steps, 1)
            z_new = sol.value
            loss_new = 0.5 * float(np.sum(res(z_new) ** 2)) if bool(jnp.all(jnp.isfinite(z_new))) else math.inf
            history.append({"iteration": done[0], "loss": loss_new})
            if not math.isfinite(loss_new):
                break
            improved = loss - loss_new
            if loss_new < loss:
                z, loss = z_new, loss_new
            if sol.result == optx.RESULTS.successful or improved <= round_rtol * loss:
                ok = True
                break
        return np.asarray(z), loss, ok, done[0]

    def run_adam(zinit):
        opt = optax.adam(learning_rate)
        mask = jnp.asarray(act, dtype=float)
        vg = eqx.filter_jit(jax.value_and_grad(lambda z: 0.5 * jnp.sum(residual_vector(z, args_rev) ** 2)))
        z = jnp.asarray(zinit)
        state = opt.init(z)
        best = (math.inf, z)
        prev = math.inf
        ok = False
        it = 0
        for it in range(1, max_steps + 1):
            loss, g = vg(z)
            loss = float(loss)
            if loss < best[0]:
                best = (loss, z)
            upd, state = opt.update(g * mask, state, z)
            z = optax.apply_updates(z, upd * mask)
            step = float(jnp.linalg.norm(upd))
            history.append({"iteration": it, "loss": loss, "step": step})
            if progress is not None:
                print(f"  iter {it:3d}  loss {loss:.6e}  step {step:.3e}", file=progress, flush=True)
            if abs(prev - loss) <= rtol * abs(loss) + atol and step < 1e-6:
                ok = True
                break
            prev = loss
        return np.asarray(best[1]), best[0], ok, it

    runner = {"lm": run_host_lm, "optimistix": run_lm, "adam": run_adam}.get(method)
    if runner is None:
        raise FitError(f"method must be 'lm', 'optimistix' or 'adam', got {method!r}")
    rng = np.random.default_rng(seed)
    starts_z = [z0] + [np.where(act, rng.normal(0.0, 0.3, n_free), 0.0) for _ in range(max(starts, 1) - 1)]
    best = None
    for k, zs in enumerate(starts_z):
        if progress is not None and len(starts_z) > 1:
            print(f" start {k + 1}/{len(starts_z)}", file=progress, flush=True)
        z, loss, ok, iters = runner(zs)
        history.append({"start": k, "loss": loss, "converged": ok, "iterations": iters})
        if best is None or loss < best[1]:
            best = (z, loss, ok, iters)
    z, loss, ok, iters = best
    loss0 = last["loss0"] if "loss0" in last else 0.5 * float(np.sum(res(z0) ** 2))
    names = [fs.names[i] for i in aidx]
    na = len(names)
    if not final:  # an intermediate stage: estimates only, no covariance or report
        n_res = _n_samples(data)
        s2 = 2.0 * loss / max(n_res - na, 1)
        nan = np.full(na, np.nan)
        return FitResult(
            names=names, values=fs.values(params, z)[aidx], initial=np.array(fs.initial)[aidx], stderr=nan, correlation=np.full((na, na), np.nan),
            singular_values=np.array([]), unidentifiable=[], rmse=[], loss=loss, initial_loss=loss0, converged=ok, iterations=iters,
            history=history, params=fs.to_params(params, jnp.asarray(z)), method=method, elapsed_s=time.perf_counter() - t_start, n_residuals=n_res,
            reduced_chi2=s2, warnings=[], friction=options.friction,
        )
    # uncertainty: Gauss-Newton at the optimum
    r, J = last[tuple(z)] if tuple(z) in last else rj(z)
    J = J[:, aidx]
    N = _n_samples(data)
    dof = max(N - na, 1)
    s2 = float(r @ r) / dof
    D = fs.dvalue_dz(params, z).diagonal()[aidx]
    values = fs.values(params, z)[aidx]
    if not np.all(np.isfinite(J)):
        raise FitError("the Jacobian at the estimate is not finite: the simulation fails near the optimum; check the initial values and the logs")
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    Sinv2 = np.zeros_like(S)
    keep = S > S[0] * 1e-12
    Sinv2[keep] = 1.0 / S[keep] ** 2
    cov_z = (Vt.T * Sinv2) @ Vt * s2
    cov = cov_z * np.outer(D, D)
    stderr = np.sqrt(np.maximum(np.diag(cov), 0.0))
    d = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = np.where(np.outer(d, d) > 0, cov / np.outer(d, d), np.nan)
    # J's columns are d r / d z; for log parameters z = d log theta: a scaled sensitivity
    unident = []
    for i, sv in enumerate(S):
        if sv < 1e-6 * S[0]:
            v = Vt[i]
            comps = [f"{'+' if v[j] > 0 else '-'}{abs(v[j]):.2f} log {names[j]}" for j in np.argsort(-np.abs(v)) if abs(v[j]) > 0.1]
            unident.append(f"singular value {sv:.2e} (relative {sv / S[0]:.1e}): the data cannot separate " + " ".join(comps)
                           + ("; only the product EI is identifiable" if {"antenna.E", "antenna.I"} <= set(names) else ""))
            for j in range(na):
                if abs(v[j]) > 0.1:
                    stderr[j] = math.inf
    for nm in fs.at_bound(z):
        if nm in names:
            unident.append(f"{nm} ended at the edge of its search range (initial value x/÷ {SEARCH_FACTOR:g}): start nearer, or the data do not hold it")
    p_fit = fs.to_params(params, jnp.asarray(z))
    rmse = []
    if report:
        data_r = [prepare(lg, p_fit, channels=list(MEASURED), sigma=sigma, loop=loop) for lg in logs]
        rmse = channel_rmse(p_fit, data_r, logs, dataclasses.replace(options, loop=loop))
    return FitResult(
        names=names, values=values, initial=np.array(fs.initial)[aidx], stderr=stderr, correlation=corr, singular_values=S,
        unidentifiable=unident, rmse=rmse, loss=loss, initial_loss=loss0, converged=ok, iterations=iters, history=history,
        params=p_fit, method=method, elapsed_s=time.perf_counter() - t_start, n_residuals=N, reduced_chi2=s2, warnings=_chi2_warning(s2),
        friction=options.friction,
    )


def _replay_residuals(logs, params, free, options: FitOptions, sigma=None, channels=None) -> np.ndarray:
    """The residual vector of the plain replay at `params` (z = 0 for the free set `free`)."""
    fs = FreeSet.build(params, free)
    data = prepare_all(logs, params, channels=channels, sigma=sigma, loop="replay")
    return np.asarray(_RES(jnp.zeros(len(fs.names)), (fs, params, data, dataclasses.replace(options, loop="replay"), diffrax.ForwardMode())))


def replay_loss(logs, params, *, free=DEFAULT_FREE, options: FitOptions = FitOptions(), sigma=None, channels=None) -> float:
    """The loss of the plain replay (smooth friction unless `options` say otherwise) at `params`."""
    r = _replay_residuals(logs, params, free, options, sigma, channels)
    return 0.5 * float(r @ r)


# --------------------------------------------------------------------------------------
# Stage 3: exact stick-slip
# --------------------------------------------------------------------------------------

# Profile-scan grids (factors of the current value, points). The antenna's push rises by
# K_c = 0.45 cu per count of error, so its breakaway plateaus in V_f^S are ~2.5% wide and a
# deep one can be narrower: with 6% spacing the scan missed the right one (loss 3864
# against 2829; docs/identification.md), hence 1.4%.
SCAN_COARSE = (0.75, 1.3, 41)
SCAN_FINE = 0.03  # then +- this factor around the coarse minimum, 11 points
SCAN_FINAL = (0.94, 1.06, 25)  # the interval at the end
SCAN_ROUND = (0.9, 1.1, 15)  # the scans after the start scan (the full window again where this one reaches its edge)
POLISH_ROUND = 4  # LM steps of a candidate fit in stage 3 (from near its optimum: converges in 2-3)


def profile_scan(logs, params, name, options: FitOptions, *, sigma=None, channels=None, s2: float = 1.0, basis=None,
                 coarse=SCAN_COARSE, fine=SCAN_FINE, free=None, extend: bool = False):
    """The profile of the exact stick-slip replay's loss in `name` (a V_f^S).

    With exact friction and held voltages, a motor breaks away on the tick at which
    |V - Gamma^u / k_t| first exceeds V_f^S: the loss is piecewise constant in V_f^S (its
    gradient is zero almost everywhere) and is searched on a grid instead: log-spaced
    factors `coarse` = (low, high, points) of the current value, then 11 points within
    +-`fine` of the best and 11 within +-`fine`/5 of the best again (every fifth coarse point first: when those are all equal the
    profile is flat and the scan stops there). `basis`: an orthonormal basis Q of the columns of the
    Jacobian of the residuals in the other free parameters; each grid point's loss is
    then minimised over those to first order, 1/2 (|r|^2 - |Q^T r|^2) (variable
    projection): a profile, in which the other parameters follow V_f^S. The estimate is
    the middle of the run of grid points that share the minimum (the current value if it
    is one of them); the interval is the range of grid points whose loss is within
    0.5 s2 of it (the profile-likelihood 1-sigma rule, Delta chi^2 = 1, the noise scaled
    by the reduced chi-square `s2`), ``interval_2sigma`` within 2 s2 (Delta chi^2 = 4).

    **Returns:** dict with ``value``, ``interval`` and ``interval_2sigma`` (lo, hi; None
    at a side where the scan's edge is within it: the data do not bound it there),
    ``grid``, ``loss``. `free`: the free set whose compiled residuals evaluate the
    grid (at z = 0, `name` set in the base parameters; default `name` alone): the
    stage's own, so that a scan compiles nothing new. `extend`: when the sparse first
    points fall towards an edge of the window, move the window that way (by its own
    width, up to a factor 4 from the current value) before the full grid: a start far from
    the plateau that the data prefer (measured: smooth stages on a log that does not hold
    V_f^S left it at a third of the truth).
    """
    v0 = float(get_value(params, name))
    fs = FreeSet.build(params, free or [name])
    loop_opts = dataclasses.replace(options, friction="exact", loop="replay")
    data = prepare_all(logs, params, channels=channels, sigma=sigma, loop="replay")
    z0 = jnp.zeros(len(fs.names))

    def loss_at(f):
        r = np.asarray(_RES(z0, (fs, set_value(params, name, v0 * f), data, loop_opts, diffrax.ForwardMode())))
        rr = float(r @ r)
        if basis is not None:
            rr -= float(np.sum((basis.T @ r) ** 2))
        return 0.5 * rr

    cache = {}  # one replay per distinct factor (log rounded to 1e-9)

    def loss_of(f):
        k = round(math.log(f), 9)
        if k not in cache:
            cache[k] = (float(f), loss_at(f))
        return cache[k]

    lo, hi, n = coarse
    tol = 0.01 * s2  # "the same loss": far below the 1-sigma step of 0.5 s2
    full = sorted(set(np.geomspace(lo, hi, n).tolist()) | {1.0})
    # every 5th point first: a breakaway tick is monotone in V_f^S, so a replay that is the
    # same at both ends and between is the same throughout (a flat profile: the data do
    # not hold it) and the rest of the grid is not needed
    pre = full[::5] + ([full[-1]] if (len(full) - 1) % 5 else [])
    pre_pts = [loss_of(f) for f in pre]
    flat = max(L for _, L in pre_pts) - min(L for _, L in pre_pts) <= tol
    centre = 1.0
    while extend and not flat:
        pts = sorted(cache.values())
        k = int(np.argmin([L for _, L in pts]))
        if 0 < k < len(pts) - 1:
            break
        step = lo if k == 0 else hi
        if not (0.25 <= centre * step <= 4.0):
            break
        centre *= step
        for f in pre:
            loss_of(centre * f)
    if centre != 1.0:
        full = sorted(set(centre * f for f in full) | {1.0})
    pts = dict(cache) if flat else {round(math.log(f), 9): loss_of(f) for f in full}
    # refine twice around the best point: +-fine, then +-fine/5 (11 points each); a
    # breakaway test's staircase has plateaus ~0.3% wide (five breakaways, each moving
    # by one tick per ~1% of V_f^S), which one refinement missed (measured: 384 above)
    for width in [] if flat else (fine, fine / 5):
        fb = min(pts.values(), key=lambda x: x[1])[0]
        for f in np.geomspace(fb / (1 + width), fb * (1 + width), 11):
            pts[round(math.log(f), 9)] = loss_of(f)
    grid = [f for f, _ in pts.values()]
    losses = [L for _, L in pts.values()]
    order = np.argsort(grid)
    grid, losses = np.asarray(grid)[order], np.asarray(losses)[order]
    i = int(np.argmin(losses))
    j0 = j1 = i
    while j0 > 0 and losses[j0 - 1] <= losses[i] + tol:
        j0 -= 1
    while j1 < grid.size - 1 and losses[j1 + 1] <= losses[i] + tol:
        j1 += 1
    i1 = int(np.argmin(np.abs(grid - 1.0)))
    value = v0 if losses[i1] <= losses[i] + tol else v0 * math.sqrt(grid[j0] * grid[j1])
    def interval_at(dl):
        within = np.nonzero(losses <= losses[i] + dl)[0]
        a, b = int(within.min()), int(within.max())
        return (v0 * grid[a - 1] if a > 0 else None, v0 * grid[b + 1] if b < grid.size - 1 else None)

    return {"name": name, "value": value, "interval": interval_at(0.5 * s2), "interval_2sigma": interval_at(2.0 * s2),
            "grid": (v0 * grid).tolist(), "loss": losses.tolist(), "at": v0,
            "profiled_over": [] if basis is None else "the other free parameters (first order)"}


def _basis(logs, params, free, cols, options, sigma, channels):
    """Orthonormal basis of the columns of d r / d z for the names `cols` at `params`
    (exact replay), from the compiled Jacobian of the free set `free`."""
    fs = FreeSet.build(params, free)
    data = prepare_all(logs, params, channels=channels, sigma=sigma, loop="replay")
    _, J = _RJ(jnp.zeros(len(fs.names)), (fs, params, data, options, diffrax.ForwardMode()))
    J = np.asarray(J)[:, [fs.names.index(resolve_name(n)) for n in cols]]
    if not np.all(np.isfinite(J)):
        return None
    U, S, _ = np.linalg.svd(J, full_matrices=False)
    return U[:, S > S[0] * 1e-10]


def _iv(iv) -> str:
    lo, hi = iv
    return f"{'unbounded' if lo is None else f'{lo:.4g}'} .. {'unbounded' if hi is None else f'{hi:.4g}'}"


def _candidates(prof, width: float, current: float, most: int = 5):
    """Up to `most` values of a profile scan to try for real: one per plateau within `width`
    of its minimum (the middle of each run of equal losses), spread over the range, the
    plateau of the current value left out."""
    g, L = np.asarray(prof["grid"]), np.asarray(prof["loss"])
    tol = 1e-3 * width
    runs, a = [], 0
    for b in range(1, g.size + 1):
        if b == g.size or abs(L[b] - L[a]) > tol:
            runs.append((a, b - 1))
            a = b
    ok = [(math.sqrt(g[a] * g[b]), L[a]) for a, b in runs if L[a] <= L.min() + width and not (g[a] * (1 - 1e-9) <= current <= g[b] * (1 + 1e-9))]
    if len(ok) > most:
        best = min(ok, key=lambda x: x[1])
        idx = np.linspace(0, len(ok) - 1, most - 1).round().astype(int)
        ok = [best] + [ok[i] for i in idx if ok[i] is not best]
    return [v for v, _ in ok][:most]


def exact_polish(logs, params, *, free=DEFAULT_FREE, options: FitOptions = FitOptions(), progress=None, sigma=None, channels=None,
                 report: bool = True) -> FitResult:
    """Stage 3 of :func:`fit`: the replay with exact stick-slip friction.

    A smooth friction law is what makes gradients possible, but a robot sticks and slips
    exactly: fitted with the smooth law, a log with real stick-slip gave estimates biased
    by up to 13% (docs/identification.md). This stage refits the parameters with the
    exact law (``friction="exact"``: events at each breakaway and stop, gradients
    through them):

    0. Each V_f^S is first set to the minimum of its profile scan (below) at the start.
    1. Levenberg-Marquardt on every free parameter except the static friction levels
       V_f^S, whose gradient is zero (a breakaway happens on the tick at which the held
       voltage first exceeds it), ``options.polish_steps`` steps.
    2. A profile scan of each V_f^S (:func:`profile_scan`, the others following to first
       order). A flat profile (unbounded on a side) is left alone: the data do not hold
       it. Otherwise the scan is a linearisation and cannot rank plateaus that are
       within 2 sigma of its minimum, so up to five of them (:func:`_candidates`) are
       tried for real, each by a few LM steps; the lowest loss is kept if it is lower by
       more than 1 sigma. Repeated (``options.polish_rounds``) while a candidate lowers
       the loss by more than 2 sigma.
    3. The reported intervals are those of the last round's scans when no candidate was
       taken after them, else of a scan again at the final point (finer grid); then the
       final LM run and its Gauss-Newton covariance.

    The V_f^S standard errors are a quarter of the width of the 2-sigma profile interval
    (the 1-sigma one is often a single plateau of the staircase: measured, it put the
    truth 5.7 of its half-widths away where the 2-sigma rule gives 1.1); infinite where
    the data do not bound it on one side (e.g. a controller whose minimum push always
    exceeds V_f^S). The others are Gauss-Newton (conditional on V_f^S) plus, with
    ``options.polish_propagate``, the shift of their estimates when each bounded V_f^S
    moves by one standard error (two short refits each), added in quadrature; the
    correlation matrix stays the conditional one. `report`: the per-channel RMSE of the
    exact replay at the estimates (:func:`fit` reports the closed loop's instead).
    """
    t0 = time.perf_counter()
    names = [resolve_name(n) for n in free]
    scan = [n for n in names if n.endswith("_motor.VfS")]
    cont = [n for n in names if n not in scan]
    ex = dataclasses.replace(options, friction="exact", loop="replay", exact_polish=False)
    p = params
    history, profiles = [], {}
    r = None
    s2 = 1.0
    def say(prof, what="scan"):
        if progress is not None:
            print(f"  {what} {prof['name']}: {prof['value']:.4g} {unit_of(prof['name'])} (1-sigma interval {_iv(prof['interval'])}; "
                  f"2-sigma {_iv(prof['interval_2sigma'])}; profile minimum {min(prof['loss']):.6g})", file=progress, flush=True)

    def scan_at(base, n, Q, **kw):
        return profile_scan(logs, base, n, ex, free=names, sigma=sigma, channels=channels, s2=s2, basis=Q, **kw)

    def refit_at(base, n, v, show_against=None):
        """A short LM fit of the others with `n` set to `v` (a candidate, or a propagation end)."""
        rc = fit_stage(logs, set_value(base, n, v), free=names, fixed=scan, options=ex, progress=None, max_steps=POLISH_ROUND,
                       round_steps=POLISH_ROUND, sigma=sigma, channels=channels, final=False)
        if progress is not None and show_against is not None:
            print(f"  try {n} = {v:.4g} {unit_of(n)}: loss {rc.loss:.6g} (now {show_against:.6g})", file=progress, flush=True)
        return rc

    flat = set()
    if scan and cont:
        # start each V_f^S on the plateau its profile prefers: with the smooth stages' value, a
        # breakaway off by a few ticks drags the others away (measured on a breakaway-test
        # log: the LM ended at a loss 45 times the noise level before the scans could help)
        Q = _basis(logs, p, names, cont, ex, sigma, channels)
        for n in scan:
            prof = scan_at(p, n, Q, extend=True)
            profiles[n] = prof
            say(prof, "start scan")
            if None not in prof["interval"]:  # a flat one is left alone (and scanned again below)
                p = set_value(p, n, prof["value"])
    if cont:
        r = fit_stage(logs, p, free=names, fixed=scan, options=ex, progress=progress, max_steps=options.polish_steps, round_steps=POLISH_ROUND,
                      sigma=sigma, channels=channels, final=not scan, report=False)
        p, s2 = r.params, max(r.reduced_chi2, 1.0)
        history += r.history
    version, scanned_at = 0, {}  # p's version (bumped when a candidate is taken), per scan
    for k in range(max(options.polish_rounds, 1) if scan else 0):
        Q = _basis(logs, p, names, cont, ex, sigma, channels) if cont else None
        improved = False
        for n in scan:
            if n in flat:
                continue
            prof = scan_at(p, n, Q, coarse=SCAN_ROUND)
            if None in prof["interval"]:
                prof = scan_at(p, n, Q)
            profiles[n], scanned_at[n] = prof, version
            say(prof)
            if None in prof["interval"]:
                flat.add(n)  # not bounded by the data: nothing to choose
                continue
            if not cont:
                p = set_value(p, n, prof["value"])
                continue
            # the profile is linearised: try the candidates it cannot tell apart (within 2 sigma) for real
            cur = float(get_value(p, n))
            for c in _candidates(prof, 2.0 * s2, cur):
                rc = refit_at(p, n, c, show_against=r.loss)
                if rc.loss < r.loss - 0.5 * s2:
                    # taken when better by more than 1 sigma; another round of scans only when
                    # by more than 2 (the others have then moved enough to shift the profiles)
                    improved = improved or rc.loss < r.loss - 2.0 * s2
                    r, p = rc, rc.params
                    version += 1
                    history += [{"candidate": n, "value": c, "loss": rc.loss}]
            s2 = max(r.reduced_chi2, 1.0)
        if not improved:
            break
    if cont and scan:
        # the intervals at the final point (the estimates stay where the candidates put
        # them): a scan made before a candidate was taken is made again, on a finer grid
        stale = [n for n in scan if n not in flat and scanned_at.get(n) != version]
        Q = _basis(logs, p, names, cont, ex, sigma, channels) if stale else None
        for n in scan:
            if n in flat:
                continue
            if n in stale:
                prof = scan_at(p, n, Q, coarse=SCAN_FINAL, fine=0.005)
                if None in prof["interval"]:  # wider than the fine grid: the full one
                    prof = scan_at(p, n, Q)
                profiles[n] = prof
                say(prof, "final scan")
                # the finer grid can show a better plateau: try it for real
                if min(prof["loss"]) < r.loss - 0.5 * s2 and abs(prof["value"] / float(get_value(p, n)) - 1) > 1e-9:
                    rc = refit_at(p, n, prof["value"], show_against=r.loss)
                    if rc.loss < r.loss - 0.5 * s2:
                        r, p = rc, rc.params
                        history += [{"candidate": n, "value": prof["value"], "loss": rc.loss}]
            profiles[n]["value"] = float(get_value(p, n))
        r = fit_stage(logs, p, free=names, fixed=scan, options=ex, progress=progress, max_steps=options.polish_steps, round_steps=POLISH_ROUND,
                      sigma=sigma, channels=channels, final=True, report=False)
        p = r.params
    if r is None:  # only V_f^S free
        rr = _replay_residuals(logs, p, [], ex, sigma, channels)
        n_rr = _n_samples(prepare_all(logs, p, channels=channels, sigma=sigma, loop="replay"))
        r = FitResult(names=[], values=np.zeros(0), initial=np.zeros(0), stderr=np.zeros(0), correlation=np.zeros((0, 0)), singular_values=np.zeros(0),
                      unidentifiable=[], rmse=[], loss=0.5 * float(rr @ rr), initial_loss=0.5 * float(rr @ rr), converged=True, iterations=0, history=[],
                      params=p, method="lm", elapsed_s=0.0, n_residuals=n_rr, reduced_chi2=float(rr @ rr) / max(n_rr - len(scan), 1), friction="exact")
    # merge: the scanned V_f^S into the Gauss-Newton result, in the order of `free`
    vals, errs, unident = [], [], list(r.unidentifiable)
    for n in names:
        if n in scan:
            prof = profiles[n]
            lo, hi = prof["interval"]
            vals.append(prof["value"])
            # the profile is a staircase (a breakaway moves by whole ticks): its 1-sigma interval
            # is often one plateau, narrower than the scatter of the estimate; the standard
            # error is a quarter of the 2-sigma interval, which spans several plateaus
            lo2, hi2 = prof["interval_2sigma"]
            errs.append(math.inf if lo is None or hi is None else 0.25 * (hi2 - lo2) if lo2 is not None and hi2 is not None else 0.5 * (hi - lo))
            if lo is None or hi is None:
                g = prof["grid"]
                span = f"{g[0] if lo is None else lo:.4g} .. {g[-1] if hi is None else hi:.4g} {unit_of(n)}"
                side = "on either side" if lo is None and hi is None else "below" if lo is None else "above"
                unident.append(f"{n} is not bounded {side} by the data (the exact-friction loss is within 1 sigma of its minimum over {span}, "
                               "the scan's edge included): the logged pushes never rise slowly through it; a breakaway test would")
        else:
            i = r.names.index(n)
            vals.append(float(r.values[i]))
            errs.append(float(r.stderr[i]))
    # the Gauss-Newton errors hold V_f^S fixed; add what its uncertainty carries into the
    # others: refit them with each bounded V_f^S moved by -+ one standard error and add
    # ((theta+ - theta-) / 2)^2 to their variances (linear propagation along the profile)
    if cont and options.polish_propagate and any(np.isfinite(errs[names.index(n)]) and errs[names.index(n)] > 0 for n in scan):
        # refit the others with each bounded V_f^S moved by -+ one standard error. (A
        # linearised version, the least-squares response of the others to the change of
        # the residuals, overstated it: a breakaway one tick earlier is a jump that no
        # small change of the others undoes; measured, wheel V_f^K 2.05 cu against 0.24.)
        if progress is not None:
            print(f"  propagating the V_f^S uncertainty (two refits per bounded V_f^S){_since(t0)}", file=progress, flush=True)
        extra = np.zeros(len(cont))
        for n in scan:
            k = names.index(n)
            if not np.isfinite(errs[k]) or errs[k] <= 0:
                continue
            ends = []
            for sgn in (-1.0, 1.0):
                ends.append(np.asarray(refit_at(p, n, vals[k] + sgn * errs[k]).values, dtype=float))
            shift = 0.5 * (ends[1] - ends[0])
            extra += shift**2
            profiles[n]["shift_of_others_per_stderr"] = dict(zip(cont, map(float, shift)))
        for j, n in enumerate(cont):
            k = names.index(n)
            errs[k] = math.sqrt(errs[k] ** 2 + extra[j])
    nn = len(names)
    corr = np.full((nn, nn), np.nan)
    ci = [names.index(n) for n in r.names]
    if ci:
        corr[np.ix_(ci, ci)] = r.correlation
    for n in scan:
        corr[names.index(n), names.index(n)] = 1.0
    n_res = r.n_residuals
    s2f = 2.0 * r.loss / max(n_res - nn, 1)
    rmse = r.rmse
    if report:
        data_r = [prepare(lg, p, channels=list(MEASURED), sigma=sigma, loop="replay") for lg in logs]
        rmse = channel_rmse(p, data_r, logs, ex)
    return FitResult(
        names=names, values=np.asarray(vals), initial=np.array([float(get_value(params, n)) for n in names]), stderr=np.asarray(errs),
        correlation=corr, singular_values=r.singular_values, unidentifiable=unident, rmse=rmse, loss=r.loss, initial_loss=r.initial_loss,
        converged=r.converged, iterations=r.iterations, history=history, params=p, method="exact stick-slip replay" + (" (V_f^S by profile scans and candidate fits)" if profiles else ""),
        elapsed_s=time.perf_counter() - t0, n_residuals=n_res, reduced_chi2=s2f, warnings=_chi2_warning(s2f), friction="exact", profiles=profiles,
    )


def channel_rmse(p, data, logs, options: FitOptions) -> list[dict]:
    """Per-log, per-channel RMSE (FT offset removed) in the paper's units."""
    out = []
    for d, lg in zip(data, logs):
        r, _ = log_residuals(p, d, options)
        row = {"log": lg.path}
        for c, rc in r.items():
            ch = d.channels[c]
            raw = np.asarray(rc) * ch.sigma
            n = float(np.sum(np.asarray(ch.mask)))
            u, f = REPORT_UNITS[c]
            row[c] = {"rmse": float(np.sqrt(np.sum(raw**2) / n)) * f, "unit": u, "noise": ch.sigma * f, "samples": int(n)}
        out.append(row)
    return out


def simulate_log(p, log: ExperimentLog, options: FitOptions = FitOptions(), channels=None):
    """The model's closed-loop run for a log (reports, validation): (simulation, prepared data)."""
    d = prepare(log, p, channels=channels, loop="closed" if options.loop == "auto" else options.loop)
    return _simulate_log(p, d, options, None), d
