"""Optimal experiment design: the excitation that determines the parameters best.

The references of an experiment (platform p_b*(t), antenna theta_a*(t)) are a windowed
multisine (:class:`MultisineExcitation`, a dozen amplitudes), squashed into the motion
limits (:class:`mrhs_jax.MotionLimits`: speeds, accelerations, travel) so that every
coefficient vector is a feasible experiment, followed by a rest period in which the rod
rings down. The objective is D-optimality,

    log det F,   F = sum_c w_c J_c^T J_c / sigma_c^2,   J_c = d y_c / d log theta,

the Fisher information of the scaled parameters for the measured channels c (the fit's
default channels: FT sensor with its offset free, motion capture p_b, h_b, p_t, h_t),
sigma_c the sensor noise (:func:`identification.default_sigma`), w_c the samples per
control period of channel c. J comes from forward-mode derivatives of the simulated
measurements in the simulation given by :class:`mrhs_jax.SimOptions` (the one option type
of the fit and the shaping): by default the replay of the closed loop's voltages
(``SimOptions(loop="replay", quantization=None)``: what the fit's estimates and standard
errors come from; smooth friction, or exact stick-slip with ``friction="exact"``, the
encoders quantised with the exact law), or the closed loop (``loop="closed"``). The gradient of log det F
in the coefficients is forward mode too (a dozen coefficients); Adam (optax's, as the fit's solver object) from several
starts. The criterion is a small object: :class:`DOptimal` (log det F, the default) or
:class:`WorstDetermined` (minimax: the largest predicted variance among chosen parameters,
by a soft maximum), which spends the experiment on the parameter determined worst instead
of on the volume of the whole confidence ellipsoid.

The static friction levels V_f^S have no smooth information (a motor breaks away on the
tick where the push first exceeds V_f^S): they are reported with the experiment that bounds
them, the ``breakaway`` preset, not designed for.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import mrhs_jax as mj
from mrhs_jax import SimOptions, get_value, set_value
from mrhs_jax.toolkit import resolve_name

from ._data import default_sigma

DESIGN_FREE = ("antenna.EI", "antenna.rho", "wheel_motor.A", "wheel_motor.B", "wheel_motor.VfK", "antenna_motor.A", "antenna_motor.B")
DESIGN_CHANNELS = ("gamma_c", "p_b", "h_b", "p_t", "h_t")
# parameters a smooth design cannot see, and the experiment that bounds each
BOUNDED_ELSEWHERE = {
    "wheel_motor.VfS": "breakaway preset (mrhs synth --preset breakaway; fitted in the exact stage, profile scan)",
    "antenna_motor.VfS": "exact stage of the fit (profile scan): the antenna breaks away at every reversal of a sweep",
}


# the information of the replay of the applied voltages (the closed loop's at the nominal
# parameters) is what identification.fit estimates from and its covariance measures; with
# the exact law and quantised encoders (as a robot's log) it predicts the fitted standard
# errors to a few per cent, where the unquantised exact law and the smooth law are too
# optimistic for the wheel (docs/design.md has the comparison). The closed loop's
# information (loop="closed") is that of the measurements with the controllers running.
REPLAY = SimOptions(loop="replay", quantization=None)


class DOptimal(eqx.Module):
    """D-optimality: log det F, the (negative log) volume of the confidence ellipsoid of all
    the designed parameters."""

    label = "log det F"

    def describe(self) -> str:
        return "D-optimal, log det of the scaled Fisher information"

    def __call__(self, F, names):
        return jnp.linalg.slogdet(F)[1]


class WorstDetermined(eqx.Module):
    """Minimax: -(1/q) log sum_i var_i^q over the parameters `of` (a soft maximum of their
    relative Cramer-Rao variances var_i = (F^-1)_ii, q = `sharpness`; -log of the largest
    variance as q grows). The other designed parameters stay in F as nuisance parameters.
    Default `of`: EI, rho and the motors' A and B."""

    of: tuple = eqx.field(static=True, default=("antenna.EI", "antenna.rho", "wheel_motor.A", "wheel_motor.B",
                                                  "antenna_motor.A", "antenna_motor.B"))
    sharpness: float = eqx.field(static=True, default=8.0)

    label = "-log max var (soft)"

    def describe(self) -> str:
        return f"minimax: the largest predicted variance of {', '.join(self.of)}"

    def __call__(self, F, names):
        missing = [n for n in self.of if n not in names]
        if missing:
            raise ValueError(f"WorstDetermined: {missing} are not among the designed parameters {list(names)}")
        idx = jnp.array([list(names).index(n) for n in self.of])
        var = jnp.diag(jnp.linalg.inv(F))[idx]
        q = self.sharpness
        return -jax.nn.logsumexp(q * jnp.log(var)) / q


