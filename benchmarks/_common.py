"""Shared bits of the benchmark scripts: the machine description and the JSON report writer."""

from __future__ import annotations

import json
import os
import platform
import sys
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
