"""Residuals and loss, with their compiled programs.

The loss (docs/fit.md) is the maximum-likelihood weighted least squares

    L(theta) = 1/2 sum_logs sum_channels sum_samples ((sim_c(t_i; theta) - meas_c(t_i)) / sigma_c)^2,

sigma_c the channel's noise level (:func:`~identification.default_sigma`). Per channel
it is N_c RMSE_c^2 / sigma_c^2. The FT sensor's constant offset is a free constant per
log, eliminated in closed form (the residual's mean is removed).

Two compiled programs serve a stage (:data:`_RES`: the residual vector, for trial
points and scans; :data:`_RJ`: the residuals and their forward-mode Jacobian, for the
Levenberg-Marquardt steps, the covariance and the scans' projection basis). They are
keyed by the free set, the :class:`SimOptions` and the shapes of the prepared data, so
every stage that shares those shares the programs (the observer replay and the plain
replay differ only in a traced gain, and share them). They are
:class:`~mrhs_jax._programs.StoredProgram`: with the compilation cache on, a later process
reads them back traced as well as compiled.
"""

from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import mrhs_jax as mj
from mrhs_jax.toolkit import StoredProgram

from ._data import K_FINE, REPORT_UNITS, LogData, _Stacked, pad_like, prepare, prepare_all
from ._freeset import DEFAULT_FREE, FreeSet
from ._log import ExperimentLog
from ._rig import NO_RIG, RigModel, rig_solution, weigh_with_rig


# the simulation a stage fits: mrhs_jax's option type, shared with the design and the shaping
# (static: part of the compiled programs' key)
SimOptions = mj.SimOptions

DEFAULT_SIM = SimOptions()


@eqx.filter_jit  # one small program, not each operation compiled apart when called outside a jit (reports, validation)
def _log_inputs(p, control, voltages, q0, meas, fb_gain):
    """The log's simulation inputs: the parameters with its controllers, voltages, initial state, observer."""
    p = eqx.tree_at(lambda q: (q.wheel_control, q.antenna_control), p, control)  # the experiment's controllers
    V = None if voltages is None else (voltages[:, 0], voltages[:, 1])
    qd0 = jnp.zeros_like(q0)
    # rod in static equilibrium for the current parameters
    q0 = jnp.concatenate([q0[:2], mj.static_modal_state(p, q0[1])])
    fb = None
    if meas is not None and voltages is not None:
        # the controllers' own proportional gains, in cu/rad, times fb_gain (0: plain replay)
        k_w = p.wheel_control.Kc * p.motor_unit_per_rad(p.wheel_motor)
        k_a = p.antenna_control.Kc * p.motor_unit_per_rad(p.antenna_motor)
        fb = (meas[:, 0], meas[:, 1], fb_gain * jnp.stack([k_w, k_a]))
    return p, V, q0, qd0, fb


def _simulate_log(p, d: LogData, opts: SimOptions, adjoint):
    p, V, q0, qd0, fb = _log_inputs(p, d.control, d.voltages, d.q0, d.meas, d.fb_gain)
    return mj.simulate(p, d.reference, friction=opts.friction, smoothing=opts.smoothing, substeps=opts.substeps, output_substeps=K_FINE,
                       initial_state=(q0, qd0), voltages=V, voltage_feedback=fb, adjoint=adjoint, quantization=opts.quantised,
                       controller=opts.controller if V is None else None, check=False).fine


def _weigh(sim, channels, rig: RigModel = NO_RIG, step: float = 0.0025) -> dict:
    """The weighted residuals of a simulation against a log's channels (the sensor model:
    interpolation to the samples, the FT offset removed, the rig's terms solved for
    (identification/_rig.py), divided by sigma)."""
    out = weigh_with_rig(sim, channels, rig, step)[0] if rig.terms else {}
    for c, ch in channels.items():
        if c in out:
            continue
        x = getattr(sim, "gamma_c_balance" if c == "gamma_c" else c)
        pred = (1 - ch.w) * x[ch.i0] + ch.w * x[ch.i0 + 1]
        r = (pred - ch.y) * ch.mask
        if ch.offset_free:
            r = r - jnp.sum(r) / jnp.sum(ch.mask) * ch.mask
        out[c] = r / ch.sigma
    return out


