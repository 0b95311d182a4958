"""Exact stick-slip friction's integration of one control period: the segments between
events, the events' location, the modes' switch (docs/model.md, "Friction").

The period is integrated in segments of the solver's fixed steps (:func:`_segment`: the
steps and the sign test of ``diffeqsolve`` with a constant step and a ``diffrax.Event``,
written out); a segment stops at the end of the step in which a slipping motor's velocity
reaches zero or a stuck motor's holding voltage reaches V_f^S, :func:`_locate_event` finds
the time inside that step (Newton's method on the step's dense output, the derivative by the
implicit function theorem), :func:`_update_modes` switches the mode there, and integration
resumes. More than the law's ``max_events`` switches in one period is a failure (status 2),
not smeared. Forward mode differentiates it; reverse mode does not (the segments are while
loops). Used by :mod:`mrhs_jax._simulate` for :class:`mrhs_jax.ExactFriction`.
"""

from __future__ import annotations

import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp

from ._dynamics import accelerations, motor_velocities, split_state
from ._friction import AbstractFriction
from ._params import Params


def integrate_stick_slip(params: Params, m, friction: AbstractFriction, solver, term, y, V, mode, h, dt):
    """Integrate the plant (`term`, its vector field under the held voltages V and the
    modes) over [0, h] in steps of `dt` of `solver`, switching the stick-slip modes at each
    event. Returns ``(y, mode, status)``: status 2 where more than ``friction.max_events``
    switches would be needed, else 0."""
    VfS = jnp.stack([params.wheel_motor.VfS, params.antenna_motor.VfS])
    VfK = jnp.stack([params.wheel_motor.VfK, params.antenna_motor.VfK])

    def conds(plant):
        """The event conditions of the plant `plant` = (params, modes, V_f^S, V_f^K)."""
        p, mm, vfs, vfk = plant

        def make(j):
            def cond(t, y, args, **kwargs):
                V, mode = args
                q, qd = split_state(p, y)
                vel = motor_velocities(p, qd)[j]
                _, loads = accelerations(p, mm, q, qd, V, vfk * mode, mode == 0)
                return jnp.where(mode[j] != 0, mode[j] * vel, vfs[j] - jnp.abs(loads.v_required[j]))

            return cond

        return [make(0), make(1)]

    plant = (params, m, VfS, VfK)
    cond_fns = conds(plant)

    def seg_body(c):
        t, y, mode, nseg = c
        t_prev, t1, y1, interp, fired = _segment(term, solver, cond_fns, t, h, dt, y, (V, mode))
        # most segments end with no event: the dense output (phi-functions at each time tried)
        # is evaluated only when one fired (in any member of a batch)
        t1, y1, fired = jax.lax.cond(eqxi.unvmap_any(fired[0] | fired[1]),
                                     lambda: _locate_event(conds, plant, interp, t_prev, t1, y1, fired, (V, mode)),
                                     lambda: (t1, y1, fired))
        y1, mode1 = _update_modes(params, m, y1, V, mode, (fired[0], fired[1]))
        return t1, y1, mode1, nseg + 1

    def seg_cond(c):
        t, y, mode, nseg = c
        return (h - t > 1e-12 * h) & (nseg < friction.max_events)

    t, y, mode, nseg = jax.lax.while_loop(seg_cond, seg_body, (jnp.asarray(0.0, y.dtype), y, mode, jnp.asarray(0)))
    return y, mode, jnp.where(h - t > 1e-12 * h, 2, 0)