class MultisineExcitation(eqx.Module):
    """References x(t) = s W(t) sum_k c_k sin(2 pi f_k t) per channel, then rest.

    - `duration`: of the experiment, s; `rest`: at the end, s (the ring-down).
    - `ramp`: W rises as the quintic smoothstep over [0, ramp] and falls over the last
      `ramp` seconds of the motion [0, duration - rest], so position, velocity and
      acceleration start and end at zero.
    - `platform_hz`, `antenna_hz`: the frequencies (Hz); coefficients ordered platform then
      antenna, ``(len(platform_hz) + len(antenna_hz),)``.
    - s = 1 / (1 + u^q)^(1/q) with u a q-norm over ticks of |signal| / bound for every limit
      of the channel (q = `sharpness`): u >= its largest ratio, so the experiment keeps
      every limit for any c (a squashing parametrisation), smoothly.
    """

    duration: float = eqx.field(static=True, default=10.0)
    rest: float = eqx.field(static=True, default=3.0)
    ramp: float = eqx.field(static=True, default=0.5)
    platform_hz: tuple = eqx.field(static=True, default=(0.15, 0.4, 0.8, 1.5, 2.5))
    antenna_hz: tuple = eqx.field(static=True, default=(0.4, 1.0, 2.0, 3.0, 4.5, 6.0, 8.0))
    sharpness: float = eqx.field(static=True, default=16.0)

    @property
    def n_coefficients(self) -> int:
        return len(self.platform_hz) + len(self.antenna_hz)

    def initial(self, key) -> jax.Array:
        """A random start: amplitudes N(0, 1)."""
        return jax.random.normal(key, (self.n_coefficients,), dtype=jnp.float64)

    def reference(self, params, coefficients, limits: mj.MotionLimits = None, bounds: dict | None = None) -> mj.Reference:
        """The :class:`mrhs_jax.Reference` of `coefficients` (traceable with `bounds` from
        ``limits.bounds(params)`` given, computed outside the trace)."""
        limits = mj.MotionLimits() if limits is None else limits
        b = limits.bounds(params) if bounds is None else bounds
        t = jnp.asarray(mj._reference.tick_times(params, self.duration))
        Tm = self.duration - self.rest
        W = _s5(t / self.ramp) - _s5((t - Tm + self.ramp) / self.ramp)
        c = jnp.asarray(coefficients, dtype=jnp.float64)
        npf = len(self.platform_hz)
        sines = lambda fs: jnp.stack([jnp.sin(2 * jnp.pi * f * t) for f in fs]) * W  # noqa: E731
        Ts = params.Ts
        d = lambda x: jnp.diff(x) / Ts  # noqa: E731

        def squash(x, ratios):
            q = self.sharpness
            u = sum(jnp.sum(r**q) for r in ratios) ** (1.0 / q)
            return x / (1.0 + u**q) ** (1.0 / q)

        p = c[:npf] @ sines(self.platform_hz)
        p = squash(p, [jnp.abs(p) / b["p_b"], jnp.abs(d(p)) / b["p_b_d"], jnp.abs(d(d(p))) / b["p_b_dd"]])
        th = c[npf:] @ sines(self.antenna_hz)
        th = squash(th, [jnp.abs(th) / b["theta_a"], jnp.abs(d(th)) / b["theta_a_d"], jnp.abs(d(d(th))) / b["theta_a_dd"]])
        return mj.Reference(t=t, p_b=p, theta_w=mj.wheel_angle_from_position(params, p), theta_a=th)


DEFAULT_LIMITS = mj.MotionLimits()
DEFAULT_EXCITATION = MultisineExcitation()
D_OPTIMAL = DOptimal()


