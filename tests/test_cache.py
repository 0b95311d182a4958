"""The persistent compilation cache can keep the programs that matter.

JAX refuses to store a compiled program that holds a host callback, and a run-time check
(``equinox.error_if``, inside diffrax) is one: the closed loop integrates with the step
held by its controller (``mrhs_jax._solver.FixedStep``) and ``throw=False``, reporting a
failed solve through its status, and the exact replay's event times get their
derivative without a linear solve, so that the closed loop and the replays'
Jacobians are compiled once per machine, not once per process. Checked on
the lowered programs (no ``python_cpu_callback`` custom call), on the cache folder of a
fresh process (the programs are written, then read back), and on the cache switches.
The fit's programs are also kept traced (``mrhs_jax._programs.StoredProgram``): a second
process reads the replay's Jacobian back without tracing it, with the same result; the
key separates what the trace depends on and nothing else.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest

import identification as idn
import mrhs_jax as mj
from identification._data import prepare_all
from identification._freeset import FreeSet
from identification._residuals import _RJ
from mrhs_jax import _programs, _simulate

ROOT = Path(__file__).parent.parent


def _has_callback(lowered) -> bool:
    return "callback" in lowered.as_text()


@pytest.mark.parametrize("friction", ["exact", "smooth"])
def test_the_closed_loop_has_no_host_callback(params_one_mode, friction, monkeypatch):
    seen = []
    run = _simulate._run

    def spy(*a, **k):
        seen.append(_has_callback(run.lower(*a, **k)))
        return run(*a, **k)

    monkeypatch.setattr(_simulate, "_run", spy)
    mj.simulate(params_one_mode, mj.reference_preset(params_one_mode, "paper-like", duration=0.2), friction=friction)
    assert seen == [False]


@pytest.mark.parametrize("friction", ["exact", "smooth"])
def test_the_replays_jacobian_has_no_host_callback(params_one_mode, friction):
    # the exact replay's event times get their derivative without a linear solve
    # (mrhs_jax._stickslip._locate_event), so its Jacobian is cacheable too
    ref = mj.reference_preset(params_one_mode, "paper-like", duration=0.3)
    log = idn.synthesize(params_one_mode, ref, seed=1, friction="exact")
    fs = FreeSet.build(params_one_mode, ["antenna_motor.A", "antenna.EI"])
    data = prepare_all([log], params_one_mode, loop="replay")
    args = (fs, params_one_mode, data, idn.SimOptions(friction=friction, loop="replay"), diffrax.ForwardMode())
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
    stored = sorted((folder / "programs").glob("*.jaxexport"))  # the closed loop kept traced as well
    assert len(stored) == 1, stored
    before = {f: (folder / f).stat().st_mtime_ns for f in runs + [stored[0].relative_to(folder)]}
    _child({"MRHS_JAX_CACHE": str(folder)})
    # read back, not written again: the same entries, none new
    assert sorted(f.name for f in folder.iterdir() if f.name.startswith("jit__run-")) == runs
    assert sorted((folder / "programs").glob("*.jaxexport")) == stored
    assert {f: (folder / f).stat().st_mtime_ns for f in before} == before
    # MRHS_JAX_CACHE=off: no cache at all
    assert _child({"MRHS_JAX_CACHE": "off"}) == "None"


def test_off_as_the_path_turns_the_cache_off_and_makes_no_folder(tmp_path, monkeypatch):
    import jax

    before = jax.config.jax_compilation_cache_dir
    programs_before = _programs.program_folder()
    monkeypatch.chdir(tmp_path)
    try:
        assert mj.enable_compilation_cache("off") is None and mj.enable_compilation_cache(" No ") is None
        assert jax.config.jax_compilation_cache_dir is None
        assert list(tmp_path.iterdir()) == []  # no folder called "off"
        assert mj.enable_compilation_cache(tmp_path / "c") == tmp_path / "c" and (tmp_path / "c").is_dir()
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
        assert _programs.program_folder() == tmp_path / "c" / "programs"
        mj.disable_compilation_cache()
        assert _programs.program_folder() is None
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
        _programs.set_program_folder(programs_before)


_STORED_CHILD = """
import sys, jax
jax.config.update("jax_enable_x64", True)
import diffrax, numpy as np, jax.numpy as jnp
import identification as idn, mrhs_jax as mj
import identification._residuals as R
from identification._data import prepare_all
from identification._freeset import FreeSet
mj.enable_compilation_cache(sys.argv[1])
traces = []
fn = R._RJ._fn
R._RJ._fn = lambda *a: (traces.append(1), fn(*a))[1]  # counts the traces of the stored program
p = mj.default_params(n_modes=1)
log = idn.synthesize(p, mj.reference_preset(p, "paper-like", duration=0.3), seed=1, friction="smooth")
fs = FreeSet.build(p, ["antenna_motor.A", "antenna.EI"])
args = (fs, p, prepare_all([log], p, loop="replay"), idn.SimOptions(loop="replay"), diffrax.ForwardMode())
r, J = R._RJ(jnp.zeros(2), args)
r2, J2 = R._RJ._jit(jnp.zeros(2), args)  # the plain program, traced here
np.save(sys.argv[2], np.asarray(J))
print(len(traces), float(np.max(np.abs(np.asarray(J) - np.asarray(J2)))), float(np.max(np.abs(np.asarray(r) - np.asarray(r2)))),
      R._RJ.key(jnp.zeros(2), args))
