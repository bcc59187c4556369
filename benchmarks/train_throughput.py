"""Agent-samples/s of a full PPO iteration (rollout + update) for both network presets, against this machine's
real ceiling, with the iteration's split.

The ceiling is measured in the same run, at its start and at its end: fp32 and bf16 matrix products of several
sizes, best of a few bursts each (``_common.machine_ceiling``); the ceiling is the fastest rate measured, whichever
precision gave it. Each PPO iteration runs the ``thesis`` training preset's shapes (the thesis game, agent-mode
36 x 39 x 39 observations, 4 stacked frames, 16 games x 64 steps x 4 agents, 2 epochs of minibatch 256; the KL
early stop off, so every iteration does its full epochs) for the ``compact`` and ``thesis`` networks, in fp32
and under bf16 autocast, after one warm-up iteration. It reports agent samples/s; the seconds in the env, in the
rollout's policy forward passes, and in the update's loss forward, backward and optimiser; the analytic FLOPs per
agent sample of an iteration (rollout forward + epochs x (forward + backward = 3 forwards); checked against
torch's counter in the tests); the achieved FLOP/s; its ratio to the ceiling; and the samples/s that half the
ceiling would take (issue 21's bar).

Prints and writes ``benchmarks/results/train_throughput.json``. Run:
``python benchmarks/train_throughput.py [--iterations N] [--quick] [--threads N] [--nets compact,thesis]``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import torch

from _common import machine_ceiling, machine_info, thesis_shapes_config, write_report
from hrlctf.rl.trainer import Trainer

PARTS = ("env", "rollout_forward", "update_forward", "update_backward", "update_optimizer", "other")


def run(preset: str, precision: str, iterations: int, num_envs: int | None, rollout: int | None) -> dict:
    """Time ``iterations`` PPO iterations (after one warm-up) for one network preset and precision."""
    cfg = thesis_shapes_config(preset, precision, num_envs, rollout)
    ppo = cfg.ppo
    tr = Trainer(cfg, None)
    tr.collect()
    tr.update()
    split = dict.fromkeys(PARTS, 0.0)
    wall = 0.0
    for _ in range(iterations):
        t0 = time.perf_counter()
        roll = tr.collect()
        upd = tr.update()
        dt = time.perf_counter() - t0
        wall += dt
        parts = {"env": roll["time_env_s"], "rollout_forward": roll["time_policy_s"],
                 "update_forward": upd["time_update_forward_s"], "update_backward": upd["time_update_backward_s"],
                 "update_optimizer": upd["time_update_optimizer_s"]}
        parts["other"] = dt - sum(parts.values())
        for k, v in parts.items():
            split[k] += v
    per_iter = ppo.num_envs * ppo.rollout_steps * tr.n_agents
    rate = iterations * per_iter / wall
    fwd = tr.net.flops_per_sample()
    per_sample = fwd * (1 + 3 * ppo.epochs)
    return {"net": preset, "precision": precision, "agent_samples_per_s": rate, "seconds": wall,
            "split_s": split, "forward_flops_per_sample": fwd, "iteration_flops_per_sample": per_sample,
            "achieved_flops": rate * per_sample, "samples_per_iteration": per_iter, "iterations": iterations,
            "epochs": ppo.epochs, "minibatch": ppo.minibatch}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write its JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="4 games x 16 steps per iteration, short ceiling bursts")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--nets", default="compact,thesis")
    ap.add_argument("--precisions", default="fp32,bf16")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "train_throughput.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    sizes, burst = ((512, 1024), 0.2) if args.quick else ((1024, 2048, 4096), 0.5)
    start = machine_ceiling(sizes, burst)
    print(f"matmul at the start: fp32 {start['fp32'] / 1e9:,.0f} GFLOP/s, bf16 {start['bf16'] / 1e9:,.0f} GFLOP/s "
          f"(sizes {', '.join(map(str, sizes))}; {args.threads} threads; CPU {start['cpu']})")
    num_envs, rollout = (4, 16) if args.quick else (None, None)
    results = [run(net, prec, args.iterations, num_envs, rollout)
               for net in args.nets.split(",") for prec in args.precisions.split(",")]
    end = machine_ceiling(sizes, burst)
    fp32, bf16 = max(start["fp32"], end["fp32"]), max(start["bf16"], end["bf16"])
    ceiling = max(fp32, bf16)
    which = "fp32" if fp32 >= bf16 else "bf16"
    print(f"matmul at the end:   fp32 {end['fp32'] / 1e9:,.0f} GFLOP/s, bf16 {end['bf16'] / 1e9:,.0f} GFLOP/s")
    print(f"ceiling: {ceiling / 1e9:,.0f} GFLOP/s ({which}, the fastest rate measured)\n")
    print(f"{'net':>8} {'prec':>5} {'samples/s':>10} " + " ".join(f"{p.replace('_', ' '):>16}" for p in PARTS)
          + f" {'MFLOP/sample':>13} {'GFLOP/s':>8} {'÷ ceiling':>9} {'0.5 needs':>10}")
    for r in results:
        r["fraction_of_ceiling"] = r["achieved_flops"] / ceiling
        r["samples_per_s_at_half_ceiling"] = 0.5 * ceiling / r["iteration_flops_per_sample"]
        shares = " ".join(f"{r['split_s'][p]:>9.2f} s {r['split_s'][p] / r['seconds']:>4.0%}" for p in PARTS)
        print(f"{r['net']:>8} {r['precision']:>5} {r['agent_samples_per_s']:>10,.0f} {shares} "
              f"{r['iteration_flops_per_sample'] / 1e6:>13.1f} {r['achieved_flops'] / 1e9:>8.1f} "
              f"{r['fraction_of_ceiling']:>9.3f} {r['samples_per_s_at_half_ceiling']:>10,.0f}")
    report = {"benchmark": "train_throughput", "ceiling_flops": ceiling, "ceiling_precision": which,
              "matmul_start": start, "matmul_end": end, "threads": args.threads, "results": results,
              "machine": machine_info(torch=torch.__version__)}
    write_report(report, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
