"""The in-memory experiment log and the checks every log reader applies.

Every source of a log (the CSV format, :func:`identification.log_from_dataframe`, ROS bags)
hands :func:`build_log` the channel names, their units and the values in those units,
with a :class:`Locator` that names where each value came from (file, line and column for a
CSV; row and column for a table; topic, message and field for a bag). The checks are the
same for all of them:

- channel names from :data:`CHANNELS`, each once; the time ``t`` first, in a time unit;
- units of the channel's dimension (:mod:`mrhs_jax._units`), encoder counts only for angles,
  whole numbers of counts;
- finite values (missing samples are NaN), times finite and strictly increasing, relative
  to the start of the experiment (``|t| <= MAX_TIME_S``);
- every value plausible for its channel whatever the unit written (:data:`PLAUSIBLE_SI`);
  a value in an SI unit that would be plausible in the usual smaller unit gets the hint;
- no channel without a single sample;
- the tip about the rod's length from the antenna's axle where the platform and the tip
  are both captured (:func:`check_tip_distance`: a unit mistake on the positions);
- the platform's captured travel about the wheel encoder's rolled distance where the
  wheel turns (:func:`check_platform_travel`: a unit mistake on p_b, or the encoder's
  resolution);
- each channel against what the others and the geometry predict
  (:func:`identification._plausibility.check_cross_channels`: h_b against the wheel, the
  tip at L from the axle on each sample and turning with theta_a, the encoders against
  their references, Gamma_c against the rod's static moment and inertia, the voltages
  within saturation), a unit mistake on one channel alone named with the unit that fits;
- metadata: ``format`` must be ``mrhs-log 1``; ``control`` must be JSON that
  :func:`mrhs_jax.with_control` accepts.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from mrhs_jax import MRHSError
from mrhs_jax.toolkit import unique_keys
from mrhs_jax.toolkit import UnitError, convert

from ._plausibility import check_cross_channels, tip_from_axle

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
FORMAT = "mrhs-log 1"  # the one format version this reader reads
ACTED_META = ("format", "control", "fit", "synthetic")  # metadata keys the readers and the fit act on
MAX_TIME_S = 1.0e6  # s: times are from the start of the experiment (not epoch seconds)
# |value| beyond these (SI) is implausible for the channel: the robot's rod turns less than
# 200 deg, the platform stays within 50 m, the FT sensor reads a 5.3 g rod (mN m), the wheel
# (R = 27 mm) turns at most 5000 rad over 50 m, the controllers saturate near 4000 cu
PLAUSIBLE_SI = {"theta_a": 3.5, "theta_a_ref": 3.5, "theta_w": 5e3, "theta_w_ref": 5e3, "gamma_c": 5.0, "p_b": 50.0, "h_b": 5.0,
                "p_t": 50.0, "h_t": 50.0, "p_b_ref": 50.0, "V_w": 1e5, "V_a": 1e5}
# the unit a value in SI that is implausible most likely was written in
_GUESS = {"theta_a": "deg", "theta_a_ref": "deg", "gamma_c": "mN m", "p_b": "mm", "h_b": "mm", "p_t": "mm", "h_t": "mm", "p_b_ref": "mm"}
_LONG = {"deg": "degrees", "mm": "millimetres", "mN m": "millinewton metres"}


class LogError(MRHSError, ValueError):
    """A log is malformed; the message names the file (or source), line and column."""


@dataclass
class ExperimentLog:
    """A log in SI units: ``t`` (s, every row) and ``data[name]`` (NaN where not sampled)."""

    t: np.ndarray
    data: dict[str, np.ndarray]
    units: dict[str, str] = field(default_factory=dict)
    meta: dict[str, str] = field(default_factory=dict)
    comments: list[str] = field(default_factory=list)
    path: str = "<memory>"
    # the rig's nuisance terms the fit estimates on this log (identification.RigModel;
    # None: the FT offset alone); set by identification.fit from its `rig` argument
    rig: object = None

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
            msg = (f"{self.path}: references are not on a {Ts * 1e3:g} ms grid (model.Ts of the parameters): "
                   f"step of {dt[i] * 1e3:.4g} ms after t = {t[i]:.4f} s")
            step = float(np.median(dt))
            if abs(step / (1e3 * Ts) - 1) < 1e-3:
                msg += f"; every step is {step:g} s, a thousand times Ts: the times look like milliseconds, write the header as 't [ms]'"
            elif abs(step / (2 * Ts) - 1) < 1e-3 or abs(step / (5 * Ts) - 1) < 1e-3:
                msg += f"; the references are logged every {step * 1e3:g} ms: log them at every control tick ({Ts * 1e3:g} ms)"
            raise LogError(msg)
        return t


class Locator:
    """Names where a value of a log came from. Subclasses override the three methods."""

    source = "<memory>"

    def column(self, j: int, name: str) -> str:
        """The column `j` (0-based) named `name` as a whole (its header)."""
        return f"{self.source}: column {j + 1} ({name})"

    def cell(self, r: int, j: int, name: str) -> str:
        """Row `r` (0-based, data rows only) of column `j`."""
        return f"{self.source}: row {r + 1}, column {j + 1} ({name})"

    def meta(self, key: str) -> str:
        return f"{self.source}: metadata {key!r}"


def check_names(names: list[str], loc: Locator) -> None:
    """``t`` first, then known channels, each once."""
    if not names or names[0] != "t":
        raise LogError(f"{loc.column(0, names[0] if names else '')}: the first column must be the time 't [s]'")
    seen = set()
    for j, n in enumerate(names[1:], start=1):
        if n not in CHANNELS:
            raise LogError(f"{loc.column(j, n)}: {n!r} is not a known channel ({', '.join(CHANNELS)})")
        if n in seen:
            raise LogError(f"{loc.column(j, n)}: {n!r} appears twice")
        seen.add(n)


def factor(name: str, unit: str, params, where: str) -> float:
    """Factor from the unit `unit` to SI for the channel `name` (``"t"`` for the time)."""
    dim = "time" if name == "t" else CHANNELS[name][0]
    if unit == "count":
        if dim != "angle":
            raise LogError(f"{where}: unit 'count' is only for encoder angles")
        if params is None:
            raise LogError(f"{where}: counts need the encoder resolution; pass the parameters")
        motor = params.wheel_motor if name.startswith("theta_w") else params.antenna_motor
        return float(motor.rad_per_count)
    try:
        return convert(1.0, unit, SI[dim], where=where)
    except UnitError as exc:
        raise LogError(str(exc)) from None


FIT_MARKS = ("exact-only",)  # the values of a log's '# fit:' line


def check_meta(meta: dict, loc: Locator, params) -> None:
    """The metadata the reader acts on: the format version and the controller constants."""
    import difflib

    for k in meta:
        close = difflib.get_close_matches(k, ACTED_META, n=1, cutoff=0.75)
        if k not in ACTED_META and close:
            raise LogError(f"{loc.meta(k)}: unknown metadata key {k!r}; did you mean {close[0]!r}? (the reader acts on: {', '.join(ACTED_META)})")
    fmt = meta.get("format")
    if fmt is not None and " ".join(str(fmt).split()) != FORMAT:
        raise LogError(f"{loc.meta('format')}: format {fmt!r} is not one this reader reads ({FORMAT!r}); "
                       "convert the file, or remove the line if it is an mrhs log")
    fit = meta.get("fit")
    if fit is not None and str(fit).strip().lower() not in FIT_MARKS:
        raise LogError(f"{loc.meta('fit')}: '# fit: {fit}' is not a mark the fit knows ({', '.join(FIT_MARKS)}); "
                       "write '# fit: exact-only' for a log the exact stage alone fits (a breakaway test), or remove the line")
    raw = meta.get("control")
    if raw:
        from mrhs_jax import ParameterError, with_control

        try:
            ov = json.loads(raw, object_pairs_hook=unique_keys(loc.meta("control"), LogError))
        except json.JSONDecodeError as exc:
            raise LogError(f"{loc.meta('control')}: not valid JSON ({exc}); write e.g. # control: {{\"wheel_control.Vf_min\": 0}}") from None
        if params is not None:
            try:
                with_control(params, ov, where=loc.meta("control"))
            except ParameterError as exc:
                raise LogError(str(exc)) from None


def _with_log_control(params, meta):
    """`params` with the log's ``# control:`` constants (checked by :func:`check_meta`)."""
    raw = meta.get("control")
    if params is None or not raw:
        return params
    from mrhs_jax import with_control

    return with_control(params, json.loads(raw))


