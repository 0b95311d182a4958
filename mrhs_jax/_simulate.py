"""The closed loop: sensors, controllers, delays, and the coupled plant integrated by diffrax.

Time integration (docs/model.md): a ``jax.lax.scan`` over control periods. At each tick
the sensors are read (:class:`mrhs_jax.Sensors`: the encoders' counts, the FT sensor), the
drive gives the voltage over [t_k, t_k + Ts) (:class:`mrhs_jax.ClosedLoop`: the
controller's commands through Table II's saturation and delay lines;
:class:`mrhs_jax.Replay`, :class:`mrhs_jax.Observer`: a log's voltages), and the plant is
integrated over that period by the solver under the held input (``diffrax.diffeqsolve``;
with exact friction its steps written out, see below), so no solver stage sees the next
period's input. What one tick hands the next is :class:`_TickState`.

Friction (``friction=``, :mod:`mrhs_jax._friction`):

- :class:`mrhs_jax.ExactFriction` (``"exact"``): stick-slip with a mode per motor (stuck,
  or slipping +-), integrated by :mod:`mrhs_jax._stickslip` in segments of the solver's
  fixed steps between events, each event located inside its step and the mode switched
  there. More than ``max_events`` switches in one period is
  reported as a failure, not smeared. Forward mode (``jax.jvp``, ``jax.jacfwd``)
  differentiates it; reverse mode does not (the segments are while loops).
- :class:`mrhs_jax.SmoothFriction` (``"smooth"``): :func:`mrhs_jax._friction.smooth_friction`
  with its scales (u/s, per motor); one solve per period; differentiable (use it for
  gradients). With the default :class:`mrhs_jax.TickAdjoint` the period's fixed steps are
  a plain scan of the solver's steps (the steps ``diffeqsolve`` takes at a constant step),
  and reverse mode runs by per-tick Jacobians (:mod:`mrhs_jax._adjoint`).

The quantiser has a straight-through gradient. Nothing fails silently: a non-finite
state or too many events gives ``status != 0``; :func:`simulate` raises
:class:`SimulationError` saying which and when (or, under a JAX transform, raises
at run time through ``equinox.error_if``).
"""

from __future__ import annotations

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._adjoint import TickAdjoint
from ._controller import AbstractCompensator, AbstractController, Setpoint, TableIIController, push_delay, saturate
from ._drive import AbstractDrive, ClosedLoop, Observer, Replay
from ._devices import check_memory_maps
from ._dynamics import accelerations, motor_velocities, split_state
from ._errors import MRHSError
from ._exponential import ModalRK4
from ._friction import EXACT, SMOOTH, AbstractFriction, friction_law
from ._kinematics import platform_derivatives, platform_position, tip_position
from ._modal import (
    coupling_torque_balance,
    coupling_torque_printed,
    modes,
    static_modal_state,
    tip_deflection,
)
from ._params import Params
from ._programs import StoredProgram
from ._reference import Reference
from ._sensors import Sensors
from ._solver import RK4, AbstractPlantSolver, FixedStep
from ._stickslip import EVENT_MAX_ITERATIONS, _locate_event, _segment, _update_modes, integrate_stick_slip  # noqa: F401 (tests reach them here)

STATUS = {0: "ok", 1: "non-finite state", 2: "too many stick-slip events in one control period", 3: "the integrator failed in a control period"}

class SimulationError(MRHSError, RuntimeError):
    """A simulation failed: the message says what happened and when."""


def default_substeps(n_modes: int, Ts: float = 0.01, solver: diffrax.AbstractSolver | None = None, friction: str = EXACT) -> int:
    """Solver steps per control period for `solver` (default :class:`ModalRK4`), from its own rule.

    An :class:`~mrhs_jax.AbstractPlantSolver` sets its own
    (:class:`ModalRK4`: 8 per 10 ms with exact friction, 16 with smooth, any n;
    :class:`mrhs_jax.RK4`: omega_max h <= 1, at least 16); any other diffrax solver gets
    RK4's rule.
    """
    solver = ModalRK4() if solver is None else solver
    rule = solver.default_substeps if isinstance(solver, AbstractPlantSolver) else RK4().default_substeps
    return int(rule(n_modes, Ts, friction))


