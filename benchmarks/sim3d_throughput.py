"""Real-time factor of the MuJoCo 3D simulation with its controllers, emulator and planner running.

Scenarios (astar vs patrol, full matches capped at ``--decisions`` decisions, on ``--seeds`` seeds):

* ``4v4_ground``: the ``thesis`` preset (4 rovers per team);
* ``4ugv_2uav``: the ``scouts`` preset (4 rovers + 2 quadrotors per team);

each without rendering, and with the overhead camera rendered at ``--render-fps`` frames per simulated
second (a real-time video at that frame rate) at ``--size`` pixels (on fewer decisions: rendering is
software OpenGL on a CPU machine). Also: the physics alone (``mj_step`` with zero commands) and the time
per rendered frame. The real-time factor is simulated seconds per wall-clock second; the CPU-time figure
(seconds of this process's CPU) is also given because the machine may be shared.

Prints and writes JSON (default ``benchmarks/results/sim3d_throughput.json``).
Run: ``python benchmarks/sim3d_throughput.py [--decisions 40] [--seeds 2] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from _common import machine_info, write_report  # noqa: E402
from hrlctf.game.config import preset  # noqa: E402
from hrlctf.sim3d.config import SimConfig  # noqa: E402
from hrlctf.sim3d.match import Sim3DMatch  # noqa: E402
from hrlctf.sim3d.render import Camera, check_rendering  # noqa: E402

SCENARIOS = {"4v4_ground": "thesis", "4ugv_2uav": "scouts"}


def _cfg(name: str, decisions: int):
    c = preset(name)
    return c.replace(max_steps=decisions, map=replace(c.map, bank_size=16))


def _match(cfg, seed: int, sim: SimConfig, render: tuple[int, float] | None) -> dict:
    size = render[0] if render else 0
    m = Sim3DMatch(cfg, "astar", "patrol", seed=seed, sim=sim, offscreen=(max(1280, size), max(1280, size)))
    cam = Camera(m.world, "overhead", size, size) if render else None
    frames = 0

    def frame() -> None:
        nonlocal frames
        cam.render()
        frames += 1

    every = max(1, round(1.0 / (render[1] * sim.physics_dt))) if render else 0
    w0, c0 = time.perf_counter(), time.process_time()
    m.start()
    while not m.advance(until_decision=True, frame_every=every, on_frame=frame if render else None):
        m.decide()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    if cam is not None:
        cam.close()
    out = m.outcome(wall)
    return {"seed": seed, "sim_s": out.sim_time, "wall_s": wall, "cpu_s": cpu, "decisions": out.decisions,
            "frames": frames, "reason": out.reason}


def _summary(runs: list[dict]) -> dict:
    sim = sum(r["sim_s"] for r in runs)
    wall = sum(r["wall_s"] for r in runs)
    cpu = sum(r["cpu_s"] for r in runs)
    frames = sum(r["frames"] for r in runs)
    return {"runs": runs, "sim_s": sim, "wall_s": wall, "cpu_s": cpu, "rtf_wall": sim / wall, "rtf_cpu": sim / cpu,
            "decisions_per_s": sum(r["decisions"] for r in runs) / wall, "frames": frames}


def _physics_only(cfg, sim: SimConfig, steps: int = 4000) -> float:
    m = Sim3DMatch(cfg, "stay", "stay", seed=0, sim=sim)
    t0 = time.process_time()
    m.world.step(steps)
    return steps * sim.physics_dt / (time.process_time() - t0)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write its JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--decisions", type=int, default=40, help="decision cap of a match without rendering")
    ap.add_argument("--render-decisions", type=int, default=8, help="decision cap of a rendered match")
    ap.add_argument("--seeds", type=int, default=2, help="matches per scenario")
    ap.add_argument("--render-fps", type=float, default=30.0, help="frames per simulated second when rendering")
    ap.add_argument("--size", type=int, default=480, help="rendered frame size (pixels, square)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "sim3d_throughput.json"))
    args = ap.parse_args(argv)
    sim = SimConfig()
    backend = check_rendering()
    report: dict = {"benchmark": "sim3d_throughput", "gl_backend": backend, "physics_dt": sim.physics_dt,
                    "rates_hz": {"ground": sim.ground_rate_hz, "uav_attitude": sim.uav_rate_hz,
                                 "uav_position": sim.uav_position_rate_hz, "gps": sim.gps_rate_hz,
                                 "planner": sim.planner_rate_hz},
                    "render": {"fps_sim": args.render_fps, "size": args.size}}
    _match(_cfg("scouts", 2), 0, sim, None)  # warm-up: numba kernels, opponents' caches
    for label, name in SCENARIOS.items():
        cfg = _cfg(name, args.decisions)
        s = _summary([_match(cfg, seed, sim, None) for seed in range(args.seeds)])
        report[f"{label}_no_render"] = s
        print(f"{label:11s} no rendering: {s['sim_s']:7.1f} sim s in {s['wall_s']:6.2f} s wall -> real-time factor "
              f"{s['rtf_wall']:6.1f}x ({s['rtf_cpu']:.1f}x per CPU second), {s['decisions_per_s']:.1f} decisions/s")
        cfg_r = _cfg(name, args.render_decisions)
        s = _summary([_match(cfg_r, 0, sim, (args.size, args.render_fps))])
        s["ms_per_frame"] = 1e3 * s["wall_s"] / max(1, s["frames"])
        report[f"{label}_render"] = s
        print(f"{label:11s} rendering {args.size}px at {args.render_fps:g} frames/sim s: real-time factor "
              f"{s['rtf_wall']:6.1f}x ({s['frames']} frames, {s['ms_per_frame']:.1f} ms of wall time per frame "
              "including the simulation)")
        rtf = _physics_only(_cfg(name, 10), sim)
        report[f"{label}_physics_only_rtf_cpu"] = rtf
        print(f"{label:11s} physics alone (mj_step): real-time factor {rtf:.1f}x per CPU second")
    report["machine"] = machine_info(load_average=os.getloadavg())
    write_report(report, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
