"""Vibration-free moves: references optimised through the closed loop, and the ZV/ZVD
input shapers they are measured against.

A :class:`Move` takes the antenna from theta_0 to theta_1 and/or the platform by dp in T
seconds, starting at rest in static equilibrium. Its residual vibration is the RMS, over
the `settle` seconds after the move ends, of the tip deflection w(L, t) (eq. (31)) and of
the base moment Gamma_c (moment balance, as the FT sensor reads it), each about its mean
over that window (a rod at rest in a new static pose has no vibration).

- :func:`quintic_move`: the quintic reference of the presets (zero velocity and
  acceleration at both ends).
- :func:`zv_shaper`, :func:`zvd_shaper` (:class:`InputShaper`): the classical shapers of
  one mode (Singer and Seering), built from the model's first mode by
  :func:`first_mode_shaper`; :func:`shaped_quintic` applies one to the quintic so that the
  shaped move ends at the same time T.
- :func:`shape_move`: the reference quintic + sum_k c_k phi_k (:class:`ShapedMoveBasis`,
  per channel a :class:`ChannelBasis`: windowed oscillations at the rod's first natural
  frequencies with polynomial envelopes, slow windowed terms), c optimised by
  Levenberg-Marquardt on forward-mode derivatives through the closed loop, by default the
  paper's (``SimOptions(friction="exact")``: exact stick-slip, quantised encoders), or a
  smooth surrogate (``SimOptions(friction="smooth", quantization=False)``, :class:`mrhs_jax.SimOptions`);
  :func:`residual_vibration` checks any reference with the exact
  stick-slip law and quantised encoders.
- :class:`MotionLimits`: the speed, acceleration and travel limits a reference must keep
  (also used by :mod:`identification` to design experiments).
"""

from __future__ import annotations

import dataclasses
import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._errors import MRHSError
from ._kinematics import wheel_angle_from_position
from ._modal import modes
from ._options import SimOptions
from ._params import Params, with_n_modes
from ._reference import Reference, tick_times, top_speeds
from ._simulate import simulate


class ShapingError(MRHSError, ValueError):
    """A move or a shaper that cannot be built (e.g. a shaper longer than the move)."""


# --------------------------------------------------------------------------------------
# Limits
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class MotionLimits:
    """What a reference may ask of the robot (the experimenter's choice, documented defaults).

    - `speed_fraction`: of each motor's top speed A V_sat / B (Table II), 1.
    - `platform_acceleration`: |p_b*''| bound, m/s^2.
    - `antenna_acceleration`: |theta_a*''| bound, rad/s^2 (keeps the rod's deflection small:
      50 rad/s^2 bends the nominal rod statically by about 7 mm at the tip).
    - `platform_travel`: |p_b*| bound about the start, m.
    - `antenna_range`: |theta_a*| bound, rad.
    """

    speed_fraction: float = 0.5
    platform_acceleration: float = 1.0
    antenna_acceleration: float = 50.0
    platform_travel: float = 0.3
    antenna_range: float = math.radians(30.0)

    def bounds(self, params: Params) -> dict[str, float]:
        """Each bound in SI units: theta_w_d and theta_a_d (rad/s), p_b_d (m/s, implied by theta_w_d), p_b_dd (m/s^2), theta_a_dd (rad/s^2), p_b (m), theta_a (rad)."""
        vw, va = top_speeds(params)
        R, e = float(params.platform.R), float(params.platform.e)
        # p_b_d: |dp_b/dtheta_w| >= R - e, so a platform at this speed keeps the wheel's bound
        return {"theta_w_d": self.speed_fraction * vw, "theta_a_d": self.speed_fraction * va, "p_b_d": self.speed_fraction * vw * (R - e),
                "p_b_dd": self.platform_acceleration, "theta_a_dd": self.antenna_acceleration,
                "p_b": self.platform_travel, "theta_a": self.antenna_range}

    def _ratios(self, params: Params, ref: Reference, bounds):
        Ts = params.Ts
        d = lambda x: jnp.diff(x) / Ts  # noqa: E731
        sig = {"theta_w_d": d(ref.theta_w), "theta_a_d": d(ref.theta_a), "p_b_dd": d(d(ref.p_b)), "theta_a_dd": d(d(ref.theta_a)),
               "p_b": ref.p_b - ref.p_b[0], "theta_a": ref.theta_a}
        b = self.bounds(params) if bounds is None else bounds
        return {k: jnp.abs(v) / b[k] for k, v in sig.items()}  # p_b_d is implied by theta_w_d

    def usage(self, params: Params, ref: Reference, bounds: dict | None = None) -> dict:
        """The largest |signal| / bound of each limit over the reference ((K,) ticks; finite
        differences at the control period). Values <= 1 keep the limit. JAX-traceable when
        `bounds` (from :meth:`bounds`, computed outside the trace) is given."""
        return {k: jnp.max(v) for k, v in self._ratios(params, ref, bounds).items()}

    def penalty(self, params: Params, ref: Reference, bounds: dict | None = None):
        """Smooth penalty: sum over limits and ticks of max(|signal| / bound - 1, 0)^2, 1
        (traceable with `bounds` given, as :meth:`usage`)."""
        return sum(jnp.sum(jnp.maximum(v - 1.0, 0.0) ** 2) for v in self._ratios(params, ref, bounds).values())


