"""Fuzzing checkpoints (seeded hypothesis property tests, bounded in time): mutations of a real tiny run's checkpoint
dict (dropped, retyped, reshaped, NaN and out-of-range entries, foreign configs) and of its bytes. Every input is
either accepted (and restores what it holds) or refused with a one-line CheckpointError naming the file; nothing
else.

``HRLCTF_FUZZ_EXAMPLES`` sets the examples per test (default 15); with ``HRLCTF_FUZZ_REPORT=<file>`` each test
appends its counts (inputs tried, accepted, clean errors, crashes, hangs) to that file as a JSON line, and a
crash is counted and listed there instead of stopping the test at once (the test still fails at its end).
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

torch = pytest.importorskip("torch")
hypothesis = pytest.importorskip("hypothesis")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from hrlctf.game.config import ConfigError, apply_overrides, dump_toml, from_dict  # noqa: E402
from hrlctf.rl.checkpoint import (  # noqa: E402
    CHECKPOINT_FILE,
    CheckpointError,
    load_checkpoint,
    open_run,
    save_checkpoint,  # noqa: E402
)
from hrlctf.rl.config import TrainConfig, train_preset  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402

EXAMPLES = int(os.environ.get("HRLCTF_FUZZ_EXAMPLES", "15"))
REPORT = os.environ.get("HRLCTF_FUZZ_REPORT")
HANG_S = 60.0  # an input taking longer than this counts as a hang
FUZZ = settings(derandomize=True, deadline=None, max_examples=EXAMPLES, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])


class Counts:
    """What one fuzz test saw."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.n = {"tried": 0, "accepted": 0, "clean_errors": 0, "crashes": 0, "hangs": 0}
        self.crashes: list[str] = []
        self.doors: dict[str, dict[str, int]] = {}  # per function called: accepted / refused

    def crash(self, what: str) -> None:
        """Count a crash; raise at once unless the counts are reported (:data:`REPORT`)."""
        self.n["crashes"] += 1
        self.crashes.append(what)
        if not REPORT:
            raise AssertionError(what)

    def report(self) -> None:
        if REPORT:
            with open(REPORT, "a") as f:
                f.write(json.dumps({"test": self.name, **self.n, "by_door": self.doors,
                                    "crash_kinds": sorted(set(self.crashes))}) + "\n")
        assert not self.crashes, self.crashes[:5]


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny run folder after one iteration, on the smallest training preset."""
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=8"])
    cfg = replace(cfg, ppo=replace(cfg.ppo, num_envs=2, rollout_steps=8, minibatch=16), total_steps=10**6)
    out = tmp_path_factory.mktemp("fuzz") / "run"
    Trainer(cfg, out).train(progress=False, max_iterations=1)
    return out


class Source:
    """The source checkpoint's dict (a short repr, for hypothesis' reports)."""

    def __init__(self, data: dict[str, Any]) -> None:
        self.data = data

    def __repr__(self) -> str:
        return "<the tiny run's checkpoint>"


@pytest.fixture(scope="module")
def checkpoint(source: Path) -> Source:
    return Source(load_checkpoint(source / CHECKPOINT_FILE))


def _paths(x: Any, prefix: tuple = (), depth: int = 0) -> list[tuple]:
    """Every entry of the checkpoint, as key paths (down to four levels)."""
    out = [prefix] if prefix else []
    if isinstance(x, dict) and depth < 4:
        for k, v in x.items():
            out += _paths(v, (*prefix, k), depth + 1)
    elif isinstance(x, (list, tuple)) and depth < 4:
        for i, v in enumerate(x[:3]):
            out += _paths(v, (*prefix, i), depth + 1)
    return out


JUNK = [None, "x", "", 1.5, -1, 0, 2**63, 2**70, -(2**63), [], {}, [1, 2], {"a": 1}, True, False, math.nan, math.inf,
        b"bytes"]


@st.composite
def values(draw: st.DrawFn, old: Any) -> Any:
    """A replacement for the entry ``old``: junk of any type, or ``old`` reshaped, NaN'd or pushed out of range."""
    kind = draw(st.sampled_from(["junk", "tensor", "edit"]))
    if kind == "junk":
        return draw(st.sampled_from(JUNK))
    if kind == "tensor":
        shape = draw(st.lists(st.integers(0, 4), max_size=3))
        dtype = draw(st.sampled_from([torch.float32, torch.float64, torch.uint8, torch.int64, torch.bool]))
        return torch.zeros(shape, dtype=dtype)
    if isinstance(old, torch.Tensor):
        how = draw(st.sampled_from(["flat", "cut", "grow", "nan", "inf", "dtype", "scale"]))
        if how == "flat":
            return old.reshape(-1)
        if how == "cut":
            return old.reshape(-1)[: max(old.numel() - 1, 0)]
        if how == "grow":
            return old.unsqueeze(0)
        if how == "dtype":
            return old.to(torch.float16 if old.dtype != torch.float16 else torch.float32)
        t = old.clone()
        if how in ("nan", "inf") and t.is_floating_point() and t.numel():
            t.view(-1)[draw(st.integers(0, t.numel() - 1))] = math.nan if how == "nan" else -math.inf
        elif how == "scale" and t.is_floating_point():
            t *= draw(st.sampled_from([0.0, -1.0, 1e30]))
        return t
    if isinstance(old, bool):
        return not old
    if isinstance(old, int):
        return draw(st.sampled_from([-1, -old - 1, old + 1, 2**31, 2**63, 2**64, old * 10**6]))
    if isinstance(old, float):
        return draw(st.sampled_from([math.nan, math.inf, -math.inf, -old, old * 1e12, 0.0]))
    if isinstance(old, str):
        return draw(st.sampled_from([old + "x", "", old[::-1], "{}"]))
    if isinstance(old, (list, tuple)):
        return draw(st.sampled_from([list(old)[:-1], [*old, *old[:1]], list(reversed(old))]))
    if isinstance(old, dict):
        return {k: v for i, (k, v) in enumerate(old.items()) if i % 2}
    return None


