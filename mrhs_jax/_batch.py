"""Batch simulation, Monte Carlo and forward-mode sensitivities.

- :func:`batch_simulate`: ``jax.vmap`` of :func:`mrhs_jax.simulate` over a batch of
  parameters (and optionally of references), in chunks of bounded size, each chunk
  laid out over all devices along the batch axis with ``jax.sharding`` (a
  ``NamedSharding`` over a one-axis ``Mesh``), every device simulating its own shard
  in its own host thread. The same call runs on a laptop (one CPU device, or one XLA
  host device per core: :func:`mrhs_jax.use_cpu_cores`), on a multi-GPU host, and on
  several hosts once ``jax.distributed.initialize()`` has been called (each process runs
  the shards of its own devices and the results are gathered onto every process: pass the
  same inputs in every process; on CPUs the gathering needs
  ``jax_cpu_collectives_implementation = "gloo"``). Tested as two processes on one machine
  against one process (``tests/test_multihost.py``; docs/api.md, "Running on a cluster").
- :func:`monte_carlo`: parameters drawn from a Gaussian (e.g. a fit's covariance),
  simulated in a batch, summarised by percentile bands.
- :func:`sensitivities`: time-resolved scaled sensitivities
  (d y_c / d theta_j) theta_j / scale_c by forward-mode differentiation through the
  simulator (smooth friction, unquantised feedback), and a ranking per channel.
"""

from __future__ import annotations

import concurrent.futures
import functools
import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._params import Params, get_value, resolve_name, set_value
from ._reference import Reference
from ._simulate import SimulationError, SimulationResult, simulate

CHUNK_PER_DEVICE = 512  # runs per device and compiled call by default (docs/performance.md)


def batch_params(base: Params, values: dict) -> Params:
    """A batched :class:`Params`: every leaf gets a leading axis of size B.

    `values` maps parameter names to arrays of shape ``(B,)`` (internal SI units);
    parameters not named are repeated from `base`.
    """
    arrs = {resolve_name(k): jnp.asarray(v, dtype=jnp.float64) for k, v in values.items()}
    sizes = {a.shape[0] for a in arrs.values()}
    if len(sizes) != 1:
        raise ValueError(f"all batched parameters need the same length, got {sorted(sizes)}")
    B = sizes.pop()

    def one(i):
        p = base
        for k, a in arrs.items():
            p = set_value(p, k, a[i])
        return p

    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[one(i) for i in range(B)])


def batch_size(params_batch: Params) -> int:
    return int(jax.tree_util.tree_leaves(params_batch)[0].shape[0])


def _devices():
    return jax.devices()


@functools.lru_cache(maxsize=64)
def _chunk_runner(kw_items, batched_reference):
    """One compiled vmapped simulation per set of options (cached: no recompilation)."""
    kw = dict(kw_items)

    @eqx.filter_jit
    def run_chunk(pb, ref):
        if batched_reference:
            return jax.vmap(lambda p, r: simulate(p, r, **kw))(pb, ref)
        return jax.vmap(lambda p: simulate(p, ref, **kw))(pb)

    return run_chunk


def _run_per_device(run_chunk, pb, rb, batched_reference, shard):
    """Run a sharded chunk with every device simulating its own shard, concurrently.

    The chunk's inputs are laid out by `shard` (``NamedSharding`` along the batch); each
    addressable device runs the compiled vmapped simulation on the shard it holds, and
    the results are put back together as arrays of the same sharding. Why not one
    program partitioned by XLA: the stick-slip segments and event searches are while
    loops whose exit depends on the batch, and in a partitioned program every one of
    their iterations waits for an all-device reduction (slower on two CPU devices than one
    device alone: docs/performance.md). Here a device waits for nobody.
    """
    leaves = [a for a in jax.tree_util.tree_leaves(pb) if isinstance(a, jax.Array)]
    if len(shard.mesh.devices.flat) == 1 or not leaves:
        return run_chunk(pb, rb)
    devices = [s.device for s in leaves[0].addressable_shards]

    def shard_on(dev, a):
        shards = {s.device: s.data for s in a.addressable_shards}
        if dev not in shards:  # seen once in the test suite under load (when the threads took the shards), not reproduced
            raise RuntimeError(f"batch_simulate: an input of shape {a.shape} has no shard on {dev} (its shards: {sorted(map(str, shards))}; "
                               f"sharding {a.sharding}; the chunk's devices: {[str(d) for d in devices]})")
        return shards[dev]

    def on(dev, tree):
        return jax.tree_util.tree_map(lambda a: shard_on(dev, a) if isinstance(a, jax.Array) else a, tree)

    # each device's inputs taken here, in one thread, before the threads start: the threads
    # then only dispatch and wait (two threads reading the same arrays' shards at once is
    # the one difference from a sequential run that could explain the failure above)
    inputs = {dev: (on(dev, pb), on(dev, rb) if batched_reference else jax.device_put(rb, dev)) for dev in devices}

    def run_on(dev):
        p_dev, r_dev = inputs[dev]
        return jax.block_until_ready(run_chunk(p_dev, r_dev))

    # one host thread per device: dispatched from one thread, the per-device programs of
    # the simulation run one after the other (one core busy of two; docs/performance.md);
    # why, is not established
    with concurrent.futures.ThreadPoolExecutor(max_workers=len(devices)) as pool:
        parts = list(pool.map(run_on, devices))
    n = leaves[0].shape[0]

    def join(*xs):
        if not isinstance(xs[0], jax.Array):
            return xs[0]
        return jax.make_array_from_single_device_arrays((n,) + xs[0].shape[1:], shard, list(xs))

    return jax.tree_util.tree_map(join, *parts)


