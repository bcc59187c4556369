"""The message types: every ``.msg`` parses (ours and rosbags'), the ROS 2 package lists them, and Cyclone's CDR
bytes equal an independent ROS 2 serializer's (rosbags) for every type, each side decoding the other's."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from hrlctf.nodes import interfaces as ifc

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "ros2" / "hrlctf_msgs"

rosbags_typesys = pytest.importorskip("rosbags.typesys", reason="the nodes extra is not installed")
pytest.importorskip("cyclonedds", reason="the nodes extra is not installed")

from hrlctf.nodes import dds_types  # noqa: E402


@pytest.fixture(scope="module")
def store():
    """rosbags' ROS 2 Humble typestore with our own .msg files registered (its standard types are its own)."""
    ts = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_HUMBLE)
    add = {}
    for name in ifc.own_types():
        add.update(rosbags_typesys.get_types_from_msg(ifc.definition_text(name), name))
    ts.register(add)
    return ts


def test_the_ros2_package_holds_every_own_message():
    msgs = sorted(p.stem for p in (PKG / "msg").glob("*.msg"))
    assert msgs == sorted(n.rsplit("/", 1)[1] for n in ifc.own_types())
    cmake = (PKG / "CMakeLists.txt").read_text()
    assert sorted(re.findall(r'"msg/(\w+)\.msg"', cmake)) == msgs
    xml = (PKG / "package.xml").read_text()
    assert "<name>hrlctf_msgs</name>" in xml and "rosidl_default_generators" in xml
    for dep in ("std_msgs", "builtin_interfaces"):
        assert f"<depend>{dep}</depend>" in xml and dep in cmake


def test_standard_definitions_match_rosbags(store):
    """Our copies of the standard types have rosbags' fields, in order, with the same types."""
    for name in ifc.all_types():
        if name.startswith("hrlctf_msgs/"):
            continue
        theirs = [f[0] for f in store.fielddefs[name][1]]
        assert [f.name for f in ifc.spec(name).fields] == theirs, name


def _value(f: ifc.FieldSpec, rng: np.random.Generator):
    if not f.primitive:
        return _random(ifc.msg_type(f.base), rng)
    py, span = ifc.PRIMITIVES[f.base]
    if py is bool:
        return bool(rng.integers(2))
    if py is int:
        return int(rng.integers(span[0], span[1], endpoint=True, dtype=np.uint64 if span[0] == 0 else np.int64))
    if py is float:
        x = float(rng.normal() * 10.0 ** rng.integers(-3, 6))
        return float(np.float32(x)) if f.base == "float32" else x
    return "".join(rng.choice(list("abc_xyz 0é中"), size=int(rng.integers(0, 12))))


def _random(cls, rng):
    kw = {}
    for f in ifc.spec(cls.__msgtype__).fields:
        if f.array:
            n = f.size if f.array == "fixed" else int(rng.integers(0, 6))
            kw[f.name] = [_value(f, rng) for _ in range(n)]
        else:
            kw[f.name] = _value(f, rng)
    return cls(**kw)


_NP = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "float32": np.float32, "float64": np.float64,
       "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16, "int32": np.int32,
       "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64}


def _to_rosbags(msg, store):
    """Build rosbags' message from the field values alone (not from any bytes)."""
    name = type(msg).__msgtype__
    kw = {}
    for f in ifc.spec(name).fields:
        v = getattr(msg, f.name)
        if f.array and f.base in _NP:
            kw[f.name] = np.array(v, dtype=_NP[f.base])
        elif f.array:
            kw[f.name] = [_to_rosbags(x, store) if not f.primitive else x for x in v]
        elif not f.primitive:
            kw[f.name] = _to_rosbags(v, store)
        else:
            kw[f.name] = v
    return store.types[name](**kw)


def _same(a, b) -> bool:
    return ifc.as_dict(a) == ifc.as_dict(b)


@pytest.mark.parametrize("name", ifc.all_types())
def test_cyclone_bytes_equal_rosbags_bytes(name, store):
    rng = np.random.default_rng(sum(map(ord, name)))
    cls = ifc.msg_type(name)
    for msg in [cls()] + [_random(cls, rng) for _ in range(20)]:
        assert ifc.check(msg) == ""
        ours = dds_types.serialize(msg)
        theirs = bytes(store.serialize_cdr(_to_rosbags(msg, store), name))
        assert ours == theirs, name
        assert _same(dds_types.deserialize(theirs, name), msg)
        back = store.deserialize_cdr(ours, name)
        assert bytes(store.serialize_cdr(back, name)) == ours


