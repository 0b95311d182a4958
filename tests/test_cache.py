"""The persistent compilation cache can keep the programs that matter.

JAX refuses to store a compiled program that holds a host callback, and a run-time check
(``equinox.error_if``, inside diffrax) is one: the closed loop integrates with the step
held by its controller (``mrhs_jax._solver.FixedStep``) and ``throw=False``, reporting a
failed solve through its status, and the exact replay's event times get their
derivative without a linear solve, so that the closed loop and the replays'
Jacobians are compiled once per machine, not once per process. Checked on
the lowered programs (no ``python_cpu_callback`` custom call), on the cache folder of a
fresh process (the programs are written, then read back), and on the cache switches.
"""

import os
import subprocess
import sys
from pathlib import Path

import diffrax
import jax.numpy as jnp
import pytest

import identification as idn
import mrhs_jax as mj
from identification._data import prepare_all
from identification._freeset import FreeSet
from identification._residuals import _RJ
from mrhs_jax import _simulate

ROOT = Path(__file__).parent.parent


def _has_callback(lowered) -> bool:
    return "callback" in lowered.as_text()


@pytest.mark.parametrize("friction", ["exact", "smooth"])
def test_the_closed_loop_has_no_host_callback(params1, friction, monkeypatch):
    seen = []
    run = _simulate._run

    def spy(*a, **k):
        seen.append(_has_callback(run.lower(*a, **k)))
        return run(*a, **k)

    monkeypatch.setattr(_simulate, "_run", spy)
    mj.simulate(params1, mj.reference_preset(params1, "paper-like", duration=0.2), friction=friction)
    assert seen == [False]


@pytest.mark.parametrize("friction", ["exact", "smooth"])
def test_the_replays_jacobian_has_no_host_callback(params1, friction):
    # the exact replay's event times get their derivative without a linear solve
    # (mrhs_jax._simulate._locate_event), so its Jacobian is cacheable too
    ref = mj.reference_preset(params1, "paper-like", duration=0.3)
    log = idn.synthesize(params1, ref, seed=1, friction="exact")
    fs = FreeSet.build(params1, ["antenna_motor.A", "antenna.EI"])
    data = prepare_all([log], params1, loop="replay")
    args = (fs, params1, data, idn.SimOptions(friction=friction, loop="replay"), diffrax.ForwardMode())
    assert not _has_callback(_RJ.lower(jnp.zeros(2), args))


_CHILD = """
import sys, jax
jax.config.update("jax_enable_x64", True)
import mrhs_jax as mj
print(mj.enable_compilation_cache())
p = mj.default_params(n_modes=1)
mj.simulate(p, mj.reference_preset(p, "paper-like", duration=0.2), friction="smooth")  # the lighter program: the test is of the cache
"""


def _child(env):
    out = subprocess.run([sys.executable, "-c", _CHILD], env={**os.environ, **env, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip().splitlines()[-1]


def test_a_second_process_reads_the_closed_loop_back(tmp_path):
    folder = tmp_path / "cache"
    assert _child({"MRHS_JAX_CACHE": str(folder)}) == str(folder)
    runs = sorted(f.name for f in folder.iterdir() if f.name.startswith("jit__run-"))
    assert runs, sorted(f.name for f in folder.iterdir())
    before = {f: (folder / f).stat().st_mtime_ns for f in runs}
    _child({"MRHS_JAX_CACHE": str(folder)})
    # read back, not written again: the same entries, none new
    assert sorted(f.name for f in folder.iterdir() if f.name.startswith("jit__run-")) == runs
    assert {f: (folder / f).stat().st_mtime_ns for f in runs} == before
    # MRHS_JAX_CACHE=off: no cache at all
    assert _child({"MRHS_JAX_CACHE": "off"}) == "None"


def test_off_as_the_path_turns_the_cache_off_and_makes_no_folder(tmp_path, monkeypatch):
    import jax

    before = jax.config.jax_compilation_cache_dir
    monkeypatch.chdir(tmp_path)
    try:
        assert mj.enable_compilation_cache("off") is None and mj.enable_compilation_cache(" No ") is None
        assert jax.config.jax_compilation_cache_dir is None
        assert list(tmp_path.iterdir()) == []  # no folder called "off"
        assert mj.enable_compilation_cache(tmp_path / "c") == tmp_path / "c" and (tmp_path / "c").is_dir()
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