def _bind(solver, params, m, dt):
    """The solver given the plant's modes and its nominal step `dt`
    (:meth:`AbstractPlantSolver.for_plant`, :meth:`~AbstractPlantSolver.with_step`; another
    diffrax solver as it is)."""
    if not isinstance(solver, AbstractPlantSolver):
        return solver
    return solver.for_plant(params, m).with_step(dt)


class SimulationResult(eqx.Module):
    """Every signal of a closed-loop run, SI units, shape ``(K,)`` unless stated.

    Angles ``theta_w``, ``theta_a`` (rad) and rates (rad/s); modal coordinates ``phi`` and
    rates ``phi_d`` ``(K, n)``; platform
    ``p_b``, ``h_b`` and tip ``p_t``, ``h_t`` (m); ``w_tip`` (m, eq. (31)); ``gamma_c``
    (N m, eq. (30)) and ``gamma_c_balance`` (N m, moment balance); applied voltages
    ``V_w``, ``V_a`` (cu); load torques ``gamma_w_load``, ``gamma_a_load`` (N m, (35)/(36));
    encoder readings ``enc_w``, ``enc_a`` (counts); references ``theta_w_ref``,
    ``theta_a_ref`` (rad), ``p_b_ref`` (m); ``stuck`` ``(K, 2)`` (exact friction);
    ``status`` (0 = ok, see :data:`STATUS`) and ``fail_index`` (first bad sample, or -1).
    """

    t: jax.Array
    theta_w: jax.Array
    theta_a: jax.Array
    theta_w_d: jax.Array
    theta_a_d: jax.Array
    phi: jax.Array
    phi_d: jax.Array
    p_b: jax.Array
    h_b: jax.Array
    p_t: jax.Array
    h_t: jax.Array
    w_tip: jax.Array
    gamma_c: jax.Array
    gamma_c_balance: jax.Array
    V_w: jax.Array
    V_a: jax.Array
    gamma_w_load: jax.Array
    gamma_a_load: jax.Array
    enc_w: jax.Array
    enc_a: jax.Array
    theta_w_ref: jax.Array
    theta_a_ref: jax.Array
    p_b_ref: jax.Array
    stuck: jax.Array
    status: jax.Array
    fail_index: jax.Array
    friction: str = eqx.field(static=True, default=EXACT)
    fine: "SimulationResult | None" = None

    def state(self) -> jax.Array:
        """The plant state y = [theta_w, theta_a, phi, rates] at every sample, ``(K, 2n + 4)``."""
        q = jnp.concatenate([jnp.stack([self.theta_w, self.theta_a], -1), self.phi], -1)
        qd = jnp.concatenate([jnp.stack([self.theta_w_d, self.theta_a_d], -1), self.phi_d], -1)
        return jnp.concatenate([q, qd], -1)

    def columns(self) -> dict[str, tuple[np.ndarray, str]]:
        """Named columns with units, for CSV output and plots."""
        cols = [
            ("t", self.t, "s"), ("theta_w", self.theta_w, "rad"), ("theta_a", self.theta_a, "rad"),
            ("p_b", self.p_b, "m"), ("h_b", self.h_b, "m"), ("p_t", self.p_t, "m"), ("h_t", self.h_t, "m"),
            ("w_tip", self.w_tip, "m"), ("gamma_c", self.gamma_c, "N m"), ("gamma_c_balance", self.gamma_c_balance, "N m"),
            ("V_w", self.V_w, "cu"), ("V_a", self.V_a, "cu"), ("theta_w_ref", self.theta_w_ref, "rad"),
            ("theta_a_ref", self.theta_a_ref, "rad"), ("p_b_ref", self.p_b_ref, "m"),
            ("enc_w", self.enc_w, "count"), ("enc_a", self.enc_a, "count"),
        ]
        return {n: (np.asarray(v), u) for n, v, u in cols}

    def raise_if_failed(self, what: str = "simulation") -> "SimulationResult":
        """Raise :class:`SimulationError` if the run failed (``status != 0``), saying what
        failed and when; otherwise return the result (``r = f(x).raise_if_failed()``).

        The check on the host for a run made with ``simulate(..., check=False)`` or inside
        a jitted function: a program holding ``simulate``'s own check under a transform is
        not kept by JAX's persistent compilation cache (see :func:`simulate`). A batch
        (a leading axis on ``status``) fails if any member does; the message lists them.
        """
        status, index = np.asarray(self.status), np.asarray(self.fail_index)
        if not np.any(status != 0):
            return self
        t = np.asarray((self.fine if self.fine is not None else self).t)
        if status.ndim == 0:
            raise SimulationError(f"{what} failed: {_failure(int(status), int(index), t)}")
        bad = np.nonzero(status.reshape(-1))[0]
        t, index = t.reshape(-1, t.shape[-1]), index.reshape(-1)
        listed = "; ".join(f"member {i}: {_failure(int(status.reshape(-1)[i]), int(index[i]), t[min(i, len(t) - 1)])}" for i in bad[:10])
        raise SimulationError(f"{bad.size} of {status.size} {what}s failed ({listed}{'; ...' if bad.size > 10 else ''})")


