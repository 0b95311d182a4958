"""A disk cache of the independent model's runs (tests/support/numpy_model.py), for the test suite.

The reference closed loops (SciPy, DOP853 at rtol 1e-9) are the slowest pure-Python part
of the suite: the 10 s paper-like run with exact stick-slip takes 20-40 s on the 2-core
machine, and several tests use the same runs. They are deterministic functions of the
model's source and of their inputs, so :func:`run` keeps each result on disk, keyed by a
SHA-256 of

- the text of tests/support/numpy_model.py (any edit of the model is a new key),
- the NumPy and SciPy versions,
- every constant of the model instance (its ``__dict__``, which its constructor derives
  from the parameters: masses, modal constants, motors, controllers, switches),
- the method's name, its array arguments (bytes, dtype, shape) and keyword arguments,

next to the persistent compilation cache (``~/.cache/mrhs-jax/test-references``, or
``$XDG_CACHE_HOME``); ``MRHS_JAX_CACHE=off`` turns it off as it does the compilation
cache (every reference is then computed again). A missing, unreadable or mismatching
entry is computed and written again; nothing is read that another key wrote.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np
import scipy

from mrhs_jax._cache import cache_disabled_by_env

MODEL_SOURCE = Path(__file__).with_name("numpy_model.py")


def folder() -> Path | None:
    """The cache folder, or None when ``MRHS_JAX_CACHE=off``."""
    if cache_disabled_by_env():
        return None
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "mrhs-jax" / "test-references"


def _feed(h, x) -> None:
    if isinstance(x, np.ndarray):
        h.update(f"array {x.dtype.str} {x.shape}".encode())
        h.update(np.ascontiguousarray(x).tobytes())
    elif isinstance(x, dict):
        h.update(b"dict")
        for k in sorted(x, key=str):
            _feed(h, str(k))
            _feed(h, x[k])
    elif isinstance(x, (list, tuple)):
        h.update(f"seq {len(x)}".encode())
        for v in x:
            _feed(h, v)
    elif isinstance(x, (bool, int, float, str, type(None), np.generic)):
        h.update(f"{type(x).__name__} {x!r}".encode())
    else:
        raise TypeError(f"reference_cache: cannot key a {type(x).__name__}")


def key(model, method: str, args, kwargs) -> str:
    h = hashlib.sha256()
    h.update(MODEL_SOURCE.read_bytes())
    h.update(f"numpy {np.__version__} scipy {scipy.__version__}".encode())
    _feed(h, {k: v for k, v in vars(model).items() if k != "nfev"})
    _feed(h, method)
    _feed(h, [np.asarray(a) if not isinstance(a, (bool, int, float, str)) else a for a in args])
    _feed(h, dict(kwargs))
    return h.hexdigest()


def run(model, method: str, *args, **kwargs):
    """``getattr(model, method)(*args, **kwargs)``, read from the disk cache when this exact
    run (model source, constants, inputs) was made before; ``model.nfev`` advances as if
    it had run."""
    where = folder()
    if where is None:
        return getattr(model, method)(*args, **kwargs)
    path = where / f"{key(model, method, args, kwargs)}.pkl"
    try:
        with open(path, "rb") as f:
            out, nfev = pickle.load(f)
        model.nfev += nfev
        return out
    except (OSError, EOFError, pickle.UnpicklingError, ValueError, TypeError, AttributeError):
        pass
    before = model.nfev
    out = getattr(model, method)(*args, **kwargs)
    tmp = None
    try:
        where.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=where, suffix=".tmp", delete=False) as f:
            tmp = f.name
            pickle.dump((out, model.nfev - before), f)
        os.replace(tmp, path)  # whole or not at all: two workers may write the same entry
    except (OSError, pickle.PicklingError, TypeError, AttributeError):
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    return out
