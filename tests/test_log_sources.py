"""Logs from where labs keep them: DataFrames, dicts of arrays, ROS 1 and ROS 2 bags."""

import numpy as np
import pytest

import identification as idn
from identification import LogError

DEG = np.pi / 180


def _table():
    """Encoders and FT sensor every 10 ms, one motion-capture sample missing."""
    t = np.arange(5) * 0.01
    return {"t": t, "theta_a": np.array([0, 3, 7, 12, 18]), "gamma_c": np.array([5.8, 5.9, 5.7, np.nan, 5.6]),
            "p_t": np.array([474.0, 474.1, np.nan, 474.3, 474.2])}


UNITS = {"t": "s", "theta_a": "count", "gamma_c": "mN m", "p_t": "mm"}


def _check_si(lg, params):
    np.testing.assert_allclose(lg.t, np.arange(5) * 0.01, rtol=0, atol=1e-15)
    np.testing.assert_allclose(lg.data["theta_a"], np.array([0, 3, 7, 12, 18]) * 0.007 * DEG, rtol=1e-14)
    np.testing.assert_allclose(lg.data["gamma_c"], [5.8e-3, 5.9e-3, 5.7e-3, np.nan, 5.6e-3], rtol=1e-14)
    np.testing.assert_allclose(lg.data["p_t"], [0.474, 0.4741, np.nan, 0.4743, 0.4742], rtol=1e-14)


def test_dict_of_arrays_and_dataframe_like_object(params):
    _check_si(idn.log_from_dataframe(_table(), units=UNITS, params=params), params)

    class Frame:  # the least a DataFrame-like object has: columns, an index, [name]
        def __init__(self, d):
            self.d, self.columns, self.index = d, list(d), [f"r{i}" for i in range(5)]

        def __getitem__(self, k):
            return self.d[k]

    _check_si(idn.log_from_dataframe(Frame(_table()), units=UNITS, params=params), params)
    bad = _table()
    bad["theta_a"] = np.array([0, 3, 7.5, 12, 18])
    with pytest.raises(LogError, match=r"<DataFrame>: row 'r2', column 2 \(theta_a\): 7.5 counts is not a whole number"):
        idn.log_from_dataframe(Frame(bad), units=UNITS, params=params)


def test_pandas_dataframe_same_checks_as_csv(params):
    pd = pytest.importorskip("pandas")
    df = pd.DataFrame(_table())
    lg = idn.log_from_dataframe(df, units=UNITS, params=params, meta={"control": {"wheel_control.Vf_min": 0}}, source="run3")
    _check_si(lg, params)
    assert lg.path == "run3" and lg.meta["control"] == '{"wheel_control.Vf_min": 0}'
    # units in the column names, time column elsewhere, pandas NA
    df2 = pd.DataFrame({"theta_a [deg]": [0.0, 1.0], "stamp [ms]": [0.0, 10.0], "gamma_c [N m]": pd.array([0.0058, None], dtype="Float64")})
    lg2 = idn.log_from_dataframe(df2, units={}, params=params, time="stamp")
    np.testing.assert_allclose(lg2.t, [0.0, 0.01])
    assert np.isnan(lg2.data["gamma_c"][1]) and lg2.data["theta_a"][1] == pytest.approx(DEG)
    for change, words in (
        (lambda d: d.assign(theta_a=d.theta_a * 1e9), ["row 1", "column 2 (theta_a)", "implausible"]),
        (lambda d: d.assign(t=[0.0, 0.01, 0.01, 0.03, 0.04]), ["row 2", "column 1 (t)", "does not increase"]),
        (lambda d: d.assign(gamma_c=np.nan), ["column 3 (gamma_c)", "no samples"]),
        (lambda d: d.assign(p_t=["1", "2", "x", "4", "5"]), ["column 4 (p_t)", "row 0", "not a number"]),
        (lambda d: d.rename(columns={"p_t": "tip"}), ["column 'tip' has no unit"]),
        (lambda d: d.assign(t=pd.to_datetime(d.t, unit="s")), ["total_seconds"]),
    ):
        with pytest.raises(LogError) as exc:
            idn.log_from_dataframe(change(df), units=UNITS, params=params)
        for w in words:
            assert w in str(exc.value), (w, str(exc.value))
    with pytest.raises(LogError, match="control"):
        idn.log_from_dataframe(df, units=UNITS, params=params, meta={"control": {"wheel_motor.A": 1}})


