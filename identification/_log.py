"""The experiment log format (CSV), its reader and writer.

Format (documented in docs/logs.md):

- ``#`` lines before the header are metadata, ``# key: value`` (free text otherwise); a
  first line ``# format: mrhs-log 1`` names the format. A synthetic log says
  ``# synthetic: true`` with the ``seed``, the sensor model and the parameters that made it.
- The first other line is the header: ``name [unit]`` per column, separated by commas;
  ``t [s]`` first.
- One row per sample time; a channel without a sample at that time is empty or ``nan``.
  Channels may run at different rates (encoders and FT sensor every 10 ms, motion capture
  at its own rate): the rows are the union of their sample times.
- Channels: ``theta_w``, ``theta_a`` (encoders: count, rad or deg), ``gamma_c`` (FT
  sensor: N m, mN m, N mm), ``p_b``, ``h_b``, ``p_t``, ``h_t`` (motion capture: m, mm,
  cm), references ``theta_w_ref``, ``theta_a_ref`` (rad, deg, count), ``p_b_ref`` (m, mm)
  and applied voltages ``V_w``, ``V_a`` (cu), both on the 10 ms control ticks.

The reader converts to SI (counts with the encoder resolution of the parameters), never
modifies the file, accepts a UTF-8 byte-order mark and CRLF line ends, and rejects what is
wrong with ``file:line: column N (name): ...`` (the checks of :mod:`identification._logdata`,
shared with the DataFrame and ROS bag readers).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from mrhs_jax.toolkit import parse_header as _parse_header
from mrhs_jax.toolkit import parse_number as _parse_number
from mrhs_jax.toolkit import read_text as _read_text
from mrhs_jax.toolkit import separator_hint, split_cells

from ._logdata import CHANNELS, MEASURED, SI, ExperimentLog, Locator, LogError, build_log
from ._logdata import factor as _channel_factor

__all__ = ["CHANNELS", "MEASURED", "SI", "ExperimentLog", "LogError", "read_log", "write_log"]

MAX_LOG_BYTES = 512 * 2**20  # a log file larger than this is refused before it is read
_META_KEYS = ("format", "control", "fit", "synthetic", "seed", "params")  # acted on by the readers and the fit


def read_text_file(path: Path, what: str = "log file") -> str:
    return _read_text(path, what, LogError, MAX_LOG_BYTES)


def parse_header(path, lineno, text):
    return _parse_header(path, lineno, text, LogError)


def parse_number(v, where):
    return _parse_number(v, where, LogError)


class _CsvLocator(Locator):
    def __init__(self, path, hline, lines, metalines):
        self.source, self.hline, self.lines, self.metalines = str(path), hline, lines, metalines

    def column(self, j, name):
        return f"{self.source}:{self.hline}: column {j + 1} ({name})"

    def cell(self, r, j, name):
        return f"{self.source}:{self.lines[r]}: column {j + 1} ({name})"

    def meta(self, key):
        return f"{self.source}:{self.metalines.get(key, '?')}: '# {key}:'"


def read_log(path: str | Path, params=None) -> ExperimentLog:
    """Read a log (see the module docstring). `params` gives the encoder resolutions for
    columns in counts (default: the shipped parameters).

    **Raises:** :class:`LogError` naming the file, line and column of what is wrong.
    """
    if params is None:
        from mrhs_jax import default_params

        params = default_params()
    path = Path(path)
    lines = read_text_file(path, "log file").splitlines()
    meta, metalines, comments = {}, {}, []
    header = None
    rows = []
    for i, ln in enumerate(lines, start=1):
        s = ln.strip()
        if not s:
            continue
        if s.startswith("#"):
            body = s[1:].strip()
            key = body.split(":", 1)[0].strip() if ":" in body else ""
            if header is None and key and " " not in key:
                if key in meta:
                    raise LogError(f"{path}:{i}: metadata '# {key}:' given twice (first on line {metalines[key]})")
                meta[key], metalines[key] = body.split(":", 1)[1].strip(), i
                continue
            if header is not None and key in _META_KEYS:
                raise LogError(f"{path}:{i}: metadata line '# {key}:' after the header (line {header[0]}); metadata goes before the header")
            comments.append(body)
            continue
        if header is None:
            header = (i, s)
            continue
        rows.append((i, s))
    if header is None:
        raise LogError(f"{path}: no header line (expected e.g. 't [s],theta_a [count],gamma_c [N m]')")
    hline, htext = header
    names, units = parse_header(path, hline, htext)
    loc = _CsvLocator(path, hline, [r[0] for r in rows], metalines)
    if not rows:
        raise LogError(f"{path}: no data rows after the header (line {hline})")
    data = np.full((len(rows), len(names)), np.nan)
    for r, (ln, text) in enumerate(rows):
        vals = split_cells(text, f"{path}:{ln}")
        if len(vals) != len(names):
            raise LogError(f"{path}:{ln}: {len(vals)} values, but the header (line {hline}) has {len(names)} columns" + separator_hint(text))
        for j, v in enumerate(vals):
            data[r, j] = parse_number(v, f"{path}:{ln}: column {j + 1} ({names[j]})")
    return build_log(names, units, data, loc, params, meta=meta, comments=comments)


def _factor(path, lineno, j, name, unit, params):
    return _channel_factor(name, unit, params, f"{path}:{lineno}: column {j} ({name})")


def write_log(path: str | Path, log: ExperimentLog, *, units: dict[str, str] | None = None, params=None) -> Path:
    """Write a log; `units` picks the file unit per channel (default: counts for encoders,
    mm for motion capture, N m, cu, rad for references)."""
    default = {"theta_w": "count", "theta_a": "count", "gamma_c": "N m", "p_b": "mm", "h_b": "mm", "p_t": "mm", "h_t": "mm",
               "theta_w_ref": "rad", "theta_a_ref": "rad", "p_b_ref": "m", "V_w": "cu", "V_a": "cu"}
    units = {**default, **(units or {})}
    if params is None:
        from mrhs_jax import default_params

        params = default_params()
    names = [n for n in CHANNELS if n in log.data]
    cols = [log.t] + [log.data[n] / _factor(path, 0, 0, n, units[n], params) for n in names]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # whole or not at all: written beside the target and renamed when complete
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            _write_rows(fh, log, names, cols, units)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _write_rows(fh, log, names, cols, units) -> None:
    """The log's metadata, comments, header and rows, in the units `units`."""
    for k, v in log.meta.items():
        fh.write(f"# {k}: {v}\n")
    for c in log.comments:
        fh.write(f"# {c}\n")
    fh.write(",".join(["t [s]"] + [f"{n} [{units[n]}]" for n in names]) + "\n")
    fmt = {"count": "{:.0f}"}
    for i in range(log.t.size):
        vals = [f"{log.t[i]:.9f}"]
        for n, col in zip(names, cols[1:]):
            x = col[i]
            vals.append("" if not np.isfinite(x) else fmt.get(units[n], "{:.12g}").format(x))
        fh.write(",".join(vals) + "\n")