def _get(d: Any, path: tuple) -> Any:
    for k in path:
        d = d[k]
    return d


def _classify(counts: Counts, door: str, call, accept) -> None:
    """Run ``call`` (of function ``door``): accepted (then ``accept(result)`` checks it), a one-line
    CheckpointError, or a failure."""
    counts.n["tried"] += 1
    seen = counts.doors.setdefault(door, {"accepted": 0, "refused": 0})
    t0 = time.perf_counter()
    try:
        result = call()
    except CheckpointError as e:
        msg = str(e)
        if "\n" in msg or not msg.startswith(("checkpoint ", "cannot resume ")):
            counts.crash(f"not a one-line CheckpointError naming the file: {msg[:300]!r}")
        else:
            counts.n["clean_errors"] += 1
            seen["refused"] += 1
    except Exception as e:
        counts.crash(f"{type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''}")
    else:
        try:
            accept(result)
        except AssertionError as e:
            counts.crash(f"accepted wrongly: {str(e)[:200]}")
        else:
            counts.n["accepted"] += 1
            seen["accepted"] += 1
    finally:
        if time.perf_counter() - t0 > HANG_S:
            counts.n["hangs"] += 1


def _restored(ck: dict[str, Any]):
    def check(tr: Trainer) -> None:
        assert (tr.iteration, tr.global_step, tr.episodes) == (ck["iteration"], ck["global_step"], ck["episodes"])
        for k, v in tr.net.state_dict().items():
            assert torch.equal(v, ck["model"][k]), k
    return check


@pytest.fixture(scope="module")
def dict_counts():
    c = Counts("checkpoint dict mutations (load_checkpoint, open_run, Trainer.resume)")
    yield c
    c.report()


@pytest.fixture(scope="module")
def byte_counts():
    c = Counts("checkpoint byte mutations (load_checkpoint, open_run, Trainer.resume)")
    yield c
    c.report()


@pytest.fixture(scope="module")
def config_counts():
    c = Counts("foreign configs in checkpoint and config.toml (Trainer.resume)")
    yield c
    c.report()


