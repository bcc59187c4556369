"""The CPU budget of hrlctf.nodes.cpu_quota: a busy child in the group gets about its share of one CPU and is
throttled; the group is removed at the end, and bad shares are refused. Needs root and a cgroup CPU controller
(skips otherwise)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hrlctf.nodes.cpu_quota import CpuQuota, CpuQuotaError, cpu_root

pytestmark = pytest.mark.skipif(isinstance(cpu_root(), str), reason=f"no CPU quota here: {cpu_root()}")

BUSY = """
import time
end = time.monotonic() + 2.0
while time.monotonic() < end:
    pass
"""


def test_a_busy_process_gets_its_share_of_one_cpu_and_the_group_goes():
    q = CpuQuota("hrltest", 0.2)
    try:
        child = subprocess.Popen([sys.executable, "-c", BUSY], preexec_fn=q.enter())
        _, status, usage = os.wait4(child.pid, 0)
        child.returncode = os.waitstatus_to_exitcode(status)
        cpu = usage.ru_utime + usage.ru_stime
        # 2 s of wall clock at 0.2 of a CPU: 0.4 s, give or take the start (imports run under the quota too) and
        # the 0.1 s periods at either end
        assert 0.25 <= cpu <= 0.6, cpu
        st = q.stats()
        assert st["nr_throttled"] >= 10 and st["nr_periods"] >= 15, st
    finally:
        q.close()
    assert not q.path.exists()
    q.close()  # twice is fine


def test_bad_quotas_are_refused_naming_the_setting():
    with pytest.raises(CpuQuotaError, match=r"share = 0 is not allowed; expected a share of one CPU in \(0, 64\]"):
        CpuQuota("hrltest", 0)
    with pytest.raises(CpuQuotaError, match="name 'Bad Name' is not allowed"):
        CpuQuota("Bad Name", 0.5)
