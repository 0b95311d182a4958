"""Reverse mode over the closed loop by per-tick Jacobians: :class:`TickAdjoint`.

The closed loop is a scan over control ticks, c_{k+1}, o_k = F(c_k, x_k; theta): c the
carry (plant state, the controllers' delay lines, the stick-slip modes), x the per-tick
inputs (references, replayed voltages, measured angles), o the recorded signals, theta
every constant the tick reads (parameters, modes, the solver's propagators). Reverse mode
through that scan with JAX's own rule stores or recomputes each solver step and runs its
transposed step sequentially; on a CPU that transposed step is several hundred small
kernels (a scalar program fans out, and XLA does not fuse the fan-out), against a few
dozen for the forward step, so the gradient costs 13-22 forward runs
(docs/performance.md, "Reverse-mode gradient").

:class:`TickAdjoint` computes the same vector-Jacobian product in four passes, only one
of them sequential and that one tiny:

1. forward: the scan, keeping the carry entering each tick;
2. every tick's Jacobian J_k = d c_{k+1} / d c_k and the pull-back of the outputs'
   cotangent b_k = (d o_k / d c_k)^T o*_k, all ticks at once (``vmap`` over the ticks of
   forward mode over the carry's few floats: wide vector arithmetic, which XLA fuses);
3. the adjoint recursion lambda_k = J_k^T lambda_{k+1} + b_k (a scan of small
   matrix-vector products), lambda_K the final carry's cotangent;
4. the cotangents of theta and of the inputs: one reverse pass through every tick at once
   (``vmap`` over the ticks), with the cotangent (lambda_{k+1}, o*_k), summed over ticks.

This is exact (the chain rule, nothing approximated): tests/test_adjoint.py compares it
with JAX's own reverse mode and with forward mode; the gradient tests against finite
differences (tests/test_simulate.py, tests/test_exponential.py) run through it. Memory: the carries, and
the per-tick Jacobians (ticks x carry^2 floats; 1.8 MB for 1000 ticks of the paper's
model). The tick must support forward mode as well as reverse mode, so the simulator
integrates each period by a plain scan of its solver's steps when this adjoint is chosen
(the steps of ``diffeqsolve`` with a constant step, without its loop).
"""

from __future__ import annotations

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.custom_derivatives import CustomVJPPrimal, SymbolicZero
from jax.flatten_util import ravel_pytree


class TickAdjoint(eqx.Module):
    """Reverse-mode gradients of :func:`mrhs_jax.simulate` by per-tick Jacobians (smooth friction).

    ``simulate(..., friction="smooth", adjoint=TickAdjoint())``; ``jax.grad`` of anything
    computed from the result then runs the four passes of :mod:`mrhs_jax._adjoint` instead
    of JAX's reverse mode through every solver step (measured several times cheaper,
    docs/performance.md). Reverse mode only: use ``diffrax.ForwardMode()`` for ``jax.jvp`` /
    ``jax.jacfwd``. Exact stick-slip friction has no reverse mode (its events end the
    steps inside a while loop): forward mode serves it.
    """

    def loop(self, tick, init, xs):
        """The closed loop's scan over the control ticks, ``lax.scan(tick, init, xs)``,
        whose reverse mode is the per-tick adjoint (:func:`tick_scan`)."""
        return tick_scan(tick, init, xs)


def _is_float(x) -> bool:
    return jnp.issubdtype(jnp.result_type(x), jnp.inexact)


def tick_scan(tick, init, xs):
    """``jax.lax.scan(tick, init, xs)`` whose reverse mode is the per-tick adjoint above.

    `tick(carry, x) -> (carry, out)` may close over traced values (they are hoisted by
    ``jax.closure_convert`` and get their cotangents); the carry's integer and boolean
    leaves are carried along undifferentiated.
    """
    x0 = jax.tree_util.tree_map(lambda a: a[0], xs)
    conv, consts = jax.closure_convert(tick, init, x0)
    return _scan(conv, tuple(consts), init, xs)


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def _scan(f, consts, init, xs):
    return jax.lax.scan(lambda c, x: f(c, x, *consts), init, xs)


class _Residuals(eqx.Module):
    consts: tuple
    carries: object  # the carry entering each tick
    xs: object
    perturbed_consts: tuple = eqx.field(static=True)
    perturbed_xs: tuple = eqx.field(static=True)


def _value(p):
    return p.value


def _is_primal(p):
    return isinstance(p, CustomVJPPrimal)


def _scan_fwd(f, consts, init, xs):
    # symbolic zeros: which inputs depend on what is differentiated (the rest need no
    # cotangent, and their part of the pull-back is never built)
    pert_c = tuple(bool(c.perturbed) for c in consts)
    pert_x = tuple(bool(p.perturbed) for p in jax.tree_util.tree_leaves(xs, is_leaf=_is_primal))
    consts = tuple(c.value for c in consts)
    init = jax.tree_util.tree_map(_value, init, is_leaf=_is_primal)
    xs = jax.tree_util.tree_map(_value, xs, is_leaf=_is_primal)

    def body(c, x):
        c1, out = f(c, x, *consts)
        return c1, (out, c)

    last, (outs, carries) = jax.lax.scan(body, init, xs)
    return (last, outs), _Residuals(consts, carries, xs, pert_c, pert_x)