def test_dds_type_names_are_ros2s():
    assert dds_types.dds_type_name("hrlctf_msgs/msg/Waypoint") == "hrlctf_msgs::msg::dds_::Waypoint_"
    assert dds_types.dds_type("sensor_msgs/NavSatFix").__idl_typename__ == "sensor_msgs::msg::dds_::NavSatFix_"


def test_numpy_sequences_serialize_as_lists():
    snap = ifc.msg_type("hrlctf_msgs/GameSnapshot")(pos=np.array([1, 2, 3, 4], np.int16),
                                                    alive=np.array([True, False]), rng=np.uint64(2**63 + 5))
    listed = ifc.msg_type("hrlctf_msgs/GameSnapshot")(pos=[1, 2, 3, 4], alive=[True, False], rng=2**63 + 5)
    assert ifc.check(snap) == ""
    assert dds_types.serialize(snap) == dds_types.serialize(listed)


def test_defaults_and_constants_follow_the_definitions():
    ev = ifc.msg_type("hrlctf_msgs/msg/GameEvent")()
    assert (ev.row, ev.col) == (-1, -1) and ev.KIND_KILL == "kill"
    q = ifc.msg_type("geometry_msgs/Quaternion")()
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)
    fix = ifc.msg_type("sensor_msgs/NavSatFix")()
    assert fix.position_covariance == [0.0] * 9 and fix.COVARIANCE_TYPE_KNOWN == 3
    a, b = ifc.msg_type("sensor_msgs/JointState")(), ifc.msg_type("sensor_msgs/JointState")()
    a.name.append("x")
    assert b.name == []  # defaults are not shared


@pytest.mark.parametrize(("change", "words"), [
    ({"seq": -1}, ["Waypoint.seq", "uint32", "0..4294967295"]),
    ({"x": "1.0"}, ["Waypoint.x", "float64"]),
    ({"robot": 3}, ["Waypoint.robot", "string"]),
    ({"row": 2**15}, ["Waypoint.row", "int16"]),
    ({"seq": True}, ["Waypoint.seq", "uint32"]),
])
def test_check_names_the_field_and_the_allowed_values(change, words):
    wp = ifc.msg_type("hrlctf_msgs/Waypoint")(robot="blue_0")
    for k, v in change.items():
        setattr(wp, k, v)
    why = ifc.check(wp)
    assert all(w in why for w in words), why


def test_check_arrays_and_nested_types():
    out = ifc.msg_type("hrlctf_msgs/Outcome")(kills=[1, 2, 3])
    assert "Outcome.kills has 3 elements; expected exactly 2" in ifc.check(out)
    fix = ifc.msg_type("sensor_msgs/NavSatFix")(header="blue_0")
    assert "NavSatFix.header is a str; expected a std_msgs/msg/Header" in ifc.check(fix)
    res = ifc.msg_type("hrlctf_msgs/DecisionResult")(died=np.zeros((2, 2), bool))
    assert "1-D" in ifc.check(res)
    assert "not a message" in ifc.check(object())


@pytest.mark.parametrize(("text", "words"), [
    ("float64 X", ["line 1", "lower_case"]),
    ("int8 FOO = many", ["line 1", "'many' is not a int8"]),
    ("Waypoint", ["line 1", "type name"]),
    ("float64 FOO = 1\nuint8 bar\nbad-type x", ["line 3"]),
])
def test_parse_errors_name_the_line(text, words):
    with pytest.raises(ValueError) as e:
        ifc.parse_msg(text, "pkg/msg/T")
    assert all(w in str(e.value) for w in words), str(e.value)


def test_unknown_types_are_named():
    with pytest.raises(KeyError, match="known: builtin_interfaces/msg/Time"):
        ifc.msg_type("hrlctf_msgs/msg/Nope")
    with pytest.raises(KeyError, match="package/msg/Type"):
        ifc.type_name("Waypoint")


def test_one_class_per_type_whatever_the_spelling():
    assert ifc.msg_type("hrlctf_msgs/Waypoint") is ifc.msg_type("hrlctf_msgs/msg/Waypoint")
    assert dds_types.dds_type("hrlctf_msgs/Waypoint") is dds_types.dds_type("hrlctf_msgs/msg/Waypoint")