def _to_host(a):
    """A (possibly multi-host) sharded array as one NumPy array on this host."""
    if getattr(a, "is_fully_addressable", True):
        return np.asarray(a)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(a, tiled=True))


def batch_simulate(
    params_batch: Params,
    reference: Reference,
    *,
    chunk_size: int | None = None,
    batched_reference: bool = False,
    devices=None,
    raise_on_failure: bool = True,
    **sim_kwargs,
) -> SimulationResult:
    """Simulate a batch of parameter sets (and references) and stack the results.

    **Arguments:**

    - `params_batch`: a :class:`Params` whose leaves have a leading batch axis
      (:func:`batch_params`).
    - `reference`: one :class:`Reference`, or a batch of them when `batched_reference`.
    - `chunk_size`: runs per compiled call (default :data:`CHUNK_PER_DEVICE` per device);
      memory grows with it, not with the batch.
      The last chunk is padded (so no recompilation), the padding dropped.
    - `devices`: the devices to shard each chunk over (default: all of ``jax.devices()``);
      the chunk is rounded up to a multiple of their number.
    - `sim_kwargs`: passed to :func:`mrhs_jax.simulate` (``friction``, ``substeps``...).

    **Returns:** a :class:`SimulationResult` with a leading batch axis on every array.
    Results are identical to a loop of :func:`mrhs_jax.simulate` (tested).

    **Raises:** :class:`SimulationError` listing the failed members (unless
    `raise_on_failure` is False; then inspect ``result.status``).
    """
    devs = list(devices) if devices is not None else _devices()
    nd = len(devs)
    B = batch_size(params_batch)
    chunk = max(1, min(chunk_size or CHUNK_PER_DEVICE * nd, B))
    chunk = int(math.ceil(chunk / nd) * nd)
    mesh = Mesh(np.asarray(devs), ("batch",))
    shard = NamedSharding(mesh, PartitionSpec("batch"))
    kw = dict(sim_kwargs)
    kw["check"] = False
    items = tuple(sorted(kw.items(), key=lambda kv: kv[0]))
    try:
        run_chunk = _chunk_runner(items, batched_reference)
    except TypeError:  # unhashable options (arrays): compile for this call only
        run_chunk = _chunk_runner.__wrapped__(items, batched_reference)

    out = None  # host arrays of the whole batch, filled chunk by chunk
    for start in range(0, B, chunk):
        idx = np.arange(start, start + chunk)
        idx = np.minimum(idx, B - 1)  # pad with the last member
        take = lambda x: jax.device_put(jnp.asarray(x)[idx], shard) if eqx.is_array(x) else x  # noqa: E731
        pb = jax.tree_util.tree_map(take, params_batch)
        rb = jax.tree_util.tree_map(take, reference) if batched_reference else reference
        res = _run_per_device(run_chunk, pb, rb, batched_reference, shard)
        n_real = min(chunk, B - start)
        host = jax.tree_util.tree_map(lambda a: _to_host(a)[:n_real] if eqx.is_array(a) else a, res)
        if out is None:
            out = jax.tree_util.tree_map(lambda a: np.empty((B,) + a.shape[1:], a.dtype) if isinstance(a, np.ndarray) else a, host)
        for dst, src in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(host)):
            if isinstance(dst, np.ndarray):
                dst[start:start + n_real] = src
        del res, host
    result = jax.tree_util.tree_map(lambda a: jnp.asarray(a) if isinstance(a, np.ndarray) else a, out)
    return result.raise_if_failed() if raise_on_failure else result


