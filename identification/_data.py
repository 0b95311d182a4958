"""Experiment data prepared for the residuals: channels, noise levels, stacked logs.

A log (:class:`~identification.ExperimentLog`, SI units) becomes fixed-shape arrays
(:func:`prepare`): the references on the 10 ms control ticks, the applied voltages and
the encoder angles on the ticks (for the replays), the initial state (first encoder
readings, at rest, rod in static equilibrium), and per fitted channel the sample
positions on the simulation's fine grid (:data:`K_FINE` samples per control period,
linear interpolation), the measured values and the channel's noise level sigma_c
(:func:`default_sigma`). Several logs of one kind are padded and stacked
(:func:`stack_data`) so that the residuals run one compiled simulation over them.

What each stage needs from a log is checked here (:func:`lacks_voltages`,
:func:`lacks_encoders`), so that a stage can refuse a log with a message that names it.
"""

from __future__ import annotations

import json
import math
import weakref

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import mrhs_jax as mj

from ._errors import FitError
from ._log import MEASURED, ExperimentLog, LogError
from ._rig import NO_RIG, RigModel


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
    shipped log (0.4% without the encoders; docs/fit.md)."""
    chans = [c for c in MEASURED if c in log.data]
    if "p_b" in log.data:
        chans = [c for c in chans if c != "theta_w"]
    if "p_t" in log.data or "h_t" in log.data:
        chans = [c for c in chans if c != "theta_a"]
    return chans



REPORT_UNITS = {"theta_w": ("deg", 180 / math.pi), "theta_a": ("deg", 180 / math.pi), "gamma_c": ("N m", 1.0),
                "p_b": ("mm", 1e3), "h_b": ("mm", 1e3), "p_t": ("mm", 1e3), "h_t": ("mm", 1e3)}


class _Channel(eqx.Module):
    i0: jax.Array  # index into the fine simulation grid
    w: jax.Array  # linear-interpolation weight
    y: jax.Array  # measured values (0 where missing)
    mask: jax.Array  # 1 where present
    sigma: float = eqx.field(static=True)
    offset_free: bool = eqx.field(static=True)


class LogData(eqx.Module):
    reference: mj.Reference
    voltages: jax.Array | None
    meas: jax.Array | None  # encoder angles on the ticks (rad), for the corrected replay
    fb_gain: jax.Array | None  # factor on the controllers' gains: 0 = plain replay (same compiled code)
    control: tuple  # (wheel, antenna) Control of this experiment: the log's "# control:" line over the parameters'
    q0: jax.Array
    channels: dict
    rig: RigModel = eqx.field(static=True, default=NO_RIG)  # the rig's terms solved for in the residuals (identification/_rig.py)
    step: float = eqx.field(static=True, default=0.0025)  # the fine grid's step (s): Ts / K_FINE
    # (no sample count among the fields: a static field is part of a compiled program's
    # key, and logs of one shape that dropped different samples would not share programs;
    # :func:`n_samples` counts the masks)


K_FINE = 4  # simulation samples per control period for channels off the tick grid
SAMPLE_BLOCK = 256  # a channel faster than K_FINE samples per tick is padded to a multiple of this
TICK_STEPS_PER_OCTAVE = 8  # a log's ticks are padded to the next of this many sizes per octave (a power of two; 0: not padded)


def tick_bucket(n: int) -> int:
    """The number of control ticks that :func:`prepare` pads a log of `n` ticks to: the next
    multiple of 2^(bits(n - 1) - 4), one of :data:`TICK_STEPS_PER_OCTAVE` = 8 sizes per
    octave (1001 ticks -> 1024, 801 -> 832, 601 -> 640; at most 12.5% more, the padding
    masked out). A compiled program is keyed by the data's shapes, so logs whose durations
    fall in one bucket share every program of a fit, and a new log of a nearby duration
    needs no compilation (docs/performance.md, "Fit", has the times)."""
    if TICK_STEPS_PER_OCTAVE <= 0 or n <= 2 * TICK_STEPS_PER_OCTAVE:
        return n
    step = 1 << max(0, (n - 1).bit_length() - TICK_STEPS_PER_OCTAVE.bit_length())  # (a power of two)
    return -(-n // step) * step


def channel_size(n: int, ticks: int) -> int:
    """The length that :func:`prepare` pads a channel of `n` samples to (the padding masked
    out) on a log padded to `ticks` control ticks (:func:`tick_bucket`): K_FINE samples per tick (the fine grid the
    samples are interpolated from; every sensor up to 400 Hz at 10 ms), so that logs of
    one duration have the same shapes whatever samples their sensors dropped, and share
    their compiled programs (a sensor that drops a few samples would otherwise give every
    new log shapes of its own, and every program of the fit compiled again); a faster
    channel, in blocks of :data:`SAMPLE_BLOCK`."""
    return K_FINE * ticks if n <= K_FINE * ticks else -(-n // SAMPLE_BLOCK) * SAMPLE_BLOCK


def prepare(log: ExperimentLog, params, *, channels=None, sigma=None, loop: str = "auto", feedback_gain: float = 1.0) -> LogData:
    """Turn a log into fixed-shape arrays for the residuals.

    The controller constants are the experiment's: a ``# control: {json}`` metadata line
    (names and values as :func:`mrhs_jax.with_control` takes them) sets them for this
    log; the others are those of `params`. The ticks are padded to :func:`tick_bucket`'s
    size (references and measured angles held, voltages zero, no samples there), each
    channel to :func:`channel_size`'s.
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
    # padded to the bucket's ticks (the references held, as stack_data pads): causal, so the
    # log's own ticks simulate as without; the padded ticks carry no samples
    K = tick_bucket(ticks.size)
    ref = _held_reference(ref, K)
    has_v = all(n in log.data and np.all(np.isfinite(_on_ticks(log, n, ticks))) for n in ("V_w", "V_a"))
    if loop == "auto":
        loop = "closed"
    meas = fb_gain = None
    if loop in ("replay", "feedback"):
        if not has_v:
            raise LogError(f"{log.path}: loop '{loop}' needs the applied voltages V_w and V_a on every tick")
        V = _pad(np.stack([_on_ticks(log, "V_w", ticks), _on_ticks(log, "V_a", ticks)], axis=1), K, "zero")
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
            meas = _pad(np.stack(cols, axis=1), K, "edge")
            # float64, not weakly typed: the same key as a stacked log's part (a fit of one log and one of several share programs)
            fb_gain = jnp.asarray(np.float64(feedback_gain if loop == "feedback" else 0.0))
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
    for c in use:
        t, y = log.channel(c)
        keep = (t >= tf[0]) & (t <= tf[-1])
        t, y = t[keep], y[keep]
        if t.size == 0:
            continue
        pos = (t - tf[0]) / (Ts / K_FINE)
        i0 = np.clip(np.floor(pos).astype(int), 0, tf.size - 2)
        w = pos - i0
        # padded to the duration's size: index 0, weight 0, masked out
        size = channel_size(t.size, K)
        pad = lambda a, dtype=float: _pad(np.asarray(a, dtype=dtype), size, "zero")  # noqa: E731
        chans[c] = _Channel(i0=pad(i0, int), w=pad(w), y=pad(y), mask=pad(np.ones(t.size)), sigma=float(sig[c]), offset_free=(c == "gamma_c"))
    return LogData(reference=ref, voltages=V, meas=meas, fb_gain=fb_gain, control=(params.wheel_control, params.antenna_control), q0=q0,
                   channels=chans, rig=log.rig or NO_RIG, step=float(Ts) / K_FINE)


