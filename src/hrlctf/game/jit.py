"""One numba loop over games compiled twice: on one thread, and over numba's ``prange`` threads.

A batched kernel is a loop ``for i in prange(n): per_game(i, ...)``. Below a few hundred games the serial
version is faster, above it the parallel one, so the callers keep both. Numba cannot take one dispatcher both
ways, and its on-disk cache files a compiled function by module, qualified name and source line, so two
dispatchers of one Python function would overwrite each other's cache entries. :func:`serial_and_parallel`
therefore compiles two renamed copies of the function.
"""

from __future__ import annotations

import types
from typing import Any, NamedTuple

from numba import njit


class SerialParallel(NamedTuple):
    """The two compiled versions of a loop over games."""

    serial: Any
    parallel: Any


def serial_and_parallel(fn: types.FunctionType, *, name: str | None = None, module: str | None = None,
                        filename: str | None = None, scope: dict[str, Any] | None = None,
                        **options: Any) -> SerialParallel:
    """``fn`` (a plain Python function whose loop uses ``prange``) compiled with ``njit(cache=True, **options)``,
    once as it is and once with ``parallel=True``, as ``<name>_serial`` and ``<name>_parallel``.

    ``name`` (default ``fn``'s), ``module`` and ``filename`` say where numba files the copies' cache entries (a
    template shared by several kernels passes the kernel's own, so each is cached apart and recompiled when its
    source file changes); ``scope`` replaces ``fn``'s globals (e.g. to bind the per-game function it calls).
    """
    name = name or fn.__name__
    code = fn.__code__ if filename is None else fn.__code__.replace(co_filename=filename)
    compiled = []
    for kind, extra in (("serial", {}), ("parallel", {"parallel": True})):
        copy = types.FunctionType(code, fn.__globals__ if scope is None else scope, f"{name}_{kind}",
                                  fn.__defaults__, fn.__closure__)
        copy.__qualname__ = f"{name}_{kind}"
        copy.__module__ = module or fn.__module__
        copy.__doc__ = fn.__doc__
        compiled.append(njit(cache=True, **options, **extra)(copy))
    return SerialParallel(*compiled)