# ---------------------------------------------------------------------------------------
# ROS bags written with rosbags' own writers
# ---------------------------------------------------------------------------------------

MAPPING = """
time = "header"
[meta]
label = "bag test"
[channels.theta_w]
topic = "/joint_states"
field = "position[0]"
unit = "rad"
[channels.theta_a]
topic = "/joint_states"
field = "position[1]"
unit = "rad"
[channels.gamma_c]
topic = "/ft"
field = "wrench.torque.y"
unit = "N m"
scale = -1.0
[channels.p_t]
topic = "/tip"
field = "pose.position.x"
unit = "m"
[channels.h_t]
topic = "/tip"
field = "pose.position.z"
unit = "m"
"""
T0 = 1_718_000_000  # s: the stamps are seconds since 1970, as on a robot


def _messages(ts):
    """(topic, msgtype, stamp ns, message) for 10 ms joint states / FT and 120 Hz motion capture."""
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3 = T["geometry_msgs/msg/Vector3"]
    extra = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}  # ROS 1's Header counts its messages
    hdr = lambda ns: Header(stamp=Time(sec=T0 + ns // 10**9, nanosec=ns % 10**9), frame_id="base", **extra)
    out = []
    for k in range(6):
        ns = k * 10_000_000
        js = T["sensor_msgs/msg/JointState"](header=hdr(ns), name=["wheel", "antenna"], position=np.array([0.01 * k, 0.002 * k]),
                                             velocity=np.zeros(2), effort=np.zeros(2))
        ft = T["geometry_msgs/msg/WrenchStamped"](header=hdr(ns), wrench=T["geometry_msgs/msg/Wrench"](force=V3(x=0.0, y=0.0, z=0.0),
                                                                                                  torque=V3(x=0.0, y=-0.0058 - 1e-5 * k, z=0.0)))
        out += [("/joint_states", "sensor_msgs/msg/JointState", ns, js), ("/ft", "geometry_msgs/msg/WrenchStamped", ns, ft)]
    for k in range(6):
        ns = k * 8_333_333 + 1_000_000
        P = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.474 - 1e-4 * k, y=0.0, z=0.0272 + 1e-4 * k),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
        out.append(("/tip", "geometry_msgs/msg/PoseStamped", ns, T["geometry_msgs/msg/PoseStamped"](header=hdr(ns), pose=P)))
    return sorted(out, key=lambda m: m[2])


def _write_bag(path, kind):
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE if kind != "ros1" else Stores.ROS1_NOETIC)
    msgs = _messages(ts)
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        with Writer(path) as w:
            cons = {}
            for topic, typ, ns, m in msgs:
                if topic not in cons:
                    cons[topic] = w.add_connection(topic, typ, typestore=ts)
                w.write(cons[topic], T0 * 10**9 + ns, ts.serialize_ros1(m, typ))
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        cons = {}
        for topic, typ, ns, m in msgs:
            if topic not in cons:
                cons[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(cons[topic], T0 * 10**9 + ns, ts.serialize_cdr(m, typ))
    return path


@pytest.mark.parametrize("kind", ["sqlite3", "mcap", "ros1"])
def test_bag_round_trip(tmp_path, kind, params):
    pytest.importorskip("rosbags")
    bag = _write_bag(tmp_path / ("run.bag" if kind == "ros1" else "run"), kind)
    mp = tmp_path / "mapping.toml"
    mp.write_text(MAPPING)
    lg = idn.read_bag(bag, mp, params=params)
    t_js = np.arange(6) * 0.01
    t_moc = (np.arange(6) * 8_333_333 + 1_000_000) * 1e-9
    np.testing.assert_allclose(lg.t, np.unique(np.concatenate([t_js, t_moc])), rtol=0, atol=1e-12)
    for name, t_ref, v_ref in (("theta_w", t_js, 0.01 * np.arange(6)), ("theta_a", t_js, 0.002 * np.arange(6)),
                               ("gamma_c", t_js, 0.0058 + 1e-5 * np.arange(6)), ("p_t", t_moc, 0.474 - 1e-4 * np.arange(6)),
                               ("h_t", t_moc, 0.0272 + 1e-4 * np.arange(6))):
        t, v = lg.channel(name)
        np.testing.assert_allclose(t, t_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(v, v_ref, rtol=1e-14, atol=0)
    assert lg.meta["label"] == "bag test" and lg.path == str(bag)


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda m: m.replace('topic = "/ft"', 'topic = "/wrench"'), ["no topic '/wrench'", "/ft", "/joint_states"]),
        (lambda m: m.replace("wrench.torque.y", "wrench.torqu.y"), ["topic /ft, message 0", "no field 'torqu'", "torque"]),
        (lambda m: m.replace("position[1]", "position[5]"), ["topic /joint_states, message 0", "index [5]", "2 values"]),
        (lambda m: m.replace('field = "pose.position.x"', 'field = "header.frame_id"'), ["topic /tip", "str, not a number"]),
        (lambda m: m.replace('unit = "N m"', 'unit = "m"'), ["topic /ft", "length", "torque"]),
        (lambda m: m.replace('unit = "N m"', 'unit = "N mm"\nscale = 1e7').replace("scale = -1.0\n", ""), ["topic /ft, message 0", "implausible"]),
        (lambda m: m.replace('topic = "/tip"\nfield = "pose.position.z"\nunit = "m"', 'topic = "/tip"\nfield = "pose.position.z"\nunit = "m"\nunit2 = 1'),
         ["unknown key", "unit2"]),
        (lambda m: m.replace("[channels.h_t]", "[channels.tip]"), ["'tip' is not a known channel"]),
        (lambda m: m.replace('time = "header"', 'time = "now"'), ["time = 'now'"]),
        (lambda m: m + '[meta]\nformat = "x"\n', ["not valid TOML"]),
        (lambda m: m.replace('label = "bag test"', 'format = "mrhs-log 2"'), ["format", "mrhs-log 1"]),
    ],
)
def test_bag_errors_name_topic_message_field(tmp_path, change, words, params):
    pytest.importorskip("rosbags")
    bag = _write_bag(tmp_path / "run", "sqlite3")
    mp = tmp_path / "mapping.toml"
    mp.write_text(change(MAPPING))
    with pytest.raises(LogError) as exc:
        idn.read_bag(bag, mp, params=params)
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))


