"""The exact-friction closed loop's event segments stepped by ``diffrax.diffeqsolve`` itself.

`mrhs_jax._stickslip._segment` writes out the steps and the event test of ``diffeqsolve``
with a constant step and a ``diffrax.Event`` without a root finder (and reports both
events of a step where both fire, which ``diffeqsolve``'s mask does not). This module is that
solve, as the reference of
tests/test_simulate.py and the baseline of benchmarks/bench_simulate.py:
``with diffeqsolve_stepping(): mj.simulate(...)``.
"""

from __future__ import annotations

import contextlib

import diffrax
import jax
import jax.numpy as jnp

from mrhs_jax import _simulate, _stickslip


def segment_by_diffeqsolve(term, solver, cond_fns, t0, t_end, dt, y0, args):
    """`_stickslip._segment` by ``diffeqsolve``: the same arguments and results."""
    event = diffrax.Event(cond_fns, root_finder=None, direction=[False, False])
    n = int(round(0.01 / float(dt))) + 2  # the steps of one 10 ms period, and slack
    sol = diffrax.diffeqsolve(term, solver, t0, t_end, None, y0, args=args, saveat=diffrax.SaveAt(t1=True, dense=True),
                              stepsize_controller=_simulate.FixedStep(dt), max_steps=n, event=event, throw=False)
    fired = sol.event_mask if sol.event_mask is not None else [jnp.asarray(False), jnp.asarray(False)]
    interp = sol.interpolation
    t_prev, t1, y1 = interp.ts[interp.ts_size - 2], sol.ts[-1], sol.ys[-1]
    # diffeqsolve's mask keeps only the first event (tree order) of a step where both fire;
    # _segment reports both (the locator takes the earlier): the same test on the last step
    any_fired = jnp.any(jnp.stack([jnp.asarray(f) for f in fired]))
    y_prev = interp.evaluate(t_prev)
    both = [any_fired & (jnp.sign(g(t_prev, y_prev, args)) > 0) & (jnp.sign(g(t1, y1, args)) <= 0) for g in cond_fns]
    return t_prev, t1, y1, interp, both


@contextlib.contextmanager
def diffeqsolve_stepping():
    """Inside: closed loops with exact friction are traced with `segment_by_diffeqsolve`
    (JAX's caches are cleared on entry and exit, so each side traces its own program)."""
    saved = _stickslip._segment
    jax.clear_caches()
    _stickslip._segment = segment_by_diffeqsolve
    try:
        yield
    finally:
        _stickslip._segment = saved
        jax.clear_caches()
