"""Checkpoint integrity: the digest every saved file carries, verified on every load; files that are not regular."""

from __future__ import annotations

import hashlib
import io
import os
import re
import shutil
import struct
import threading
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.game.config import apply_overrides  # noqa: E402
from hrlctf.rl.checkpoint import (  # noqa: E402
    CHECKPOINT_FILE,
    CheckpointError,
    has_checkpoint,
    history,
    keep_history,
    load_checkpoint,
    open_run,
    save_checkpoint,
)
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.hierarchy import SubPolicyLibrary  # noqa: E402
from hrlctf.rl.integrity import PREFIX, is_sealed, verify  # noqa: E402
from hrlctf.rl.pretrained import PRETRAINED, export_policy, pretrained_path  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402

FLIPS = 200

#: The shipped policies before they were re-saved with their digest: the SHA-256 of the old file (no zip comment)
#: and a fingerprint of every tensor and value they hold (:func:`fingerprint`).
# The shipped files as sealed: (SHA-256 of the file without its digest, fingerprint of the whole checkpoint,
# fingerprint of everything but its config and provenance). quick-confidence-hc.pt's config was re-saved on
# 2026-12-21 to name the rule it was trained under (confidence-code); its weights are the 2026-12-14 ones.
PRETRAINED_BEFORE = {
    "quick-confidence-hc.pt": ("df0b3c5cc2ca55e043b2a51c4bf86cfadf1edc3714d925d2287488945a966336",
                               "b67b60ee598c983cc3ddd1d157b529bd3cb1de0c5991888d4841a8b01aef967f",
                               "dfdeabf733a2c33e4523afe635d16b40c0ee3ec1fcb83db338e1bffc7065ceec"),
    "quick-fixed-hc.pt": ("f5520d1b33ab2a4378a69bc380778e2b590f42d6668ea769e29e260aeb3aca1f",
                          "65f1115012b5bc94cce20279d16fbdeef13f04978ebe1f1f5ae2f769a8830481",
                          "ddff302d6cd773d98ff68f9a4eca5223e801a8c069220f946f443aca348bb873"),
    "quick-ppo.pt": ("df28523cfffa97814c91402337ededc2d5f7030f9773c3bf7c8d0c20e302d0b4",
                     "b39028cf628a5d44d016538d714376fef74fbd454fb795a76cbab8388b848eb1",
                     "3c1e64299e9b5b28bcecb4e8da4fde34fd9be14856c3adbf288f3fc662b0574f"),
}