def monte_carlo(base: Params, reference: Reference, names, mean, cov, n: int, *, seed: int = 0, positive: bool = True,
                percentiles=(5.0, 50.0, 95.0), channels=("p_t", "h_t", "gamma_c_balance", "w_tip"), **kw):
    """Monte Carlo over parameter uncertainty.

    Draws ``n`` parameter vectors from N(mean, cov) (internal units, names as in
    :func:`batch_params`; `positive` reflects draws below zero to their absolute value and
    says how many), simulates them with :func:`batch_simulate`, and returns
    ``dict(samples, result, bands)`` where ``bands[channel]`` is an array
    ``(len(percentiles), K)`` of percentiles over the batch at each tick.
    """
    names = [resolve_name(k) for k in names]
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    rng = np.random.default_rng(seed)
    # a zero or singular covariance is allowed: draw through an eigen-decomposition
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    L = V * np.sqrt(np.clip(w, 0.0, None))
    X = mean + rng.standard_normal((n, mean.size)) @ L.T
    n_neg = int(np.sum(X <= 0)) if positive else 0
    if positive:
        X = np.abs(X)
    pb = batch_params(base, {k: X[:, i] for i, k in enumerate(names)})
    res = batch_simulate(pb, reference, **kw)
    bands = {c: np.percentile(np.asarray(getattr(res, c)), percentiles, axis=0) for c in channels}
    return dict(samples=X, names=names, result=res, bands=bands, percentiles=tuple(percentiles), n_reflected=n_neg)


SENS_CHANNELS = ("theta_w", "theta_a", "p_b", "h_b", "p_t", "h_t", "w_tip", "gamma_c_balance")


def sensitivities(params: Params, reference: Reference, names, *, channels=SENS_CHANNELS, **kw):
    """Scaled sensitivities by forward-mode differentiation through the simulator.

    S[c][k, j] = d y_c(t_k) / d theta_j * theta_j / scale_c with scale_c the RMS of y_c
    about its mean (a dimensionless "percent of output variation per percent of
    parameter"). Smooth friction and unquantised feedback (the quantiser has no
    derivative); ``kw`` goes to :func:`mrhs_jax.simulate`.

    **Returns:** ``dict(S={channel: (K, P)}, ranking={channel: [(name, rms of S)]}, t, names)``.

    **Raises:** :class:`SimulationError` if the run at `params` fails, or a derivative is
    not finite (no NaN sensitivities are returned).
    """
    names = [resolve_name(k) for k in names]
    theta0 = jnp.stack([jnp.asarray(get_value(params, k), dtype=jnp.float64) for k in names])
    kw = {"friction": "smooth", "quantization": False, **kw, "adjoint": diffrax.ForwardMode(), "check": False}

    def run(logs):
        p = params
        for k, j in zip(names, range(len(names))):
            p = set_value(p, k, theta0[j] * jnp.exp(logs[j]))
        return simulate(p, reference, **kw)

    def outputs(logs):
        r = run(logs)
        return {c: getattr(r, c) for c in channels}

    z = jnp.zeros(len(names))
    r0 = run(z).raise_if_failed("sensitivities: the simulation at the given parameters")
    y0 = {c: getattr(r0, c) for c in channels}
    J = eqx.filter_jit(jax.jacfwd(outputs))(z)  # d y / d log theta = theta d y / d theta
    S, ranking = {}, {}
    for c in channels:
        y = np.asarray(y0[c])
        scale = float(np.sqrt(np.mean((y - y.mean()) ** 2)))
        scale = scale if scale > 0 else max(float(np.max(np.abs(y))), 1e-300)
        S[c] = np.asarray(J[c]) / scale
        if not np.all(np.isfinite(S[c])):
            bad = np.nonzero(~np.all(np.isfinite(S[c].reshape(S[c].shape[0], -1)), axis=1))[0]
            raise SimulationError(f"sensitivities: the derivative of {c} is not finite from t = {float(np.asarray(reference.t)[bad[0]]):.4f} s "
                                  f"({bad.size} of {S[c].shape[0]} ticks), although the run itself succeeded")
        rms = np.sqrt(np.mean(S[c] ** 2, axis=0))
        ranking[c] = sorted(zip(names, rms.tolist()), key=lambda kv: -kv[1])
    return dict(S=S, ranking=ranking, t=np.asarray(reference.t), names=names, outputs={c: np.asarray(v) for c, v in y0.items()})