def _failure(status: int, index: int, t) -> str:
    """What failed and when: the status's meaning and the time (s) of the first bad sample of
    the samples at times `t`."""
    when = f" at t = {float(t[index]):.4f} s (sample {index})" if 0 <= index < len(t) else ""
    return f"{STATUS.get(status, f'status {status}')}{when}"


class _Config(eqx.Module):
    friction: str = eqx.field(static=True)
    substeps: int = eqx.field(static=True)
    output_substeps: int = eqx.field(static=True)
    solver: diffrax.AbstractSolver
    adjoint: diffrax.AbstractAdjoint | TickAdjoint
    sensors: Sensors


class _TickState(eqx.Module):
    """What one control tick hands the next: the plant state `y`, the delay lines of the
    commands on their way to each motor (`buffer_w`, `buffer_a`, cu), the stick-slip modes
    (0 stuck, +-1 slipping), whether a period failed so far (`bad`), the drive's state (its
    controller's)."""

    y: jax.Array
    buffer_w: jax.Array
    buffer_a: jax.Array
    mode: jax.Array
    bad: jax.Array
    drive: object


def _initial_state(params: Params, ref: Reference, m):
    th_w, th_a = ref.theta_w[0], ref.theta_a[0]
    phi0 = static_modal_state(params, th_a, m)
    q = jnp.concatenate([jnp.stack([th_w, th_a]), phi0])
    return jnp.concatenate([q, jnp.zeros_like(q)])


def _friction_terms(params: Params, friction: AbstractFriction, table, qd, mode):
    """The friction voltages (2,) cu and which motors are held, by the law `friction`
    (`table`: its constants for the run, :meth:`AbstractFriction.table`)."""
    return friction.terms(params, table, motor_velocities(params, qd), mode)


def steps_per_period(substeps: int, output_substeps: int = 1) -> int:
    """The solver steps a control period takes for `substeps` asked and `output_substeps`
    samples per period: each of the period's output intervals takes at least two steps
    (``simulate(substeps=8, output_substeps=4)`` steps 8 times, ``substeps=4`` too)."""
    return substeps if output_substeps == 1 else output_substeps * max(2, math.ceil(substeps / output_substeps))


def _steps_per_interval(cfg: _Config) -> int:
    """Fixed solver steps per integration interval (a period, or a part of it with output_substeps)."""
    return steps_per_period(cfg.substeps, cfg.output_substeps) // cfg.output_substeps


def _fixed_steps(solver, term, y, args, n, dt):
    """`n` steps of length `dt` of `solver` from t = 0, as ``diffeqsolve`` with a constant step
    takes them, in a plain ``lax.scan`` (forward and reverse mode both; :class:`TickAdjoint`)."""
    state = solver.init(term, 0.0, dt, y, args)
    plant_solver = isinstance(solver, AbstractPlantSolver)

    def body(c, i):
        y, state = c
        t0 = i * dt
        if plant_solver:  # every step has the bound solver's nominal length
            return solver.fixed_step(term, t0, dt, y, args, state), None
        y1, _, _, state, _ = solver.step(term, t0, t0 + dt, y, args, state, False)
        return (y1, state), None

    # checkpointed: reverse mode (TickAdjoint's pull-back, pass 4) keeps only each step's
    # entering state and recomputes the step, instead of storing ~300 of its intermediates per
    # step, each a kernel of its own (compile 17-23 s against 23-30 s, docs/performance.md);
    # forward mode and the forward run are unchanged
    (y, _), _ = jax.lax.scan(jax.checkpoint(body), (y, state), jnp.arange(n, dtype=y.dtype))
    return y