def _update_modes(params: Params, m, y, V, mode, triggered=(False, False)):
    """Switch the stick-slip modes at rest points: hold if |V - Gamma^u / k_t| <= V_f^S.

    `triggered` marks the motors whose event fired: a stuck one then breaks away and a
    slipping one is at rest, whatever the sign of the residual left by the root finder
    (otherwise the next segment would find the same event again and make no progress).
    """
    VfS = jnp.stack([params.wheel_motor.VfS, params.antenna_motor.VfS])
    VfK = jnp.stack([params.wheel_motor.VfK, params.antenna_motor.VfK])
    k = params.n_modes + 2
    for j in range(2):
        q, qd = split_state(params, y)
        vel = motor_velocities(params, qd)[j]
        candidate = (mode[j] == 0) | (mode[j] * vel <= 0) | triggered[j]
        qd_rest = qd.at[j].set(0.0)
        mode_rest = mode.at[j].set(0)
        _, loads = accelerations(params, m, q, qd_rest, V, VfK * mode_rest, mode_rest == 0)
        v_req = loads.v_required[j]
        breakaway = triggered[j] & (mode[j] == 0)
        hold = (jnp.abs(v_req) <= VfS[j]) & ~breakaway
        new = jnp.where(hold, 0, jnp.sign(v_req).astype(mode.dtype))
        mode = mode.at[j].set(jnp.where(candidate, new, mode[j]))
        y = y.at[k + j].set(jnp.where(candidate, 0.0, y[k + j]))
    return y, mode


EVENT_RTOL, EVENT_ATOL = 1e-10, 1e-12  # event time tolerances: relative, and absolute (s)
EVENT_MAX_ITERATIONS = 60


def _locate_event(conds, plant, interp, t_prev, t_end, y_end, fired, args):
    """The time and state of the earliest event inside the step [t_prev, t_end].

    ``conds(plant)`` gives the event conditions g_j(t, y, args) of the plant `plant` (a
    pytree of the parameters they depend on; positive before, zero at the event),
    `interp` the step's dense output, `fired` which of them changed sign over it. Each
    fired g_j(t, y(t)) is solved on that step by Newton's method on the dense output,
    safeguarded by bisection (tolerances EVENT_RTOL and EVENT_ATOL), on values held out of
    differentiation, the two conditions in one loop (vmapped: one copy of the dynamics in
    the program instead of one per condition, and no reverse-mode derivative for dg/dt,
    which is the last iterate's: the exact replay's compiled Jacobian 17% smaller,
    docs/performance.md); the root then gets its derivative from the implicit function
    theorem, dt/dp = -(dg/dp) / (dg/dt), by one Newton correction whose value is zero:
    tau + (g - sg(g)) / -sg(g'). The derivative is that of diffrax's own event root
    finder, but with no linear solve and so no run-time error check (a host callback,
    which keeps a program out of the persistent compilation cache). Returns ``(t_event, y_event, triggered)``; with no event, ``(t_end, y_end,
    fired)``.
    """
    def sg(tree):
        return jax.tree_util.tree_map(lambda x: jax.lax.stop_gradient(x) if eqx.is_array(x) else x, tree)

    interp_sg, args_sg = sg(interp), sg(args)
    held, full = conds(sg(plant)), conds(plant)

    def at(fns, interp, args):
        """t (2,) -> (g_0(t_0), g_1(t_1)): each condition at its own time, the two at once."""
        def both(t):
            y = interp.evaluate(t)
            return jnp.stack([g(t, y, args) for g in fns])
        return lambda t: jnp.diagonal(jax.vmap(both)(t))

    value = at(held, interp_sg, args_sg)
    fired = jnp.stack(fired)
    a0 = jnp.broadcast_to(sg(t_prev), (2,))
    b0 = jnp.broadcast_to(sg(t_end), (2,))

    # both conditions' Newton iterations in one loop; a condition's iterate stays where it
    # converged (or at once, where it did not fire) while the other goes on
    def body(c):
        a, b, tau, k, done, der = c
        val, d = jax.jvp(value, (tau,), (jnp.ones_like(tau),))
        a1, b1 = jnp.where(val > 0, tau, a), jnp.where(val > 0, b, tau)  # keep g(a) > 0 >= g(b)
        new = tau - val / d
        new = jnp.where(jnp.isfinite(new) & (new >= a1) & (new <= b1), new, 0.5 * (a1 + b1))
        conv = (jnp.abs(new - tau) <= EVENT_ATOL + EVENT_RTOL * jnp.abs(tau)) | (val == 0)
        keep = lambda old, upd: jnp.where(done, old, upd)  # noqa: E731
        return keep(a, a1), keep(b, b1), keep(tau, jnp.where(val == 0, tau, new)), k + 1, done | conv, keep(der, d)

    def more(c):
        return (~jnp.all(c[4])) & (c[3] < EVENT_MAX_ITERATIONS)

    init = (a0, b0, b0, jnp.asarray(0), ~sg(fired), jnp.ones_like(b0))
    # der: dg/dt at the last iterate but one, within the tolerance of the root
    _, _, tau, _, _, der = jax.lax.while_loop(more, body, init)
    # the implicit derivative, added with a zero value
    g_full = at(full, interp, args)(tau)
    tau = tau - (g_full - sg(g_full)) / jnp.where(der == 0, 1.0, der)
    taus = jnp.where(fired, tau, jnp.inf)
    t_ev = jnp.min(taus)
    any_fired = fired[0] | fired[1]
    t1 = jnp.where(any_fired, t_ev, t_end)
    y1 = jnp.where(any_fired, interp.evaluate(jnp.where(any_fired, t_ev, t_end)), y_end)
    triggered = [fired[j] & (taus[j] <= t_ev) for j in range(2)]
    return t1, y1, triggered