def _scan_bwd(f, res, ct):
    consts, carries, xs = res.consts, res.carries, res.xs
    ct_last, ct_outs = ct
    leaves = jax.tree_util.tree_leaves
    is_zero = lambda a: isinstance(a, SymbolicZero)  # noqa: E731
    first = lambda tree: jax.tree_util.tree_map(lambda a: a[0], tree)  # noqa: E731

    # the carry's floats as one vector per tick; its other leaves ride along
    carry0 = first(carries)
    _, unravel = ravel_pytree(eqx.filter(carry0, _is_float))
    dcarries, ocarries = eqx.partition(carries, _is_float)
    flat_carries = jax.vmap(lambda d: ravel_pytree(d)[0])(dcarries)
    lam_last = jnp.concatenate([jnp.zeros(p.size, p.dtype) if is_zero(c) else jnp.ravel(c)
                                for p, c in zip(leaves(carry0), leaves(ct_last, is_leaf=is_zero)) if _is_float(p)])

    # what is differentiated: the perturbed float constants and inputs, and the outputs
    # whose cotangent is not a symbolic zero
    x_leaves, x_tree = jax.tree_util.tree_flatten(xs)
    dc_idx = [i for i, (c, p) in enumerate(zip(consts, res.perturbed_consts)) if p and _is_float(c)]
    dx_idx = [i for i, (x, p) in enumerate(zip(x_leaves, res.perturbed_xs)) if p and _is_float(x)]
    out_shape = jax.eval_shape(lambda c, x: f(c, x, *consts)[1], carry0, first(xs))
    ct_leaves = leaves(ct_outs, is_leaf=is_zero)
    out_idx = [i for i, (o, c) in enumerate(zip(leaves(out_shape), ct_leaves)) if _is_float(o) and not is_zero(c)]
    cts = [ct_leaves[i].reshape(ct_leaves[i].shape[0], -1) for i in out_idx]
    dconsts = [consts[i] for i in dc_idx]

    def tick_flat(cflat, ocarry, x_k, x_d, dc):
        """One tick on the carry's floats as a vector: (next floats, differentiated outputs)."""
        c1, out = f(eqx.combine(unravel(cflat), ocarry), jax.tree_util.tree_unflatten(x_tree, _put(x_k, dx_idx, x_d)),
                    *_put(consts, dc_idx, dc))
        out = leaves(out)
        return ravel_pytree(eqx.filter(c1, _is_float))[0], [jnp.ravel(out[i]) for i in out_idx]

    xd = [x_leaves[i] for i in dx_idx]

    # 2. every tick's Jacobian in the carry, and the outputs' cotangents pulled back to it
    def jac(cflat, ocarry, x_k, x_d, ct_k):
        Jc, Jo = jax.jacfwd(tick_flat)(cflat, ocarry, x_k, x_d, dconsts)
        return Jc, sum((j.T @ c for j, c in zip(Jo, ct_k)), jnp.zeros_like(cflat))

    Jc, b = jax.vmap(jac)(flat_carries, ocarries, x_leaves, xd, cts)

    # 3. the adjoint recursion, backwards in time
    def back(lam, inp):
        J, bk = inp
        return J.T @ lam + bk, lam

    lam0, lam_next = jax.lax.scan(back, lam_last, (Jc, b), reverse=True)

    # 4. the constants' and the inputs' cotangents, every tick at once
    def pull(cflat, ocarry, x_k, x_d, lam, ct_k):
        _, vjp = jax.vjp(lambda x_d, dc: tick_flat(cflat, ocarry, x_k, x_d, dc), x_d, dconsts)
        return vjp((lam, ct_k))

    ct_xd, ct_dc = jax.vmap(pull)(flat_carries, ocarries, x_leaves, xd, lam_next, cts) if dc_idx or dx_idx else ([], [])
    # None: a zero cotangent (the carry's integer leaves, whatever is not differentiated)
    ct_consts = _put([None] * len(consts), dc_idx, [jnp.sum(c, axis=0) for c in ct_dc])
    ct_xs = jax.tree_util.tree_unflatten(x_tree, _put([None] * len(x_leaves), dx_idx, ct_xd))
    return tuple(ct_consts), unravel(lam0), ct_xs


def _put(items, idx, values):
    """`items` (a list copy) with items[idx[j]] = values[j]."""
    items = list(items)
    for i, v in zip(idx, values):
        items[i] = v
    return items


_scan.defvjp(_scan_fwd, _scan_bwd, symbolic_zeros=True)
