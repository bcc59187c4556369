"""The node graph's message types, read from ROS 2 ``.msg`` interface definitions.

The definitions live beside this module in ``definitions/<package>/<Type>.msg``: ``hrlctf_msgs`` is the
project's own package (also a ROS 2 package at ``ros2/hrlctf_msgs``, so a ROS 2 user can ``colcon build`` it),
and the standard types it uses (``std_msgs/Header``, ``builtin_interfaces/Time``, ``sensor_msgs/NavSatFix``,
``sensor_msgs/Imu``, ``sensor_msgs/JointState``, ``geometry_msgs/TwistStamped``, ``rosgraph_msgs/Clock``) are
the standard definitions. Each type becomes a plain Python dataclass (:func:`msg_type`), so the in-process bus
passes messages without copying and without DDS; :mod:`hrlctf.nodes.dds` maps the same definitions onto Cyclone
DDS types for the wire (CDR, as ROS 2 sends it).

Names follow ROS 2: ``"hrlctf_msgs/msg/Waypoint"`` (``"hrlctf_msgs/Waypoint"`` is accepted too). Sequence fields
hold lists, tuples or 1-D numpy arrays; :func:`check` says what is wrong with a message before it is sent or
after it is received.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DEFINITIONS",
    "FieldSpec",
    "MsgSpec",
    "PRIMITIVES",
    "parse_msg",
    "spec",
    "msg_type",
    "type_name",
    "all_types",
    "own_types",
    "check",
    "as_dict",
    "definition_text",
]

DEFINITIONS = Path(__file__).with_name("definitions")
OWN_PACKAGE = "hrlctf_msgs"

#: The ROS 2 primitive types, with their Python type and (for integers) their range.
PRIMITIVES: dict[str, tuple[type, tuple[int, int] | None]] = {
    "bool": (bool, None),
    "byte": (int, (0, 255)),
    "char": (int, (0, 255)),
    "float32": (float, None),
    "float64": (float, None),
    "int8": (int, (-(2**7), 2**7 - 1)),
    "uint8": (int, (0, 2**8 - 1)),
    "int16": (int, (-(2**15), 2**15 - 1)),
    "uint16": (int, (0, 2**16 - 1)),
    "int32": (int, (-(2**31), 2**31 - 1)),
    "uint32": (int, (0, 2**32 - 1)),
    "int64": (int, (-(2**63), 2**63 - 1)),
    "uint64": (int, (0, 2**64 - 1)),
    "string": (str, None),
    "wstring": (str, None),
}

_TYPE = re.compile(r"^(?P<base>[A-Za-z][\w/]*?)(?:<=(?P<strbound>\d+))?(?P<array>\[(?P<size><=)?(?P<n>\d*)\])?$")
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_CONST = re.compile(r"^[A-Z][A-Z0-9_]*$")


@dataclass(frozen=True)
class FieldSpec:
    """One field of a message: ``base`` is a primitive or a full type name (``pkg/msg/Type``); ``array`` is
    ``None`` (a single value), ``"fixed"`` (exactly ``size``), ``"bounded"`` (at most ``size``) or
    ``"unbounded"``."""

    name: str
    base: str
    array: str | None = None
    size: int = 0
    string_bound: int = 0
    default: Any = None

    @property
    def primitive(self) -> bool:
        return self.base in PRIMITIVES


@dataclass(frozen=True)
class MsgSpec:
    """A parsed ``.msg``: its full name, fields in order, and constants."""

    name: str
    fields: tuple[FieldSpec, ...]
    constants: dict[str, Any] = field(default_factory=dict)


def _literal(base: str, text: str, where: str) -> Any:
    text = text.strip()
    py = PRIMITIVES[base][0] if base in PRIMITIVES else None
    try:
        if py is bool:
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError(text)
            return text.lower() in ("true", "1")
        if py is int:
            return int(text, 0)
        if py is float:
            return float(text)
        if py is str:
            return text[1:-1] if len(text) >= 2 and text[0] == text[-1] and text[0] in "\"'" else text
    except ValueError:
        pass
    raise ValueError(f"{where}: {text!r} is not a {base} value")


def _strip_comment(line: str) -> str:
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            return line[:i].strip()
    return line.strip()


def _full(base: str, package: str) -> str:
    if base in PRIMITIVES:
        return base
    parts = base.split("/")
    if len(parts) == 1:
        return f"{package}/msg/{parts[0]}"
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg":
        return base
    raise ValueError(f"{base!r} is not a message type name")


def parse_msg(text: str, name: str) -> MsgSpec:
    """Parse the ``.msg`` text of type ``name`` (``pkg/msg/Type``): fields, constants, defaults, arrays,
    bounded strings. Raises ``ValueError`` naming the line that is wrong."""
    package = name.split("/")[0]
    fields_: list[FieldSpec] = []
    consts: dict[str, Any] = {}
    for no, raw in enumerate(text.splitlines(), 1):
        line = _strip_comment(raw)
        if not line:
            continue
        where = f"{name} line {no}"
        m = re.match(r"^(\S+)\s+(\w+)\s*=\s*(.+)$", line)
        if m:  # a constant
            t, cname, value = m.groups()
            if t not in PRIMITIVES or not _CONST.match(cname):
                raise ValueError(f"{where}: constant {cname!r} of type {t!r}; expected an UPPER_CASE name of a "
                                 "primitive type")
            consts[cname] = _literal(t, value, where)
            continue
        parts = line.split(None, 2)
        if len(parts) < 2:
            raise ValueError(f"{where}: {raw.strip()!r} is not 'type name [default]'")
        t, fname = parts[0], parts[1]
        tm = _TYPE.match(t)
        if not tm or not _NAME.match(fname):
            raise ValueError(f"{where}: {raw.strip()!r} is not 'type name [default]' with a lower_case name")
        base = _full(tm["base"], package)
        array = None
        size = 0
        if tm["array"]:
            array = "unbounded" if not tm["n"] else ("bounded" if tm["size"] else "fixed")
            size = int(tm["n"] or 0)
        default = None
        if len(parts) == 3:
            dtext = parts[2].strip()
            if array:
                items = [x for x in dtext.strip("[]").split(",") if x.strip()]
                default = tuple(_literal(base, x, where) for x in items)
            else:
                default = _literal(base, dtext, where)
        fields_.append(FieldSpec(fname, base, array, size, int(tm["strbound"] or 0), default))
    return MsgSpec(name, tuple(fields_), consts)


def type_name(name: str) -> str:
    """The full ROS 2 name ``pkg/msg/Type`` of ``name`` (``pkg/Type`` or a message class accepted)."""
    if isinstance(name, type) and hasattr(name, "__msgtype__"):
        return name.__msgtype__
    parts = str(name).split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and parts[1] == "msg":
        return str(name)
    raise KeyError(f"{name!r} is not a message type name; expected 'package/msg/Type', e.g. 'hrlctf_msgs/msg/Waypoint'")


def _path(full: str) -> Path:
    pkg, _, t = full.split("/")
    return DEFINITIONS / pkg / f"{t}.msg"


@cache
def all_types() -> tuple[str, ...]:
    """Every message type defined here, own and standard, by full name."""
    return tuple(sorted(f"{p.parent.name}/msg/{p.stem}" for p in DEFINITIONS.glob("*/*.msg")))


def own_types() -> tuple[str, ...]:
    """The project's own message types (package ``hrlctf_msgs``)."""
    return tuple(n for n in all_types() if n.startswith(OWN_PACKAGE + "/"))


