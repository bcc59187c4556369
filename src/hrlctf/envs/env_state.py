"""Saved env states as plain data: header and array checks, config diffs, map-pool digests, and the conversion to
and from torch tensors that makes a state ``torch.save``-able (read back with ``weights_only``)."""

from __future__ import annotations

import functools
import hashlib
import io
from typing import Any

import numpy as np

from ..game.engine import MapPool
from ..game.maps import MapBank
from .config import TEAMS

__all__ = ["plain_data", "pool_digest", "check_state_header", "dict_diff", "check_array", "state_to_tensors",
           "state_from_tensors"]

# marks an array stored as a same-size signed-integer view (a dtype torch cannot hold or save)
_VIEW_KEY = "__ndarray_view__"


def plain_data(v: Any) -> Any:
    """``v`` as plain data: numpy scalars become Python scalars, arrays are copied, tuples become lists."""
    if isinstance(v, np.ndarray):
        return v.copy()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, dict):
        return {str(k): plain_data(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain_data(x) for x in v]
    return v


def pool_digest(pool: MapPool | MapBank) -> str:
    """SHA-256 over the arrays of a map pool (obstacles, territory, flags, spawn cells: dtype, shape, bytes)."""
    bank = pool.bank if isinstance(pool, MapPool) else pool
    h = hashlib.sha256()
    for a in (bank.obstacles, bank.territory, bank.flags, bank.spawn):
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def check_state_header(state: Any, kind: str, fmt: str, version: int, keys: tuple[str, ...], num_envs: int,
                       team: int) -> None:
    """Raise ``ValueError`` naming the first problem unless ``state`` is a complete ``get_state()`` dict of a
    ``kind`` env (format ``fmt``, ``version``, ``keys``) for ``num_envs`` games controlling ``team``."""
    if not isinstance(state, dict) or state.get("format") != fmt:
        raise ValueError(f"not a {kind} state (expected the dict returned by get_state())")
    if state.get("version") != version:
        raise ValueError(f"state version {state.get('version')!r} is not supported; expected {version}")
    missing = [k for k in keys if k not in state]
    if missing:
        raise ValueError(f"incomplete env state: no {', '.join(missing)}")
    if state["num_envs"] != num_envs:
        raise ValueError(f"num_envs mismatch: the state has {state['num_envs']} games, the env {num_envs}")
    if state["team"] != team:
        raise ValueError(f"team mismatch: the state controls team {state['team']!r}, the env {TEAMS[team]}")


def dict_diff(saved: Any, mine: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two nested config dicts differ, as ``key: state has X, env has Y``."""
    if isinstance(saved, dict) and isinstance(mine, dict):
        out = []
        for k in sorted(set(saved) | set(mine)):
            name = f"{prefix}.{k}" if prefix else str(k)
            if k not in saved or k not in mine:
                out.append(f"{name}: {'missing in the state' if k not in saved else 'missing in the env'}")
            else:
                out += dict_diff(saved[k], mine[k], name)
        return out
    return [] if saved == mine else [f"{prefix}: state has {saved!r}, env has {mine!r}"]


def check_array(where: str, saved: Any, current: np.ndarray) -> None:
    """``ValueError`` unless ``saved`` is an array of ``current``'s shape and dtype."""
    if not isinstance(saved, np.ndarray):
        raise ValueError(f"{where}: the state holds a {type(saved).__name__}, expected an array")
    if saved.shape != current.shape or saved.dtype != current.dtype:
        raise ValueError(
            f"{where} mismatch: the state has shape {saved.shape} {saved.dtype}, "
            f"the env {current.shape} {current.dtype}"
        )


@functools.cache
def _native_torch_dtypes(torch: Any) -> frozenset[str]:
    """Names of the numpy dtypes this torch holds and saves/loads (``weights_only``) unchanged."""
    ok = {"bool", "uint8", "int8", "int16", "int32", "int64", "float16", "float32", "float64"}
    for name in ("uint16", "uint32", "uint64"):
        a = np.array([0, 1, np.iinfo(name).max], name)
        try:
            buf = io.BytesIO()
            torch.save({"a": torch.from_numpy(a.copy())}, buf)
            buf.seek(0)
            b = torch.load(buf, weights_only=True)["a"].numpy()
            if b.dtype == a.dtype and np.array_equal(a, b):
                ok.add(name)
        except Exception:  # any failure means: store it as a signed view
            pass
    return frozenset(ok)


def state_to_tensors(state: dict[str, Any]) -> dict[str, Any]:
    """A copy of an env state (:meth:`CTFVectorEnv.get_state`) with every numpy array as a torch tensor.

    The result can be written with ``torch.save`` and read back with ``torch.load(..., weights_only=True)``;
    :func:`state_from_tensors` turns it back into the exact arrays (dtypes included). A dtype that this
    torch cannot hold or save unchanged (unsigned integers on old versions) is stored as a same-size
    signed-integer view in ``{"__ndarray_view__": tensor, "dtype": name}``. Numpy scalars become Python
    scalars. Raises ``TypeError`` on anything that is not plain data. Needs torch (imported here only).
    """
    import torch

    native = _native_torch_dtypes(torch)

    def conv(v: Any, where: str) -> Any:
        if isinstance(v, np.ndarray):
            if v.dtype.kind not in "biuf":
                raise TypeError(f"{where}: arrays of dtype {v.dtype} cannot be stored")
            a = np.array(v, dtype=v.dtype.newbyteorder("="), order="C", copy=True)  # keeps 0-d arrays 0-d
            if a.dtype.name in native:
                return torch.from_numpy(a)
            return {_VIEW_KEY: torch.from_numpy(a.view(np.dtype(f"i{a.itemsize}"))), "dtype": a.dtype.name}
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, dict):
            return {k: conv(x, f"{where}.{k}") for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return type(v)(conv(x, f"{where}[{i}]") for i, x in enumerate(v))
        if v is None or isinstance(v, (bool, int, float, str)):
            return v
        raise TypeError(f"{where}: a {type(v).__name__} cannot be stored in an env state")

    return conv(state, "state")


def state_from_tensors(state: dict[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`state_to_tensors`: every torch tensor back to a numpy array of its dtype.

    Tensors are moved to the CPU first, so a state loaded with any ``map_location`` works.
    """
    import torch

    def conv(v: Any) -> Any:
        if isinstance(v, torch.Tensor):
            return v.detach().cpu().numpy().copy()
        if isinstance(v, dict):
            if set(v) == {_VIEW_KEY, "dtype"}:
                return conv(v[_VIEW_KEY]).view(np.dtype(v["dtype"]))
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return type(v)(conv(x) for x in v)
        return v

    return conv(state)
