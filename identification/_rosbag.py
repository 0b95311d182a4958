"""A log from a ROS 1 or ROS 2 bag, through a small TOML mapping of topics to channels.

Needs the optional ``rosbags`` package (pure Python: ``pip install 'mrhs-jax[rosbag]'``).
A mapping file names, per channel, the topic, the message field and its unit::

    # mapping.toml
    time = "header"            # "header": each message's header.stamp (default);
                               # "bag": the time the bag recorded it
    [meta]                     # optional: as a CSV log's '# key: value' lines
    label = "sweep 3"
    control = '{"wheel_control.Vf_min": 0}'

    [channels.theta_w]
    topic = "/joint_states"
    field = "position[0]"      # dotted path, [i] indexes a sequence
    unit = "rad"
    [channels.gamma_c]
    topic = "/ft_sensor"       # geometry_msgs/WrenchStamped
    field = "wrench.torque.y"
    unit = "N m"
    scale = -1.0               # optional factor (e.g. a sensor mounted the other way)
    [channels.p_t]
    topic = "/mocap/tip"       # geometry_msgs/PoseStamped
    field = "pose.position.x"
    unit = "m"

Channels and units are those of the CSV log (docs/logs.md). Times are in s
from the first mapped message (a bag's stamps are seconds since 1970). The rows of the
log are the union of the channels' sample times; each message is one sample. The checks
and messages are the CSV reader's (:mod:`identification._logdata`), a value named by
``bag: topic T, message k, field F (channel)``.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import numpy as np

from mrhs_jax.toolkit import MissingDependencyError

from ._logdata import CHANNELS, ExperimentLog, Locator, LogError, build_log

_CHANNEL_KEYS = {"topic", "field", "unit", "scale"}
_FIELD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*)*")


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise MissingDependencyError("reading ROS bags needs the rosbags package: pip install 'mrhs-jax[rosbag]'") from exc
    return AnyReader, Stores, get_typestore


def read_mapping(path: str | Path) -> dict:
    """The mapping file, checked: ``{"time": ..., "meta": {...}, "channels": {name: {topic, field, unit, scale}}}``."""
    from mrhs_jax.toolkit import read_text

    path = Path(path)
    try:
        m = tomllib.loads(read_text(path, "bag mapping file", LogError, 2**20))
    except tomllib.TOMLDecodeError as exc:
        raise LogError(f"{path}: not valid TOML: {exc}") from None
    unknown = set(m) - {"time", "meta", "channels"}
    if unknown:
        raise LogError(f"{path}: unknown key(s) {', '.join(sorted(unknown))}; known: time, meta, channels")
    time = m.get("time", "header")
    if time not in ("header", "bag"):
        raise LogError(f"{path}: time = {time!r} must be 'header' (the messages' header.stamp) or 'bag' (the recording time)")
    meta = m.get("meta", {})
    if not isinstance(meta, dict) or not all(isinstance(v, str) for v in meta.values()):
        raise LogError(f"{path}: [meta] must be a table of strings")
    chans = m.get("channels")
    if not isinstance(chans, dict) or not chans:
        raise LogError(f"{path}: no [channels.NAME] table; map at least one channel, e.g. [channels.theta_a]")
    for name, c in chans.items():
        where = f"{path}: [channels.{name}]"
        if name not in CHANNELS:
            raise LogError(f"{where}: {name!r} is not a known channel ({', '.join(CHANNELS)})")
        if not isinstance(c, dict):
            raise LogError(f"{where}: must be a table with topic, field and unit")
        if set(c) - _CHANNEL_KEYS:
            raise LogError(f"{where}: unknown key(s) {', '.join(sorted(set(c) - _CHANNEL_KEYS))}; known: {', '.join(sorted(_CHANNEL_KEYS))}")
        for k in ("topic", "field", "unit"):
            if not isinstance(c.get(k), str) or not c[k].strip():
                raise LogError(f"{where}: {k} must be given as a string")
        if not _FIELD.fullmatch(c["field"]):
            raise LogError(f"{where}: field {c['field']!r} is not a dotted path such as 'wrench.torque.y' or 'position[0]'")
        s = c.get("scale", 1.0)
        if isinstance(s, bool) or not isinstance(s, (int, float)) or not math.isfinite(s) or s == 0:
            raise LogError(f"{where}: scale must be a finite, non-zero number, got {s!r}")
    return {"time": time, "meta": meta, "channels": chans, "path": str(path)}


def _get(msg, field: str, where: str):
    obj = msg
    for part in field.split("."):
        name, *idx = part.split("[")
        if not hasattr(obj, name):
            have = [k for k in getattr(obj, "__dataclass_fields__", {}) if not k.startswith("__")]
            raise LogError(f"{where}: the message has no field {name!r} (has: {', '.join(have)})")
        obj = getattr(obj, name)
        for i in idx:
            i = int(i.rstrip("]"))
            try:
                obj = obj[i]
            except (IndexError, TypeError):
                n = len(obj) if hasattr(obj, "__len__") else 0
                raise LogError(f"{where}: index [{i}] of {name!r} is out of range (it has {n} values)") from None
    if isinstance(obj, (bool, np.bool_)) or not isinstance(obj, (int, float, np.integer, np.floating)):
        raise LogError(f"{where}: the field is a {type(obj).__name__}, not a number")
    return float(obj)


class _BagLocator(Locator):
    def __init__(self, source, spec, origin):
        self.source, self.spec, self.origin = source, spec, origin
        self.rows: dict[str, dict[int, int]] = {}  # channel -> row -> message number

    def column(self, j, name):
        if name == "t":
            return f"{self.source}: time"
        c = self.spec[name]
        return f"{self.source}: topic {c['topic']}, field {c['field']} ({name})"

    def cell(self, r, j, name):
        if name == "t":
            return f"{self.source}: time of row {r + 1}"
        c = self.spec[name]
        k = self.rows.get(name, {}).get(r, "?")
        return f"{self.source}: topic {c['topic']}, message {k}, field {c['field']} ({name})"

    def meta(self, key):
        return f"{self.origin}: [meta] {key}"


def read_bag(path: str | Path, mapping: str | Path | dict, params=None) -> ExperimentLog:
    """Read a ROS 1 (``.bag``) or ROS 2 (folder with sqlite3 or mcap storage) bag.

    **Arguments:** `path` of the bag; `mapping`: the TOML mapping file (module docstring)
    or its contents read by :func:`read_mapping`; `params` for encoder counts.

    **Returns:** an :class:`ExperimentLog` in SI units, times from the first mapped message.

    **Raises:** :class:`identification.LogError` naming the bag, topic, message and field
    (a topic not in the bag, a field the message lacks, a value that is not a number, and
    everything the CSV reader refuses); :class:`mrhs_jax.MissingDependencyError` without rosbags.
    """
    AnyReader, Stores, get_typestore = _rosbags()
    spec = mapping if isinstance(mapping, dict) else read_mapping(mapping)
    if params is None:
        from mrhs_jax import default_params

        params = default_params()
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: bag not found")
    chans = spec["channels"]
    samples: dict[str, list[tuple[int, float]]] = {n: [] for n in chans}
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            topics = {c.topic: c for c in reader.connections}
            for n, c in chans.items():
                if c["topic"] not in topics:
                    raise LogError(f"{path}: no topic {c['topic']!r} for channel {n} (the bag has: {', '.join(sorted(topics)) or 'none'})")
            wanted = [con for con in reader.connections if con.topic in {c["topic"] for c in chans.values()}]
            counts: dict[str, int] = {}
            for con, stamp, raw in reader.messages(connections=wanted):
                k = counts[con.topic] = counts.get(con.topic, -1) + 1
                try:
                    msg = reader.deserialize(raw, con.msgtype)
                except Exception as exc:  # a corrupt message: name it
                    raise LogError(f"{path}: topic {con.topic}, message {k}: cannot be decoded as {con.msgtype} ({exc})") from None
                for n, c in chans.items():
                    if c["topic"] != con.topic:
                        continue
                    where = f"{path}: topic {con.topic}, message {k}, field {c['field']} ({n})"
                    if spec["time"] == "header":
                        h = getattr(msg, "header", None)
                        if h is None:
                            raise LogError(f"{path}: topic {con.topic} ({con.msgtype}) has no header stamp; map it with time = \"bag\"")
                        t_ns = int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)
                    else:
                        t_ns = int(stamp)
                    samples[n].append((t_ns, _get(msg, c["field"], where) * float(c.get("scale", 1.0)), k))
    except LogError:
        raise
    except Exception as exc:  # rosbags' own errors: not a bag, an unsupported version, a broken file
        raise LogError(f"{path}: cannot read the bag ({type(exc).__name__}: {exc})") from None
    for n, s in samples.items():
        if not s:
            raise LogError(f"{path}: topic {chans[n]['topic']} has no messages (channel {n})")
    stamps = np.unique(np.concatenate([np.array([x[0] for x in s], dtype=np.int64) for s in samples.values()]))
    origin = stamps[0]
    names = ["t", *chans]
    data = np.full((stamps.size, len(names)), np.nan)
    data[:, 0] = (stamps - origin) * 1e-9
    loc = _BagLocator(str(path), chans, spec.get("path", "mapping"))
    for j, n in enumerate(names[1:], start=1):
        rows = np.searchsorted(stamps, [x[0] for x in samples[n]])
        if np.unique(rows).size != rows.size:
            r = int(rows[np.argmax(np.diff(np.sort(rows)) == 0)])
            raise LogError(f"{path}: topic {chans[n]['topic']}: two messages with the same time stamp "
                           f"({(stamps[r] - origin) * 1e-9:.9f} s) for channel {n}")
        data[rows, j] = [x[1] for x in samples[n]]
        loc.rows[n] = {int(r): x[2] for r, x in zip(rows, samples[n])}
    units = ["s", *(c["unit"] for c in chans.values())]
    return build_log(names, units, data, loc, params, meta=spec["meta"], comments=[f"read from the bag {path}"])