def _integrate(params: Params, m, cfg: _Config, friction: AbstractFriction, solver, table, y, V, mode, h):
    """Integrate the plant over [0, h] under the held voltages V (`solver` bound to the plant and its step)."""

    def field(t, y, args):
        V, mode = args
        q, qd = split_state(params, y)
        Vf, stuck = _friction_terms(params, friction, table, qd, mode)
        qdd, _ = accelerations(params, m, q, qd, V, Vf, stuck)
        return jnp.concatenate([qd, qdd])

    term = diffrax.ODETerm(field)
    n = _steps_per_interval(cfg)
    dt = h / n
    if not friction.stick_slip and isinstance(cfg.adjoint, TickAdjoint):
        return _fixed_steps(solver, term, y, (V, mode), n, dt), mode, jnp.asarray(0)
    if not friction.stick_slip:
        # throw=False: a failed solve is reported through the status (an error check would be a
        # host callback, which keeps the program out of the persistent compilation cache)
        sol = diffrax.diffeqsolve(term, solver, 0.0, h, None, y, args=(V, mode), saveat=diffrax.SaveAt(t1=True),
                                  stepsize_controller=FixedStep(dt), max_steps=n + 1, adjoint=cfg.adjoint, throw=False)
        return sol.ys[-1], mode, jnp.where(sol.result == diffrax.RESULTS.successful, 0, 3)

    return integrate_stick_slip(params, m, friction, solver, term, y, V, mode, h, dt)


def _record(params: Params, m, friction: AbstractFriction, table, y, V, mode):
    q, qd = split_state(params, y)
    Vf, stuck = _friction_terms(params, friction, table, qd, mode)
    qdd, loads = accelerations(params, m, q, qd, V, Vf, stuck)
    th_w, th_a, phi = q[0], q[1], q[2:]
    p_b, h_b = platform_position(params, th_w)
    dp, dh, ddp, ddh = platform_derivatives(params, th_w)
    p_dd = dp * qdd[0] + ddp * qd[0] ** 2
    h_dd = dh * qdd[0] + ddh * qd[0] ** 2
    w_tip = tip_deflection(m, phi)
    p_t, h_t = tip_position(params, p_b, h_b, th_a, w_tip)
    return dict(
        theta_w=th_w, theta_a=th_a, theta_w_d=qd[0], theta_a_d=qd[1], phi=phi, phi_d=qd[2:], p_b=p_b, h_b=h_b, p_t=p_t, h_t=h_t,
        w_tip=w_tip, gamma_c=coupling_torque_printed(params, m, phi),
        gamma_c_balance=coupling_torque_balance(params, m, qdd[2:], th_a, qdd[1], p_dd, h_dd),
        V_w=V[0], V_a=V[1], gamma_w_load=loads.gamma_w, gamma_a_load=loads.gamma_a, stuck=stuck,
    )


TRACE_COUNT = [0]  # incremented each time the closed loop is traced (tests check no retrace)