def check_motion_limits(params: Params, ref: Reference, limits: MotionLimits, what: str = "reference") -> dict[str, float]:
    """The usage of every limit (see :meth:`MotionLimits.usage`); raise :class:`ShapingError` past one."""
    use = {k: float(v) for k, v in limits.usage(params, ref).items()}
    over = {k: v for k, v in use.items() if v > 1.0 + 1e-9}
    if over:
        raise ShapingError(f"{what} exceeds its limits: " + ", ".join(f"{k} at {v:.3g} x its bound" for k, v in over.items()))
    return use


# --------------------------------------------------------------------------------------
# Moves, quintic references, input shapers
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Move:
    """A point-to-point move from rest to rest.

    - `theta_0`, `theta_1`: antenna angle at the start and the end, rad.
    - `dp`: platform displacement, m.
    - `duration`: T, s; the move starts at t = 0 and its reference ends at T.
    - `settle`: the window after T over which the residual vibration is measured, s.
    """

    theta_0: float = 0.0
    theta_1: float = 0.0
    dp: float = 0.0
    duration: float = 1.0
    settle: float = 2.0

    def __post_init__(self):
        if not self.duration > 0 or not self.settle > 0:
            raise ShapingError(f"a move needs a positive duration and settle window, got T = {self.duration} s, settle = {self.settle} s")
        if self.theta_0 == self.theta_1 and self.dp == 0:
            raise ShapingError("the move moves nothing: give theta_0 != theta_1 and/or dp != 0")

    def arrays(self):
        return jnp.asarray([self.theta_0, self.theta_1, self.dp, self.duration], dtype=jnp.float64)


def _s5(tau):
    tau = jnp.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def _reference(params: Params, t, p_b, theta_a) -> Reference:
    return Reference(t=jnp.asarray(t), p_b=p_b, theta_w=wheel_angle_from_position(params, p_b), theta_a=theta_a)


def horizon_ticks(params: Params, horizon: float) -> np.ndarray:
    return tick_times(params, horizon)


def quintic_move(params: Params, move: Move, horizon: float | None = None) -> Reference:
    """The presets' quintic move: x(t) = x_0 + (x_1 - x_0) s(t / T), s = 10 tau^3 - 15 tau^4 + 6 tau^5,
    on the ticks of [0, `horizon`] (default T + settle)."""
    t = jnp.asarray(tick_times(params, horizon or move.duration + move.settle))
    s = _s5(t / move.duration)
    return _reference(params, t, move.dp * s, move.theta_0 + (move.theta_1 - move.theta_0) * s)


@dataclasses.dataclass(frozen=True)
class InputShaper:
    """A sequence of impulses: amplitudes A_i (summing to 1) at times t_i (s, t_0 = 0)."""

    amplitudes: tuple
    times: tuple
    name: str = "shaper"

    @property
    def length(self) -> float:
        return float(self.times[-1])


