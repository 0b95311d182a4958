"""Strict test configuration: float64 on, shared fixtures, an independent FE beam."""

import jax

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

import mrhs_jax as mj  # noqa: E402

# Compiled programs persist on disk between runs of the suite (and are shared with the
# command line's cache): a second run reads the closed loops back instead of compiling
# them. MRHS_JAX_CACHE=off runs the suite without it (cold compilation every time).
mj.enable_compilation_cache()


@pytest.fixture(scope="session")
def params():
    return mj.default_params()


@pytest.fixture(scope="session")
def params1():
    return mj.default_params(n_modes=1)


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Free each test module's compiled programs when it ends.

    Every compiled simulation maps several hundred memory regions and Linux allows a
    process 65530 by default: the whole suite in one process crossed that limit and the
    XLA compiler crashed (segmentation fault) in a later module. See
    mrhs_jax._devices.check_memory_maps.
    """
    yield
    import gc

    jax.clear_caches()
    gc.collect()
