"""``precision = "auto"``: bf16 only where a measurement finds it clearly faster, cached per machine.

The measurement is replaced by a recorder (slow or fast bf16 on a CPU claiming ``avx512_bf16``) except in the
last tests, which run the real one once.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from hrlctf.rl import device as dev  # noqa: E402
from hrlctf.rl.device import BF16_MIN_SPEEDUP, auto_precision, device_key, precision_cache_path, use_bf16  # noqa: E402

CPU = torch.device("cpu")
EPYC = "processor\t: 0\nmodel name\t: AMD EPYC 9999 Test\nflags\t\t: fpu sse2 avx512f avx512_bf16\n"
PLAIN = "processor\t: 0\nmodel name\t: Old CPU\nflags\t\t: fpu sse2 avx2\n"


class Measure:
    """A stand-in for :func:`measure_bf16_speed` that reports ``rates`` and counts its calls."""

    def __init__(self, fp32: float, bf16: float) -> None:
        self.rates, self.calls = (fp32, bf16), 0

    def __call__(self, device: torch.device) -> tuple[float, float]:
        self.calls += 1
        return self.rates


@pytest.fixture
def machine(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A CPU that claims avx512_bf16 and a private cache folder; returns a function installing a measurement."""
    monkeypatch.setenv("HRLCTF_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(dev, "_cpuinfo", lambda: EPYC)

    def install(fp32: float, bf16: float) -> Measure:
        m = Measure(fp32, bf16)
        monkeypatch.setattr(dev, "measure_bf16_speed", m)
        return m

    return install


def test_slow_bf16_on_a_cpu_claiming_avx512_bf16_gives_fp32(machine) -> None:
    m = machine(158.0, 0.26)  # the EPYC: bf16 ~600x slower than fp32
    assert use_bf16("auto", CPU) is False
    assert m.calls == 1
    cached = json.loads(precision_cache_path().read_text())
    entry = cached[device_key(CPU)]
    assert entry["bf16"] is False and entry["fp32_steps_per_s"] == 158.0 and entry["bf16_steps_per_s"] == 0.26


@pytest.mark.parametrize(("bf16_rate", "chosen"), [(300.0, True), (100.0 * BF16_MIN_SPEEDUP, True),
                                                   (129.0, False), (100.0, False)])
def test_bf16_only_when_clearly_faster(machine, bf16_rate: float, chosen: bool) -> None:
    machine(100.0, bf16_rate)
    assert use_bf16("auto", CPU) is chosen


def test_the_cache_is_reused_without_measuring_again(machine) -> None:
    m = machine(100.0, 300.0)
    assert use_bf16("auto", CPU) is True
    assert use_bf16("auto", CPU) is True and auto_precision(CPU)["bf16"] is True
    assert m.calls == 1
    m.rates = (300.0, 100.0)  # what a new measurement would say: never asked
    assert use_bf16("auto", CPU) is True and m.calls == 1


def test_the_cache_key_is_the_device_name_and_the_torch_version(machine, monkeypatch) -> None:
    m = machine(100.0, 300.0)
    key = device_key(CPU)
    assert "AMD EPYC 9999 Test" in key and torch.__version__ in key
    use_bf16("auto", CPU)
    monkeypatch.setattr(torch, "__version__", "9.9.9")  # another torch: measured again, both entries kept
    m.rates = (300.0, 100.0)
    assert use_bf16("auto", CPU) is False and m.calls == 2
    assert set(json.loads(precision_cache_path().read_text())) == {key, device_key(CPU)}


@pytest.mark.parametrize("content", [b"\x00\xffgarbage", b"{\"cpu\": ", b"[1, 2]", b"", b"null"])
def test_an_unreadable_cache_is_measured_again_and_rewritten(machine, content: bytes) -> None:
    path = precision_cache_path()
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    m = machine(100.0, 300.0)
    with pytest.warns(UserWarning, match="precision cache .* measuring again"):
        assert use_bf16("auto", CPU) is True
    assert m.calls == 1
    assert json.loads(path.read_text())[device_key(CPU)]["bf16"] is True


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_cache_path_that_is_no_regular_file_is_measured_again_without_blocking(machine) -> None:
    path = precision_cache_path()
    path.parent.mkdir(parents=True)
    os.mkfifo(path)  # reading it would wait for a writer forever
    m = machine(100.0, 300.0)
    with pytest.warns(UserWarning, match="precision cache .* unreadable .* measuring again"):
        assert use_bf16("auto", CPU) is True
    assert m.calls == 1 and path.is_file()  # replaced by the new cache


@pytest.mark.parametrize("entry", [{"bf16": "yes", "fp32_steps_per_s": 1.0, "bf16_steps_per_s": 2.0},
                                   {"bf16": True, "fp32_steps_per_s": float("nan"), "bf16_steps_per_s": 2.0},
                                   {"bf16": True, "fp32_steps_per_s": 1.0},
                                   {"bf16": 1, "fp32_steps_per_s": 1.0, "bf16_steps_per_s": -2.0},
                                   [True], "bf16"])
def test_a_corrupt_cache_entry_is_measured_again(machine, entry) -> None:
    path = precision_cache_path()
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({device_key(CPU): entry, "other machine": {"bf16": True}}))
    m = machine(100.0, 20.0)
    assert use_bf16("auto", CPU) is False and m.calls == 1
    data = json.loads(path.read_text())
    assert data[device_key(CPU)]["bf16"] is False and data["other machine"] == {"bf16": True}
    assert not list(path.parent.glob(".tmp-*"))  # written atomically: no leftover