def _segment(term, solver, cond_fns, t0, t_end, dt, y0, args):
    """Fixed steps of `solver` from `t0` towards `t_end` until an event condition changes sign.

    The steps and the event test are those of ``diffrax.diffeqsolve`` with
    ``ConstantStepSize`` and a ``diffrax.Event`` without a root finder (its stepping, written
    out so that a step keeps only its own dense output instead of the solve's buffer of
    every step; tests/test_simulate.py compares the two: RK4 bit for bit, ModalRK4 to
    rounding): the first step is
    `dt` long, step k ends at t0 + (t_end - t0) k / ceil((t_end - t0) / dt), and a time
    within 100 ulp of `t_end` is `t_end`. A condition fires when its sign goes from
    positive to zero or negative over a step; where both fire in one step both are
    reported and :func:`_locate_event` takes the earlier root. (``diffeqsolve`` reports only
    the first in the tree's order: the wheel's, so an antenna stop earlier in the same
    step was applied at the wheel's event, with the antenna slipping past rest in between;
    on a run with frequent reversals at 8 steps per period this put theta_a 0.16 counts
    off in one tick and flipped an encoder count, docs/performance.md, "Accuracy".)
    Returns ``(t_prev, t1, y1, interpolation, fired)``: the last step [t_prev, t1], the
    state at its end, its dense output, which fired.
    """
    num = jnp.ceil((t_end - t0) / eqxi.nextafter(dt)).astype(jnp.int32)
    floor = t_end
    for _ in range(100):
        floor = eqxi.prevbefore(floor)
    g0 = jnp.stack([g(t0, y0, args) for g in cond_fns])
    t1 = jnp.minimum(t0 + dt, t_end)
    state0 = solver.init(term, t0, t1, y0, args)
    dense = jax.eval_shape(lambda: solver.step(term, t0, t1, y0, args, state0, False))[2]
    zeros = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), dense)

    def body(c):
        k, tp, tn, y, state, g, _, _, _ = c
        y1, _, dense, state, _ = solver.step(term, tp, tn, y, args, state, False)
        g1 = jnp.stack([g(tn, y1, args) for g in cond_fns])
        fired = (jnp.sign(g) > 0) & (jnp.sign(g1) <= 0)
        k = k + 1
        t_next = jnp.where(k == num, t_end, t0 + (t_end - t0) * (k.astype(tn.dtype) / num.astype(tn.dtype)))
        t_next = jnp.where(t_next > floor, t_end, t_next)
        return k, tn, t_next, y1, state, g1, fired, dense, tp

    def more(c):
        k, tp, tn, y, state, g, fired, _, _ = c
        return (tp < t_end) & ~jnp.any(fired)

    # the carry's (tp, tn) are the next step; after the loop tp is the last step's end
    init = (jnp.asarray(1, jnp.int32), t0, t1, y0, state0, g0, jnp.zeros(2, bool), zeros, t0)
    _, t_last, _, y1, _, _, fired, dense, t_prev = jax.lax.while_loop(more, body, init)
    interp = solver.interpolation_cls(t0=t_prev, t1=t_last, **dense)
    return t_prev, t_last, y1, interp, [fired[0], fired[1]]