def zv_shaper(omega: float, zeta: float = 0.0) -> InputShaper:
    """Zero-vibration shaper of a mode of natural frequency `omega` (rad/s) and damping `zeta`:
    A = [1, K] / (1 + K), t = [0, pi / omega_d], K = exp(-zeta pi / sqrt(1 - zeta^2)),
    omega_d = omega sqrt(1 - zeta^2)."""
    K, wd = _shaper_constants(omega, zeta)
    return InputShaper((1 / (1 + K), K / (1 + K)), (0.0, math.pi / wd), "ZV")


def zvd_shaper(omega: float, zeta: float = 0.0) -> InputShaper:
    """Zero-vibration-derivative shaper: A = [1, 2K, K^2] / (1 + K)^2, t = [0, pi, 2 pi] / omega_d."""
    K, wd = _shaper_constants(omega, zeta)
    n = (1 + K) ** 2
    return InputShaper((1 / n, 2 * K / n, K * K / n), (0.0, math.pi / wd, 2 * math.pi / wd), "ZVD")


def _shaper_constants(omega, zeta):
    if not omega > 0 or not 0 <= zeta < 1:
        raise ShapingError(f"a shaper needs omega > 0 and 0 <= zeta < 1, got {omega}, {zeta}")
    return math.exp(-zeta * math.pi / math.sqrt(1 - zeta * zeta)), omega * math.sqrt(1 - zeta * zeta)


def first_mode(params: Params) -> tuple[float, float]:
    """The rod's first natural frequency omega_1 (rad/s, clamped-free, eq. (21)) and damping ratio."""
    m = modes(params)
    return float(m.omega[0]), float(jnp.atleast_1d(m.zeta)[0])


def first_mode_shaper(params: Params, kind=zvd_shaper) -> InputShaper:
    """`kind` (:func:`zv_shaper` or :func:`zvd_shaper`) on the model's first mode."""
    return kind(*first_mode(params))


def shaped_quintic(params: Params, move: Move, shaper: InputShaper, horizon: float | None = None) -> Reference:
    """The quintic of duration T - (shaper length) convolved with the shaper's impulses:
    x(t) = sum_i A_i q(t - t_i), so that the shaped move also ends at T."""
    T0 = move.duration - shaper.length
    if not T0 > 0:
        raise ShapingError(f"the {shaper.name} shaper lasts {shaper.length:.3f} s, not shorter than the move's {move.duration} s")
    t = jnp.asarray(tick_times(params, horizon or move.duration + move.settle))
    s = sum(a * _s5((t - ti) / T0) for a, ti in zip(shaper.amplitudes, shaper.times))
    return _reference(params, t, move.dp * s, move.theta_0 + (move.theta_1 - move.theta_0) * s)


# --------------------------------------------------------------------------------------
# Residual vibration and the shaped move
# --------------------------------------------------------------------------------------


def _window_rms(t, x, T, settle):
    mask = ((t >= T - 1e-9) & (t < T + settle - 1e-9)).astype(x.dtype)
    n = jnp.sum(mask)
    mean = jnp.sum(x * mask) / n
    return jnp.sqrt(jnp.sum(((x - mean) * mask) ** 2) / n)


def residual_vibration(params: Params, ref: Reference, move: Move, *, friction: str = "exact", quantization: bool = True, **sim_kw) -> dict:
    """RMS of w(L, t) (m) and of Gamma_c (N m, moment balance) over [T, T + settle], each about
    its mean there, for the closed loop run on `ref`. Also returns the simulation (``"run"``)
    and, with exact friction, ``"last_slip_s"``: per motor (``"wheel"``, ``"antenna"``) the
    time (s) of the last control tick at which it slips, None where it never does (see
    :func:`moving_after_move`)."""
    run = simulate(params, ref, friction=friction, quantization=quantization, **sim_kw)
    T = move.duration
    out = {"w_tip_rms": float(_window_rms(run.t, run.w_tip, T, move.settle)),
           "gamma_c_rms": float(_window_rms(run.t, run.gamma_c_balance, T, move.settle))}
    if friction == "exact":
        out["last_slip_s"] = _last_slips(run)
    out["run"] = run
    return out


