"""Shared bits of the benchmark scripts: the machine description and the JSON report writer."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any


def machine_info(**extra: Any) -> dict[str, Any]:
    """Platform, CPU count and Python version (plus ``extra`` fields) for a benchmark report."""
    return {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
            "python": sys.version.split()[0], **extra}


def write_report(report: dict[str, Any], out: str | Path) -> Path:
    """Write ``report`` as indented JSON to ``out`` (folders created) and say so."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"wrote {out}")
    return out


def cpu_features() -> dict[str, Any]:
    """torch's CPU capability string and, where torch can tell, AVX512-BF16 and AMX support."""
    import torch

    feats: dict[str, Any] = {"capability": torch.backends.cpu.get_cpu_capability()}
    for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"):
        fn = getattr(torch.cpu, name, None)
        if fn is not None:
            feats[name.strip("_").removeprefix("is_").removesuffix("_supported")] = bool(fn())
    return feats


def matmul_rate(n: int, dtype: Any, seconds: float = 0.5, tries: int = 3) -> float:
    """Best FLOP/s over ``tries`` bursts of ``n x n`` matrix products in ``dtype`` (each burst at least
    ``seconds`` long, after a warm-up product)."""
    import torch

    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    torch.mm(a, b)
    best = 0.0
    for _ in range(tries):
        reps, t0 = 0, time.perf_counter()
        while True:
            torch.mm(a, b)
            reps += 1
            dt = time.perf_counter() - t0
            if dt >= seconds:
                break
        best = max(best, 2.0 * n**3 * reps / dt)
    return best


def machine_ceiling(sizes: tuple[int, ...] = (1024, 2048, 4096), seconds: float = 0.5) -> dict[str, Any]:
    """This machine's matrix-product ceiling: the best fp32 and bf16 rates over ``sizes`` (best of a few bursts
    each) and ``ceiling``, the faster of the two -- the rate a ratio to the machine's ceiling divides by."""
    import torch

    rates: dict[str, dict[str, float]] = {"fp32": {}, "bf16": {}}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        for n in sizes:
            rates[name][str(n)] = matmul_rate(n, dtype, seconds)
    best = {k: max(v.values()) for k, v in rates.items()}
    fastest = max(best, key=best.__getitem__)
    return {"rates": rates, "fp32": best["fp32"], "bf16": best["bf16"], "ceiling": best[fastest],
            "ceiling_precision": fastest, "threads": torch.get_num_threads(), "cpu": cpu_features()}


def thesis_shapes_config(net: str, precision: str = "fp32", num_envs: int | None = None,
                         rollout: int | None = None) -> Any:
    """The ``thesis`` training preset with network preset ``net`` and ``precision``, the KL early stop off (every
    iteration runs its full epochs), optionally fewer games or rollout steps: what the training benchmarks time."""
    from dataclasses import replace

    from hrlctf.rl.config import train_preset
    from hrlctf.rl.networks import NetConfig

    cfg = train_preset("thesis")
    ppo = replace(cfg.ppo, target_kl=0.0, num_envs=num_envs or cfg.ppo.num_envs,
                  rollout_steps=rollout or cfg.ppo.rollout_steps)
    return replace(cfg, net=NetConfig(preset=net), precision=precision, total_steps=10**12, tensorboard=False,
                   ppo=ppo)