def _s5(tau):
    tau = jnp.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def _channel_weights(params, channels, sigma, sensors):
    """w_c / sigma_c^2 per channel: samples per control period (rate, dropped fraction) over the noise variance."""
    sigma = {**default_sigma(params), **(sigma or {})}
    per_tick = {"gamma_c": 1.0 - sensors.ft_drop}
    for c in ("p_b", "h_b", "p_t", "h_t"):
        per_tick[c] = sensors.mocap_rate * params.Ts * (1.0 - sensors.mocap_drop)
    return {c: per_tick[c] / sigma[c] ** 2 for c in channels}


def _information(params, reference, names, loop, weights, smoothing=(5.0, 100.0)):
    """F (P, P) of the scaled parameters, traceable (forward-mode J inside)."""
    theta0 = jnp.stack([jnp.asarray(get_value(params, n), dtype=jnp.float64) for n in names])
    # the closed loop (with the loop's controller, where it names one) gives a replay its voltages
    kw = dict(loop.with_(loop="closed").simulate_kw(), smoothing=smoothing, adjoint=diffrax.ForwardMode(), check=False)
    V = None
    if loop.loop == "replay":
        run = mj.simulate(params, reference, **kw)
        V = (run.V_w, run.V_a)
        kw.pop("controller", None)

    def outputs(z):
        p = params
        for j, n in enumerate(names):
            p = set_value(p, n, theta0[j] * jnp.exp(z[j]))
        r = mj.simulate(p, reference, voltages=V, **kw)
        return {c: getattr(r, "gamma_c_balance" if c == "gamma_c" else c) for c in weights}

    J = jax.jacfwd(outputs)(jnp.zeros(len(names)))
    F = 0.0
    for c, w in weights.items():
        Jc = J[c]
        if c == "gamma_c":  # the FT offset is free in the fit: only deviations from the mean inform
            Jc = Jc - jnp.mean(Jc, axis=0)
        F = F + w * Jc.T @ Jc
    return F


def fisher_information(params, reference, names=DESIGN_FREE, *, loop=REPLAY, channels=DESIGN_CHANNELS, sigma=None,
                       sensors=None, smoothing=(5.0, 100.0)) -> np.ndarray:
    """The Fisher information F of d log theta for an experiment, ``(P, P)`` (dimensionless).

    **Arguments:** `params`; `reference` (:class:`mrhs_jax.Reference`); `names` of the
    parameters; `loop`: the simulation (:class:`mrhs_jax.SimOptions`; default the replay of the
    closed loop's voltages, quantised with the exact law: ``SimOptions(loop="replay", quantization=None)``); `channels` measured;
    `sigma`: noise per channel (SI; default :func:`identification.default_sigma`);
    `sensors`: the :class:`identification.SensorModel` (rates, dropped fractions).

    **Returns:** F; its inverse is the Cramer-Rao covariance of log theta, so
    sqrt(diag F^-1) are the predicted relative standard errors.

    **Raises:** :class:`mrhs_jax.SimulationError` if the run at `params` fails or F is not
    finite (no NaN information is returned).
    """
    from ._synth import SensorModel

    names = [resolve_name(n) for n in names]
    w = _channel_weights(params, channels, sigma, sensors or SensorModel())
    F = np.asarray(eqx.filter_jit(_information)(params, reference, names, loop, w, smoothing))
    if not np.all(np.isfinite(F)):
        # say why: the run at the parameters (the closed loop, whose voltages a replay replays)
        mj.simulate(params, reference, **dict(loop.with_(loop="closed").simulate_kw(), smoothing=smoothing), check=False).raise_if_failed(
            "fisher_information: the simulation of the experiment at the given parameters")
        raise mj.SimulationError(f"fisher_information: the information matrix is not finite although the run succeeded "
                                 f"(the derivatives in {', '.join(names)})")
    return F


def predicted_stderr(F, names) -> dict:
    """Relative standard errors sqrt(diag F^-1) per name (inf where F is singular)."""
    try:
        C = np.linalg.inv(F)
        se = np.sqrt(np.clip(np.diag(C), 0, None))
    except np.linalg.LinAlgError:
        se = np.full(len(names), np.inf)
    return {n: float(s) for n, s in zip(names, se)}