# for the reports (outside a compiled program): one small program per log's channel layout,
# instead of one per operation and shape
_weigh_jit = eqx.filter_jit(_weigh)


def log_residuals(p, d: LogData, opts: SimOptions, adjoint=None):
    """Weighted residuals of one log, as a dict channel -> array (NaN-free, fixed shape)."""
    sim = _simulate_log(p, d, opts, adjoint)
    return _weigh(sim, d.channels, d.rig, d.step), sim


def residual_vector(z, args):
    free, base, data, opts, adjoint = args
    p = free.to_params(base, z)
    if isinstance(data, _Stacked):
        def one(d):
            r, _ = log_residuals(p, d, opts, adjoint)
            return jnp.concatenate([r[c] for c in sorted(r)])

        r = jax.vmap(one)(data.d).reshape(-1)  # one compiled simulation over the logs at once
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


def residual_batch(z, args, names, values):
    """:func:`residual_vector` at `z` for each row of `values` (shape (B, len(names))): the
    base parameters with the parameters `names` set to that row. The rows are independent
    replays run as one vmapped program (the profile scans' grid points: a batch of 16
    exact replays of the README's two logs costs about three single replays,
    docs/performance.md); each row's result is that of :func:`residual_vector` to rounding."""
    free, base, data, opts, adjoint = args

    def one(row):
        p = base
        for k, n in enumerate(names):
            p = mj.set_value(p, n, row[k])
        return residual_vector(z, (free, p, data, opts, adjoint))

    return jax.vmap(one)(values)


def rig_terms(z, args):
    """The rig's terms of each log at `z` and their inner information
    (:func:`~identification._rig.rig_solution`): a list, one entry per log of `args`' data
    (unstacked: the fit calls it per log, as :func:`by_log` does)."""
    free, base, data, opts, adjoint = args
    p = free.to_params(base, z)
    return [rig_solution(_simulate_log(p, d, opts, adjoint), d.channels, d.rig, d.step) for d in data]


# The compiled programs of a stage (one compilation per problem: free set, loop, friction
# and log shapes), shared by its LM steps, covariance, profile scans and candidates; the
# batch of the exact stage's scans (its names and batch size part of the key); kept traced
# on disk between processes where the compilation cache is on
_RES = StoredProgram(residual_vector)
_RJ = StoredProgram(residuals_and_jacobian)
_RES_BATCH = StoredProgram(residual_batch)
_RIG = StoredProgram(rig_terms)

# stacked logs run as one call per log, at once on up to this many threads (1: the stacked
# program, its logs vmapped)
LOG_THREADS = max(1, min(4, os.cpu_count() or 1))


def by_log(program, z, args, *rest, axis: int = 0):
    """``program(z, args, *rest)`` (one of :data:`_RES`, :data:`_RJ`, :data:`_RES_BATCH`) as
    the fit calls it: for stacked logs (:class:`~identification._data._Stacked`) one call per
    log of the same compiled program (the logs are padded to one shape), at once in threads
    (a compiled program releases Python's lock), the results joined along the residual axis
    `axis` (0; 1 for the batch's rows). The residuals are those of the stacked program in
    its order, to rounding. Why: the exact replay's loops are bound by their kernels per
    step, and a batch of logs runs every log's event branches, so threads beat both the
    vmapped batch and one log after the other (docs/performance.md, "Fit", has the
    times). NumPy arrays out."""
    free, base, data, opts, adjoint = args
    if not isinstance(data, _Stacked) or LOG_THREADS < 2:
        return program(z, args, *rest)
    # threads of this call's own: a pool shared between callers would queue a stage's call
    # behind another's, the exact stage's first Jacobian behind the background compilation
    # of the scans' batch (docs/performance.md, "Fit")
    parts = data.parts()
    with ThreadPoolExecutor(min(LOG_THREADS, len(parts)), thread_name_prefix="mrhs-log") as pool:
        outs = list(pool.map(lambda part: program(z, (free, base, (part,), opts, adjoint), *rest), parts))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs], axis=axis), *outs)


