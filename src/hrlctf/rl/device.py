"""Where the trainer runs: the torch device and whether it computes under bf16 autocast.

``precision = "auto"`` decides by measurement, not by CPU flags: a CPU may report ``avx512_bf16`` and still run
torch's bf16 kernels far slower than fp32. On a device that supports bf16 at all (CUDA with
``torch.cuda.is_bf16_supported()``; a CPU whose ``/proc/cpuinfo`` lists ``avx512_bf16``, ``amx_bf16`` or
``bf16``), :func:`measure_bf16_speed` times training steps (forward and backward) of the ``compact`` network on
thesis-sized observations in fp32 and under bf16 autocast, and bf16 is chosen only when it is at least
:data:`BF16_MIN_SPEEDUP` times faster. The result is cached per machine in ``precision.json`` (key: the device's
name and the torch version) in ``$HRLCTF_CACHE`` or ``~/.cache/hrlctf``, written atomically; an unreadable or
corrupt cache is measured again and rewritten.

:func:`keep_freed_memory` makes glibc's allocator keep the memory torch frees for reuse instead of handing each
large block back to the kernel and faulting it in again on the next allocation (the trainer calls it when it
runs on the CPU; ``HRLCTF_MALLOC=system`` leaves the allocator as it is).
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
import warnings
from pathlib import Path
from typing import Any

import torch

from ..atomic_file import atomic_file

__all__ = ["keep_freed_memory", "resolve_device", "use_bf16", "bf16_supported", "measure_bf16_speed",
           "auto_precision", "device_key", "precision_cache_path", "BF16_MIN_SPEEDUP"]

#: How much faster (steps/s ratio) bf16 autocast must measure than fp32 for ``precision = "auto"`` to pick it.
BF16_MIN_SPEEDUP = 1.3
#: The cached decision's fields (what :func:`auto_precision` returns).
_FIELDS = {"bf16": bool, "fp32_steps_per_s": float, "bf16_steps_per_s": float}
#: Observations of the measured steps: 4 stacked frames x 9 channels of a 39x39 egocentric crop (thesis map).
_OBS = (36, 39, 39)
_BATCH = 8
#: Measuring stops once this many seconds have passed (after one warm-up and one timed step of each).
_BUDGET_S = 0.4


_KEPT = False


def keep_freed_memory() -> bool:
    """Under glibc, serve every allocation from the heap (``M_MMAP_MAX = 0``) and never trim the heap's top
    (``M_TRIM_THRESHOLD`` at its maximum), so the large tensors a training step allocates and frees are reused
    rather than mapped and zero-filled anew each time; the process keeps its peak memory. Once per process; a
    no-op (False) off glibc or with ``HRLCTF_MALLOC=system``. Returns whether the settings are in force."""
    global _KEPT
    if _KEPT or os.environ.get("HRLCTF_MALLOC", "") == "system" or platform.system() != "Linux" \
            or platform.libc_ver()[0] != "glibc":
        return _KEPT
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_trim_threshold, m_mmap_max = -1, -4  # <malloc.h>
    _KEPT = bool(libc.mallopt(m_mmap_max, 0)) and bool(libc.mallopt(m_trim_threshold, ctypes.c_int(2**31 - 1)))
    return _KEPT


def resolve_device(name: str) -> torch.device:
    """``auto`` → CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("device = 'cuda' but no CUDA device is available; use device = 'cpu' or 'auto'")
    return torch.device(name)


def _cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return ""