SHAPING_TOLERANCE = 0.01  # the largest change of the shaped residual at the finer step, relative to the quintic's


def residual_vibration_convergence(params: Params, ref: Reference, move: Move, shaped: dict, quintic: dict, factor: int = 2) -> dict:
    """The shaping's check of its own simulation: the residual vibration of `ref` (the shaped
    move, whose :func:`residual_vibration` at the default step is `shaped`) again with
    `factor` times the solver steps per period (exact stick-slip, quantised encoders). Each
    of w(L) and Gamma_c must change by at most :data:`SHAPING_TOLERANCE` of the quintic's
    residual `quintic` (so the "x lower" ratio the shaping reports holds). JSON-ready."""
    from ._simulate import default_substeps

    n = default_substeps(params.n_modes, params.Ts)
    fine = residual_vibration(params, ref, move, friction="exact", quantization=True, substeps=factor * n)
    change = max(abs(fine[k] - shaped[k]) / quintic[k] for k in ("w_tip_rms", "gamma_c_rms"))
    return {"passed": bool(change <= SHAPING_TOLERANCE), "substeps": n, "fine_substeps": factor * n, "largest_change": float(change),
            "tolerance": SHAPING_TOLERANCE, "w_tip_rms": shaped["w_tip_rms"], "fine_w_tip_rms": fine["w_tip_rms"],
            "gamma_c_rms": shaped["gamma_c_rms"], "fine_gamma_c_rms": fine["gamma_c_rms"]}


def _last_slips(run) -> dict:
    """Per motor (``"wheel"``, ``"antenna"``) the time (s) of the last control tick at
    which it slips in `run` (exact friction), None where it never does."""
    t = np.asarray(run.t)
    slipping = ~np.asarray(run.stuck, dtype=bool)
    return {m: (float(t[np.nonzero(slipping[:, i])[0][-1]]) if slipping[:, i].any() else None) for i, m in enumerate(("wheel", "antenna"))}


def moving_after_move(residual: dict, move: Move, params: Params) -> dict[str, float]:
    """The motors still slipping after the move has ended: motor -> seconds after T of its
    last slip (from ``residual["last_slip_s"]`` of :func:`residual_vibration`), for those
    that slip later than one control period after T.

    A motor whose reference has stopped but which keeps slipping is its position loop
    correcting about the target: with Table II's wheel loop (a minimum push of 350 cu
    against V_f^S = 340 and V_f^K = 18.6 cu, a 20 ms delay), a lurch from rest moves the
    wheel about 3 encoder counts, more than the dead band of +-1 count, so a small error
    starts a hunt that ends only where a lurch happens to land inside the band
    (docs/design.md, "Moves"; ``benchmarks/trials/wheel_hunting.py``). The rod's vibration
    after the move is then set by those lurches, whatever the reference before T."""
    last = residual.get("last_slip_s") or {}
    T = move.duration
    return {m: tl - T for m, tl in last.items() if tl is not None and tl > T + params.Ts + 1e-9}


class ChannelBasis(eqx.Module):
    """The correction terms of one channel of a :class:`ShapedMoveBasis`, each times the
    window W(tau) = sin^3(pi tau), tau = t / T (x, x' and x'' vanish at both ends, so the
    end points are kept): tau^j cos(omega_m t) and tau^j sin(omega_m t) for the rod's first
    `n_modes` natural frequencies omega_m (eq. (21)) and `n_envelope` powers j = 0..n-1,
    then `n_slow` slow terms cos(k pi tau), k = 0..n_slow-1:
    2 n_envelope n_modes + n_slow terms."""

    n_envelope: int = eqx.field(static=True, default=3)
    n_modes: int = eqx.field(static=True, default=2)
    n_slow: int = eqx.field(static=True, default=0)

    def __check_init__(self):
        if self.n_envelope < 1 or self.n_modes < 0 or self.n_slow < 0:
            raise ShapingError(f"a ChannelBasis needs n_envelope >= 1, n_modes >= 0, n_slow >= 0; got "
                               f"{self.n_envelope}, {self.n_modes}, {self.n_slow}")

    @property
    def size(self) -> int:
        return 2 * self.n_envelope * self.n_modes + self.n_slow

    def rows(self, t, tau, omegas):
        """The terms at the times `t` (``(size, K)``)."""
        W = jnp.sin(jnp.pi * tau) ** 3
        out = []
        if self.n_modes:
            pw = jnp.stack([tau**j for j in range(self.n_envelope)])
            wt = jnp.asarray(omegas)[: self.n_modes, None] * t[None, :]
            cs = jnp.stack([jnp.cos(wt), jnp.sin(wt)], axis=1)  # (modes, 2, K)
            out.append((cs[:, None, :, :] * pw[None, :, None, :] * W).reshape(-1, t.shape[0]))
        if self.n_slow:
            out.append(jnp.stack([jnp.cos(k * jnp.pi * tau) * W for k in range(self.n_slow)]))
        return jnp.concatenate(out) if out else jnp.zeros((0, t.shape[0]))