def build_log(names: list[str], units: list[str], values: np.ndarray, loc: Locator, params, *, meta=None, comments=None) -> ExperimentLog:
    """Check a table of values (rows x columns, in the units given, NaN = no sample) and
    make an :class:`ExperimentLog` in SI units.

    **Raises:** :class:`LogError` naming the value through `loc`.
    """
    meta = dict(meta or {})
    check_names(names, loc)
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != len(names):
        raise LogError(f"{loc.source}: {values.shape} values for {len(names)} columns")
    if values.shape[0] == 0:
        raise LogError(f"{loc.source}: no data rows")
    if len(names) < 2:
        raise LogError(f"{loc.column(0, 't')}: the time is the only column; a log needs at least one channel ({', '.join(CHANNELS)})")
    factors = [factor(n, u, params, loc.column(j, n)) for j, (n, u) in enumerate(zip(names, units))]
    check_meta(meta, loc, params)

    def first(mask):
        return int(np.argmax(mask))

    raw_t = values[:, 0]
    if not np.all(np.isfinite(raw_t)):
        r = first(~np.isfinite(raw_t))
        raise LogError(f"{loc.cell(r, 0, 't')}: the time is missing or not finite")
    out = {}
    t = None
    with np.errstate(over="ignore", invalid="ignore"):
        for j, (n, u) in enumerate(zip(names, units)):
            x = values[:, j]
            bad = np.isinf(x)
            if np.any(bad):
                r = first(bad)
                raise LogError(f"{loc.cell(r, j, n)}: {x[r]:g} is not finite (write a missing sample as empty or nan)")
            if u == "count":
                frac = np.abs(x - np.round(x)) > 1e-6
                if np.any(frac):
                    r = first(frac)
                    raise LogError(f"{loc.cell(r, j, n)}: {x[r]:.10g} counts is not a whole number of encoder counts; "
                                   f"if the values are angles, write the unit in the header as '{n} [deg]' or '{n} [rad]'")
            si = x * factors[j]
            if n == "t":
                t = si
                if np.any(np.abs(t) > MAX_TIME_S):
                    r = first(np.abs(t) > MAX_TIME_S)
                    raise LogError(f"{loc.cell(r, j, n)}: time {t[r]:.10g} s is beyond {MAX_TIME_S:g} s; write times from the start of the "
                                   "experiment (e.g. subtract the first time stamp, if these are seconds since 1970)")
                dt = np.diff(t)
                if np.any(dt <= 0):
                    r = first(dt <= 0) + 1
                    raise LogError(f"{loc.cell(r, j, n)}: time {t[r]:g} s does not increase (previous row: {t[r - 1]:g} s)")
                continue
            ok = ~np.isnan(si)  # an overflow to inf (1e308 km) is a value, and implausible
            if not np.any(ok):
                raise LogError(f"{loc.column(j, n)}: the channel has no samples (every value empty or nan); leave the column out")
            lim = PLAUSIBLE_SI[n]
            big = np.where(ok, np.abs(si), 0.0)
            if np.any(big > lim):
                r = first(big > lim)
                guess = _GUESS.get(n)
                if guess and u == SI[CHANNELS[n][0]] and convert(big[r], guess, u) <= lim:
                    raise LogError(f"{loc.cell(r, j, n)}: value {x[r]:g} {u} is implausible for {n}; it looks like {_LONG[guess]}: "
                                   f"write the unit in the header as '{n} [{guess}]'")
                si_unit = SI[CHANNELS[n][0]]
                raise LogError(f"{loc.cell(r, j, n)}: value {x[r]:g} {u} (= {si[r]:.4g} {si_unit}) is implausible for {n} "
                               f"(|{n}| <= {lim:g} {si_unit}); check the value and the unit written")
            out[n] = si
    check_tip_distance(out, dict(zip(names, units)), loc, params)
    check_platform_travel(out, dict(zip(names, units)), loc, params)
    check_cross_channels(out, t, dict(zip(names, units)), {n: CHANNELS[n][0] for n in out}, loc.source, _with_log_control(params, meta), LogError)
    return ExperimentLog(t=t, data=out, units=dict(zip(names, units)), meta=meta, comments=list(comments or []), path=loc.source)


