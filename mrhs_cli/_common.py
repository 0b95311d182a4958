"""What every subcommand shares: the ``--params`` option, the experiment's controller
constants, CSV and JSON output written whole or not at all, and the usage error."""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from mrhs_jax import MRHSError


class UsageError(MRHSError):
    """A command line that cannot work (options that contradict each other, an unwritable output)."""


def provenance(params_files=(), **files) -> dict:
    """What made an output: the package version and the SHA-256 of each parameter file
    (``--params`` in order, then the named `files`, e.g. ``init=``) as JSON-ready values."""
    import hashlib

    from mrhs_jax import __version__

    def entry(f):
        try:
            digest = hashlib.sha256(Path(f).read_bytes()).hexdigest()
        except OSError:
            digest = None
        return {"path": str(f), "sha256": digest}

    out = {"mrhs_jax_version": __version__, "params_files": [entry(f) for f in params_files or ()]}
    out.update({k: entry(v) for k, v in files.items() if v})
    return out


def add_params(sp) -> None:
    sp.add_argument("--params", action="append", metavar="FILE", help="partial TOML file overriding the defaults (repeatable)")


def load_cli_params(args):
    """The parameters of ``--params`` (defaults overridden in order), with ``--n`` modes if given."""
    from mrhs_jax import load_params, with_n_modes

    p = load_params(*(args.params or []))
    if getattr(args, "n", None) is not None:
        p = with_n_modes(p, args.n)
    return p


def experiment_control(args, p):
    """The parameters with the controller constants of the experiment: the preset's own
    (e.g. ``breakaway`` turns the wheel's minimum push off), then ``--control`` JSON."""
    from mrhs_jax import ParameterError, preset_control, with_control
    from mrhs_jax.toolkit import unique_keys

    if not getattr(args, "reference", None):
        pc = preset_control(args.preset)
        if pc:
            print(f"preset {args.preset}: controller constants {json.dumps(pc)} (the experiment's; --control overrides)", file=sys.stderr)
            p = with_control(p, pc, where=f"preset {args.preset}")
    if getattr(args, "control", None):
        try:
            ov = json.loads(args.control, object_pairs_hook=unique_keys("--control", ParameterError))
        except json.JSONDecodeError as exc:
            raise ParameterError(f"--control: not valid JSON ({exc}); write e.g. '{{\"wheel_control.Vf_min\": 0}}'") from None
        p = with_control(p, ov, where="--control")
    return p


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    v = int(text)
    if v < 1:
        raise ValueError(text)
    return v


positive_int.__name__ = "integer >= 1"  # argparse names the type in its message


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    v = int(text)
    if v < 0:
        raise ValueError(text)
    return v


nonnegative_int.__name__ = "integer >= 0"


def real_in(lo: float, hi: float, *, low_open: bool = False, unit: str = ""):
    """argparse type: a finite number within [lo, hi] ((lo, hi] with `low_open`); argparse
    names the range in its one-line error (``invalid number in (0, 1] value: '2'``)."""
    def parse(text: str) -> float:
        v = float(text)
        if not math.isfinite(v) or v > hi or (v <= lo if low_open else v < lo):
            raise ValueError(text)
        return v

    parse.__name__ = f"number in {'(' if low_open else '['}{lo:g}, {hi:g}]{' ' + unit if unit else ''}"
    return parse


positive_float = real_in(0.0, math.inf, low_open=True)
positive_float.__name__ = "positive finite number"


def seconds(text: str) -> float:
    """argparse type: a positive, finite duration in s (its size is checked against the
    memory bound once the control period is known)."""
    v = float(text)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(text)
    return v


seconds.__name__ = "positive finite duration in s"


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def check_writable(path: str | Path, what: str = "--out", inputs=()) -> Path:
    """Refuse, before any long work, an output path that cannot be written as a file, or
    that is one of the `inputs` (an output never replaces what the command reads)."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"{what} {path}: is a directory; give a file name")
    if path.exists() and not path.is_file():
        raise UsageError(f"{what} {path}: is not a regular file (a device or a pipe); give a file name")
    for f in inputs:
        if f and _same_file(path, Path(f)):
            raise UsageError(f"{what} {path}: is also an input or another output of this command; give another file name")
    parent = path.parent if str(path.parent) else Path(".")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK) or not _can_create_in(probe):
        raise UsageError(f"{what} {path}: cannot write in {probe}")
    return path


def _can_create_in(folder: Path) -> bool:
    """Whether a file can be made in `folder` (tried: permissions do not tell for /proc,
    /sys or a read-only mount, where root's access test passes and the write fails)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".mrhs-probe.", dir=folder)
    except OSError:
        return False
    os.close(fd)
    Path(tmp).unlink(missing_ok=True)
    return True


PLOT_FORMATS = ("png", "pdf", "svg", "svgz", "eps", "ps", "jpg", "jpeg", "tif", "tiff", "webp", "pgf")


def check_plot(path: str | Path, what: str = "--plot", inputs=()) -> Path:
    """:func:`check_writable` for a figure, and a format matplotlib writes (by the suffix)."""
    path = check_writable(path, what, inputs)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in PLOT_FORMATS:
        raise UsageError(f"{what} {path}: {'no file extension' if not fmt else f'.{fmt} is not a figure format'}; "
                         f"use one of {', '.join('.' + f for f in PLOT_FORMATS)}")
    return path


def check_out_dir(path: str | Path, what: str = "--out", inputs=()) -> Path:
    """Refuse, before any long work, an output folder that exists as a file, cannot be made,
    or holds one of the `inputs`' names."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{what} {path}: exists and is not a folder; give a folder name")
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK) or not _can_create_in(probe):
        raise UsageError(f"{what} {path}: cannot write in {probe}")
    for f in inputs:
        if f and _same_file(path, Path(f)):
            raise UsageError(f"{what} {path}: is also an input of this command")
    return path


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path: str | Path, obj) -> None:
    """Write ``obj`` as JSON, whole or not at all (a temporary file renamed into place).

    NumPy/JAX values become plain numbers; infinities and NaN are written as JSON's
    ``Infinity``/``NaN`` tokens, which Python's ``json`` reads back.
    """
    from identification.toolkit import plain

    text = json.dumps(plain(obj), indent=2)
    _atomic_write(Path(path), lambda fh: fh.write(text))


def write_csv(path: str | Path, cols: dict, meta: list[str] | None = None) -> None:
    """A CSV with a header 'name [unit]' and '#' metadata lines, written whole or not at all."""
    names = list(cols)
    data = np.column_stack([np.asarray(cols[n][0], dtype=float) for n in names])

    def write(fh):
        for line in meta or []:
            fh.write(f"# {line}\n")
        fh.write(",".join(f"{n} [{cols[n][1]}]" for n in names) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.10g")

    _atomic_write(Path(path), write)
