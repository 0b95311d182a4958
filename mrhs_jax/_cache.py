"""The persistent JAX compilation cache: compiled closed loops kept on disk between runs.

Compiling a closed-loop simulation, or a fit's residual and Jacobian programs, takes
seconds to tens of seconds; the same program compiled again in a later process is read
back from the cache instead. The closed loop and the fit's programs are also kept traced
(:mod:`mrhs_jax._programs`, the folder's ``programs`` subfolder), which spares a later
process their tracing as well. :func:`enable_compilation_cache` turns both on (the
``mrhs`` command line does so by default; ``--no-cache`` or ``MRHS_JAX_CACHE=off`` turn
them off).
"""

from __future__ import annotations

import os
from pathlib import Path

from ._programs import set_program_folder

ENV = "MRHS_JAX_CACHE"


OFF = ("off", "0", "false", "no")  # the words that turn the cache off (MRHS_JAX_CACHE, or `path`)


def default_cache_dir() -> Path:
    """``$MRHS_JAX_CACHE`` if it names a folder, else ``$XDG_CACHE_HOME/mrhs-jax/jax`` (``~/.cache/mrhs-jax/jax``)."""
    env = os.environ.get(ENV, "")
    if env and env.lower() not in OFF:
        return Path(env).expanduser()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "mrhs-jax" / "jax"


def cache_disabled_by_env() -> bool:
    """True when ``MRHS_JAX_CACHE`` is ``off`` (or 0, false, no)."""
    return os.environ.get(ENV, "").lower() in OFF


def enable_compilation_cache(path: str | Path | None = None, *, min_compile_time_s: float = 0.5) -> Path | None:
    """Keep compiled programs on disk in `path` (default :func:`default_cache_dir`), and
    the traced programs (the closed loop, the fit's residuals) in its ``programs`` subfolder (:mod:`mrhs_jax._programs`).

    **Arguments:**

    - `path`: the cache folder (created if missing); the string ``"off"`` (or ``"0"``,
      ``"false"``, ``"no"``), as in ``MRHS_JAX_CACHE``, turns the cache off instead
      (:func:`disable_compilation_cache`) rather than naming a folder.
    - `min_compile_time_s`: programs that compiled faster than this are not stored.

    **Returns:** the folder in use, or ``None`` when the cache is off (``MRHS_JAX_CACHE=off``,
    ``path="off"``) or the folder cannot be created (the run goes on without a cache).
    """
    import jax

    if isinstance(path, str) and path.strip().lower() in OFF:
        disable_compilation_cache()
        return None
    if path is None and cache_disabled_by_env():
        return None
    folder = Path(path) if path is not None else default_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    set_program_folder(folder / "programs")
    return folder


def disable_compilation_cache() -> None:
    """Stop reading and writing the persistent cache (and the traced programs) in this process."""
    import jax

    jax.config.update("jax_compilation_cache_dir", None)
    set_program_folder(None)
