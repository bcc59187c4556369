"""The message types as Cyclone DDS types, named and laid out as ROS 2 puts them on the wire.

For each definition of :mod:`hrlctf.nodes.interfaces`, :func:`dds_type` builds a Cyclone ``IdlStruct`` named
``pkg::msg::dds_::Type_`` (the name ROS 2's rmw layer gives its DDS types), field for field, so a ROS 2 node sees
our topics as its own. :func:`to_dds` and :func:`from_dds` convert between the plain dataclasses and those
types; :func:`serialize` / :func:`deserialize` give the CDR bytes (XCDR1, little endian, with the 4-byte
encapsulation header, as ROS 2 sends and records them). Needs ``cyclonedds`` (``pip install 'hrlctf[nodes]'``).
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np

from .interfaces import PRIMITIVES, FieldSpec, msg_type, spec, type_name

__all__ = ["import_cyclonedds", "dds_type", "dds_type_name", "to_dds", "from_dds", "serialize", "deserialize"]


def import_cyclonedds() -> Any:
    """The ``cyclonedds`` module, or an ``ImportError`` saying how to install it."""
    try:
        import cyclonedds.idl  # noqa: F401
    except ImportError:  # pragma: no cover - depends on the environment
        raise ImportError("the DDS transport needs cyclonedds: pip install 'hrlctf[nodes]'") from None
    import cyclonedds

    return cyclonedds


def dds_type_name(name: str) -> str:
    """``pkg/msg/Type`` -> ``pkg::msg::dds_::Type_`` (ROS 2's DDS type name)."""
    pkg, _, t = type_name(name).split("/")
    return f"{pkg}::msg::dds_::{t}_"


def _idl_base(base: str) -> Any:
    from cyclonedds.idl import types as t

    prim = {
        "bool": bool, "byte": t.uint8, "char": t.uint8, "float32": t.float32, "float64": t.float64,
        "int8": t.int8, "uint8": t.uint8, "int16": t.int16, "uint16": t.uint16, "int32": t.int32,
        "uint32": t.uint32, "int64": t.int64, "uint64": t.uint64, "string": str, "wstring": str,
    }
    return prim[base] if base in PRIMITIVES else dds_type(base)


def _idl_field(f: FieldSpec) -> Any:
    from cyclonedds.idl import types as t

    base = t.bounded_str[f.string_bound] if f.base in ("string", "wstring") and f.string_bound else _idl_base(f.base)
    if f.array == "fixed":
        return t.array[base, f.size]
    if f.array == "bounded":
        return t.sequence[base, f.size]
    if f.array == "unbounded":
        return t.sequence[base]
    return base


def dds_type(name: str) -> type:
    """The Cyclone ``IdlStruct`` of message type ``name`` (one class per type)."""
    return _dds_type(type_name(name))


@cache
def _dds_type(name: str) -> type:
    import_cyclonedds()
    from cyclonedds.idl import make_idl_struct

    s = spec(type_name(name))
    fields = {f.name: _idl_field(f) for f in s.fields}
    return make_idl_struct(s.name.rsplit("/", 1)[1] + "_", dds_type_name(s.name), fields)


@cache
def _plan(name: str) -> tuple[tuple[str, str, str | None, bool], ...]:
    """(field, base, array kind, primitive) of each field, for the converters."""
    return tuple((f.name, f.base, f.array, f.primitive) for f in spec(name).fields)


def _py(base: str, v: Any) -> Any:
    py = PRIMITIVES[base][0]
    return py(v.item() if isinstance(v, np.generic) else v)


def to_dds(msg: Any) -> Any:
    """The Cyclone sample of ``msg`` (a dataclass of :func:`~hrlctf.nodes.interfaces.msg_type`)."""
    name = type(msg).__msgtype__
    kw = {}
    for fname, base, array, prim in _plan(name):
        v = getattr(msg, fname)
        if array:
            if prim:
                kw[fname] = v.tolist() if isinstance(v, np.ndarray) else [_py(base, x) for x in v]
                if base in ("float32", "float64"):
                    kw[fname] = [float(x) for x in kw[fname]]
            else:
                kw[fname] = [to_dds(x) for x in v]
        else:
            kw[fname] = _py(base, v) if prim else to_dds(v)
    return dds_type(name)(**kw)


def from_dds(sample: Any, name: str) -> Any:
    """The plain dataclass of Cyclone ``sample`` of type ``name``."""
    name = type_name(name)
    kw = {}
    for fname, base, array, prim in _plan(name):
        v = getattr(sample, fname)
        if array:
            kw[fname] = list(v) if prim else [from_dds(x, base) for x in v]
        else:
            kw[fname] = v if prim else from_dds(v, base)
    return msg_type(name)(**kw)


def serialize(msg: Any) -> bytes:
    """The CDR bytes of ``msg`` as ROS 2 puts them on the wire (XCDR1, little endian, encapsulation header)."""
    return to_dds(msg).serialize(use_version_2=False)


def deserialize(data: bytes, name: str) -> Any:
    """The message of type ``name`` in CDR ``data``."""
    return from_dds(dds_type(name).deserialize(data, has_header=True), name)