def replay_residuals(logs, params, free, options: SimOptions, sigma=None, channels=None) -> np.ndarray:
    """The residual vector of the plain replay at `params` (z = 0 for the free set `free`)."""
    fs = FreeSet.build(params, free)
    data = prepare_all(logs, params, channels=channels, sigma=sigma, loop="replay")
    return np.asarray(by_log(_RES, jnp.zeros(len(fs.names)), (fs, params, data, dataclasses.replace(options, loop="replay"), diffrax.ForwardMode())))


def replay_loss(logs, params, *, free=DEFAULT_FREE, options: SimOptions = DEFAULT_SIM, sigma=None, channels=None) -> float:
    """The loss of the plain replay (smooth friction unless `options` say otherwise) at `params`."""
    r = replay_residuals(logs, params, free, options, sigma, channels)
    return 0.5 * float(r @ r)


def observer_replay_loss(logs, params, *, gain: float = 1.0, options: SimOptions = DEFAULT_SIM) -> float:
    """The loss of the replay corrected towards the logged angles (the observer of
    :class:`~identification.ObserverReplay`, `gain` times the controllers' gains) at `params`."""
    fs = FreeSet.build(params, ["antenna.EI"])  # a free set is the program's argument; z = 0 is `params`
    data = prepare_all(logs, params, loop="feedback", feedback_gain=gain)
    r = np.asarray(by_log(_RES, jnp.zeros(1), (fs, params, data, dataclasses.replace(options, loop="replay"), diffrax.ForwardMode())))
    return 0.5 * float(r @ r)



def channel_rmse(p, data, logs, options: SimOptions, like=()) -> list[dict]:
    """Per-log, per-channel RMSE (FT offset removed) in the paper's units. `like`: prepared
    logs whose compiled simulation a log no longer than one of them reuses, padded to its
    shapes (:func:`~identification._data.pad_like`; the RMSE over the log's own samples)."""
    out = []
    for d, lg in zip(data, logs):
        d = pad_like(d, like)
        # eager around the simulator's own compiled run: the report's and the spectral
        # start's simulations of the same kind reuse it
        r = _weigh_jit(_simulate_log(p, d, options, None), d.channels, d.rig, d.step)
        row = {"log": lg.path}
        for c, rc in r.items():
            ch = d.channels[c]
            raw = np.asarray(rc) * ch.sigma
            n = float(np.sum(np.asarray(ch.mask)))
            u, f = REPORT_UNITS[c]
            row[c] = {"rmse": float(np.sqrt(np.sum(raw**2) / n)) * f, "unit": u, "noise": ch.sigma * f, "samples": int(n)}
        out.append(row)
    return out


def simulate_log(p, log: ExperimentLog, options: SimOptions = DEFAULT_SIM, channels=None):
    """The model's closed-loop run for a log (reports, validation): (simulation, prepared data).

    The simulation is on the fine grid (K_FINE samples per tick) over the log's own ticks;
    the prepared data are padded to their bucket (:func:`~identification._data.tick_bucket`),
    whose compiled run this one shares with the fit's, and the padded ticks' samples are
    dropped from the result (a failure there included: after the log, nothing is measured)."""
    d = prepare(log, p, channels=channels, loop=options.loop)
    return _own_ticks(_simulate_log(p, d, options, None), K_FINE * log.ticks(p.Ts).size), d


def _own_ticks(sim, n: int):
    """`sim` (a fine-grid SimulationResult) cut to its first `n` samples, on the host."""
    N = int(sim.t.shape[0])
    if n >= N:
        return sim
    cut = jax.tree_util.tree_map(lambda a: np.asarray(a)[:n] if np.ndim(a) >= 1 and np.shape(a)[0] == N else a, sim)
    if int(cut.fail_index) >= n:  # failed only on the padding
        cut = eqx.tree_at(lambda r: (r.status, r.fail_index), cut, (np.asarray(0, np.asarray(cut.status).dtype), np.asarray(-1, np.asarray(cut.fail_index).dtype)))
    return cut