TIP_RATIO = (0.5, 2.0)  # the tip's distance from the axle over the rod's length L: beyond it, the log is refused


TRAVEL_RATIO = (0.2, 5.0)  # the platform's captured travel over the wheel encoder's R |d theta_w|: beyond it, refused
TRAVEL_MIN_M = 0.02  # the wheel's rolled distance (m) from which the travel is compared


def check_platform_travel(data: dict, units: dict, loc: Locator, params) -> None:
    """The motion capture's platform against the wheel encoder: by eq. (1), p_b = -R theta_w
    + e cos(theta_w + varphi), so the span of p_b is the wheel's rolled distance R times
    the span of theta_w, within 2 e. Where the wheel rolls at least :data:`TRAVEL_MIN_M`,
    a span of p_b beyond :data:`TRAVEL_RATIO` times it is a unit written wrongly (metres
    under a 'mm' header), the encoder's resolution wrong in the parameters, or another
    marker in the p_b column; raises :class:`LogError` naming the columns."""
    if params is None or "p_b" not in data or "theta_w" not in data:
        return
    pb, th = np.asarray(data["p_b"]), np.asarray(data["theta_w"])
    pb, th = pb[np.isfinite(pb)], th[np.isfinite(th)]
    if pb.size < 3 or th.size < 3:
        return
    R = float(params.platform.R)
    rolled = R * float(np.ptp(th))
    span = float(np.ptp(pb))
    if rolled < TRAVEL_MIN_M or TRAVEL_RATIO[0] <= span / rolled <= TRAVEL_RATIO[1]:
        return
    msg = (f"{loc.source}: columns theta_w and p_b: the wheel encoder turns {np.ptp(th):.4g} rad, which rolls the platform "
           f"{rolled * 1e3:.4g} mm (eq. (1), R = {R * 1e3:.4g} mm), but p_b spans {span * 1e3:.4g} mm")
    scale = {"mm": 1e3, "m": 1e-3}.get(units["p_b"])
    if scale is not None and TRAVEL_RATIO[0] <= span * scale / rolled <= TRAVEL_RATIO[1]:
        other = "m" if units["p_b"] == "mm" else "mm"
        msg += f"; read in {other} it fits: write its unit in the header as 'p_b [{other}]'"
    else:
        msg += ("; check p_b's unit, the encoder's resolution in the parameters (wheel_motor.deg_per_count) and which marker the "
                "p_b column records (a platform on a stand, its wheels turning in the air: leave p_b out)")
    raise LogError(msg)


