"""Policy-network throughput of the ``compact`` and ``thesis`` presets on 36 x 39 x 39 uint8 observations.

For each preset: parameters, forward FLOPs per sample, and samples/s for
``fwd64`` / ``fwd1024`` (inference forward at batch 64 / 1024) and ``train256`` (forward + backward + Adam step
on a minibatch of 256), in each mode:

* ``fp32``           -- eager, float32;
* ``bf16``           -- eager under ``torch.autocast("cpu", dtype=torch.bfloat16)``;
* ``compile-fp32``   -- ``torch.compile``, float32;
* ``compile-bf16``   -- ``torch.compile`` under bf16 autocast.

Compile time (all graphs of a preset and mode, first calls) is reported separately; a failing compile is
reported and skipped. Achieved FLOP/s (training counts 3x the forward FLOPs) are compared with this CPU's
measured matmul ceilings (square fp32 and bf16 matmuls, 4096^2 by default, best of the start and the end of the
run). The machine is shared and is at times slowed down several-fold from outside, so each figure is the best of
several short bursts taken round-robin over all modes, presets and metrics (spread over the whole run; a matmul
probe also waits out slow phases before each burst); medians and all bursts are in the JSON. Compare ratios
from one run. Uses 2 threads (``torch.set_num_threads(2)``).

Compile times are cold (inductor's and AOTAutograd's on-disk caches are off unless ``--compile-cache``).

Run: ``python benchmarks/network_throughput.py [--quick] [--compile/--no-compile] [--compile-cache] [--out FILE]``
(``--quick``: short bursts, 2048^2 ceilings, no compile unless ``--compile``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F

from _common import cpu_features, matmul_rate
from hrlctf.rl.networks import ActorCritic, NetConfig, build_network, param_count

OBS_SHAPE = (36, 39, 39)
N_ACTIONS = 5
PRESETS = ("compact", "thesis")
METRICS = {"fwd64": 64, "fwd1024": 1024, "train256": 256}
MODES = {"fp32": (False, False), "bf16": (False, True), "compile-fp32": (True, False), "compile-bf16": (True, True)}


def _make_runner(net: ActorCritic, model: Callable, metric: str, bf16: bool) -> Callable[[], None]:
    """One call of ``metric`` (a forward pass, or one training step) on fixed random data."""
    batch = METRICS[metric]
    g = torch.Generator().manual_seed(1)
    obs = torch.randint(0, 2, (batch, *OBS_SHAPE), generator=g, dtype=torch.uint8)
    if metric.startswith("fwd"):

        def fwd() -> None:
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                model(obs)

        return fwd
    act = torch.randint(0, N_ACTIONS, (batch,), generator=g)
    ret = torch.randn(batch, generator=g)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4, eps=1e-5)

    def train() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            logits, value = model(obs)
        loss = F.cross_entropy(logits, act) + 0.5 * (value - ret).square().mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return train


class Contention:
    """Waits out phases when this shared machine is slowed down from outside.

    Before each burst a 30 ms fp32 matmul probe runs; while it reaches under ``threshold`` of the best probe
    rate seen so far, it sleeps and re-probes (at most ``max_wait_s`` per burst). ``waited_s`` is reported.
    """

    def __init__(self, threshold: float = 0.6, max_wait_s: float = 5.0) -> None:
        self.threshold, self.max_wait_s = threshold, max_wait_s
        self.a, self.b = torch.randn(384, 384), torch.randn(384, 384)
        self.best = 0.0
        self.waited_s = 0.0
        self.slow_bursts = 0

    def probe(self) -> float:
        reps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < 0.03:
            torch.mm(self.a, self.b)
            reps += 1
        rate = reps / (time.perf_counter() - t0)
        self.best = max(self.best, rate)
        return rate

    def wait(self) -> None:
        """Return once the probe runs at near its best rate (or after ``max_wait_s``)."""
        t0 = time.perf_counter()
        while self.probe() < self.threshold * self.best:
            if time.perf_counter() - t0 > self.max_wait_s:
                self.slow_bursts += 1
                break
            time.sleep(0.5)
        self.waited_s += time.perf_counter() - t0


def _burst(fn: Callable[[], None], batch: int, seconds: float) -> float:
    calls, t0 = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return batch * calls / dt


def prepare_mode(mode: str) -> tuple[dict, dict[tuple[str, str], Callable[[], None]]]:
    """Fresh networks of both presets for ``mode``, compiled when it says so, and their warmed-up runners."""
    compiled, bf16 = MODES[mode]
    info: dict = {}
    runners: dict[tuple[str, str], Callable[[], None]] = {}
    for preset in PRESETS:
        torch.manual_seed(0)
        net = build_network(NetConfig(preset=preset), OBS_SHAPE, N_ACTIONS)
        res: dict = {"compile_s": None, "error": None}
        info[preset] = res
        model = torch.compile(net, dynamic=False) if compiled else net
        t0 = time.perf_counter()
        try:
            for metric in METRICS:
                fn = _make_runner(net, model, metric, bf16)
                fn()  # compiles (compiled modes) and warms up
                fn()
                runners[preset, metric] = fn
        except Exception as e:  # a failing torch.compile must not end the benchmark
            res["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:300] if str(e) else ''}"
            print(f"  {mode} {preset}: FAILED ({res['error']}); skipped", flush=True)
            for metric in METRICS:
                runners.pop((preset, metric), None)
            continue
        if compiled:
            res["compile_s"] = time.perf_counter() - t0
    return info, runners


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the table and write its JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="0.25 s bursts x 2 rounds (not 0.5 s x 4), 2048^2 ceilings, no compile"
    )
    ap.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="include the torch.compile modes (default: yes, except with --quick)",
    )
    ap.add_argument(
        "--compile-cache",
        action="store_true",
        help="let torch.compile reuse its on-disk caches (compile times then are not cold)",
    )
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "network_throughput.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(2)
    seconds, rounds, n_ceil = (0.25, 2, 2048) if args.quick else (0.5, 4, 4096)
    do_compile = (not args.quick) if args.compile is None else args.compile
    t_start = time.perf_counter()

    feats = cpu_features()
    fp32_peak = matmul_rate(n_ceil, torch.float32, 1.0, tries=1)
    bf16_peak = matmul_rate(n_ceil, torch.bfloat16, 1.0, tries=1)
    print(f"CPU: {feats}; threads {torch.get_num_threads()}")
    print(f"matmul {n_ceil}^2 ceilings: fp32 {fp32_peak / 1e9:,.0f} GFLOP/s, bf16 {bf16_peak / 1e9:,.0f} GFLOP/s")

    nets = {p: build_network(NetConfig(preset=p), OBS_SHAPE, N_ACTIONS) for p in PRESETS}
    info = {
        p: {"params": param_count(n), "flops_per_sample": n.flops_per_sample(), "attention_hw": n.attention_hw}
        for p, n in nets.items()
    }
    for p, d in info.items():
        print(
            f"{p:>8}: {d['params']:,} parameters, {d['flops_per_sample'] / 1e6:.2f} MFLOP forward per sample, "
            f"attention at {d['attention_hw'][0]}x{d['attention_hw'][1]}"
        )

    modes = [m for m in MODES if do_compile or not MODES[m][0]]
    if do_compile and not args.compile_cache:  # report cold compile times: no on-disk graph caches
        from torch._functorch import config as functorch_config
        from torch._inductor import config as inductor_config

        inductor_config.fx_graph_cache = False
        functorch_config.enable_autograd_cache = False
    # every compiled module adds graphs for 2 batch sizes x grad modes to the same forward's dynamo cache
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 64)
    results: dict = {}
    runners: dict[tuple[str, str, str], Callable[[], None]] = {}
    for mode in modes:
        print(f"preparing {mode} ...", flush=True)
        results[mode], mode_runners = prepare_mode(mode)
        runners.update({(mode, p, m): fn for (p, m), fn in mode_runners.items()})
    # bursts round-robin over every mode, preset and metric, so each figure's bursts spread over the whole run
    quiet = Contention()
    for _ in range(10):
        quiet.probe()
    samples: dict[tuple[str, str, str], list[float]] = {k: [] for k in runners}
    for r in range(rounds):
        print(f"round {r + 1}/{rounds} ...", flush=True)
        for (mode, p, m), fn in runners.items():
            quiet.wait()
            samples[mode, p, m].append(_burst(fn, METRICS[m], seconds))
    for (mode, p, m), v in samples.items():
        results[mode][p][m] = {"best": max(v), "median": statistics.median(v), "all": v}
    fp32_peak = max(fp32_peak, matmul_rate(n_ceil, torch.float32, 1.0, tries=1))
    bf16_peak = max(bf16_peak, matmul_rate(n_ceil, torch.bfloat16, 1.0, tries=1))
    print(
        f"matmul {n_ceil}^2 ceilings (best of start and end): fp32 {fp32_peak / 1e9:,.0f} GFLOP/s, "
        f"bf16 {bf16_peak / 1e9:,.0f} GFLOP/s"
    )

    head = (
        f"{'mode':>13} {'preset':>8} {'fwd B=64':>9} {'fwd B=1024':>10} {'train mb=256':>12} "
        f"{'train GFLOP/s':>13} {'/fp32 peak':>10} {'/bf16 peak':>10} {'compile s':>9}"
    )
    print("\nsamples/s (best of the bursts)")
    print(head)
    for mode in modes:
        for p in PRESETS:
            r = results[mode][p]
            if "train256" not in r:
                print(f"{mode:>13} {p:>8}   failed: {r['error']}")
                continue
            tr = r["train256"]["best"] * 3 * info[p]["flops_per_sample"]
            r["train_flops_per_s"] = tr
            r["train_frac_fp32_peak"] = tr / fp32_peak
            r["train_frac_bf16_peak"] = tr / bf16_peak
            for m in ("fwd64", "fwd1024"):
                r[m]["flops_per_s"] = r[m]["best"] * info[p]["flops_per_sample"]
            cs = f"{r['compile_s']:.1f}" if r["compile_s"] is not None else "-"
            print(
                f"{mode:>13} {p:>8} {r['fwd64']['best']:>9,.0f} {r['fwd1024']['best']:>10,.0f} "
                f"{r['train256']['best']:>12,.0f} {tr / 1e9:>13.1f} {tr / fp32_peak:>10.3f} "
                f"{tr / bf16_peak:>10.3f} {cs:>9}"
            )

    print("\ncompact / thesis samples/s")
    print(f"{'mode':>13} {'fwd B=64':>9} {'fwd B=1024':>10} {'train mb=256':>12}")
    ratios: dict = {}
    for mode in modes:
        rc, rt = results[mode]["compact"], results[mode]["thesis"]
        if not all(m in rc and m in rt for m in METRICS):
            continue
        ratios[mode] = {m: rc[m]["best"] / rt[m]["best"] for m in METRICS}
        print(
            f"{mode:>13} " + " ".join(f"{ratios[mode][m]:>{w}.2f}" for m, w in zip(METRICS, (9, 10, 12), strict=True))
        )
    print("\nspeed-up over fp32 eager (train mb=256)")
    for p in PRESETS:
        base = results["fp32"][p]["train256"]["best"]
        line = ", ".join(
            f"{m} x{results[m][p]['train256']['best'] / base:.2f}" for m in modes[1:] if "train256" in results[m][p]
        )
        print(f"{p:>8}: {line}")

    elapsed = time.perf_counter() - t_start
    report = {
        "benchmark": "network_throughput",
        "obs_shape": list(OBS_SHAPE),
        "n_actions": N_ACTIONS,
        "threads": torch.get_num_threads(),
        "seconds_per_burst": seconds,
        "rounds": rounds,
        "statistic": "best of the bursts (median and all bursts alongside)",
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            "python": sys.version.split()[0],
            "torch": torch.__version__,
            "cpu_features": feats,
        },
        "ceilings_flops_per_s": {"matmul_n": n_ceil, "fp32": fp32_peak, "bf16": bf16_peak},
        "networks": info,
        "results": results,
        "compact_over_thesis": ratios,
        "contention": {"waited_s": quiet.waited_s, "bursts_run_while_slow": quiet.slow_bursts},
        "elapsed_s": elapsed,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"\nwaited {quiet.waited_s:.0f} s for outside load to pass ({quiet.slow_bursts} bursts ran while slow)")
    print(f"wrote {out} ({elapsed:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