@dataclasses.dataclass
class DesignResult:
    """What :func:`design_experiment` found.

    - `reference`: the designed :class:`mrhs_jax.Reference`; `coefficients` ``(D,)``.
    - `log_det`: log det F of the design; `criterion`: the criterion optimised, `value` its
      best value; `history`: per start, the criterion per step.
    - `stderr`: predicted relative standard errors of the design (name -> 1);
      `information`: F ``(P, P)``; `names`.
    - `limits_usage`: largest |signal| / bound per limit (<= 1).
    - `bounded_elsewhere`: the parameters the design cannot see, with the experiment that bounds each.
    - `convergence`: the design's predicted standard errors and criterion again with twice
      the solver steps per period (:func:`design_convergence`).
    """

    reference: mj.Reference
    coefficients: np.ndarray
    log_det: float
    history: list
    stderr: dict
    criterion: object
    value: float
    information: np.ndarray
    names: list
    limits_usage: dict
    bounded_elsewhere: dict
    convergence: dict = dataclasses.field(default_factory=dict)


def _criterion_value(params, c, names, loop, weights, bounds, excitation, limits, criterion):
    ref = excitation.reference(params, c, limits, bounds)
    return criterion(_information(params, ref, names, loop, weights), names)


@eqx.filter_jit
def _value_and_gradient(params, c, names, loop, weights, bounds, excitation, limits, criterion):
    """The criterion and its gradient in the coefficients, both by forward mode (one compiled program)."""
    f = lambda c: _criterion_value(params, c, names, loop, weights, bounds, excitation, limits, criterion)  # noqa: E731
    return f(c), jax.jacfwd(f)(c)


def design_objective(params, coefficients, names=DESIGN_FREE, *, excitation: MultisineExcitation = DEFAULT_EXCITATION,
                     limits: mj.MotionLimits = DEFAULT_LIMITS, loop=REPLAY, criterion=D_OPTIMAL, channels=DESIGN_CHANNELS,
                     sigma=None, sensors=None, gradient: bool = False):
    """The `criterion` (default log det F) of the experiment of `coefficients`, and with
    `gradient` its gradient ``(D,)`` in them (forward mode through the simulation)."""
    from ._synth import SensorModel

    names = tuple(resolve_name(n) for n in names)
    w = _channel_weights(params, channels, sigma, sensors or SensorModel())
    v, g = _value_and_gradient(params, jnp.asarray(coefficients, dtype=jnp.float64), names, loop, w, limits.bounds(params), excitation,
                               limits, criterion)
    return (float(v), np.asarray(g)) if gradient else float(v)


