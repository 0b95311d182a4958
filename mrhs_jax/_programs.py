"""Traced programs kept on disk: a later process skips the tracing as well as the compilation.

The persistent compilation cache (:mod:`mrhs_jax._cache`) keeps XLA's compiled programs,
but JAX looks a program up only after tracing the Python function again, and tracing
is not cached: in a process whose compilation cache is warm, the exact replay's
residuals with their Jacobian over the README's two logs still trace for about 10 s
before the cache is read (about 3 s). :class:`StoredProgram` is ``equinox.filter_jit``
with one more level: the first call of a program exports it (``jax.export``: the traced
and lowered StableHLO, serialized, a fraction of a megabyte), writes it to the programs
folder, and calls it; a later process with the same program deserializes it (about 0.5 s
to lower) and compiles it, from the compilation cache where that is warm. The results
are bit for bit those of the traced function (tests/test_cache.py).

Used for the closed loop (``mrhs_jax._simulate._run``) and the fit's residual programs
(``identification._residuals``). A program's key is everything its trace depends on: the
function's name and the text of its file, the source of ``mrhs_jax`` and
``identification`` (a hash of every module's text), the versions of JAX and of the
libraries it traces through, the 64-bit flag, the backend and its device count, the static arguments (dataclasses by their
compared fields, tuples, numbers, strings), the structure of the array arguments and
their shapes, dtypes and weak types, and the text of the file of every class in the
arguments from outside those packages (a user's controller: edited, it is another
program though its name is the same). An argument that cannot be written stably (a function, an
object without a value representation), an array argument that is a tracer (the call
inside another transformation) or spread over several devices, or a store that is off
all make the call the plain ``equinox.filter_jit`` one: nothing is stored and the result
is the same. The store is on where the compilation cache is (:func:`enable_compilation_cache`,
its folder's ``programs`` subfolder); ``MRHS_JAX_CACHE=off`` turns both off.

The folder is kept small: a file's name starts with the source hash of the code that
traced it, and the first export of a process deletes the programs of every source but
the current one and the :data:`KEEP_SOURCES` - 1 used most recently (a file's access time is
set when it is read back). Each edit of the packages' source is a new source, so
without this a developer's folder grew by every program of every edit (about 0.3 MB per
program, some 150 for a run of the test suite); two checkouts of different versions that
share one cache folder keep each other's programs.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import importlib.metadata
import importlib.util
import inspect
import os
import threading
import time
import weakref
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

_FOLDER: list[Path | None] = [None]  # the programs folder in use (set by _cache.enable_compilation_cache)
_SOURCE_HASH: list[str | None] = [None]
KEEP_SOURCES = 3  # the sources whose programs the folder keeps (the current one and the latest others)
_PRUNED: list[Path | None] = [None]  # the folder this process has pruned
_LIBRARIES = ("jax", "jaxlib", "equinox", "diffrax", "lineax", "optimistix", "numpy")


def set_program_folder(folder: Path | None) -> None:
    """Keep exported programs in `folder` (None: store nothing). Without the ``flatbuffers``
    package (a dependency, which JAX needs to serialize a program) nothing is stored."""
    _FOLDER[0] = folder if folder is not None and importlib.util.find_spec("flatbuffers") is not None else None


def program_folder() -> Path | None:
    """The folder of the exported programs, or None when the store is off."""
    return _FOLDER[0]


def _source_hash() -> str:
    """A hash of the text of every module of ``mrhs_jax`` and ``identification``: a changed
    model is a different program."""
    if _SOURCE_HASH[0] is None:
        h = hashlib.sha256()
        root = Path(__file__).resolve().parent.parent
        for pkg in ("mrhs_jax", "identification"):
            for f in sorted((root / pkg).rglob("*.py")):
                h.update(str(f.relative_to(root)).encode())
                h.update(f.read_bytes())
        for lib in _LIBRARIES:
            try:
                h.update(f"{lib}={importlib.metadata.version(lib)}".encode())
            except importlib.metadata.PackageNotFoundError:
                h.update(f"{lib}=none".encode())
        _SOURCE_HASH[0] = h.hexdigest()
    return _SOURCE_HASH[0]


# marks of a repr that is not the value (an object's address, a truncated array, a function)
_UNSTABLE_REPR = ("<", "...", "array(", "Array(")


def _file_hash(fn) -> str | None:
    """A hash of the text of the file that defines `fn`, a function or a class (None where
    it has none, e.g. one typed at the prompt: such a program is not stored)."""
    try:
        path = inspect.getsourcefile(fn)
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() if path else None
    except (TypeError, OSError):
        return None


class _NotStable(Exception):
    pass


def _stable(x) -> str:
    """A text for a static argument that is the same in every process for equal values
    (equal under the ``==`` that ``jax.jit`` keys static arguments by); raises
    :class:`_NotStable` for anything else."""
    if x is None or isinstance(x, (bool, int, str)):
        return repr(x)
    if isinstance(x, float):
        return float.hex(x)
    if isinstance(x, (np.integer, np.floating, np.bool_)):
        return f"{type(x).__name__}({_stable(x.item())})"
    if isinstance(x, enum.Enum):
        return f"{type(x).__module__}.{type(x).__qualname__}.{x.name}"
    if isinstance(x, (tuple, list)):
        return f"{type(x).__name__}({','.join(map(_stable, x))})"
    if isinstance(x, dict):
        return "dict(" + ",".join(f"{_stable(k)}:{_stable(v)}" for k, v in sorted(x.items(), key=lambda kv: repr(kv[0]))) + ")"
    if isinstance(x, np.dtype):
        return f"dtype({x.str})"
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        t = type(x)
        if "<locals>" in t.__qualname__:
            raise _NotStable(t.__qualname__)
        fields = [f for f in dataclasses.fields(x) if f.compare]
        return f"{t.__module__}.{t.__qualname__}(" + ",".join(f"{f.name}={_stable(getattr(x, f.name))}" for f in fields) + ")"
    raise _NotStable(type(x).__qualname__)


# packages whose source the key holds already (by _source_hash and the library versions)
_KNOWN_PACKAGES = ("mrhs_jax", "identification", "jax", "jaxlib", "equinox", "diffrax", "lineax", "optimistix", "numpy", "builtins")


@functools.lru_cache(maxsize=None)
def _class_file_hash(t: type) -> str | None:
    """:func:`_file_hash` of a class, read once per class object (a class edited and run again
    is a new class object)."""
    return _file_hash(t)


def _external_sources(args) -> str | None:
    """A hash of the text of the file of every class in `args` from outside the packages
    the key holds already (a user's controller, compensator or solver): a program traced
    through a class's methods is another program when that class's file changes, though
    its name does not. None where such a class has no file to read (defined at the prompt)."""
    seen, files = set(), {}

    def walk(x):
        t = type(x)
        if t not in seen:
            seen.add(t)
            if t.__module__.split(".")[0] not in _KNOWN_PACKAGES:
                files[t.__module__ + "." + t.__qualname__] = _class_file_hash(t)
        if isinstance(x, (tuple, list)):
            for v in x:
                walk(v)
        elif isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif dataclasses.is_dataclass(x) and not isinstance(x, type):
            for f in dataclasses.fields(x):
                walk(getattr(x, f.name, None))

    walk(args)
    if any(h is None for h in files.values()):
        return None
    return ",".join(f"{k}:{v}" for k, v in sorted(files.items()))


def _on_one_device(x) -> bool:
    """A NumPy array, or a JAX array on one device (not sharded over several)."""
    sharding = getattr(x, "sharding", None)
    return sharding is None or len(sharding.device_set) == 1


class StoredProgram:
    """``equinox.filter_jit(fn)`` whose traced program is kept on disk between processes
    (module docstring). Array leaves of the arguments are traced, everything else is
    static; the results are those of ``equinox.filter_jit(fn)``."""

    def __init__(self, fn):
        self._fn = fn
        self._jit = eqx.filter_jit(fn)
        self._name = f"{fn.__module__}.{fn.__qualname__}"
        self._file_hash = _file_hash(fn)
        self._calls: dict[str, object] = {}  # key -> the jitted program of this process
        self._making: dict[str, threading.Lock] = {}
        self._lock = threading.Lock()
        self.__wrapped__ = fn
        self.__doc__ = fn.__doc__
        _INSTANCES.add(self)

    def clear(self) -> None:
        """Forget this process's programs (as ``jax.clear_caches`` does for jitted functions);
        the files stay."""
        with self._lock:
            self._calls.clear()
            self._making.clear()

    def lower(self, *args, **kwargs):
        """The lowered program of ``equinox.filter_jit(fn)`` (for inspection)."""
        return self._jit.lower(*args, **kwargs)

    def key(self, *args) -> str | None:
        """The program's key for these arguments (a hex digest), or None when they cannot be
        keyed stably (see the module docstring)."""
        return self._split(args)[0]

    def _split(self, args):
        dyn, static = eqx.partition(args, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(dyn)
        if self._file_hash is None or any(isinstance(x, jax.core.Tracer) for x in leaves) or not all(map(_on_one_device, leaves)):
            return None, leaves, treedef, static
        td = str(treedef)  # the structure, and the static fields of modules by their repr
        if any(mark in td for mark in _UNSTABLE_REPR):
            return None, leaves, treedef, static
        try:
            st = _stable(jax.tree_util.tree_leaves(static))
        except _NotStable:
            return None, leaves, treedef, static
        ext = _external_sources(args)
        if ext is None:
            return None, leaves, treedef, static
        h = hashlib.sha256()
        for part in (self._name, self._file_hash, _source_hash(), str(jax.config.jax_enable_x64), jax.default_backend(), str(jax.device_count()), td, st, ext,
                     ",".join(f"{x.shape}{x.dtype.str}{'w' if getattr(x, 'weak_type', False) else ''}" for x in leaves)):
            h.update(part.encode())
            h.update(b"\0")
        return h.hexdigest(), leaves, treedef, static

    def __call__(self, *args):
        folder = program_folder()
        if folder is None:
            return self._jit(*args)
        key, leaves, treedef, static = self._split(args)
        if key is None:
            return self._jit(*args)
        with self._lock:
            call = self._calls.get(key)
            once = self._making.setdefault(key, threading.Lock()) if call is None else None
        if call is None:
            with once:  # one thread reads or exports a program; another that needs it waits for it
                call = self._calls.get(key)
                if call is None:
                    call = self._load(folder, key, leaves) or self._export(folder, key, leaves, treedef, static)
                    self._calls[key] = call
        return call(*leaves)

    def _load(self, folder: Path, key: str, leaves):
        path = folder / _file_name(key)
        try:
            exp = jax.export.deserialize(bytearray(path.read_bytes()))
        except Exception:  # noqa: BLE001 - none yet, or a damaged or foreign file: exported (again) by the caller
            return None
        if [(tuple(a.shape), np.dtype(a.dtype)) for a in exp.in_avals] != [(tuple(x.shape), np.dtype(x.dtype)) for x in leaves]:
            return None
        try:
            os.utime(path, ns=(time.time_ns(), path.stat().st_mtime_ns))  # in use (its access time): kept by the pruning
        except OSError:
            pass
        return self._jit_exported(exp)

    def _export(self, folder: Path, key: str, leaves, treedef, static):
        fn = self._fn

        def flat(*lv):
            return fn(*eqx.combine(jax.tree_util.tree_unflatten(treedef, lv), static))

        try:
            exp = jax.export.export(jax.jit(flat))(*leaves)
            data = exp.serialize()
        except Exception:  # noqa: BLE001 - a program that cannot be exported (a host callback): the plain one
            return self._jit_flat(treedef, static)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            if _PRUNED[0] != folder:  # once per process and folder
                _PRUNED[0] = folder
                prune(folder)
            tmp = folder / f".{key}.{os.getpid()}.{threading.get_ident()}.tmp"
            tmp.write_bytes(data)
            os.replace(tmp, folder / _file_name(key))
        except OSError:
            pass  # a read-only or full disk: this process still runs the program
        return self._jit_exported(exp)

    def _jit_exported(self, exp):
        """The exported program as a jitted function named as `fn` (the compilation cache's
        entries are named after it: ``jit_<name>-<hash>``)."""

        def run(*lv):
            return exp.call(*lv)

        run.__name__ = run.__qualname__ = self._fn.__name__
        return jax.jit(run)

    def _jit_flat(self, treedef, static):
        jit = self._jit
        return lambda *lv: jit(*eqx.combine(jax.tree_util.tree_unflatten(treedef, lv), static))


def _file_name(key: str) -> str:
    """``<source hash, 16 digits>-<key>.jaxexport``: the programs of one source share a prefix."""
    return f"{_source_hash()[:16]}-{key}.jaxexport"


def prune(folder: Path, keep: int | None = None) -> list[Path]:
    """Delete the programs in `folder` of every source but the current one and the
    ``keep - 1`` (default :data:`KEEP_SOURCES` - 1) others used most recently (by the
    newest access or modification time of their files); files of the older naming, without a source prefix, count
    as one source. The temporary files of writes older than an hour (a process killed while
    writing) go as well. A process runs it on the folder of its first export; returns the
    files deleted."""
    keep = KEEP_SOURCES if keep is None else keep
    current = _source_hash()[:16]
    groups: dict[str, list[tuple[Path, float]]] = {}
    try:
        stale = [f for f in folder.glob(".*.tmp") if f.stat().st_mtime < time.time() - 3600]
        for f in folder.glob("*.jaxexport"):
            prefix = f.name.split("-", 1)[0] if "-" in f.name else ""
            try:
                st = f.stat()
                groups.setdefault(prefix, []).append((f, max(st.st_atime, st.st_mtime)))
            except OSError:
                continue  # deleted meanwhile by another process
    except OSError:
        return []
    others = sorted((p for p in groups if p != current), key=lambda p: max(t for _, t in groups[p]), reverse=True)
    deleted = []
    for f in stale + [f for prefix in others[max(keep - 1, 0):] for f, _ in groups[prefix]]:
        try:
            f.unlink()
            deleted.append(f)
        except OSError:
            pass  # another process's deletion, or a read-only folder
    return deleted


_INSTANCES: weakref.WeakSet = weakref.WeakSet()


def clear_programs() -> None:
    """:meth:`StoredProgram.clear` for every stored program (with ``jax.clear_caches``: frees
    the compiled programs of this process)."""
    for prog in list(_INSTANCES):
        prog.clear()
