"""Environment throughput on the ``thesis`` preset (4v4 ground units, 20x20).

Prints and writes to JSON (default ``benchmarks/results/env_throughput.json``):

* batched engine, all 8 units' actions given by the caller, for N in {1, 64, 1024, 8192}:
  ``rules``  — rules only (moves, combat, capture, rewards, autoreset), no observation;
  ``obs``    — plus the controlled team's (blue's) team observation (9 x 20 x 20 uint8);
  ``vector`` — the native :class:`CTFVectorEnv` (blue acts, red = ``stay`` heuristic), with obs;
* the single Gymnasium env (unwrapped, N=1) with random actions against ``stay``.

env-steps/s counts game steps; agent-steps/s multiplies by the 4 controlled agents. Run:
``python benchmarks/env_throughput.py [--quick] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from _common import machine_info, write_report
from hrlctf.envs.vector import CTFVectorEnv
from hrlctf.game.config import preset
from hrlctf.game.engine import Engine
from hrlctf.game.observe import Observer
from hrlctf.game.state import StepResult

AGENTS = 4


def _engine_rate(eng: Engine, n: int, with_obs: bool, seconds: float) -> float:
    s = eng.new_state(n, seeds=0)
    ob = Observer(s, 0, parallel=n >= 1024)
    ob.observe(s)
    acts = np.random.default_rng(0).integers(0, 5, (64, n, 8)).astype(np.int8)
    out = StepResult.empty(n, 8)
    done = np.zeros(n, np.bool_)
    for k in range(3):  # compile and warm up
        eng.step(s, acts[k], out, validate=False)
        ob.observe(s, done)
    steps, t0 = 0, time.perf_counter()
    while True:
        for k in range(16):
            r = eng.step(s, acts[(steps + k) % 64], out, validate=False)
            d = r.terminated | r.truncated
            if d.any():
                eng.reset(s, d)
            if with_obs:
                ob.observe(s, d)
        steps += 16
        dt = time.perf_counter() - t0
        if dt > seconds:
            return n * steps / dt


def _vector_rate(n: int, seconds: float) -> float:
    env = CTFVectorEnv("thesis", num_envs=n, opponent="stay", seed=0)
    env.reset(seed=0)
    acts = np.random.default_rng(0).integers(0, 5, (64, n, AGENTS)).astype(np.int8)
    for k in range(3):
        env.step(acts[k])
    steps, t0 = 0, time.perf_counter()
    while True:
        for k in range(16):
            env.step(acts[(steps + k) % 64])
        steps += 16
        dt = time.perf_counter() - t0
        if dt > seconds:
            return n * steps / dt


def _gym_rate(seconds: float, opponent: str) -> float:
    import gymnasium as gym

    import hrlctf.envs.gym_env  # noqa: F401  (registers the env ids)

    env = gym.make("hrlctf/CTF-v0", preset="thesis", opponent=opponent).unwrapped
    env.reset(seed=0)
    acts = np.random.default_rng(0).integers(0, 5, (256, AGENTS))
    steps, t0 = 0, time.perf_counter()
    while True:
        for k in range(256):
            _, _, term, trunc, _ = env.step(acts[k])
            if term or trunc:
                env.reset()
        steps += 256
        dt = time.perf_counter() - t0
        if dt > seconds:
            return steps / dt


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write its JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="0.3 s per figure instead of 2 s")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "env_throughput.json"))
    args = ap.parse_args(argv)
    sec = 0.3 if args.quick else 2.0
    eng = Engine(preset("thesis"))
    rows = []
    print(f"{'N':>6} {'rules env-steps/s':>18} {'obs env-steps/s':>16} {'obs agent-steps/s':>18} "
          f"{'vector env-steps/s':>19} {'obs/rules':>9}")
    for n in (1, 64, 1024, 8192):
        rules = _engine_rate(eng, n, False, sec)
        obs = _engine_rate(eng, n, True, sec)
        vec = _vector_rate(n, sec)
        rows.append({"n": n, "rules": rules, "obs": obs, "obs_agent_steps": obs * AGENTS, "vector": vec,
                     "obs_over_rules": obs / rules})
        print(f"{n:>6} {rules:>18,.0f} {obs:>16,.0f} {obs * AGENTS:>18,.0f} {vec:>19,.0f} {obs / rules:>9.2f}")
    gym_stay = _gym_rate(sec, "stay")
    gym_random = _gym_rate(sec, "random")
    print(f"gymnasium single env (unwrapped, random actions): {gym_stay:,.0f} env-steps/s vs stay, "
          f"{gym_random:,.0f} vs random")
    best = max(rows, key=lambda r: r["obs"])
    targets = {
        "obs >= 1,000,000": best["obs"] >= 1e6,
        "rules >= 3,000,000": max(r["rules"] for r in rows) >= 3e6,
        "gym >= 50,000": gym_stay >= 5e4,
    }
    for k, v in targets.items():
        print(f"target {k}: {'met' if v else 'NOT met'}")
    report = {
        "benchmark": "env_throughput",
        "preset": "thesis",
        "seconds_per_figure": sec,
        "machine": machine_info(),
        "batched": rows,
        "gym_single_env": {"vs_stay": gym_stay, "vs_random": gym_random},
        "targets_met": targets,
    }
    write_report(report, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
