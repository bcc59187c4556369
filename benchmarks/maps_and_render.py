"""Map bank generation, cache load, and frame rendering speed.

Prints and writes to JSON (default ``benchmarks/results/maps_and_render.json``):

* building a bank of 2000 random fair 20x20 maps (no cache, numba already compiled), both symmetries;
* loading the same bank from the on-disk cache;
* ``render_frame`` on the ``thesis`` and ``scouts`` presets at 24 px per cell, with and without the
  team-observation panel (the old simulation: ~45 ms per frame).

Run: ``python benchmarks/maps_and_render.py [--out FILE]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from _common import machine_info, write_report
from hrlctf.game.config import MapConfig, preset
from hrlctf.game.engine import Engine
from hrlctf.game.maps import generate_bank, load_bank
from hrlctf.game.render import render_frame


def _best(fn, reps: int) -> float:
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and write its JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "maps_and_render.json"))
    args = ap.parse_args(argv)
    report: dict = {"benchmark": "maps_and_render"}
    generate_bank(MapConfig(bank_size=4))  # compile
    for sym in ("rotate", "mirror"):
        cfg = MapConfig(bank_size=2000, symmetry=sym, bank_seed=1)
        t = _best(lambda cfg=cfg: generate_bank(cfg), 3)
        report[f"generate_2000_{sym}_s"] = t
        print(f"generate 2000 maps ({sym}): {t:.3f} s ({2000 / t:,.0f} maps/s)")
    with tempfile.TemporaryDirectory() as d:
        cfg = MapConfig(bank_size=2000, cache_dir=d)
        load_bank(cfg)
        t = _best(lambda: load_bank(cfg), 5)
        report["cache_load_2000_s"] = t
        print(f"load 2000 maps from the disk cache: {t * 1e3:.1f} ms")
    for name in ("thesis", "scouts"):
        gcfg = preset(name).replace(map=replace(preset(name).map, bank_size=16))
        eng = Engine(gcfg)
        s = eng.new_state(1, seeds=0)
        rng = np.random.default_rng(0)
        for _ in range(5):
            eng.step(s, rng.integers(0, 5, (1, s.layout.n_units)))
        for team, label in ((None, "map"), (0, "map+obs")):
            render_frame(s, 0, team=team, cfg=gcfg)
            t = _best(lambda team=team, gcfg=gcfg, s=s: render_frame(s, 0, team=team, cfg=gcfg), 50)
            report[f"render_{name}_{label}_ms"] = t * 1e3
            print(f"render_frame {name} {label}: {t * 1e3:.2f} ms ({45 / (t * 1e3):.0f}x faster than ~45 ms)")
    report["machine"] = machine_info()
    write_report(report, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