def _tip_distance(pb, hb, pt, ht, params) -> float:
    """The median distance (m) of the tip from the antenna's axle, eqs. (4)-(5)."""
    return float(np.median(np.hypot(*tip_from_axle(pb, hb, pt, ht, params))))


def check_tip_distance(data: dict, units: dict, loc: Locator, params) -> None:
    """The motion capture's platform and tip against each other: by eq. (5) the tip is
    sqrt(L^2 + w_tip^2), about L, from the antenna's axle r_b + d [cos alpha, sin alpha]
    (eq. (4)), whatever the origin of the capture. A median distance beyond
    :data:`TIP_RATIO` times L (wide enough for a rod of half or twice the length read with
    the shipped parameters) is a unit written wrongly (metres under a 'mm' header) or a
    marker in the wrong column; raises :class:`LogError` naming the columns."""
    pos = ("p_b", "h_b", "p_t", "h_t")
    if params is None or not all(n in data for n in pos):
        return
    x = [np.asarray(data[n]) for n in pos]
    ok = np.logical_and.reduce([np.isfinite(v) for v in x])
    if np.count_nonzero(ok) < 3:
        return
    x = [v[ok] for v in x]
    L = float(params.antenna.L)
    dist = _tip_distance(*x, params)
    if TIP_RATIO[0] <= dist / L <= TIP_RATIO[1]:
        return
    msg = (f"{loc.source}: columns p_b, h_b, p_t, h_t: the tip is {dist * 1e3:.4g} mm from the antenna's axle (the median over "
           f"{np.count_nonzero(ok)} rows with all four; eqs. (4)-(5)), but the rod is {L * 1e3:.4g} mm long (antenna.L of the parameters "
           "given to the reader: pass the robot's own)")
    as_m = _tip_distance(*(1e3 * v for v in x), params) / L
    if all(units[n] == "mm" for n in pos) and TIP_RATIO[0] <= as_m <= TIP_RATIO[1]:
        msg += "; read as metres they fit: write their units in the header as 'p_b [m]', 'h_b [m]', 'p_t [m]', 'h_t [m]'"
    else:
        msg += "; check the positions' units and which marker each column records"
    raise LogError(msg)
