"""Agent-samples/s of a full PPO iteration (rollout + update) for both network presets, with the breakdown.

On the ``thesis`` game (agent-mode 36 x 39 x 39 observations, 4 stacked frames), for the ``compact`` and
``thesis`` network presets in fp32 and bf16 autocast: a few PPO iterations after one warm-up, reporting
agent-samples/s and the seconds spent in the env, in policy forward passes during the rollout, and in the
update. Also the FLOPs per agent sample of an iteration (rollout forward + epochs x (forward + backward
≈ 3 forward)) and the ratio of the achieved FLOP/s to this CPU's bf16 matrix-product rate measured here.

Prints and writes ``benchmarks/results/train_throughput.json``. Run:
``python benchmarks/train_throughput.py [--iterations N] [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import torch

from _common import machine_info, write_report
from hrlctf.rl.config import train_preset
from hrlctf.rl.networks import NetConfig
from hrlctf.rl.trainer import Trainer


def bf16_matmul_rate(n: int = 4096, reps: int = 5) -> float:
    """Measured FLOP/s of an n x n bf16 matrix product on this CPU."""
    a = torch.randn(n, n, dtype=torch.bfloat16)
    b = torch.randn(n, n, dtype=torch.bfloat16)
    a @ b
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best


def run(preset: str, precision: str, iterations: int, num_envs: int, rollout: int) -> dict:
    """Time ``iterations`` PPO iterations (after one warm-up) for one network preset and precision."""
    cfg = train_preset("thesis")
    cfg = replace(cfg, net=NetConfig(preset=preset), precision=precision, total_steps=10**12, tensorboard=False,
                  ppo=replace(cfg.ppo, num_envs=num_envs, rollout_steps=rollout))
    tr = Trainer(cfg, None)
    tr.iterate()
    rows = [tr.iterate() for _ in range(iterations)]
    total = sum(r["time_env_s"] + r["time_policy_s"] + r["time_update_s"] for r in rows)
    samples = iterations * num_envs * rollout * tr.n_agents
    fwd = tr.net.flops_per_sample()
    per_sample = fwd * (1 + 3 * cfg.ppo.epochs)
    rate = samples / total
    return {
        "net": preset, "precision": precision, "agent_samples_per_s": rate,
        "env_s": sum(r["time_env_s"] for r in rows), "policy_s": sum(r["time_policy_s"] for r in rows),
        "update_s": sum(r["time_update_s"] for r in rows), "forward_flops_per_sample": fwd,
        "iteration_flops_per_sample": per_sample, "achieved_flops": rate * per_sample,
        "samples_per_iteration": num_envs * rollout * tr.n_agents,
    }


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write its JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="fewer samples per iteration")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "train_throughput.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(os.cpu_count() or 1)
    ceiling = bf16_matmul_rate()
    print(f"bf16 4096² matmul: {ceiling / 1e12:.2f} TFLOP/s (the ceiling used below)")
    num_envs, rollout = (4, 16) if args.quick else (8, 64)
    results = []
    print(f"{'net':>8} {'prec':>5} {'samples/s':>10} {'env s':>7} {'policy s':>9} {'update s':>9} "
          f"{'MFLOP/sample':>13} {'of bf16 ceiling':>16}")
    for preset in ("compact", "thesis"):
        for precision in ("fp32", "bf16"):
            r = run(preset, precision, args.iterations, num_envs, rollout)
            r["fraction_of_bf16_ceiling"] = r["achieved_flops"] / ceiling
            results.append(r)
            print(f"{preset:>8} {precision:>5} {r['agent_samples_per_s']:>10,.0f} {r['env_s']:>7.2f} "
                  f"{r['policy_s']:>9.2f} {r['update_s']:>9.2f} {r['iteration_flops_per_sample'] / 1e6:>13.1f} "
                  f"{r['fraction_of_bf16_ceiling']:>16.3f}")
    best = {p: max(r["agent_samples_per_s"] for r in results if r["net"] == p) for p in ("compact", "thesis")}
    print(f"compact / thesis samples/s: {best['compact'] / best['thesis']:.1f}x; "
          f"thesis best {best['thesis']:,.0f} samples/s (prototype: 97 fp32, 213 compile+bf16)")
    report = {"benchmark": "train_throughput", "bf16_ceiling_flops": ceiling, "results": results,
              "machine": machine_info(torch=torch.__version__)}
    write_report(report, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