@StoredProgram  # jitted; kept traced on disk where the compilation cache is on (mrhs_jax/_programs.py)
def _run(params: Params, ref: Reference, cfg: _Config, friction: AbstractFriction, y_init, drive: AbstractDrive):
    TRACE_COUNT[0] += 1
    check_memory_maps()  # a new program is about to be compiled (Linux: warn near vm.max_map_count)
    m = modes(params)
    wm, am = params.wheel_motor, params.antenna_motor
    table = friction.table(params)  # the law's constants, once per run (the smooth law's hump heights)
    sensors = cfg.sensors
    y0 = _initial_state(params, ref, m) if y_init is None else y_init
    buf_w = jnp.zeros(params.delay_ticks(wm))
    buf_a = jnp.zeros(params.delay_ticks(am))
    # motors at rest start stuck; a motor given an initial velocity starts slipping that way
    mode0 = jnp.sign(motor_velocities(params, y0[params.n_modes + 2 :])).astype(jnp.int32)
    h = params.Ts / cfg.output_substeps
    # the solver bound once per run: the modes, and the nominal step's propagators (ModalRK4)
    solver = _bind(cfg.solver, params, m, h / _steps_per_interval(cfg))

    def tick(carry: _TickState, r):
        th_w_ref, th_a_ref, x, t_k, k = r
        y, mode, bad = carry.y, carry.mode, carry.bad
        q, _ = split_state(params, y)
        obs = sensors.read(params, m, t_k, k, y)
        u, d_state = drive.commands(params, obs, carry.drive, Setpoint(theta_w=th_w_ref, theta_a=th_a_ref))
        u_w, u_a = saturate(u, params)
        V_w, buf_w = push_delay(carry.buffer_w, u_w)
        V_a, buf_a = push_delay(carry.buffer_a, u_a)
        V = drive.applied(params, jnp.stack([V_w, V_a]), x, q)
        if friction.stick_slip:
            y, mode = _update_modes(params, m, y, V, mode)

        def sub(c, _):
            y, mode, bad = c
            out = _record(params, m, friction, table, y, V, mode)
            y, mode, fail = _integrate(params, m, cfg, friction, solver, table, y, V, mode, h)
            out["fail"] = fail  # 0, or the STATUS code of the failure
            return (y, mode, bad | (fail > 0)), out

        (y, mode, bad), outs = jax.lax.scan(sub, (y, mode, bad), None, length=cfg.output_substeps)
        outs["enc_w"] = jnp.broadcast_to(obs.enc_w, (cfg.output_substeps,))
        outs["enc_a"] = jnp.broadcast_to(obs.enc_a, (cfg.output_substeps,))
        return _TickState(y=y, buffer_w=buf_w, buffer_a=buf_a, mode=mode, bad=bad, drive=d_state), outs

    # the adjoint runs the loop over ticks where it has its own (TickAdjoint.loop); a diffrax
    # adjoint acts inside each period's diffeqsolve, and the ticks are a plain scan
    scan = cfg.adjoint.loop if isinstance(cfg.adjoint, TickAdjoint) else jax.lax.scan
    ticks = jnp.arange(ref.t.shape[0], dtype=jnp.int32)
    t_seq = jax.lax.stop_gradient(ref.t)  # the ticks' times, read by a controller or the sensors' noise: no derivative
    d_state0 = drive.init(params, sensors.read(params, m, t_seq[0], ticks[0], y0))
    init = _TickState(y=y0, buffer_w=buf_w, buffer_a=buf_a, mode=mode0, bad=jnp.array(False), drive=d_state0)
    _, outs = scan(tick, init, (ref.theta_w, ref.theta_a, drive.inputs(ref.t.shape[0]), t_seq, ticks))
    outs = jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), outs)
    finite = jnp.all(jnp.isfinite(outs["theta_w"])[:, None] & jnp.isfinite(outs["phi"]), axis=1) & jnp.isfinite(outs["theta_a"])
    bad = (~finite) | (outs["fail"] > 0)
    status = jnp.where(jnp.any(~finite), 1, jnp.max(outs["fail"]))
    fail_index = jnp.where(jnp.any(bad), jnp.argmax(bad), -1)
    return outs, status, fail_index