def _folder(source: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "run"
    if not folder.exists():
        shutil.copytree(source, folder)
    return folder


@FUZZ
@given(data=st.data())
def test_fuzz_checkpoint_dict(source, checkpoint, dict_counts, tmp_path, data):
    folder = _folder(source, tmp_path)
    shutil.copyfile(source / "progress.csv", folder / "progress.csv")
    paths = _paths(checkpoint.data)
    ck = copy.deepcopy(checkpoint.data)
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        try:
            parent, old = _get(ck, path[:-1]), _get(ck, path)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed it
        if isinstance(parent, tuple):
            continue
        if data.draw(st.booleans()) and isinstance(parent, dict):
            del parent[path[-1]]
        else:
            parent[path[-1]] = data.draw(values(old))
    file = folder / CHECKPOINT_FILE
    save_checkpoint(ck, file)
    _classify(dict_counts, "load_checkpoint", lambda: load_checkpoint(file), lambda r: None)
    _classify(dict_counts, "open_run", lambda: open_run(folder), lambda r: None)
    _classify(dict_counts, "Trainer.resume", lambda: Trainer.resume(folder), _restored(ck))


@FUZZ
@given(data=st.data())
def test_fuzz_checkpoint_bytes(source, byte_counts, tmp_path, data):
    folder = _folder(source, tmp_path)
    raw = (source / CHECKPOINT_FILE).read_bytes()
    b = bytearray(raw)
    how = data.draw(st.sampled_from(["flip", "flips", "cut", "append", "insert", "zero"]))
    pos = data.draw(st.integers(0, len(b) - 1))
    if how == "flip":
        b[pos] ^= 1 << data.draw(st.integers(0, 7))
    elif how == "flips":
        for p in data.draw(st.lists(st.integers(0, len(b) - 1), min_size=2, max_size=8)):
            b[p] ^= data.draw(st.integers(1, 255))
    elif how == "cut":
        del b[pos:]
    elif how == "append":
        b += data.draw(st.binary(min_size=1, max_size=64))
    elif how == "insert":
        b[pos:pos] = data.draw(st.binary(min_size=1, max_size=16))
    else:
        b[pos:pos + data.draw(st.integers(1, 4096))] = bytes(min(4096, len(b) - pos))
    if bytes(b) == raw:
        return
    file = folder / CHECKPOINT_FILE
    file.write_bytes(bytes(b))

    def never(_: Any) -> None:
        raise AssertionError(f"a checkpoint changed by {how!r} at {pos} loaded")

    _classify(byte_counts, "load_checkpoint", lambda: load_checkpoint(file), never)
    _classify(byte_counts, "open_run", lambda: open_run(folder), never)
    _classify(byte_counts, "Trainer.resume", lambda: Trainer.resume(folder), never)


SMALL_CONFIG_KEYS = ["seed", "frame_stack", "ppo.num_envs", "ppo.rollout_steps", "ppo.minibatch", "ppo.lr",
                     "ppo.gamma", "net.hidden", "net.width", "game.map.height", "game.map.width",
                     "game.map.bank_size", "game.max_steps", "team", "opponents", "ppo.after_death", "total_steps"]


@FUZZ
@given(data=st.data())
def test_fuzz_foreign_configs(source, checkpoint, config_counts, tmp_path, data):
    """A checkpoint whose config was changed, with config.toml changed alike (a consistent foreign run) or not."""
    folder = _folder(source, tmp_path)
    key = data.draw(st.sampled_from(SMALL_CONFIG_KEYS))
    *head, last = key.split(".")
    ck = copy.deepcopy(checkpoint.data)
    table = _get(ck["config"], tuple(head))
    old = table[last]
    if isinstance(old, bool):
        new: Any = not old
    elif isinstance(old, int):
        new = max(old + data.draw(st.sampled_from([-3, -1, 1, 2, 5])), 0)
    elif isinstance(old, float):
        new = old * data.draw(st.sampled_from([0.5, 0.9, 1.5]))
    elif isinstance(old, list):
        new = data.draw(st.sampled_from([["random"], ["stay", "random"], []]))
    else:
        new = data.draw(st.sampled_from(["red", "blue", "zero", "team", "nonsense"]))
    table[last] = new
    both = data.draw(st.booleans())
    try:
        toml = dump_toml(from_dict(TrainConfig, ck["config"])) if both else None
    except ConfigError:
        toml = None
    (folder / "config.toml").write_text(toml if toml is not None else (source / "config.toml").read_text())
    shutil.copyfile(source / "progress.csv", folder / "progress.csv")
    save_checkpoint(ck, folder / CHECKPOINT_FILE)
    _classify(config_counts, "Trainer.resume", lambda: Trainer.resume(folder), _restored(ck))
