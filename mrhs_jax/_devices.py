"""Use every CPU core for batches: one XLA host device per core.

On a CPU, XLA gives one device to the process and runs a vmapped batch of small
simulations on roughly one core (its elementwise kernels are too small to be split
across threads). :func:`batch_simulate` shards each chunk over ``jax.devices()``, so
asking XLA for one host device per core (``--xla_force_host_platform_device_count``)
runs the shards on all cores (docs/performance.md has the speed-up). It has to happen
before JAX creates its backend, i.e. before
the first computation; the ``mrhs`` batch commands call it first thing.
"""

from __future__ import annotations

import os
import re

_FLAG = "--xla_force_host_platform_device_count"


def use_cpu_cores(n: int | None = None) -> int:
    """Ask XLA for `n` CPU host devices (default: the cores this process may use).

    Returns the number asked for. Has no effect on GPU/TPU devices. Raises
    ``RuntimeError`` if JAX has already created its backend (then it is too late: call
    this before the first JAX computation), unless the flag already asks for `n`.
    """
    from jax._src import xla_bridge

    if n is None:
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    n = max(1, int(n))
    flags = os.environ.get("XLA_FLAGS", "")
    m = re.search(_FLAG + r"=(\d+)", flags)
    if m and int(m.group(1)) == n:
        return n
    if xla_bridge.backends_are_initialized():
        raise RuntimeError(f"use_cpu_cores({n}) must be called before the first JAX computation (the backend already exists); "
                           f"or set XLA_FLAGS={_FLAG}={n} in the environment")
    flags = re.sub(_FLAG + r"=\d+", "", flags).strip()
    os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={n}".strip()
    return n


_WARNED = [False]


def check_memory_maps(fraction: float = 0.8) -> bool:
    """Warn once when this process nears the kernel's limit on memory mappings (Linux).

    Every compiled XLA program on CPU maps several hundred memory regions (measured: about
    450 for a smooth closed-loop run, 1000 for an exact one). Linux allows a process
    ``vm.max_map_count`` of them (65530 by default), so a process that compiles about a
    hundred distinct simulations (other options, shapes or parameter structures) crashes
    inside the compiler with a segmentation fault. Called each time the closed loop is
    traced; returns True if it warned. ``jax.clear_caches()`` releases the programs (and
    their mappings); ``sysctl vm.max_map_count=262144`` raises the limit.
    """
    if _WARNED[0]:
        return False
    try:
        with open("/proc/sys/vm/max_map_count") as f:
            limit = int(f.read())
        with open("/proc/self/maps") as f:
            used = sum(1 for _ in f)
    except (OSError, ValueError):
        return False
    if used < fraction * limit:
        return False
    import warnings

    _WARNED[0] = True
    warnings.warn(f"this process uses {used} of the {limit} memory mappings Linux allows it (vm.max_map_count); every compiled "
                  "simulation adds several hundred, and at the limit the XLA compiler crashes. Call jax.clear_caches() to "
                  "release compiled programs, or raise the limit (sysctl vm.max_map_count=262144).", RuntimeWarning, stacklevel=3)
    return True