def simulate(
    params: Params,
    reference: Reference,
    *,
    friction: AbstractFriction | str = EXACT,
    smoothing: tuple[float, float] | None = None,
    substeps: int | None = None,
    output_substeps: int = 1,
    compensator: tuple[AbstractCompensator, AbstractCompensator] | None = None,
    controller: AbstractController | None = None,
    drive: AbstractDrive | None = None,
    sensors: Sensors | None = None,
    solver: diffrax.AbstractSolver | None = None,
    adjoint: diffrax.AbstractAdjoint | None = None,
    max_events: int | None = None,
    quantization: bool = True,
    initial_state=None,
    voltages=None,
    voltage_feedback=None,
    check: bool = True,
) -> SimulationResult:
    """Simulate the closed-loop MRHS for a reference.

    **Arguments:**

    - `params`: :class:`Params`.
    - `reference`: :class:`Reference` (ticks, p_b*, theta_w*, theta_a*).
    - `friction`: the law (:class:`ExactFriction` stick-slip, the default, simulation
      fidelity; :class:`SmoothFriction` for gradients), or its name ``"exact"`` /
      ``"smooth"``. The result records which ran (``result.friction``, the name).
    - `smoothing`: with ``friction="smooth"``, its smoothing scales v_s (u/s), (wheel,
      antenna); default (5, 100). Shorthand for ``SmoothFriction(scales)``.
    - `substeps`: fixed solver steps per period (default :func:`default_substeps` of the solver).
    - `output_substeps`: also record the state this many times per period (``result.fine``).
    - `controller`: the control law of both motors (:class:`AbstractController`: it reads
      the sensors every tick and may keep a state); default :class:`TableIIController`,
      the paper's. Its commands are saturated and delayed as Table II's (docs/model.md).
    - `compensator`: a pair (wheel, antenna) of :class:`AbstractCompensator`: shorthand
      for ``controller=TableIIController(wheel, antenna)`` (per-motor laws on the position
      error).
    - `drive`: what drives the motors (:class:`ClosedLoop` of a controller, the default;
      :class:`Replay` of a log's voltages; :class:`Observer`). `controller`, `voltages`
      and `voltage_feedback` are shorthands for these three.
    - `sensors`: what the controller reads (:class:`Sensors`: encoder quantisation, the FT
      sensor's offset and noise); default ``Sensors(quantization=quantization)``.
    - `solver`: a diffrax solver, fixed step (default :class:`ModalRK4`, the modes propagated
      exactly; :class:`RK4` is the classical alternative).
    - `adjoint`: how derivatives are taken through the run. Default with smooth friction
      :class:`TickAdjoint` (reverse mode by per-tick Jacobians, several times cheaper than
      JAX's reverse mode through every step); ``diffrax.ForwardMode()`` for forward-mode
      sensitivities (``jax.jvp``, ``jax.jacfwd``); any other diffrax adjoint is passed to
      ``diffeqsolve``. With exact friction the period's steps are not a ``diffeqsolve``
      (:func:`_segment`) and no adjoint is used: forward mode differentiates the run,
      reverse mode does not.
    - `max_events`: with ``friction="exact"``, the stick-slip switches allowed per period
      before failing (default 8). Shorthand for ``ExactFriction(max_events)``.
    - `quantization`: read the encoders to the nearest count (default). ``False`` feeds
      the exact angles back (for accuracy and gradient studies without count flips).
      Shorthand for ``sensors=Sensors(quantization=...)``.
    - `initial_state`: ``(q, qd)`` with q = [theta_w, theta_a, phi...] (rad, rad,
      kg^(1/2) m) and rates; default: at rest on the references' first values with the
      rod in static equilibrium (docs/model.md). Motors start stuck (exact friction).
    - `voltages`: ``(V_w, V_a)`` arrays ``(K,)`` in cu: replay these applied voltages
      instead of running the controllers (open loop, e.g. from a log's recorded commands).
    - `voltage_feedback`: with `voltages`, ``(theta_w_meas, theta_a_meas, (k_w, k_a))``:
      measured angles (rad, ``(K,)`` each, one per tick) and gains (cu/rad); the replayed
      voltage becomes V + k (theta_meas - theta), clipped to V_sat. It keeps an open-loop
      replay from drifting away from the log when the parameters are far off (the fit's
      ObserverReplay stage); with k = 0 it is the plain replay.
    - `check`: raise :class:`SimulationError` on failure: here when called outside JAX
      transforms, and at run time inside ``jax.jit``/``grad``/``vmap`` (``equinox.error_if``).
      That run-time check is a host callback, and JAX's persistent compilation cache
      (:func:`enable_compilation_cache`) does not keep a program holding one: a jitted
      function of a ``simulate(check=True)`` compiles again in every process (the
      gradient of docs/performance.md: 32-35 s each time, against 9 s in a second process
      with ``check=False``). ``check=False`` leaves the check out: then check on the host,
      :meth:`SimulationResult.raise_if_failed` on a returned result, or return
      ``result.status`` from the jitted function (``has_aux`` for a gradient).

    **Returns:** a :class:`SimulationResult` at the control ticks (its ``fine`` attribute
    at ``output_substeps`` samples per period when that is > 1).
    """
    law = friction_law(friction, smoothing, max_events)
    friction = law.name
    if output_substeps < 1:
        raise ValueError("output_substeps must be >= 1")
    if isinstance(adjoint, TickAdjoint) and friction != SMOOTH:
        raise ValueError("TickAdjoint is for smooth friction (exact stick-slip has no reverse mode: use diffrax.ForwardMode())")
    if compensator is not None and controller is not None:
        raise ValueError("give controller= or compensator= (a shorthand for TableIIController(wheel, antenna)), not both")
    if compensator is not None:
        if len(tuple(compensator)) != 2 or not all(isinstance(c, AbstractCompensator) for c in compensator):
            raise TypeError("compensator must be a pair (wheel, antenna) of mrhs_jax.AbstractCompensator")
        controller = TableIIController(*compensator)
    if controller is not None and not isinstance(controller, AbstractController):
        raise TypeError(f"controller must be an mrhs_jax.AbstractController, got {type(controller).__name__}")
    shorthand = [n for n, v in (("controller", controller), ("compensator", compensator), ("voltages", voltages)) if v is not None]
    if drive is not None and shorthand:
        raise ValueError(f"give drive= or its shorthand {shorthand[0]}=, not both")
    if controller is not None and voltages is not None:
        raise ValueError("controller= (or compensator=) does nothing in a replay of voltages: give one or the other")
    if drive is not None and not isinstance(drive, AbstractDrive):
        raise TypeError(f"drive must be an mrhs_jax.AbstractDrive (ClosedLoop, Replay, Observer), got {type(drive).__name__}")
    if sensors is not None and not isinstance(sensors, Sensors):
        raise TypeError(f"sensors must be an mrhs_jax.Sensors, got {type(sensors).__name__}")
    if sensors is not None and not quantization:
        raise ValueError("give sensors=Sensors(quantization=False) or quantization=False, not both")
    cfg = _Config(
        friction=friction,
        substeps=int(substeps or default_substeps(params.n_modes, params.Ts, solver, friction)),
        output_substeps=int(output_substeps),
        solver=solver if solver is not None else ModalRK4(),
        adjoint=adjoint if adjoint is not None else (TickAdjoint() if friction == SMOOTH else diffrax.RecursiveCheckpointAdjoint()),
        sensors=sensors if sensors is not None else Sensors(quantization=bool(quantization)),
    )
    y_init = None
    if initial_state is not None:
        q0, qd0 = (jnp.asarray(a, dtype=jnp.float64) for a in initial_state)
        if q0.shape != (params.n_modes + 2,) or qd0.shape != q0.shape:
            raise ValueError(f"initial_state must be (q, qd) of shape ({params.n_modes + 2},) each: theta_w, theta_a, {params.n_modes} modes")
        y_init = jnp.concatenate([q0, qd0])
    if voltage_feedback is not None and voltages is None:
        raise ValueError("voltage_feedback needs voltages (it corrects a replay)")
    if drive is None:
        if voltage_feedback is not None:
            tw, ta, gains = voltage_feedback
            drive = Observer(voltages, (tw, ta), gains)
        elif voltages is not None:
            drive = Replay(voltages)
        else:
            drive = ClosedLoop(controller if controller is not None else TableIIController())
    drive.check(int(reference.t.shape[0]))
    drive.check_shapes(params)
    outs, status, fail_index = _run(params, reference, cfg, law, y_init, drive)
    k = output_substeps
    traced = isinstance(status, jax.core.Tracer)
    if check and not traced and int(status) != 0:
        t = (np.asarray(reference.t)[:, None] + float(params.Ts) / k * np.arange(k)[None, :]).reshape(-1)
        raise SimulationError(f"simulation failed: {_failure(int(status), int(fail_index), t)}; no result returned")
    if check and traced:
        outs = eqx.error_if(outs, status != 0, "simulation failed: non-finite state, too many stick-slip events or a failed solve")
    return _results(outs, status, fail_index, reference, params.Ts, k, friction)


# One small program per output layout for the slicing of the run's outputs into a
# SimulationResult: done op by op, a first run of a new shape compiled each of its dozens
# of operations apart, each too quick to compile for the persistent cache to keep it, so
# every process paid them again (docs/performance.md, "Fit")
@eqx.filter_jit
def _results(outs, status, fail_index, reference, Ts, k, friction):
    t_fine = (reference.t[:, None] + Ts / k * jnp.arange(k)[None, :]).reshape(-1)

    def build(sel, t):
        o = {kk: v[sel] for kk, v in outs.items() if kk != "fail"}
        enc = dict(enc_w=o.pop("enc_w"), enc_a=o.pop("enc_a"))
        rep = lambda a: jnp.repeat(a, k)[sel]  # noqa: E731
        return SimulationResult(
            t=t, **o, **enc, theta_w_ref=rep(reference.theta_w), theta_a_ref=rep(reference.theta_a),
            p_b_ref=rep(reference.p_b), status=status, fail_index=fail_index, friction=friction,
        )

    res = build(slice(None, None, k), reference.t)
    if k > 1:
        res = eqx.tree_at(lambda r: r.fine, res, build(slice(None), t_fine), is_leaf=lambda x: x is None)
    return res
