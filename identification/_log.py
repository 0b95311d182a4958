"""The experiment log format (CSV), its reader and writer.

Format (documented in the README, section "Experiment logs"):

- ``#`` lines are metadata, ``# key: value`` (free text otherwise). A synthetic log says
  ``# synthetic: true`` with the ``seed``, the sensor model and the parameters that made it.
- The first other line is the header: ``name [unit]`` per column; ``t [s]`` first.
- One row per sample time; a channel without a sample at that time is empty or ``nan``.
  Channels may run at different rates (encoders and FT sensor every 10 ms, motion capture
  at its own rate): the rows are the union of their sample times.
- Channels: ``theta_w``, ``theta_a`` (encoders: count, rad or deg), ``gamma_c`` (FT
  sensor: N m, mN m, N mm), ``p_b``, ``h_b``, ``p_t``, ``h_t`` (motion capture: m, mm,
  cm), references ``theta_w_ref``, ``theta_a_ref`` (rad, deg, count), ``p_b_ref`` (m, mm)
  and applied voltages ``V_w``, ``V_a`` (cu), both on the 10 ms control ticks.

The reader converts to SI (counts with the encoder resolution of the parameters), never
modifies the file, and rejects what is wrong with ``file:line: column N (name): ...``.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mrhs_jax import MRHSError
from mrhs_jax._units import UnitError, convert

# name -> (dimension, what records it)
CHANNELS = {
    "theta_w": ("angle", "wheel encoder"),
    "theta_a": ("angle", "antenna encoder"),
    "gamma_c": ("torque", "FT sensor"),
    "p_b": ("length", "motion capture"),
    "h_b": ("length", "motion capture"),
    "p_t": ("length", "motion capture"),
    "h_t": ("length", "motion capture"),
    "theta_w_ref": ("angle", "reference"),
    "theta_a_ref": ("angle", "reference"),
    "p_b_ref": ("length", "reference"),
    "V_w": ("voltage", "applied wheel voltage"),
    "V_a": ("voltage", "applied antenna voltage"),
}
MEASURED = ("theta_w", "theta_a", "gamma_c", "p_b", "h_b", "p_t", "h_t")
SI = {"angle": "rad", "torque": "N m", "length": "m", "voltage": "cu", "time": "s"}
# values beyond these (in SI) mean the unit written is almost certainly wrong
PLAUSIBLE = {"theta_a": (3.5, "deg"), "theta_a_ref": (3.5, "deg"), "gamma_c": (5.0, "mN m"), "p_b": (50.0, "mm"), "h_b": (5.0, "mm"),
             "p_t": (50.0, "mm"), "h_t": (50.0, "mm"), "p_b_ref": (50.0, "mm")}


class LogError(MRHSError, ValueError):
    """A log file is malformed; the message names the file, line and column."""


@dataclass
class ExperimentLog:
    """A log in SI units: ``t`` (s, every row) and ``data[name]`` (NaN where not sampled)."""

    t: np.ndarray
    data: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=dict)
    meta: dict[str, str] = field(default_factory=dict)
    comments: list[str] = field(default_factory=list)
    path: str = "<memory>"

    @property
    def synthetic(self) -> bool:
        return self.meta.get("synthetic", "").lower() == "true"

    def channel(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(times, values) of the samples present of one channel, SI units."""
        if name not in self.data:
            raise LogError(f"{self.path}: no channel {name!r} (has: {', '.join(self.data)})")
        x = self.data[name]
        ok = np.isfinite(x)
        return self.t[ok], x[ok]

    def ticks(self, Ts: float) -> np.ndarray:
        """The control ticks: the rows where the references are given, checked to be every Ts."""
        ref = "theta_a_ref"
        if ref not in self.data:
            raise LogError(f"{self.path}: the log has no reference channel theta_a_ref; a closed-loop fit needs the references")
        t, _ = self.channel(ref)
        if t.size < 2:
            raise LogError(f"{self.path}: fewer than two reference samples")
        dt = np.diff(t)
        bad = np.abs(dt - Ts) > 1e-6 * Ts + 1e-9
        if np.any(bad):
            i = int(np.argmax(bad))
            raise LogError(f"{self.path}: references are not on a {Ts * 1e3:g} ms grid: step of {dt[i] * 1e3:.4g} ms after t = {t[i]:.4f} s")
        return t