"""


def _stored_child(folder, out):
    run = subprocess.run([sys.executable, "-c", _STORED_CHILD, str(folder), str(out)], env={**os.environ, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout.strip().splitlines()[-1].split()


def test_a_second_process_reads_the_replays_jacobian_back_untraced(tmp_path):
    folder = tmp_path / "cache"
    traces, dJ, dr, key = _stored_child(folder, tmp_path / "J1.npy")
    assert int(traces) == 1 and float(dJ) == 0.0 and float(dr) == 0.0  # stored as traced: the plain program's result
    stored = folder / "programs" / _programs._file_name(key)  # (beside it, the closed loop that made the log)
    files = sorted((folder / "programs").glob("*.jaxexport"))
    assert stored in files, files
    traces, dJ, dr, key2 = _stored_child(folder, tmp_path / "J2.npy")
    assert int(traces) == 0 and float(dJ) == 0.0 and float(dr) == 0.0 and key2 == key  # read back: not traced again
    assert np.array_equal(np.load(tmp_path / "J1.npy"), np.load(tmp_path / "J2.npy"))
    assert sorted((folder / "programs").glob("*.jaxexport")) == files
    # a damaged file is exported again, and the result is still the plain program's
    stored.write_bytes(b"not a program")
    traces, dJ, dr, _ = _stored_child(folder, tmp_path / "J3.npy")
    assert int(traces) == 1 and float(dJ) == 0.0
    assert stored.stat().st_size > 1000


def _stored_fn(x, options):
    return x * options.smoothing[0] if options.friction == "smooth" else -x


def test_the_stored_programs_key(params_one_mode, tmp_path, monkeypatch):
    import jax

    monkeypatch.setattr(_programs, "_FOLDER", [tmp_path])
    prog = _programs.StoredProgram(_stored_fn)
    x = jnp.arange(3.0)
    smooth, exact = idn.SimOptions(), idn.SimOptions(friction="exact")
    k = prog.key(x, smooth)
    assert k is not None and k == prog.key(x + 1.0, idn.SimOptions())  # values traced, equal options equal
    assert k != prog.key(x, exact) and k != prog.key(jnp.arange(4.0), smooth)  # static values and shapes part of it
    assert k != prog.key(x.astype(jnp.float32), smooth)
    assert k != prog.key(x, idn.SimOptions(smoothing=(5.0 + 1e-12, 100.0)))  # floats exactly
    # the free set's starting values (reports only, not compared) are not part of it
    a, b = FreeSet.build(params_one_mode, ["antenna.EI"]), FreeSet.build(mj.set_value(params_one_mode, "antenna.EI", 0.2), ["antenna.EI"])
    assert a == b and prog.key(x, a) == prog.key(x, b)
    # what cannot be keyed is not stored, and runs as the plain program
    assert prog.key(x, lambda: 0) is None
    assert float(jax.grad(lambda y: prog(y, smooth).sum())(x)[0]) == 5.0  # inside a transformation: tracers, the plain path
    assert list(tmp_path.iterdir()) == []
    assert np.asarray(prog(x, exact)).tolist() == [-0.0, -1.0, -2.0]
    assert len(list(tmp_path.glob("*.jaxexport"))) == 1
    assert np.asarray(prog(x + 2.0, exact)).tolist() == [-2.0, -3.0, -4.0]  # the same program, new values
    assert len(list(tmp_path.glob("*.jaxexport"))) == 1


def test_the_programs_folder_keeps_the_latest_sources(tmp_path, monkeypatch):
    """The programs of old sources are deleted, those of the current source and of the
    latest others (by their newest file) kept; a stale temporary file goes."""
    monkeypatch.setattr(_programs, "_SOURCE_HASH", ["c" * 64])
    now = time.time()

    def made(name, age_s):
        f = tmp_path / name
        f.write_bytes(b"x")
        os.utime(f, (now - age_s, now - age_s))
        return f

    current = [made(f"{'c' * 16}-k{i}.jaxexport", 9e6) for i in range(2)]  # the current source, however old
    recent = [made(f"{'a' * 16}-k0.jaxexport", 5e6), made(f"{'a' * 16}-k1.jaxexport", 10.0)]  # used 10 s ago
    second = [made(f"{'b' * 16}-k0.jaxexport", 100.0)]
    old = [made(f"{'d' * 16}-k0.jaxexport", 200.0), made("0123abcd.jaxexport", 300.0)]  # the older naming counts as one source
    stale, fresh = made(".k.1.2.tmp", 7200.0), made(".k.3.4.tmp", 60.0)
    deleted = _programs.prune(tmp_path, keep=3)
    assert sorted(deleted) == sorted(old + [stale])
    assert sorted(tmp_path.iterdir()) == sorted(current + recent + second + [fresh])
    assert sorted(_programs.prune(tmp_path, keep=1)) == sorted(recent + second)
    assert sorted(tmp_path.iterdir()) == sorted(current + [fresh])
    # a process's first export prunes its folder (the default: the current source and two others)
    for k, age in (("a", 30.0), ("b", 20.0), ("d", 10.0)):
        made(f"{k * 16}-k.jaxexport", age)
    monkeypatch.setattr(_programs, "_FOLDER", [tmp_path])
    monkeypatch.setattr(_programs, "_PRUNED", [None])
    assert np.asarray(_programs.StoredProgram(_stored_fn)(jnp.arange(2.0), idn.SimOptions(friction="exact"))).tolist() == [-0.0, -1.0]
    names = sorted(f.name.split("-")[0] for f in tmp_path.glob("*.jaxexport"))
    assert names == ["b" * 16, "c" * 16, "c" * 16, "c" * 16, "d" * 16], names  # the oldest other source went


def test_a_users_class_edited_is_another_program(tmp_path, params_one_mode):
    """A controller defined outside the packages keys the stored program by its file's text:
    edited under the same name, it is not the old program read back."""
    import importlib.util

    def load(text):
        f = tmp_path / "user_controller.py"
        f.write_text(text)
        spec = importlib.util.spec_from_file_location("user_controller", f)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["user_controller"] = mod  # as an import would
        spec.loader.exec_module(mod)
        return mod.Push()

    body = "import jax.numpy as jnp, mrhs_jax as mj\nclass Push(mj.AbstractController):\n    def init(self, p, o): return ()\n    def __call__(self, p, o, s, r): return jnp.stack([0.0 * o.enc_w, {v} + 0.0 * o.enc_a]), s\n"
    ref = mj.reference_preset(params_one_mode, "rest", duration=0.1)
    cfg = lambda c: _simulate._Config(friction="exact", substeps=8, output_substeps=1, solver=mj.ModalRK4(), adjoint=diffrax.RecursiveCheckpointAdjoint(),  # noqa: E731
                                      sensors=mj.Sensors())
    keys = []
    for v in ("10.0", "20.0"):
        drive = mj.ClosedLoop(load(body.format(v=v)))
        keys.append(_simulate._run.key(params_one_mode, ref, cfg(None), mj.ExactFriction(), None, drive))
    assert keys[0] is not None and keys[1] is not None and keys[0] != keys[1]
    # the package's own classes need no file of their own in the key: the default drive is keyed as before
    assert _simulate._run.key(params_one_mode, ref, cfg(None), mj.ExactFriction(), None, mj.ClosedLoop()) is not None