def test_explicit_settings_are_unchanged_and_never_measure(machine) -> None:
    m = machine(100.0, 300.0)
    assert use_bf16("bf16", CPU) is True
    assert use_bf16("fp32", CPU) is False
    m.rates = (300.0, 100.0)
    assert use_bf16("bf16", CPU) is True
    assert m.calls == 0 and not precision_cache_path().exists()


def test_a_cpu_without_bf16_is_fp32_without_measuring(machine, monkeypatch) -> None:
    m = machine(100.0, 300.0)
    monkeypatch.setattr(dev, "_cpuinfo", lambda: PLAIN)
    assert use_bf16("auto", CPU) is False and m.calls == 0
    monkeypatch.setattr(dev, "_cpuinfo", lambda: "")  # no /proc/cpuinfo (macOS, Windows)
    assert use_bf16("auto", CPU) is False and m.calls == 0


def test_an_unwritable_cache_folder_warns_and_still_decides(machine, tmp_path, monkeypatch) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("HRLCTF_CACHE", str(blocker / "cache"))
    m = machine(100.0, 300.0)
    with pytest.warns(UserWarning, match="could not write the precision cache"):
        assert use_bf16("auto", CPU) is True
    assert m.calls == 1


def test_a_failing_bf16_measurement_gives_fp32(machine, monkeypatch) -> None:
    def broken(device):
        raise RuntimeError("no bf16 kernel")

    monkeypatch.setattr(dev, "measure_bf16_speed", broken)
    with pytest.warns(UserWarning, match="bf16 failed .* using fp32"):
        assert use_bf16("auto", CPU) is False


def test_the_trainer_follows_the_measurement(machine) -> None:
    from hrlctf.game.config import apply_overrides
    from hrlctf.rl.config import train_preset
    from hrlctf.rl.trainer import Trainer

    cfg = replace(apply_overrides(train_preset("tiny"), ["game.map.bank_size=16"]), device="cpu", precision="auto")
    machine(158.0, 0.26)
    assert Trainer(cfg, None).bf16 is False
    precision_cache_path().unlink()
    machine(100.0, 300.0)
    assert Trainer(cfg, None).bf16 is True


def test_the_real_measurement_is_short_and_leaves_the_random_state(monkeypatch) -> None:
    import time

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        state = torch.random.get_rng_state()
        t = time.perf_counter()
        fp32, bf16 = dev.measure_bf16_speed(CPU)
        took = time.perf_counter() - t
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(torch.random.get_rng_state(), state)
    assert all(math.isfinite(r) and r > 0 for r in (fp32, bf16)), (fp32, bf16)
    assert took < 5.0, took  # about 0.4 s on an idle core