class ShapedMoveBasis(eqx.Module):
    """The correction added to the quintic s(tau) of a move:
    theta_a*(t) = theta_0 + (theta_1 - theta_0) s(tau) + a_a c_a . antenna(t),
    p_b*(t) = dp (s(tau) + c_p . platform(t)), each channel a :class:`ChannelBasis`;
    a_a = theta_1 - theta_0, or 1 rad when the move keeps the antenna's angle: the antenna,
    the fast actuator, may then move during a platform move to cancel the rod's ring, and
    is back at theta_1 at T. The platform's correction exists where dp != 0.

    Defaults: the antenna at the rod's first two natural frequencies (the second mode,
    6.3 omega_1, rings in Gamma_c after a move stops with stick-slip; the tip deflection
    barely sees it); the platform by six slow terms only: its loop passes about 1 Hz, and
    the acceleration bound allows a 10 Hz correction of a quarter of a millimetre.
    """

    antenna: ChannelBasis = ChannelBasis()
    platform: ChannelBasis = ChannelBasis(n_modes=0, n_slow=6)

    def sizes(self, move: Move) -> tuple[int, int]:
        """The coefficients of each channel on `move` (antenna's, platform's)."""
        return self.antenna.size, (self.platform.size if move.dp != 0 else 0)

    def n_coefficients(self, move: Move) -> int:
        return sum(self.sizes(move))

    @property
    def n_modes(self) -> int:
        return max(self.antenna.n_modes, self.platform.n_modes)

    def frequencies(self, params: Params) -> np.ndarray:
        """omega_1..omega_n_modes (rad/s) of the rod of `params` (clamped-free, eq. (21))."""
        if self.n_modes == 0:
            return np.zeros(0)
        return np.asarray(modes(with_n_modes(params, max(params.n_modes, self.n_modes))).omega[: self.n_modes], dtype=float)

    def signals(self, t, arrs, omegas, c_a, c_p):
        th0, th1, dp, T = arrs[0], arrs[1], arrs[2], arrs[3]
        tau = jnp.clip(t / T, 0.0, 1.0)
        s = _s5(tau)
        amp = jnp.where(th1 != th0, th1 - th0, 1.0)
        theta = th0 + (th1 - th0) * s + amp * (c_a @ self.antenna.rows(t, tau, omegas))
        p = dp * (s + c_p @ self.platform.rows(t, tau, omegas))
        return p, theta


DEFAULT_BASIS = ShapedMoveBasis()


@dataclasses.dataclass
class ShapedMove:
    """The result of :func:`shape_move`: the optimised `reference` (:class:`Reference`), its
    `coefficients`, the objective `history` (|r|^2 per Levenberg-Marquardt step, 2 = the quintic),
    and the residual vibration of the quintic (`before`) and of the result (`after`) in the
    loop of the optimisation (dicts of the RMS entries of :func:`residual_vibration`: ``"w_tip_rms"``, ``"gamma_c_rms"``)."""

    move: Move
    reference: Reference
    coefficients: np.ndarray
    history: list
    before: dict
    after: dict
    limits_usage: dict