def design_experiment(params, names=DESIGN_FREE, *, excitation: MultisineExcitation = DEFAULT_EXCITATION,
                      limits: mj.MotionLimits = DEFAULT_LIMITS, loop=REPLAY, criterion=D_OPTIMAL, starts: int = 3,
                      steps: int = 30, learning_rate: float = 0.1, seed: int = 0, initial=None, channels=DESIGN_CHANNELS,
                      sigma=None, sensors=None, progress=None) -> DesignResult:
    """Maximise the `criterion` (:class:`DOptimal`, default, or :class:`WorstDetermined`)
    over the excitation's coefficients (:class:`identification.Adam`, the fit's solver object, on
    the criterion's negative; gradients by forward mode through the simulation), from `starts` starts of `steps` steps, the best iterate kept. The starts
    are random unless `initial` gives coefficients ``(D,)`` or ``(S, D)`` for the first S
    (a design to refine, for example one of another criterion).

    `params` sets the model optimised (its ``n_modes``: the first mode carries the rod's
    information, so 1-2 modes keep the cost down; evaluate the result with the full model by
    :func:`fisher_information`).
    """
    from ._lm import ScalarProblem
    from ._lm import solve as solve_least_squares
    from ._optim import Adam
    from ._synth import SensorModel

    names = tuple(resolve_name(n) for n in names)
    w = _channel_weights(params, channels, sigma, sensors or SensorModel())
    b = limits.bounds(params)
    vg = lambda c: _value_and_gradient(params, jnp.asarray(c), names, loop, w, b, excitation, limits, criterion)  # noqa: E731
    # Adam (the fit's solver object) on the criterion's negative: every step taken (no
    # tolerance), the best iterate of each start kept, a start ended where the gradient is
    # not finite
    problem = ScalarProblem(lambda c: tuple(-np.asarray(x, dtype=np.float64) for x in vg(c)))
    solver = Adam(max_steps=steps, learning_rate=learning_rate, rtol=0.0, atol=0.0)
    keys = jax.random.split(jax.random.PRNGKey(seed), starts)
    given = np.zeros((0, excitation.n_coefficients)) if initial is None else np.atleast_2d(np.asarray(initial, dtype=np.float64))
    if given.shape[1] != excitation.n_coefficients:
        raise ValueError(f"initial: {given.shape[1]} coefficients given, the excitation has {excitation.n_coefficients}")
    best = (-np.inf, None)
    history = []
    for s in range(starts):
        c0 = np.asarray(given[s]) if s < len(given) else np.asarray(excitation.initial(keys[s]))
        show = None
        if progress is not None:
            show = lambda k, loss, _d, _a, s=s: print(f"  start {s} step {int(k) - 1:3d}  {criterion.label} {-float(loss):.4f}",  # noqa: E731
                                                       file=progress, flush=True)
        out = solve_least_squares(solver, problem, c0, show=show)
        history.append([-h["loss"] for h in out.history])
        if np.isfinite(out.loss) and -out.loss > best[0]:
            best = (-out.loss, jnp.asarray(out.z))
    if best[1] is None:
        raise ValueError(f"design_experiment: the criterion ({criterion.label}) was not finite at any step of {starts} start(s)")
    c = best[1]
    ref = excitation.reference(params, c, limits)
    F = fisher_information(params, ref, names, loop=loop, channels=channels, sigma=sigma, sensors=sensors)
    usage = {k: float(v) for k, v in limits.usage(params, ref).items()}
    if progress is not None:
        print("  convergence check: the design's information with twice the solver steps per period", file=progress, flush=True)
    conv = design_convergence(params, ref, names, F, loop=loop, channels=channels, sigma=sigma, sensors=sensors, criterion=criterion)
    return DesignResult(reference=ref, coefficients=np.asarray(c), log_det=float(np.linalg.slogdet(F)[1]), history=history,
                        stderr=predicted_stderr(F, names), criterion=criterion, value=float(best[0]), information=F, names=list(names), limits_usage=usage,
                        bounded_elsewhere={k: v for k, v in BOUNDED_ELSEWHERE.items()}, convergence=conv)


DESIGN_STDERR_TOLERANCE = 0.05  # the largest relative change of a predicted standard error at the finer step (a design ranks
# experiments: the smooth law at its 16 steps puts the antenna motor's within 3% of converged on tests/test_design.py's design)


def design_convergence(params, reference, names, F, *, loop=REPLAY, channels=DESIGN_CHANNELS, sigma=None, sensors=None,
                       criterion=D_OPTIMAL, factor: int = 2) -> dict:
    """The design's check of its own simulation (as the fit's,
    :class:`~identification.ConvergenceCheck`): the information `F` of `reference` computed
    again with `factor` times the solver steps per period; the predicted standard errors
    must agree within :data:`DESIGN_STDERR_TOLERANCE` (relative). JSON-ready: ``passed``,
    the settings, the criterion at both, the largest relative change and the name it is of."""
    names = [resolve_name(n) for n in names]
    fine = loop.finer(factor)
    F2 = fisher_information(params, reference, names, loop=fine, channels=channels, sigma=sigma, sensors=sensors)
    se, se2 = predicted_stderr(F, names), predicted_stderr(F2, names)
    change = {n: abs(se2[n] / se[n] - 1.0) if np.isfinite(se[n]) and se[n] > 0 else 0.0 for n in names}
    worst = max(change, key=change.get)
    v, v2 = float(criterion(jnp.asarray(F), names)), float(criterion(jnp.asarray(F2), names))
    return {"passed": bool(change[worst] <= DESIGN_STDERR_TOLERANCE), "substeps": fine.substeps // factor, "fine_substeps": fine.substeps, "criterion": v, "fine_criterion": v2, "largest_stderr_change": float(change[worst]),
            "of": worst, "tolerance": DESIGN_STDERR_TOLERANCE}


def paper_like_reference(params, duration: float = 10.0) -> mj.Reference:
    """The anchor: the paper-like preset of the same duration."""
    return mj.reference_preset(params, "paper-like", duration)