def _held_reference(ref: mj.Reference, K: int) -> mj.Reference:
    """`ref` run on to `K` ticks, every reference held at its last value (on the host: no
    compiled operation per shape)."""
    n = int(ref.t.shape[0])
    if K <= n:
        return ref
    t = np.asarray(ref.t)
    t = np.concatenate([t, t[-1] + (t[1] - t[0]) * np.arange(1, K - n + 1)])
    return mj.Reference(t=jnp.asarray(t), p_b=_pad(ref.p_b, K, "edge"), theta_w=_pad(ref.theta_w, K, "edge"), theta_a=_pad(ref.theta_a, K, "edge"))


class _Stacked(eqx.Module):
    """Several logs' data padded to one shape and stacked on a leading axis, so that a fit
    of several logs compiles the simulation once. The fit calls its programs log by log
    (:func:`~identification._residuals.by_log`: the same single-log program for each of
    :meth:`parts`, in threads); inside a compiled program the residuals run over the
    stacked logs at once (``jax.vmap``), not one after the other (``jax.lax.map``): the
    compiled loops are bound by their kernel count, which a batch shares, so the vmapped
    residuals and Jacobian run and compile faster (docs/performance.md, "Fit", has the
    ratios; a compute-bound integrator would favour ``lax.map``)."""

    d: LogData
    n_logs: int = eqx.field(static=True)

    def parts(self) -> tuple:
        """The padded logs, one :class:`LogData` each (the same shapes and static fields, so
        one compiled program serves them all): the stacked arrays' rows copied out on the
        host, with no compiled operation, once per stacked object (a fit calls its programs
        a hundred times on one; the copy takes about 3 ms for the README's two logs)."""
        key = id(self)
        got = _PARTS.get(key)
        if got is None:
            leaves, treedef = jax.tree_util.tree_flatten(self.d)
            host = [np.asarray(a) for a in leaves]
            got = tuple(jax.tree_util.tree_unflatten(treedef, jax.device_put([a[i] for a in host])) for i in range(self.n_logs))
            _PARTS[key] = got
            weakref.finalize(self, _PARTS.pop, key, None)
        return got


