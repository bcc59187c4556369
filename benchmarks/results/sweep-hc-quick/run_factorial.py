"""The c_max x c_delta factorial of the confidence HC at the quick scale (issue 20 item 1), over the quick library."""
import csv
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hrlctf.experiments.reproduce import scale_config, source_config
from hrlctf.experiments.sweep import DEFAULT_GRIDS, sweep


def main():
    lib, out, steps = Path(sys.argv[1]), Path(sys.argv[2]), int(float(sys.argv[3]))
    cfg = scale_config("quick")
    base = replace(source_config(cfg, "confidence", lib, 0), total_steps=steps)
    t0 = time.time()
    res = sweep(base, DEFAULT_GRIDS["hc"], out, window=64, target=0.3, workers=2)
    print(f"factorial: {(time.time() - t0) / 60:.1f} min")
    for r in res:
        rows = list(csv.DictReader(open(out / r["run"] / "progress.csv")))
        seg = np.array([float(x["hc_segment_length"]) for x in rows])
        n = max(1, len(seg) // 10)
        print(r["combo"], f"win {r['win_rate']:.3f} eps {r['episodes']} to0.3 {r['episodes_to_target']} "
              f"segment first10% {np.nanmean(seg[:n]):.1f} last10% {np.nanmean(seg[-n:]):.1f} min {r['minutes']:.1f}")


if __name__ == "__main__":
    main()
