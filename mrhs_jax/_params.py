"""The parameter pytree: every value of Tables II and III with its unit and source.

A :class:`Params` is an equinox Module. Its array leaves are the numbers a fit may change
(float64 scalars, SI units inside); its static fields are the structure (number of
modes, variant switches, control period, delays), so equal structures never retrace.

Values are read from TOML (``mrhs_jax/data/params_default.toml``, package data, is the shipped set). A file
lists, per section, ``name = number`` (in the unit of :data:`SPEC`) or
``name = {value = number, unit = "..."}``; a partial file overrides the defaults.
Unknown keys, wrong types, units of the wrong dimension and values outside physics are
rejected with a message naming the file, the key and the allowed range.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import tomllib
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._errors import MRHSError
from ._units import DEG, UnitError, convert

# the shipped parameter set is package data (a wheel or `pip install .` carries it)
DEFAULT_PARAMS_FILE = importlib.resources.files("mrhs_jax") / "data" / "params_default.toml"


class ParameterError(MRHSError, ValueError):
    """A parameter file or value is wrong; the message names the key and the range."""


def _f(x) -> jax.Array:
    return jnp.asarray(x, dtype=jnp.float64)


# --------------------------------------------------------------------------------------
# The pytree
# --------------------------------------------------------------------------------------


class Platform(eqx.Module):
    """Platform and wheels, Table III; kinematics (1)-(4)."""

    M_b: jax.Array  # kg, mass of the whole system (Table III)
    R: jax.Array  # m, wheel radius (Table III)
    e: jax.Array  # m, wheel eccentricity, 0 <= e < R (Table III)
    varphi: jax.Array  # rad, wheel phase in (1)-(2) (Table III: -90 deg)
    d: jax.Array  # m, distance from the centre of mass to the antenna motor axle (Table III)
    alpha: jax.Array  # rad, angle of that offset (Table III: 24.17 deg)
    g: jax.Array  # m/s^2, gravity (docs/model.md)


class Antenna(eqx.Module):
    """The carbon-fibre rod, Table III; Euler-Bernoulli beam (14)-(16)."""

    L: jax.Array  # m, rod length (Table III)
    rho: jax.Array  # kg/m, linear density (Table III)
    E: jax.Array  # Pa, Young's modulus (Table III)
    I: jax.Array  # m^4, second moment of area (Table III)  # noqa: E741
    J_a: jax.Array  # kg m^2, antenna motor inertia in (7), (13); not printed, cancels in (36)
    zeta: jax.Array  # 1, modal damping ratio per mode, shape (n_modes,) (extension, docs/model.md)

    @property
    def EI(self) -> jax.Array:
        """Bending stiffness EI in N m^2 (the identifiable product, docs/model.md)."""
        return self.E * self.I


class Motor(eqx.Module):
    """One motor's plant, (32)-(33) with friction and delay (Table II, docs/model.md-4).

    ``u`` is the motor-model angle unit (an encoder count by default), ``cu`` the
    controller's voltage unit.
    """

    A: jax.Array  # u/s^2/cu, gain of (33) (Table II)
    B: jax.Array  # 1/s, pole of (33) (Table II)
    VfS: jax.Array  # cu, static friction (stiction) as an equivalent voltage (Table II)
    VfK: jax.Array  # cu, kinetic friction as an equivalent voltage (Table II)
    k_t: jax.Array  # N m/cu, output torque per controller unit (not printed; docs/model.md)
    rad_per_count: jax.Array  # rad, encoder resolution (section II: 1.2 deg, 0.007 deg)
    delay: float = eqx.field(static=True)  # s, input delay L (Table II), a multiple of Ts


class Control(eqx.Module):
    """One discrete position loop, Table II and docs/model.md (not fitted)."""

    Kc: jax.Array  # cu/u, proportional gain (Table II)
    Vf_ff: jax.Array  # cu, kinetic-friction feed-forward (Table II's V_f^K)
    Vf_min: jax.Array  # cu, minimum push outside the dead band (Table II)
    e_min: jax.Array  # rad, dead band on the position error (Table II, printed in degrees)
    V_sat: jax.Array  # cu, output saturation (Table II)


class Params(eqx.Module):
    """All parameters of the MRHS model.

    Static fields (structure): ``n_modes`` (modes kept in (26)), ``wheel_load``
    (``"paper"`` = eq. (35), or ``"virtual_work"``), ``angle_unit`` (``"counts"`` or
    ``"degrees"``), ``antenna_kinetics`` (``"first_order"`` = the paper's linearised
    beam, or ``"full"`` keeping the second-order terms of (7)), ``Ts`` (control period, s).
    """

    platform: Platform
    antenna: Antenna
    wheel_motor: Motor
    antenna_motor: Motor
    wheel_control: Control
    antenna_control: Control
    n_modes: int = eqx.field(static=True, default=4)
    wheel_load: str = eqx.field(static=True, default="paper")
    angle_unit: str = eqx.field(static=True, default="counts")
    antenna_kinetics: str = eqx.field(static=True, default="first_order")
    Ts: float = eqx.field(static=True, default=0.01)

    @property
    def EI(self) -> jax.Array:
        return self.antenna.EI

    def motor_unit_per_rad(self, motor: Motor) -> jax.Array:
        """Motor-model angle units per radian: counts per rad, or degrees per rad."""
        if self.angle_unit == "counts":
            return 1.0 / motor.rad_per_count
        return _f(1.0 / DEG)

    def delay_ticks(self, motor: Motor) -> int:
        return int(round(motor.delay / self.Ts))

    def replace(self, **values) -> Params:
        """A copy with values set by dotted name (``"antenna.E"``) or alias (``"EI"``)."""
        p = self
        for name, v in values.items():
            p = set_value(p, name, v)
        return p


# --------------------------------------------------------------------------------------
# The specification: units in files, bounds, sources
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Spec:
    section: str
    name: str
    unit: str  # unit in files and in reports
    internal: str  # unit inside the pytree
    lower: float
    upper: float
    source: str
    doc: str
    lower_open: bool = False
    upper_open: bool = False
    plausible: tuple[float, float] | None = None  # a narrower range (file unit) outside which a value is a slip, not physics

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}"

    def range_text(self) -> str:
        lo = "(" if self.lower_open else "["
        hi = ")" if self.upper_open else "]"
        return f"{lo}{self.lower:g}, {self.upper:g}{hi} {self.unit}"


def _s(section, name, unit, internal, lower, upper, source, doc, lo_open=False, hi_open=False, plausible=None):
    return Spec(section, name, unit, internal, lower, upper, source, doc, lo_open, hi_open, plausible)


_INF = math.inf
SPEC: dict[str, Spec] = {
    s.key: s
    for s in [
        _s("platform", "M_b", "kg", "kg", 0, 1e3, "Table III", "mass of the whole system", True, plausible=(0.05, 500.0)),
        _s("platform", "R", "m", "m", 0, 1.0, "Table III", "wheel radius", True),
        _s("platform", "e", "m", "m", 0, 1.0, "Table III", "wheel eccentricity (must be < R)"),
        _s("platform", "varphi", "deg", "rad", -360, 360, "Table III", "wheel phase in (1)-(2)"),
        _s("platform", "d", "m", "m", 0, 10, "Table III", "centre of mass to antenna axle"),
        _s("platform", "alpha", "deg", "rad", -360, 360, "Table III", "angle of the axle offset"),
        _s("platform", "g", "m/s^2", "m/s^2", 0, 100, "docs/model.md", "gravity", True),
        _s("antenna", "L", "m", "m", 0, 10, "Table III", "rod length", True),
        _s("antenna", "rho", "kg/m", "kg/m", 0, 100, "Table III", "rod linear density", True),
        _s("antenna", "E", "Pa", "Pa", 0, 1e13, "Table III", "Young's modulus", True, plausible=(1e9, 2e12)),
        _s("antenna", "I", "m^4", "m^4", 0, 1.0, "Table III", "second moment of area", True, plausible=(1e-18, 1e-4)),
        _s("antenna", "J_a", "kg m^2", "kg m^2", 0, 10, "not printed (cancels in (36))", "antenna motor inertia"),
        _s("antenna", "zeta", "1", "1", 0, 1, "assumption (docs/model.md; 0 = paper)", "modal damping ratio, scalar or one per mode", False, True),
    ]
    + [
        s
        for sec, src in (("wheel_motor", "Table II"), ("antenna_motor", "Table II"))
        for s in [
            _s(sec, "A", "u/s^2/cu", "u/s^2/cu", 0, _INF, src, "gain A of (33)", True, True),
            _s(sec, "B", "1/s", "1/s", 0, _INF, src, "pole B of (33)", False, True),
            _s(sec, "L", "s", "s", 0, 1.0, src, "input delay (a multiple of Ts)"),
            _s(sec, "VfS", "cu", "cu", 0, _INF, src, "static friction voltage", False, True),
            _s(sec, "VfK", "cu", "cu", 0, _INF, src, "kinetic friction voltage (<= VfS)", False, True),
            _s(sec, "k_t", "N m/cu", "N m/cu", 0, _INF, "assumption (docs/model.md)", "output torque per controller unit", True, True),
            _s(sec, "deg_per_count", "deg", "rad", 0, 360, "section II", "encoder resolution", True),
        ]
    ]
    + [
        s
        for sec in ("wheel_control", "antenna_control")
        for s in [
            _s(sec, "Kc", "cu/u", "cu/u", 0, _INF, "Table II", "proportional gain", False, True),
            _s(sec, "Vf_ff", "cu", "cu", 0, _INF, "Table II (V_f^K)", "kinetic-friction feed-forward", False, True),
            _s(sec, "Vf_min", "cu", "cu", 0, _INF, "Table II", "minimum push outside the dead band", False, True),
            _s(sec, "e_min", "deg", "rad", 0, 360, "Table II", "dead band on the position error"),
            _s(sec, "V_sat", "cu", "cu", 0, _INF, "Table II", "output saturation", True, True),
        ]
    ]
}

# Static (structural) entries of the [model] section: name -> (type, allowed, doc)
MODEL_OPTIONS: dict[str, tuple[type, tuple | None, str]] = {
    "n_modes": (int, None, "number of beam modes kept in (26), 1 to 12"),
    "wheel_load": (str, ("paper", "virtual_work"), "wheel load torque: (35) or virtual work"),
    "angle_unit": (str, ("counts", "degrees"), "angle unit of the motor models and controllers"),
    "antenna_kinetics": (str, ("first_order", "full"), "beam kinetic energy: paper's first order, or full (7)"),
    "Ts": (float, None, "control period in s, 1e-4 to 1"),
}

# Aliases accepted wherever a parameter is named.
ALIASES = {"EI": "antenna.EI", "rho": "antenna.rho", "E": "antenna.E", "I": "antenna.I", "L_rod": "antenna.L", "M_b": "platform.M_b"}
VIRTUAL = {"antenna.EI": ("N m^2", "bending stiffness E*I (identifiable product)")}

_MOTOR_FIELD = {"deg_per_count": "rad_per_count", "L": "delay"}


def _field(sec: str, field: str) -> str:
    return _MOTOR_FIELD.get(field, field) if sec.endswith("_motor") else field


def resolve_name(name: str) -> str:
    """Turn an alias or a dotted name into the canonical dotted name, or raise."""
    name = ALIASES.get(name, name)
    if name in SPEC or name in VIRTUAL:
        return name
    short = [k for k in SPEC if k.split(".")[1] == name]
    if len(short) == 1:
        return short[0]
    hint = f" (ambiguous: {', '.join(short)})" if short else ""
    raise ParameterError(f"unknown parameter {name!r}{hint}; known: {', '.join(list(SPEC) + list(VIRTUAL))}")


def unit_of(name: str) -> str:
    name = resolve_name(name)
    return VIRTUAL[name][0] if name in VIRTUAL else SPEC[name].unit


def _to_file_unit(spec: Spec, v: float) -> float:
    return v / DEG if spec.internal == "rad" and spec.unit == "deg" else v


def get_value(p: Params, name: str) -> jax.Array:
    """A parameter by name, in its internal (SI) unit. Delays are returned in s."""
    name = resolve_name(name)
    if name == "antenna.EI":
        return p.antenna.EI
    sec, field = name.split(".")
    return getattr(getattr(p, sec), _field(sec, field))


def get_file_value(p: Params, name: str):
    """A parameter by name, in the unit files and reports use (degrees for angles)."""
    name = resolve_name(name)
    v = get_value(p, name)
    return v if name in VIRTUAL else _to_file_unit(SPEC[name], v)


def set_value(p: Params, name: str, value) -> Params:
    """A copy of ``p`` with one parameter set (internal units). ``EI`` sets E at fixed I."""
    name = resolve_name(name)
    if name == "antenna.EI":
        return eqx.tree_at(lambda q: q.antenna.E, p, _f(value) / p.antenna.I)
    sec, field = name.split(".")
    field = _field(sec, field)
    if field == "delay":
        return eqx.tree_at(lambda q: getattr(q, sec), p, dataclasses.replace(getattr(p, sec), delay=float(value)))
    if field == "zeta":
        value = jnp.broadcast_to(_f(value), (p.n_modes,))
    return eqx.tree_at(lambda q: getattr(getattr(q, sec), field), p, _f(value))


def control_names() -> list[str]:
    """The controller constants (``wheel_control.*``, ``antenna_control.*``): known to the
    experimenter, set per experiment, never fitted."""
    return [k for k in SPEC if "_control." in k]


def with_control(p: Params, overrides: dict, where: str = "control") -> Params:
    """A copy of `p` with controller constants set, e.g. ``{"wheel_control.Vf_min": 0}``.

    Values are numbers in the parameter's file unit (``cu``, ``cu/u``, ``deg``) or
    ``{"value": ..., "unit": ...}``; each is unit-converted and range-checked.

    **Raises:** :class:`ParameterError` naming `where` and the key for an unknown name,
    a name that is not a controller constant, a wrong unit or a value outside physics.
    """
    if not isinstance(overrides, dict):
        raise ParameterError(f"{where}: controller constants must be an object {{name: value}}, got {type(overrides).__name__}")
    for key, raw in overrides.items():
        try:
            name = resolve_name(key)
        except ParameterError as exc:
            raise ParameterError(f"{where}: {exc}") from None
        if "_control." not in name:
            raise ParameterError(f"{where}: {key!r} is not a controller constant; known: {', '.join(control_names())}")
        spec = SPEC[name]
        v = _number(name, raw, spec.unit, where)
        check_value(spec, v, where)
        p = set_value(p, name, v * DEG if spec.internal == "rad" and spec.unit == "deg" else v)
    for c in ("wheel_control", "antenna_control"):
        ctrl = getattr(p, c)
        for k in ("Vf_min", "Vf_ff"):
            if float(getattr(ctrl, k)) > float(ctrl.V_sat):
                raise ParameterError(f"{where}: {c}.{k} = {float(getattr(ctrl, k)):g} cu is above the saturation {c}.V_sat = "
                                     f"{float(ctrl.V_sat):g} cu: the controller could not give it")
        m = c.replace("_control", "_motor")
        if float(getattr(p, m).VfS) >= float(ctrl.V_sat):
            raise ParameterError(f"{where}: {c}.V_sat = {float(ctrl.V_sat):g} cu is at or below the stiction {m}.VfS = "
                                 f"{float(getattr(p, m).VfS):g} cu: the motor could never break away")
    return p


def control_record(p: Params) -> dict:
    """Every controller constant of `p` in its file unit (for a log's ``# control:`` line)."""
    return {k: float(get_file_value(p, k)) for k in control_names()}


def with_n_modes(params: Params, n: int) -> Params:
    """The same parameters with ``n`` beam modes (modal damping taken from the first mode)."""
    if not (1 <= n <= 12):
        raise ParameterError(f"n_modes = {n} is outside the allowed range [1, 12]")
    zeta = jnp.broadcast_to(params.antenna.zeta[0], (n,))
    return dataclasses.replace(params, n_modes=n, antenna=dataclasses.replace(params.antenna, zeta=zeta))


def with_options(params: Params, **options) -> Params:
    """The same parameters with other static ``[model]`` options (``wheel_load=...``)."""
    for k, v in options.items():
        typ, allowed, doc = MODEL_OPTIONS[k]
        if allowed and v not in allowed:
            raise ParameterError(f"model.{k} = {v!r} is not one of {', '.join(map(repr, allowed))}")
    if "n_modes" in options:
        params = with_n_modes(params, options.pop("n_modes"))
    return dataclasses.replace(params, **options)


def leaf_names() -> list[str]:
    """Every dotted name of a numeric (fittable in principle) parameter."""
    return [k for k in SPEC if not k.endswith("_motor.L")]


# --------------------------------------------------------------------------------------
# Reading, checking, writing
# --------------------------------------------------------------------------------------


# the linear Euler-Bernoulli beam of eqs. (14)-(31) holds for small deflections: a static sag
# under the rod's own weight, or a simulated tip deflection, beyond this fraction of L is outside it
SMALL_DEFLECTION = 0.1
MAX_PARAMS_BYTES = 2**20  # a parameter file is a few kB; a larger one is refused unread


def _read_toml(path) -> dict:
    try:
        if path.is_file() and path.stat().st_size > MAX_PARAMS_BYTES:
            raise ParameterError(f"{path}: {path.stat().st_size / 2**20:.1f} MiB is too large for a parameter file (at most 1 MiB)")
        data = path.read_bytes()
        if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
            raise ParameterError(f"{path}: the parameter file is UTF-16 text; save it as UTF-8")
        return tomllib.loads(data.decode("utf-8-sig"))
    except FileNotFoundError:
        raise ParameterError(f"{path}: parameter file not found") from None
    except IsADirectoryError:
        raise ParameterError(f"{path}: is a directory, not a parameter file") from None
    except OSError as exc:
        raise ParameterError(f"{path}: cannot read the parameter file ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{path}: not a text file in UTF-8 (byte {exc.start}: {exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None


def _number(spec_key: str, raw: Any, unit: str, where: str) -> float:
    if isinstance(raw, dict):
        extra = set(raw) - {"value", "unit", "source", "doc"}
        if extra or "value" not in raw:
            raise ParameterError(f"{where}: {spec_key} must be a number or {{value = ..., unit = \"...\"}}; got keys {sorted(raw)}")
        val = raw["value"]
        given = raw.get("unit", unit)
        if not isinstance(given, str):
            raise ParameterError(f"{where}: {spec_key}: unit must be a string such as \"{unit}\", got {given!r}")
    else:
        val, given = raw, unit
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise ParameterError(f"{where}: {spec_key} must be a number in {unit}, got {type(val).__name__} {val!r}")
    try:
        return convert(val, given, unit, where=f"{where}: {spec_key}")
    except UnitError as exc:
        raise ParameterError(str(exc)) from None


def _zeta_values(raw, where: str):
    v = raw.get("value") if isinstance(raw, dict) else raw
    if isinstance(v, list):
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise ParameterError(f"{where}: antenna.zeta must be a number or a list of numbers")
        return [float(x) for x in v]
    return _number("antenna.zeta", raw, "1", where)


def _merge(base: dict, override: dict, where: str) -> dict:
    out = {k: dict(v) for k, v in base.items()}
    for section, table in override.items():
        if section in ("meta", "synthetic"):
            continue
        if not isinstance(table, dict):
            home = [k.split(".")[0] for k in SPEC if k.split(".")[1] == section] + (["model"] if section in MODEL_OPTIONS else [])
            hint = f"; put it under [{home[0]}]" if home else ""
            raise ParameterError(f"{where}: {section} = {table!r} is outside any section{hint}" if section not in out
                                 else f"{where}: [{section}] must be a table")
        if section not in out:
            raise ParameterError(f"{where}: unknown section [{section}]; known: {', '.join(out)}")
        for key, raw in table.items():
            full = f"{section}.{key}"
            if section == "model":
                if key not in MODEL_OPTIONS:
                    raise ParameterError(f"{where}: unknown key {full!r}; known: {', '.join('model.' + k for k in MODEL_OPTIONS)}")
            elif full not in SPEC:
                raise ParameterError(f"{where}: unknown key {full!r}; known in [{section}]: {', '.join(k.split('.')[1] for k in SPEC if k.startswith(section + '.'))}")
            out[section][key] = (raw, where)
    return out


def _flat_from_dict(merged: dict, sources: dict | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """Numbers (with the file each came from) and ``[model]`` options; `sources`, if given,
    receives the file of each option."""
    numeric: dict[str, Any] = {}
    options: dict[str, Any] = {}
    sources = {} if sources is None else sources
    for section, table in merged.items():
        for key, item in table.items():
            raw, where = item if isinstance(item, tuple) else (item, "defaults")
            if section == "model":
                typ, allowed, doc = MODEL_OPTIONS[key]
                val = raw.get("value") if isinstance(raw, dict) else raw
                if typ is float and isinstance(val, int) and not isinstance(val, bool):
                    val = float(val)
                if not isinstance(val, typ) or isinstance(val, bool):
                    raise ParameterError(f"{where}: model.{key} must be {typ.__name__} ({doc}), got {val!r}")
                if allowed and val not in allowed:
                    raise ParameterError(f"{where}: model.{key} = {val!r} is not one of {', '.join(map(repr, allowed))}")
                options[key] = val
                sources[key] = where
                continue
            full = f"{section}.{key}"
            spec = SPEC[full]
            if full == "antenna.zeta":
                numeric[full] = (_zeta_values(raw, where), where)
                continue
            v = _number(full, raw, spec.unit, where)
            numeric[full] = (v, where)
    return numeric, options


def _in_range(spec: Spec, v: float) -> bool:
    bad = (not math.isfinite(v)) or v < spec.lower or v > spec.upper
    bad = bad or (spec.lower_open and v == spec.lower) or (spec.upper_open and v == spec.upper)
    if spec.plausible is not None and not bad:
        bad = not (spec.plausible[0] <= v <= spec.plausible[1])
    return not bad


def unit_hint(spec: Spec, v: float) -> str:
    """``"; did you mean 115 GPa?"`` when `v`, read in another unit of the same dimension,
    would be in range (a number written without its unit); else ``""``."""
    from ._units import _UNITS

    if not math.isfinite(v) or spec.unit not in _UNITS:
        return ""
    dim = _UNITS[spec.unit][0]
    fits = [u for u, (d, _) in _UNITS.items() if d == dim and u != spec.unit and _in_range(spec, convert(v, u, spec.unit))]
    if not fits:
        return ""
    return (f"; did you mean {' or '.join(f'{v:g} {u}' for u in fits)}? write e.g. "
            f"{spec.name} = {{ value = {v:g}, unit = \"{fits[0]}\" }} in [{spec.section}]")


def check_value(spec: Spec, v: float, where: str = "") -> None:
    """Raise :class:`ParameterError` if ``v`` (in ``spec.unit``) is outside its range (or,
    for the few parameters with one, its plausible range: ``E = 115`` Pa is a slip for GPa)."""
    prefix = f"{where}: " if where else ""
    if _in_range(spec, v):
        return
    hint = unit_hint(spec, v)
    if spec.plausible is not None and math.isfinite(v) and spec.lower <= v <= spec.upper:
        lo, hi = spec.plausible
        raise ParameterError(f"{prefix}{spec.key} = {v:g} {spec.unit} is implausible for the {spec.doc} (expected {lo:g} to {hi:g} {spec.unit}){hint}")
    raise ParameterError(f"{prefix}{spec.key} = {v:g} {spec.unit} is outside physics: allowed {spec.range_text()} ({spec.doc}){hint}")


def build_params(numeric: dict[str, tuple[Any, str]], options: dict[str, Any], option_sources: dict[str, str] | None = None) -> Params:
    """Check every value and assemble a :class:`Params` (file units in, SI inside).

    `numeric` maps each key to (value in file units, the file it came from);
    `option_sources` names the file of each ``[model]`` option, for the messages.
    """
    osrc = {k: f"{v}: " for k, v in (option_sources or {}).items()}
    n = options.get("n_modes", 4)
    Ts = options.get("Ts", 0.01)
    if not (1 <= n <= 12):
        raise ParameterError(f"{osrc.get('n_modes', '')}model.n_modes = {n} is outside the allowed range [1, 12]")
    if not (1e-4 <= Ts <= 1.0):
        raise ParameterError(f"{osrc.get('Ts', '')}model.Ts = {Ts:g} s is outside the allowed range [0.0001, 1] s (control period)")
    vals: dict[str, Any] = {}
    src = {k: w for k, (_, w) in numeric.items()}
    for key, spec in SPEC.items():
        if key not in numeric:
            raise ParameterError(f"missing parameter {key} ({spec.doc}, {spec.unit})")
        v, where = numeric[key]
        if key == "antenna.zeta":
            zs = v if isinstance(v, list) else [v] * n
            if len(zs) != n:
                raise ParameterError(f"{where}: antenna.zeta has {len(zs)} values but model.n_modes = {n}")
            for z in zs:
                check_value(spec, z, where)
            vals[key] = np.asarray(zs, dtype=np.float64)
            continue
        check_value(spec, v, where)
        vals[key] = v * DEG if (spec.internal == "rad" and spec.unit == "deg") else v
    # cross-field physics
    def blame(*keys):
        """The files the values of `keys` came from: the ones the user gave first."""
        files = list(dict.fromkeys(src.get(k) or (option_sources or {}).get(k.split(".")[-1], "defaults") for k in keys))
        user = [f for f in files if f != str(DEFAULT_PARAMS_FILE)]
        return ", ".join(user or files)

    if not vals["platform.e"] < vals["platform.R"]:
        raise ParameterError(f"{blame('platform.e', 'platform.R')}: platform.e = {vals['platform.e']:g} m must be smaller than platform.R = "
                             f"{vals['platform.R']:g} m (eq. (1) is invertible only for e < R)")
    for m in ("wheel_motor", "antenna_motor"):
        c = m.replace("_motor", "_control")
        if vals[f"{m}.VfS"] >= vals[f"{c}.V_sat"]:
            raise ParameterError(f"{blame(m + '.VfS', c + '.V_sat')}: {m}.VfS = {vals[m + '.VfS']:g} cu reaches the controller's saturation "
                                 f"{c}.V_sat = {vals[c + '.V_sat']:g} cu: the motor could never break away; check the value and its unit (cu)")
        if vals[f"{m}.VfK"] > vals[f"{m}.VfS"]:
            raise ParameterError(f"{blame(m + '.VfK', m + '.VfS')}: {m}.VfK = {vals[m + '.VfK']:g} cu exceeds {m}.VfS = {vals[m + '.VfS']:g} cu: "
                                 "kinetic friction cannot exceed stiction")
        ticks = vals[f"{m}.L"] / Ts
        if abs(ticks - round(ticks)) > 1e-9:
            ts_from = (option_sources or {}).get("Ts", "defaults")
            raise ParameterError(f"{blame(m + '.L', 'model.Ts')}: {m}.L = {vals[m + '.L']:g} s (from {src[m + '.L']}) is not a whole number of "
                                 f"control periods model.Ts = {Ts:g} s (from {ts_from}); give a Ts that divides the delays, or set {m}.L "
                                 "in your file as well")

    L, EI = vals["antenna.L"], vals["antenna.E"] * vals["antenna.I"]
    sag = vals["antenna.rho"] * vals["platform.g"] * L**4 / (8 * EI)
    if sag > SMALL_DEFLECTION * L:
        raise ParameterError(f"{blame('antenna.L', 'antenna.E', 'antenna.I', 'antenna.rho')}: the rod sags {sag * 1e3:.4g} mm under its own weight "
                             f"(rho g L^4 / (8 EI), held horizontal), {sag / L:.3g} of its length L = {L * 1e3:.4g} mm: beyond "
                             f"{SMALL_DEFLECTION:g} L the linear beam of eqs. (14)-(31) (small deflections) does not hold; check antenna.L, "
                             "antenna.E, antenna.I and antenna.rho and their units")

    def motor(m):
        return Motor(A=_f(vals[f"{m}.A"]), B=_f(vals[f"{m}.B"]), VfS=_f(vals[f"{m}.VfS"]), VfK=_f(vals[f"{m}.VfK"]),
                     k_t=_f(vals[f"{m}.k_t"]), rad_per_count=_f(vals[f"{m}.deg_per_count"]), delay=float(vals[f"{m}.L"]))

    def control(c):
        return Control(Kc=_f(vals[f"{c}.Kc"]), Vf_ff=_f(vals[f"{c}.Vf_ff"]), Vf_min=_f(vals[f"{c}.Vf_min"]),
                       e_min=_f(vals[f"{c}.e_min"]), V_sat=_f(vals[f"{c}.V_sat"]))

    pl = {k.split(".")[1]: _f(v) for k, v in vals.items() if k.startswith("platform.")}
    an = {k.split(".")[1]: _f(v) for k, v in vals.items() if k.startswith("antenna.")}
    return Params(
        platform=Platform(**pl),
        antenna=Antenna(**an),
        wheel_motor=motor("wheel_motor"),
        antenna_motor=motor("antenna_motor"),
        wheel_control=control("wheel_control"),
        antenna_control=control("antenna_control"),
        n_modes=n,
        wheel_load=options.get("wheel_load", "paper"),
        angle_unit=options.get("angle_unit", "counts"),
        antenna_kinetics=options.get("antenna_kinetics", "first_order"),
        Ts=float(Ts),
    )


def small_deflection_warning(params: Params, w_tip) -> str | None:
    """A warning where a simulated tip deflection `w_tip` (m, eq. (31)) leaves the linear
    beam's small-deflection range (:data:`SMALL_DEFLECTION` times L), else ``None``."""
    L = float(params.antenna.L)
    w = float(np.max(np.abs(np.asarray(w_tip))))
    if w <= SMALL_DEFLECTION * L:
        return None
    return (f"the tip deflects up to |w(L)| = {w * 1e3:.4g} mm, {w / L:.3g} of the rod's length L = {L * 1e3:.4g} mm: beyond "
            f"{SMALL_DEFLECTION:g} L the linear beam of eqs. (14)-(31) is outside its small-deflection range, and the run's rod "
            "motion is not to be trusted there")


def load_params(*overrides: str | Path | dict, base: str | Path | None = None) -> Params:
    """Read the default parameters and apply partial override files (or dicts) in order.

    **Arguments:**

    - `overrides`: paths of TOML files, or dicts of the same shape
      (``{"antenna": {"E": 1.2e11}}``), applied left to right.
    - `base`: the complete parameter file to start from (default
      ``mrhs_jax/data/params_default.toml``, shipped with the package).

    **Returns:** a checked :class:`Params`.

    **Raises:** :class:`ParameterError` naming the file and key for an unknown key, a
    wrong type, a wrong unit, or a value outside physics.
    """
    base_path = Path(base) if base is not None else DEFAULT_PARAMS_FILE
    merged = _merge({k: {} for k in ["platform", "antenna", "wheel_motor", "antenna_motor", "wheel_control", "antenna_control", "model"]},
                    _read_toml(base_path), str(base_path))
    for ov in overrides:
        if isinstance(ov, dict):
            merged = _merge(merged, ov, "override")
        else:
            merged = _merge(merged, _read_toml(Path(ov)), str(ov))
    sources: dict[str, str] = {}
    numeric, options = _flat_from_dict(merged, sources)
    return build_params(numeric, options, sources)


def check_params(p: Params, where: str, values: dict | None = None) -> Params:
    """Every check :func:`load_params` applies (ranges, e < R, whole-period delays, kinetic
    friction below stiction, the rod's small deflections), on parameters that came another
    way: a sweep's run, a fit.json, a log's ``# params:``. `values` (name or alias -> value
    in the file unit, as a TOML file writes it) are set on top of `p` first.

    **Returns:** the checked :class:`Params`. **Raises:** :class:`ParameterError` naming
    `where`.
    """
    numeric = {}
    for key in SPEC:
        v = np.asarray(get_file_value(p, key))
        numeric[key] = ([float(x) for x in v] if v.ndim else float(v), where)
    for name, v in (values or {}).items():
        key = resolve_name(name)
        if key == "antenna.EI":
            key, v = "antenna.E", float(v) / float(p.antenna.I)
        numeric[key] = (v, where)
    return build_params(numeric, {k: getattr(p, k) for k in MODEL_OPTIONS}, {k: where for k in MODEL_OPTIONS})


def default_params(**options) -> Params:
    """The shipped parameter set (Tables II and III plus docs/model.md's decisions).

    Keyword arguments override ``[model]`` options, e.g. ``default_params(n_modes=1)``.
    """
    return load_params({"model": options}) if options else load_params()


def params_to_toml(p: Params, *, header: str = "") -> str:
    """The parameters as a complete TOML file, each value with its unit and source."""
    lines = [header] if header else []
    sections = ["platform", "antenna", "wheel_motor", "antenna_motor", "wheel_control", "antenna_control"]
    for sec in sections:
        lines.append(f"\n[{sec}]")
        for key, spec in SPEC.items():
            if not key.startswith(sec + "."):
                continue
            v = get_file_value(p, key)
            arr = np.asarray(v)
            if arr.ndim:
                if np.all(arr == arr.flat[0]):
                    txt = repr(float(arr.flat[0]))
                else:
                    txt = "[" + ", ".join(repr(float(x)) for x in arr) + "]"
            else:
                txt = repr(float(arr))
            lines.append(f'{spec.name} = {{ value = {txt}, unit = "{spec.unit}", source = "{spec.source}" }}  # {spec.doc}')
    lines.append("\n[model]")
    for key in MODEL_OPTIONS:
        v = getattr(p, key)
        lines.append(f"{key} = {v!r}  # {MODEL_OPTIONS[key][2]}".replace("'", '"'))
    return "\n".join(lines) + "\n"


def params_table(p: Params) -> list[tuple[str, str, str, str]]:
    """Rows (name, value, unit, source) for reports."""
    rows = []
    for key, spec in SPEC.items():
        v = np.asarray(get_file_value(p, key))
        rows.append((key, np.array2string(v, precision=6) if v.ndim else f"{float(v):.6g}", spec.unit, spec.source))
    rows.append(("antenna.EI", f"{float(p.antenna.EI):.6g}", "N m^2", "E*I"))
    return rows