def _parse_header(path, lineno, text):
    names, units = [], []
    for j, c in enumerate(next(csv.reader([text]))):
        c = c.strip()
        if not (c.endswith("]") and "[" in c):
            raise LogError(f"{path}:{lineno}: column {j + 1} {c!r} has no unit; write it as 'name [unit]', e.g. 'gamma_c [N m]'")
        n, u = c[:-1].split("[", 1)
        names.append(n.strip())
        units.append(u.strip())
    if not names or names[0] != "t":
        raise LogError(f"{path}:{lineno}: the first column must be the time 't [s]'")
    seen = set()
    for j, n in enumerate(names[1:], start=2):
        if n not in CHANNELS:
            raise LogError(f"{path}:{lineno}: column {j} {n!r} is not a known channel ({', '.join(CHANNELS)})")
        if n in seen:
            raise LogError(f"{path}:{lineno}: column {j} {n!r} appears twice")
        seen.add(n)
    return names, units


def _factor(path, lineno, j, name, unit, params):
    """Factor from the file's unit to SI for one column."""
    dim = "time" if name == "t" else CHANNELS[name][0]
    if unit == "count":
        if dim != "angle":
            raise LogError(f"{path}:{lineno}: column {j} ({name}): unit 'count' is only for encoder angles")
        if params is None:
            raise LogError(f"{path}:{lineno}: column {j} ({name}): counts need the encoder resolution; pass the parameters")
        motor = params.wheel_motor if name.startswith("theta_w") else params.antenna_motor
        return float(motor.rad_per_count)
    try:
        return convert(1.0, unit, SI[dim], where=f"{path}:{lineno}: column {j} ({name})")
    except UnitError as exc:
        raise LogError(str(exc)) from None


def read_log(path: str | Path, params=None) -> ExperimentLog:
    """Read a log (see the module docstring). `params` gives the encoder resolutions for
    columns in counts (default: the shipped parameters)."""
    if params is None:
        from mrhs_jax import default_params

        params = default_params()
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise LogError(f"{path}: log file not found") from None
    except UnicodeDecodeError:
        raise LogError(f"{path}: not a text file") from None
    meta, comments = {}, []
    header = None
    rows = []
    for i, ln in enumerate(lines, start=1):
        s = ln.strip()
        if not s:
            continue
        if s.startswith("#"):
            body = s[1:].strip()
            if ":" in body and header is None:
                k, v = body.split(":", 1)
                if k.strip() and " " not in k.strip():
                    meta[k.strip()] = v.strip()
                    continue
            comments.append(body)
            continue
        if header is None:
            header = (i, s)
            continue
        rows.append((i, s))
    if header is None:
        raise LogError(f"{path}: no header line (expected e.g. 't [s],theta_a [count],gamma_c [N m]')")
    hline, htext = header
    names, units = _parse_header(path, hline, htext)
    factors = [_factor(path, hline, j + 1, n, u, params) for j, (n, u) in enumerate(zip(names, units))]
    if not rows:
        raise LogError(f"{path}: no data rows after the header (line {hline})")
    data = np.full((len(rows), len(names)), np.nan)
    for r, (ln, text) in enumerate(rows):
        vals = next(csv.reader([text]))
        if len(vals) != len(names):
            raise LogError(f"{path}:{ln}: {len(vals)} values, but the header (line {hline}) has {len(names)} columns")
        for j, v in enumerate(vals):
            v = v.strip()
            if v == "" or v.lower() == "nan":
                if j == 0:
                    raise LogError(f"{path}:{ln}: column 1 (t): the time is missing")
                continue
            try:
                data[r, j] = float(v) * factors[j]
            except ValueError:
                raise LogError(f"{path}:{ln}: column {j + 1} ({names[j]}): {v!r} is not a number") from None
            if not math.isfinite(data[r, j]):
                raise LogError(f"{path}:{ln}: column {j + 1} ({names[j]}): {v!r} is not finite (write a missing sample as empty or nan)")
    t = data[:, 0]
    dt = np.diff(t)
    if np.any(dt <= 0):
        r = int(np.argmax(dt <= 0)) + 1
        raise LogError(f"{path}:{rows[r][0]}: column 1 (t): time {t[r]:g} s does not increase (previous row: {t[r - 1]:g} s)")
    out = {}
    for j, n in enumerate(names[1:], start=1):
        x = data[:, j]
        if n in PLAUSIBLE and units[j] in ("rad", "m", "N m"):
            lim, guess = PLAUSIBLE[n]
            big = np.nanmax(np.abs(x)) if np.any(np.isfinite(x)) else 0.0
            if big > lim:
                r = int(np.nanargmax(np.abs(x)))
                long = {"deg": "degrees", "mm": "millimetres", "mN m": "millinewton metres"}[guess]
                raise LogError(f"{path}:{rows[r][0]}: column {j + 1} ({n} [{units[j]}]): value {big:g} {units[j]} is implausible for {n}; "
                               f"it looks like {long}: write the unit in the header as '{n} [{guess}]'")
        out[n] = x
    return ExperimentLog(t=t, data=out, units=dict(zip(names, units)), meta=meta, comments=comments, path=str(path))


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
    with open(path, "w") as fh:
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
    return path