def definition_text(name: str) -> str:
    """The ``.msg`` text of type ``name``."""
    full = type_name(name)
    p = _path(full)
    if not p.is_file():
        raise KeyError(f"no message type {full!r}; known: {', '.join(all_types())}")
    return p.read_text()


def spec(name: str) -> MsgSpec:
    """The parsed definition of type ``name``."""
    return _spec(type_name(name))


@cache
def _spec(full: str) -> MsgSpec:
    return parse_msg(definition_text(full), full)


def _default_factory(f: FieldSpec) -> Any:
    if f.array:
        if f.default is not None:
            return lambda d=f.default: list(d)
        if f.array == "fixed":
            zero = _zero(f.base)
            return lambda n=f.size, z=zero: [z() if callable(z) else z for _ in range(n)]
        return list
    if not f.primitive:
        return lambda b=f.base: msg_type(b)()
    return None


def _zero(base: str) -> Any:
    if base in PRIMITIVES:
        return PRIMITIVES[base][0]()
    return lambda b=base: msg_type(b)()


def msg_type(name: str) -> type:
    """The dataclass of message type ``name`` (fields in definition order, ROS 2 defaults; class attributes
    ``__msgtype__`` (the full name) and the constants). One class per type, whichever spelling of the name."""
    return _msg_type(type_name(name))


