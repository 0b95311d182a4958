"""Strict test configuration: float64 on, shared fixtures, the helpers in tests/support on the path."""

import sys
from pathlib import Path

import jax

# the test helpers (the independent models, the logs made by them, the bad-input corpus) are
# modules of tests/support, imported by name
sys.path.insert(0, str(Path(__file__).resolve().parent / "support"))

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
def params_one_mode():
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

    from mrhs_jax._programs import clear_programs

    jax.clear_caches()
    clear_programs()
    gc.collect()


# Seconds each module took in a warm run of the suite on the 2-core machine (2026-12-18,
# `--durations=0`, summed per module). The two workers take whole modules (`--dist
# loadfile`) in this order, heaviest first, so that no long module starts last while the
# other worker idles (longest-processing-time-first; xdist's own order is by test count,
# which put the 3-test, 2-minute independent-log fit near the end). Approximate on
# purpose: only the order matters, and a module missing here runs after these.
MODULE_SECONDS = {
    "test_fit_independent.py": 280, "test_accuracy_limits.py": 200, "test_simulate.py": 133, "test_exponential.py": 92, "test_fit_exact.py": 85,
    "test_fit.py": 77, "test_breakaway.py": 65, "test_batch.py": 54, "test_antenna.py": 53, "test_adjoint.py": 41,
    "test_cache.py": 40, "test_design.py": 38, "test_accuracy.py": 35, "test_fit_stages.py": 65, "test_multihost.py": 25,
    "test_cli.py": 20, "test_solver.py": 19, "test_shaping.py": 12, "test_bad_input.py": 11,
    "test_golden_runs.py": 60, "test_controller.py": 60,
}


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: -MODULE_SECONDS.get(item.path.name, 0))  # stable: each module's own order kept