def shaped_reference(params: Params, move: Move, coefficients, basis: ShapedMoveBasis = DEFAULT_BASIS,
                     horizon: float | None = None) -> Reference:
    """The reference of :class:`ShapedMoveBasis` with `coefficients` (antenna's first, then the platform's)."""
    t = jnp.asarray(tick_times(params, horizon or move.duration + move.settle))
    n_a, n_p = basis.sizes(move)
    c = jnp.asarray(coefficients, dtype=jnp.float64)
    if c.shape != (n_a + n_p,):
        raise ShapingError(f"{c.shape[0] if c.ndim == 1 else c.shape} coefficients for a basis of {n_a + n_p} on this move")
    ca, cp = c[:n_a], (c[n_a:] if n_p else jnp.zeros(basis.platform.size))
    p, th = basis.signals(t, move.arrays(), basis.frequencies(params), ca, cp)
    return _reference(params, t, p, th)


# the loop shape_move differentiates by default: the paper's, exact stick-slip friction
# (located by events) and quantised encoders, the residual vibration it minimises the one
# residual_vibration checks. Derivatives by forward mode through the events (the instants
# where a motor sticks or breaks away move with the reference), the quantiser's straight
# through; the objective is piecewise smooth (a breakaway that moves by a tick is a small
# jump), and a Levenberg-Marquardt step is taken only where it lowers it. The smooth
# surrogate, SimOptions(friction="smooth", quantization=False), is cheaper and smooth, but
# its motors creep where the exact law sticks, so what it cancels is partly lost with exact
# friction (docs/design.md, "Moves").
DEFAULT_LOOP = SimOptions(friction="exact", quantization=True)