def fingerprint(obj: object) -> str:
    """SHA-256 over a loaded checkpoint's structure: keys, values, and every tensor's dtype, shape and bytes."""
    h = hashlib.sha256()

    def walk(x: object) -> None:
        if isinstance(x, torch.Tensor):
            h.update(f"T{x.dtype}{tuple(x.shape)}".encode())
            if x.numel():
                h.update(x.contiguous().view(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(x, dict):
            h.update(b"{")
            for k, v in x.items():
                h.update(repr(k).encode())
                walk(v)
            h.update(b"}")
        elif isinstance(x, (list, tuple)):
            h.update(b"[")
            for v in x:
                walk(v)
            h.update(b"]")
        else:
            h.update(repr(x).encode())

    walk(obj)
    return h.hexdigest()


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny run folder after one iteration (its checkpoint, config.toml, progress.csv, history)."""
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=8"])
    cfg = replace(cfg, ppo=replace(cfg.ppo, num_envs=2, rollout_steps=8, minibatch=16), total_steps=10**6,
                  checkpoint_every=1, keep_checkpoints=1)
    out = tmp_path_factory.mktemp("integrity") / "run"
    Trainer(cfg, out).train(progress=False, max_iterations=1)
    return out


def _flips(n: int, seed: int) -> list[tuple[int, int]]:
    """:data:`FLIPS` (position, xor mask) pairs over a file of ``n`` bytes (seeded): distinct positions, masks
    1..255."""
    rng = np.random.default_rng(seed)
    return [(int(p), int(rng.integers(1, 256))) for p in rng.choice(n, FLIPS, replace=False)]


def _flipped(data: bytes, pos: int, mask: int) -> bytes:
    b = bytearray(data)
    b[pos] ^= mask
    return bytes(b)


def _refused(call, path: Path) -> str:
    with pytest.raises(CheckpointError) as e:
        call()
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg, msg
    return msg


def test_a_fresh_checkpoint_is_sealed_and_loads_with_plain_torch(run):
    file = run / CHECKPOINT_FILE
    data = file.read_bytes()
    assert is_sealed(data) and verify(data)
    assert zipfile.ZipFile(file).comment.startswith(PREFIX)
    plain = torch.load(file, weights_only=True)  # zip readers ignore the comment
    assert plain["iteration"] == load_checkpoint(file)["iteration"] == 1


def test_each_of_200_byte_flips_anywhere_is_refused_naming_the_file(run, tmp_path):
    data = (run / CHECKPOINT_FILE).read_bytes()
    tail = [(len(data) - 100 + i, 1 + i) for i in range(0, 100, 5)]  # the directory record and the digest
    f = tmp_path / "flipped.pt"
    for pos, mask in _flips(len(data), 25) + tail:
        f.write_bytes(_flipped(data, pos, mask))
        _refused(lambda: load_checkpoint(f), f)
    f.write_bytes(data)
    assert load_checkpoint(f)["global_step"] == 16


def test_flips_are_refused_by_open_run_and_resume_too(run, tmp_path):
    folder = tmp_path / "copy"
    shutil.copytree(run, folder)
    file = folder / CHECKPOINT_FILE
    data = file.read_bytes()
    for pos, mask in _flips(len(data), 26):
        file.write_bytes(_flipped(data, pos, mask))
        _refused(lambda: open_run(folder), file)
        _refused(lambda: Trainer.resume(folder), file)
    file.write_bytes(data)
    assert Trainer.resume(folder).iteration == 1


def test_a_file_written_before_digests_loads_and_its_crcs_are_checked(run, tmp_path):
    ck = load_checkpoint(run / CHECKPOINT_FILE)
    buf = io.BytesIO()
    torch.save(ck, buf)  # as hrlctf wrote before the digest: no zip comment
    data = buf.getvalue()
    old = tmp_path / "old.pt"
    old.write_bytes(data)
    assert not is_sealed(data) and load_checkpoint(old)["iteration"] == 1
    caught = 0
    for pos, mask in _flips(len(data), 27):
        old.write_bytes(_flipped(data, pos, mask))
        try:
            load_checkpoint(old)
        except CheckpointError as e:
            assert "\n" not in str(e) and str(old) in str(e)
            caught += 1
    print(f"legacy checkpoint: {caught} of {FLIPS} single-byte flips refused by the archive's CRCs")
    assert caught >= FLIPS * 3 // 4  # the CRCs cover the members' data, not their headers' padding


def test_a_fifo_or_a_folder_at_the_checkpoint_path_is_refused_without_opening_it(run, tmp_path):
    folder = tmp_path / "fifo-run"
    shutil.copytree(run, folder)
    file = folder / CHECKPOINT_FILE
    file.unlink()
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    os.mkfifo(file)
    assert has_checkpoint(folder)  # so sweeps and train resume it (and are refused) rather than start over it
    errors: list[str] = []

    def calls() -> None:
        for call in (lambda: load_checkpoint(file), lambda: open_run(folder), lambda: Trainer.resume(folder)):
            errors.append(_refused(call, file))

    t = threading.Thread(target=calls, daemon=True)
    t.start()
    t.join(60)
    assert not t.is_alive(), "reading a FIFO checkpoint hangs"
    assert len(errors) == 3 and all("not a regular file (a FIFO)" in m for m in errors), errors
    file.unlink()
    file.mkdir()
    for call in (lambda: load_checkpoint(file), lambda: open_run(folder), lambda: Trainer.resume(folder)):
        assert "not a regular file (a folder)" in _refused(call, file)


def test_history_exports_and_libraries_go_through_the_same_door(run, tmp_path):
    copy = history(run)[-1]
    exported = export_policy(run, tmp_path / "policy.pt")
    lib = SubPolicyLibrary.from_runs({"attack": run}).save(tmp_path / "library.pt")
    folder = tmp_path / "hist"
    shutil.copytree(run, folder)
    again = keep_history(folder, 999, keep=2)
    assert again is not None
    for f, load in ((copy, load_checkpoint), (again, load_checkpoint), (exported, open_run),
                    (lib, SubPolicyLibrary.load)):
        data = Path(f).read_bytes()
        assert is_sealed(data), f
        bad = tmp_path / f"bad-{Path(f).name}"
        bad.write_bytes(_flipped(data, len(data) // 2, 0x10))
        msg = _refused(lambda load=load, bad=bad: load(bad), bad)
        assert "digest" in msg


def test_saving_removes_what_interrupted_saves_left(tmp_path):
    path = tmp_path / "c.pt"
    left = [tmp_path / "c.pt.abc123.tmp", tmp_path / "c.pt.x.tmp"]
    for f in left:
        f.write_bytes(b"half a checkpoint")
    other = tmp_path / "d.pt.abc.tmp"
    other.write_bytes(b"another file's")
    save_checkpoint({"format": "x", "format_version": 1}, path)
    assert not any(f.exists() for f in left) and other.exists()
    assert load_checkpoint(path, kind="x") == {"format": "x", "format_version": 1}


@pytest.mark.parametrize("name", sorted(PRETRAINED_BEFORE))
def test_the_shipped_policies_are_sealed_and_hold_the_same_tensors_bit_for_bit(name):
    key = next(k for k, (f, _) in PRETRAINED.items() if f == name)
    path = pretrained_path(key)
    data = path.read_bytes()
    assert is_sealed(data) and verify(data)
    comment = len(PREFIX) + 64
    before = data[:-comment - 2] + struct.pack("<H", 0)  # the file as it was, without the digest
    file_hash, whole, weights = PRETRAINED_BEFORE[name]
    assert hashlib.sha256(before).hexdigest() == file_hash
    ck = load_checkpoint(path, kind=torch.load(path, weights_only=True)["format"])
    assert fingerprint(ck) == whole
    assert fingerprint({k: v for k, v in ck.items() if k not in ("config", "provenance")}) == weights
    assert re.fullmatch(rb"hrlctf-sha256:[0-9a-f]{64}", data[-comment:])