def bf16_supported(device: torch.device) -> bool:
    """Whether ``device`` has bf16 arithmetic of its own (not whether it is fast: :func:`measure_bf16_speed`)."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return False
    for line in _cpuinfo().splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features") and {"avx512_bf16", "amx_bf16", "bf16"} & set(value.split()):
            return True
    return False


def device_key(device: torch.device) -> str:
    """The cache key of ``device``: its name (the CPU's model name, the CUDA device's name) and the torch version."""
    if device.type == "cuda":
        name = torch.cuda.get_device_name(device)
    else:
        models = [v.strip() for k, _, v in (ln.partition(":") for ln in _cpuinfo().splitlines())
                  if k.strip() == "model name"]
        name = models[0] if models else (platform.processor() or platform.machine() or "unknown")
    return f"{device.type}: {name} | torch {torch.__version__}"


def precision_cache_path() -> Path:
    """``precision.json`` in ``$HRLCTF_CACHE`` (as the map banks), else in ``~/.cache/hrlctf``."""
    env = os.environ.get("HRLCTF_CACHE")
    return (Path(env).expanduser() if env else Path.home() / ".cache" / "hrlctf") / "precision.json"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def measure_bf16_speed(device: torch.device) -> tuple[float, float]:
    """Training steps per second ``(fp32, bf16 autocast)`` of the ``compact`` network on ``device``: the best of
    alternating timed steps (the first of each a warm-up) within about :data:`_BUDGET_S` seconds. Leaves torch's
    random state as it was."""
    from .networks import NetConfig, build_network

    forked = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=forked), torch.enable_grad():
        torch.manual_seed(0)
        net = build_network(NetConfig(), _OBS, 5).to(device)
        obs = (torch.rand(_BATCH, *_OBS) < 0.2).to(torch.uint8).to(device)

        def step(bf16: bool) -> float:
            _sync(device)
            t = time.perf_counter()
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                logits, value = net(obs)
            (logits.sum() + value.sum()).backward()
            _sync(device)
            return time.perf_counter() - t

        start = time.perf_counter()
        # the warm-up steps (kernel selection, allocations) count too: a very slow bf16 ends the measurement there
        best = {False: step(False), True: step(True)}
        while time.perf_counter() - start < _BUDGET_S:
            for bf16 in (False, True):
                best[bf16] = min(best[bf16], step(bf16))
    return 1.0 / max(best[False], 1e-9), 1.0 / max(best[True], 1e-9)


def _read_cache(path: Path) -> dict[str, Any]:
    try:
        if path.exists() and not path.is_file():  # a FIFO would block the read; a folder cannot be read
            raise OSError("not a regular file")
        data = json.loads(path.read_text())
    except (FileNotFoundError, NotADirectoryError):  # nothing cached (an unusable folder warns when written)
        return {}
    except (OSError, ValueError) as e:
        warnings.warn(f"precision cache {path} is unreadable ({type(e).__name__}); measuring again", stacklevel=3)
        return {}
    if not isinstance(data, dict):
        warnings.warn(f"precision cache {path} is not a JSON object; measuring again", stacklevel=3)
        return {}
    return data


def _valid(entry: Any) -> bool:
    return isinstance(entry, dict) and all(
        isinstance(entry.get(k), t) and (t is bool or (math.isfinite(entry[k]) and entry[k] > 0))
        for k, t in _FIELDS.items()
    )


def _write_cache(path: Path, data: dict[str, Any]) -> None:
    try:
        with atomic_file(path, "w", prefix=".tmp-precision-", suffix=".json") as f:
            json.dump(data, f, indent=1, sort_keys=True)
    except OSError as e:
        warnings.warn(f"could not write the precision cache {path}: {e}", stacklevel=3)


def auto_precision(device: torch.device) -> dict[str, Any]:
    """What ``precision = "auto"`` picks on ``device``: ``{"bf16": ..., "fp32_steps_per_s": ...,
    "bf16_steps_per_s": ...}`` from the cache, else measured (rates 0 where bf16 is unsupported: nothing measured)
    and cached."""
    if not bf16_supported(device):
        return {"bf16": False, "fp32_steps_per_s": 0.0, "bf16_steps_per_s": 0.0}
    path, key = precision_cache_path(), device_key(device)
    cache = _read_cache(path)
    entry = cache.get(key)
    if _valid(entry):
        return {k: entry[k] for k in _FIELDS}
    try:
        fp32, bf16 = measure_bf16_speed(device)
    except RuntimeError as e:  # a bf16 kernel this torch build lacks on this device: fp32 (measured again next time)
        warnings.warn(f"precision = 'auto': bf16 failed on {key} ({e}); using fp32", stacklevel=2)
        return {"bf16": False, "fp32_steps_per_s": 0.0, "bf16_steps_per_s": 0.0}
    entry = {"bf16": bool(bf16 >= BF16_MIN_SPEEDUP * fp32), "fp32_steps_per_s": float(fp32),
             "bf16_steps_per_s": float(bf16)}
    cache[key] = entry | {"threads": torch.get_num_threads(), "measured": time.strftime("%Y-%m-%dT%H:%M:%S")}
    _write_cache(path, cache)
    return entry


def use_bf16(precision: str, device: torch.device) -> bool:
    """Whether to run under bf16 autocast: ``bf16`` yes, ``fp32`` no, ``auto`` as :func:`auto_precision` measures."""
    if precision == "bf16":
        return True
    if precision == "fp32":
        return False
    return bool(auto_precision(device)["bf16"])
