"""``keep_freed_memory``: glibc keeps what torch frees for reuse; ``HRLCTF_MALLOC=system`` leaves the allocator."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

pytest.importorskip("torch")

PROBE = ("from hrlctf.rl.device import keep_freed_memory as k; a = k(); b = k(); "
         "import hrlctf.rl.device as d; print(a, b, d._KEPT)")


def _probe(**env: str) -> str:
    out = subprocess.run([sys.executable, "-c", PROBE], env={**os.environ, **env}, capture_output=True, text=True,
                         timeout=120, check=True)
    return out.stdout.strip()


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_the_settings_take_once_and_the_opt_out_leaves_the_allocator():
    assert _probe(HRLCTF_MALLOC="") == "True True True"
    assert _probe(HRLCTF_MALLOC="system") == "False False False"