_PARTS: dict[int, tuple] = {}  # id of a live _Stacked -> its parts (dropped with it)


def _pad(a, n: int, mode: str):
    """`a` (ticks or samples first) padded to `n` rows, on the host (no compiled operation
    per shape): its last row repeated ("edge") or zeros ("zero"); a JAX array."""
    k = n - a.shape[0]
    if k <= 0:
        return jnp.asarray(a)
    a = np.asarray(a)
    tail = np.repeat(a[-1:], k, axis=0) if mode == "edge" else np.zeros((k,) + a.shape[1:], a.dtype)
    return jnp.asarray(np.concatenate([a, tail]))


def _compatible(d: LogData, d0: LogData) -> bool:
    """Whether `d` can be padded to the shapes of `d0` (or stacked with it): the same
    channels, loop and voltages, initial-state size and channel noise levels."""
    return (set(d.channels) == set(d0.channels) and (d.voltages is None) == (d0.voltages is None) and (d.meas is None) == (d0.meas is None)
            and (d.fb_gain is None) == (d0.fb_gain is None) and d.q0.shape == d0.q0.shape and d.rig == d0.rig and d.step == d0.step
            and all(d.channels[c].sigma == d0.channels[c].sigma and d.channels[c].offset_free == d0.channels[c].offset_free for c in d0.channels))


def _padded(d: LogData, K: int, sizes: dict) -> LogData:
    """`d` padded to `K` ticks and `sizes[c]` samples per channel: references and measured
    angles held at their last value, voltages zero, samples masked out."""
    ref = _held_reference(d.reference, K)
    chans = {c: _Channel(i0=_pad(ch.i0, sizes[c], "zero"), w=_pad(ch.w, sizes[c], "zero"), y=_pad(ch.y, sizes[c], "zero"),
                         mask=_pad(ch.mask, sizes[c], "zero"), sigma=ch.sigma, offset_free=ch.offset_free) for c, ch in d.channels.items()}
    return LogData(reference=ref, voltages=None if d.voltages is None else _pad(d.voltages, K, "zero"),
                   meas=None if d.meas is None else _pad(d.meas, K, "edge"), fb_gain=d.fb_gain, control=d.control, q0=d.q0,
                   channels=chans, rig=d.rig, step=d.step)


def _ticks(d: LogData) -> int:
    return int(d.reference.t.shape[0])


def stack_data(data):
    """One :class:`_Stacked` for several prepared logs of one kind (same channels, loop
    and voltages), else the tuple unchanged. Shorter logs are padded: references and
    measured angles held at their last value, voltages zero, samples masked out (their
    residuals are exactly zero and do not count in the degrees of freedom)."""
    data = tuple(data)
    if len(data) < 2:
        return data
    d0 = data[0]
    if not all(_compatible(d, d0) for d in data):
        return data
    K = max(_ticks(d) for d in data)
    sizes = {c: max(int(e.channels[c].y.shape[0]) for e in data) for c in d0.channels}
    padded = [_padded(d, K, sizes) for d in data]
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *padded)
    return _Stacked(d=stacked, n_logs=len(data))