def shape_move(params: Params, move: Move, *, limits: MotionLimits = MotionLimits(), basis: ShapedMoveBasis = DEFAULT_BASIS,
               loop: SimOptions = DEFAULT_LOOP, steps: int = 8, penalty_weight: float = 100.0,
               horizon: float | None = None, progress=None) -> ShapedMove:
    """Optimise a vibration-free reference for `move` by gradients through the closed loop.

    The residual vector r(c) holds, over the window [T, T + settle], the tip deflection and
    the base moment about their window means, each divided by the quintic's RMS and by
    sqrt(samples), so that |r|^2 = rms_w^2 / rms_w,q^2 + rms_Gamma^2 / rms_Gamma,q^2 (the
    quintic scores 2), and sqrt(`penalty_weight` times :meth:`MotionLimits.penalty`). It is
    simulated by `loop` (:class:`~mrhs_jax.SimOptions`, the closed loop; default
    ``SimOptions(friction="exact", quantization=True)``: exact stick-slip friction, quantised
    encoders, the loop the result is checked with; ``SimOptions(friction="smooth",
    quantization=False)``: the smooth surrogate); its Jacobian d r / d c comes from
    forward-mode derivatives through the closed loop (one tangent per coefficient,
    ``diffrax.ForwardMode``), and Levenberg-Marquardt steps minimise |r|^2 from c = 0 (the
    quintic), `steps` Jacobians at most, the best iterate kept.

    **Arguments:** `params` (its ``n_modes`` is the model optimised: the paper's 4 by
    default; the basis needs the first ``basis.n_modes`` frequencies); `move`; `limits`;
    `basis`; `loop`; `horizon`: simulated span, s (default T + settle; give one value to
    several moves to share one compiled program).

    **Returns:** a :class:`ShapedMove`.

    **Raises:** :class:`mrhs_jax.SimulationError` if the closed loop on the quintic fails
    (a trial step whose run fails is rejected like one that does not lower the cost).
    """
    import diffrax

    horizon = horizon or move.duration + move.settle
    if horizon < move.duration + move.settle - 1e-9:
        raise ShapingError(f"horizon {horizon} s shorter than the move and its settle window ({move.duration + move.settle} s)")
    t = jnp.asarray(tick_times(params, horizon))
    n_a, n_p = basis.sizes(move)
    omegas = basis.frequencies(params)
    kw = dict(loop.simulate_kw(), check=False, adjoint=diffrax.ForwardMode())
    arrs = move.arrays()
    settle = jnp.asarray(move.settle)
    masks = jnp.asarray([1.0, float(n_p > 0)])
    bounds = limits.bounds(params)

    def signals(c, arrs, settle, masks):
        ca, cp = c[:n_a] * masks[0], c[n_a:] * masks[1]
        p, th = basis.signals(t, arrs, omegas, ca, cp)
        ref = _reference(params, t, p, th)
        run = simulate(params, ref, **kw)
        T = arrs[3]
        mask = ((t >= T - 1e-9) & (t < T + settle - 1e-9)).astype(t.dtype)
        nw = jnp.sum(mask)
        dev = lambda x: (x - jnp.sum(x * mask) / nw) * mask / jnp.sqrt(nw)  # noqa: E731
        pen = jnp.sqrt(penalty_weight * limits.penalty(params, ref, bounds) + 1e-30)
        return dev(run.w_tip), dev(run.gamma_c_balance), pen, run

    def resid(c, arrs, settle, masks, scale):
        w, g, pen, _ = signals(c, arrs, settle, masks)
        return jnp.concatenate([w / scale[0], g / scale[1], pen[None]])

    sig = eqx.filter_jit(signals)
    res = eqx.filter_jit(resid)
    jac = eqx.filter_jit(lambda c, *a: jax.jacfwd(resid)(c, *a))
    c = jnp.zeros(n_a + basis.platform.size)  # (the platform's coefficients, masked, where it does not move)
    t_start = time.perf_counter()

    def say(text):
        if progress is not None:
            print(f"  [{time.perf_counter() - t_start:6.1f} s] {text}", file=progress, flush=True)

    say("the closed loop on the quintic (its first call compiles it)")
    w0, g0, _, run0 = sig(c, arrs, settle, masks)
    run0.raise_if_failed("shape_move: the closed loop on the quintic")
    scale = jnp.stack([jnp.linalg.norm(w0), jnp.linalg.norm(g0)])
    r = res(c, arrs, settle, masks, scale)
    cost = float(r @ r)
    history = [cost]
    lam = 1e-3
    active = np.concatenate([np.full(n_a, True), np.full(basis.platform.size, n_p > 0)])
    for k in range(steps):
        if k == 0:
            say(f"the Jacobian of {int(active.sum())} coefficients by forward mode through the closed loop "
                "(its first call compiles it)")
        J = np.asarray(jac(c, arrs, settle, masks, scale))[:, active]
        if k == 0 and n_a and not np.any(J[:, :n_a]):
            say("the antenna's terms do not move the residuals (its motor stays stuck: the corrections leave its error below "
                "breakaway); only the platform's can")
        rn = np.asarray(r)
        JtJ, g = J.T @ J, J.T @ rn
        for _ in range(8):  # Marquardt's scaled damping; a rejected step raises it
            step = -np.linalg.solve(JtJ + lam * np.diag(np.diag(JtJ) + 1e-12), g)
            trial = np.zeros(c.shape[0])
            trial[active] = step
            c_try = c + jnp.asarray(trial)
            r_try = res(c_try, arrs, settle, masks, scale)
            cost_try = float(r_try @ r_try)
            if np.isfinite(cost_try) and cost_try < cost:
                c, r, cost, lam = c_try, r_try, cost_try, max(lam / 3.0, 1e-7)
                break
            lam *= 4.0
        history.append(cost)
        say(f"step {k:2d}  |r|^2 {cost:.5g} (quintic 2)  damping {lam:.2g}")
        if len(history) > 2 and history[-2] - history[-1] < 1e-4 * history[-1]:
            break
    w1, g1, _, _ = sig(c, arrs, settle, masks)
    coeffs = np.asarray(c)[active]
    ref = shaped_reference(params, move, coeffs, basis, horizon)
    usage = {k: float(v) for k, v in limits.usage(params, ref).items()}
    return ShapedMove(move=move, reference=ref, coefficients=coeffs, history=history,
                      before={"w_tip_rms": float(jnp.linalg.norm(w0)), "gamma_c_rms": float(jnp.linalg.norm(g0))},
                      after={"w_tip_rms": float(jnp.linalg.norm(w1)), "gamma_c_rms": float(jnp.linalg.norm(g1))}, limits_usage=usage)