def test_bag_files_that_are_no_bags(tmp_path, params):
    pytest.importorskip("rosbags")
    mp = tmp_path / "mapping.toml"
    mp.write_text(MAPPING)
    for bag, word in ((tmp_path / "none.bag", "bag not found"), (tmp_path, "cannot read the bag")):
        with pytest.raises(LogError, match=word):
            idn.read_bag(bag, mp, params=params)
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all")
    with pytest.raises(LogError, match="junk.bag: cannot read the bag"):
        idn.read_bag(junk, mp, params=params)
    (tmp_path / "m.toml").mkdir()
    with pytest.raises(LogError, match="m.toml: is a directory"):
        idn.read_bag(junk, tmp_path / "m.toml", params=params)


def test_a_table_with_a_name_twice_or_two_units_for_a_column_is_refused(params):
    """Two columns of one name, or a unit in a column's name and another in units=: each
    refused with what to do (not a shape, not one unit silently winning)."""
    pd = pytest.importorskip("pandas")
    twice = pd.DataFrame([[0.0, 0.0, 0.0], [0.01, 1.0, 1.0]], columns=["t", "theta_a", "theta_a"])
    with pytest.raises(LogError, match=r"column name\(s\) appear more than once \('theta_a'\); give each channel one column"):
        idn.log_from_dataframe(twice, units={"t": "s", "theta_a": "rad"}, params=params)
    both = pd.DataFrame({"t": [0.0, 0.01], "theta_a [deg]": [0.0, 1.0]})
    with pytest.raises(LogError, match=r"column 'theta_a \[deg\]' carries the unit 'deg' in its name, and units= gives 'rad'"):
        idn.log_from_dataframe(both, units={"t": "s", "theta_a": "rad"}, params=params)
    same = idn.log_from_dataframe(both, units={"t": "s", "theta_a": "deg"}, params=params)
    assert same.data["theta_a"][1] == pytest.approx(0.017453292519943295)


@pytest.mark.parametrize("values, kind", [(np.array([True, False, True]), "booleans"), (np.array([0j, 1 + 1j, 2j]), "complex numbers")])
def test_a_column_of_booleans_or_complex_numbers_is_refused(values, kind, params):
    with pytest.raises(LogError, match=rf"column 2 \(theta_a\): the column holds {kind}"):
        idn.log_from_dataframe({"t": [0.0, 0.01, 0.02], "theta_a": values}, units={"t": "s", "theta_a": "rad"}, params=params)