def pad_like(d: LogData, shapes) -> LogData:
    """`d` padded (as :func:`stack_data` pads: the padding masked out, its residuals
    exactly zero) to the shapes of the shortest of `shapes` (prepared logs) that holds it,
    so that its simulation runs the program already compiled for them (the validation
    logs after a fit, when no longer than the fitted ones); `d` itself where none has its
    kind (:func:`stack_data`'s rule) and is at least as long in ticks and in every
    channel's samples. A closed loop is causal: the simulation of the log's own ticks is
    the same, the padded ticks run on with the references held."""
    fits = [e for e in shapes if _compatible(d, e) and _ticks(e) >= _ticks(d)
            and all(int(e.channels[c].y.shape[0]) >= int(ch.y.shape[0]) for c, ch in d.channels.items())]
    if not fits:
        return d
    e = min(fits, key=_ticks)
    if _ticks(e) == _ticks(d) and all(e.channels[c].y.shape == ch.y.shape for c, ch in d.channels.items()):
        return d
    return _padded(d, _ticks(e), {c: int(e.channels[c].y.shape[0]) for c in d.channels})


def n_samples(data) -> int:
    """The number of residuals that count (padding excluded)."""
    logs = [data.d] if isinstance(data, _Stacked) else list(data)
    return int(sum(np.sum(np.asarray(ch.mask) > 0) for d in logs for ch in d.channels.values()))


def n_nuisance(data) -> int:
    """The number of values the residuals solve for per log (the FT offset, the rig's
    terms: :meth:`~identification.RigModel.n_terms`): degrees of freedom they take."""
    if isinstance(data, _Stacked):
        return data.n_logs * data.d.rig.n_terms(data.d.channels)
    return int(sum(d.rig.n_terms(d.channels) for d in data))


_n_samples = n_samples


def prepare_all(logs, params, **kw):
    """:func:`prepare` for every log, stacked (:func:`stack_data`) where they allow."""
    return stack_data(prepare(lg, params, **kw) for lg in logs)


def log_control(log: ExperimentLog, params):
    """`params` with the controller constants of the log's ``# control:`` line, if any."""
    raw = log.meta.get("control")
    if not raw:
        return params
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

def exact_only_log(log: ExperimentLog) -> bool:
    """True for a log marked ``# fit: exact-only`` (e.g. a breakaway test: the smooth
    friction law creeps where the robot sticks, so the log enters the exact-friction
    stage only)."""
    return log.meta.get("fit", "").strip().lower() == "exact-only"


def lacks_voltages(log: ExperimentLog, Ts: float) -> str | None:
    """Why `log` cannot be replayed (None if it can): the applied voltages ``V_w`` and
    ``V_a`` must be on every control tick of period `Ts` (s)."""
    miss = [n for n in ("V_w", "V_a") if n not in log.data]
    if miss:
        return f"{log.path}: no {' and no '.join(miss)} column (the applied voltages)"
    ticks = log.ticks(Ts)
    for n in ("V_w", "V_a"):
        bad = int(np.sum(~np.isfinite(_on_ticks(log, n, ticks))))
        if bad:
            return f"{log.path}: {n} is missing on {bad} of {ticks.size} control ticks (the replay needs the applied voltage on every tick)"
    return None


def lacks_encoders(log: ExperimentLog) -> str | None:
    """Why `log` cannot drive the observer (None if it can): it needs the encoder channels
    ``theta_w`` and ``theta_a``."""
    miss = [n for n in ("theta_w", "theta_a") if n not in log.data]
    return f"{log.path}: no {' and no '.join(miss)} column (the encoder angles)" if miss else None


def channel_layout(data) -> list[tuple[int, str, np.ndarray]]:
    """Where each (log, channel) lies in the residual vector of `data` (what
    :func:`~identification._residuals.residual_vector` returns for it): a list of
    ``(log index, channel, indices)``, padding left out."""
    out = []
    if isinstance(data, _Stacked):
        chans = sorted(data.d.channels)
        sizes = [int(data.d.channels[c].y.shape[1]) for c in chans]
        block = sum(sizes)
        for i in range(data.n_logs):
            off = i * block
            for c, n in zip(chans, sizes):
                m = np.asarray(data.d.channels[c].mask[i]) > 0
                out.append((i, c, off + np.nonzero(m)[0]))
                off += n
        return out
    off = 0
    for i, d in enumerate(data):
        for c in sorted(d.channels):
            n = int(d.channels[c].y.shape[0])
            out.append((i, c, off + np.nonzero(np.asarray(d.channels[c].mask) > 0)[0]))
            off += n
    return out