@cache
def _msg_type(name: str) -> type:
    s = spec(name)
    cls_fields = []
    for f in s.fields:
        fac = _default_factory(f)
        if fac is not None:
            cls_fields.append((f.name, Any, dataclasses.field(default_factory=fac)))
        else:
            cls_fields.append((f.name, Any, dataclasses.field(default=f.default if f.default is not None
                                                                else PRIMITIVES[f.base][0]())))
    cls = dataclasses.make_dataclass(s.name.rsplit("/", 1)[1], cls_fields, slots=True,
                                     namespace={"__msgtype__": s.name, **s.constants})
    cls.__module__ = __name__
    cls.__doc__ = f"ROS 2 message {s.name}.\n\n" + definition_text(s.name)
    return cls


def _check_value(f: FieldSpec, v: Any, where: str) -> str:
    if not f.primitive:
        want = _msg_type(f.base)
        if not isinstance(v, want):
            return f"{where} is a {type(v).__name__}; expected a {f.base}"
        return check(v, where)
    py, rng = PRIMITIVES[f.base]
    if py is bool:
        ok = isinstance(v, (bool, np.bool_))
    elif py is int:
        ok = isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))
        if ok and rng is not None and not rng[0] <= int(v) <= rng[1]:
            return f"{where} = {v} is out of range; expected a {f.base} in {rng[0]}..{rng[1]}"
    elif py is float:
        ok = isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, (bool, np.bool_))
        if ok and f.base == "float32" and math.isfinite(float(v)) and abs(float(v)) > 3.4028234663852886e38:
            return f"{where} = {v} is out of range for a float32"
    else:
        ok = isinstance(v, str)
        if ok and f.string_bound and len(v) > f.string_bound:
            return f"{where} has {len(v)} characters; expected at most {f.string_bound}"
    return "" if ok else f"{where} = {v!r} is a {type(v).__name__}; expected a {f.base}"


def check(msg: Any, where: str = "") -> str:
    """What is wrong with ``msg`` as its type says (field types, integer ranges, array lengths), or ``''``."""
    name = getattr(type(msg), "__msgtype__", None)
    if name is None:
        return f"{where or 'message'} is a {type(msg).__name__}, not a message"
    for f in _spec(name).fields:
        v = getattr(msg, f.name)
        w = f"{where or name.rsplit('/', 1)[1]}.{f.name}"
        if f.array:
            if isinstance(v, np.ndarray):
                if v.ndim != 1:
                    return f"{w} is a {v.ndim}-D array; expected a 1-D sequence"
                v = v.tolist()
            if not isinstance(v, (list, tuple)):
                return f"{w} = {v!r} is a {type(v).__name__}; expected a sequence of {f.base}"
            if f.array == "fixed" and len(v) != f.size:
                return f"{w} has {len(v)} elements; expected exactly {f.size}"
            if f.array == "bounded" and len(v) > f.size:
                return f"{w} has {len(v)} elements; expected at most {f.size}"
            for i, x in enumerate(v):
                why = _check_value(f, x, f"{w}[{i}]")
                if why:
                    return why
        else:
            why = _check_value(f, v, w)
            if why:
                return why
    return ""


def as_dict(msg: Any) -> dict[str, Any]:
    """A message as nested plain dicts and lists (for printing and JSON)."""
    out: dict[str, Any] = {}
    for f in spec(type(msg).__msgtype__).fields:
        v = getattr(msg, f.name)
        if f.array:
            v = [as_dict(x) for x in v] if not f.primitive else (v.tolist() if isinstance(v, np.ndarray) else list(v))
        elif not f.primitive:
            v = as_dict(v)
        elif isinstance(v, np.generic):
            v = v.item()
        out[f.name] = v
    return out
