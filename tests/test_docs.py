"""The docs run: every fenced Python block and every ``hrlctf ...`` command of README.md and docs/*.md.

One test per fenced block, in a fresh temp folder (its cwd) with the repo's ``configs/`` linked in; a block's
commands run in order in that folder, ``hrlctf`` as ``python -m hrlctf.cli`` in a subprocess with a timeout. Only
success is checked (exit 0), never output text. Markers keep the long ones short, visible in the doc:

- after a command, ``# test: --steps 2e3 --games 4``: each flag's value replaced (appended when absent;
  ``--set`` and ``--sim`` are always appended); ``# test: skip (reason)`` skips that command;
- an HTML comment on the lines just above a block: ``<!-- test: skip (reason) -->`` skips the block,
  ``<!-- test: setup hrlctf train ... -->`` runs a command first (e.g. the run a block reads), and
  ``<!-- test: replace OLD => NEW -->`` substitutes text in the block (a Python block's budget).

Blocks in other languages (``toml``, diagrams) and commands other than ``hrlctf`` (``pip``, ``apt-get``) are not
run.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
TIMEOUT_S = 420
APPEND_FLAGS = ("--set", "--sim")
FENCE = re.compile(r"^(\s*)```\s*([\w+-]*)\s*$")
MARKER = re.compile(r"<!--\s*test:\s*(.*?)\s*-->")
TRAILING = re.compile(r"#\s*test:\s*(.*)$")


@dataclass
class Block:
    """One fenced block of a doc: where it is, its language, text and the markers above it."""

    doc: str
    line: int
    lang: str
    text: str
    markers: list[str] = field(default_factory=list)

    @property
    def id(self) -> str:
        return f"{self.doc}:{self.line}"


def blocks(path: Path) -> list[Block]:
    """The fenced blocks of a Markdown file with the ``<!-- test: ... -->`` markers just above each."""
    doc = path.relative_to(ROOT).as_posix()
    lines = path.read_text().splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, lang = i, m.group(2).lower()
        j = i + 1
        while j < len(lines) and not lines[j].strip().startswith("```"):
            j += 1
        markers = []
        k = start - 1
        while k >= 0 and MARKER.search(lines[k]):
            markers = [x.group(1) for x in MARKER.finditer(lines[k])] + markers
            k -= 1
        out.append(Block(doc, start + 1, lang, "\n".join(lines[start + 1 : j]), markers))
        i = j + 1
    return out


def commands(text: str) -> list[tuple[str, str]]:
    """The ``hrlctf`` commands of a shell block (``\\`` continuations joined, after ``&&`` too) with each one's
    trailing ``# test:`` marker ('' when none)."""
    joined: list[str] = []
    buf = ""
    for raw in text.splitlines():
        line = raw.rstrip()
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        joined.append(buf + line)
        buf = ""
    if buf:
        joined.append(buf)
    out = []
    for line in joined:
        m = TRAILING.search(line)
        marker = m.group(1).strip() if m else ""
        for part in line.split("&&"):
            part = part.strip()
            if part.startswith("hrlctf "):
                out.append((" ".join(shlex.split(part, comments=True)), marker))
    return out


def substitute(argv: list[str], marker: str) -> list[str]:
    """``argv`` with the flags of a ``# test:`` marker replaced or appended."""
    argv = list(argv)
    extra = shlex.split(marker)
    i = 0
    while i < len(extra):
        flag = extra[i]
        assert flag.startswith("--"), f"marker {marker!r}: expected --flag [value]..., got {flag!r}"
        j = i + 1
        while j < len(extra) and not extra[j].startswith("--"):
            j += 1
        values = extra[i + 1 : j]
        if flag in argv and flag not in APPEND_FLAGS:
            k = argv.index(flag)
            n = 0
            while k + 1 + n < len(argv) and not argv[k + 1 + n].startswith("--"):
                n += 1
            argv[k + 1 : k + 1 + n] = values
        else:
            argv += [flag, *values]
        i = j
    return argv


def _skip_reason(marker: str) -> str | None:
    m = re.fullmatch(r"skip\s*(?:\((.*)\))?\s*", marker)
    return None if m is None else (m.group(1) or "marked skip")


def _cases() -> list:
    params = []
    for path in DOCS:
        for b in blocks(path):
            if b.lang == "python" or (b.lang in ("", "bash", "sh", "console") and commands(b.text)):
                params.append(pytest.param(b, id=b.id))
    return params


CASES = _cases()


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _run(argv: list[str], cwd: Path, what: str) -> None:
    try:
        r = subprocess.run(argv, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{what} ran past {TIMEOUT_S} s: shorten it with a '# test:' marker")
    tail = f"--- stdout\n{r.stdout[-3000:]}\n--- stderr\n{r.stderr[-3000:]}"
    assert r.returncode == 0, f"{what} exited {r.returncode}\n{tail}"


def _hrlctf(command: str, cwd: Path, what: str) -> None:
    argv = shlex.split(command)
    assert argv[0] == "hrlctf"
    _run([sys.executable, "-m", "hrlctf.cli", *argv[1:]], cwd, what)


def _apply_replacements(block: Block) -> str:
    text = block.text
    for m in block.markers:
        if m.startswith("replace "):
            old, sep, new = m[len("replace "):].partition(" => ")
            assert sep and old in text, f"{block.id}: marker {m!r} does not match the block"
            text = text.replace(old, new)
    return text


@pytest.mark.parametrize("block", CASES)
def test_doc_block_runs(block: Block, tmp_path: Path):
    for m in block.markers:
        if (reason := _skip_reason(m)) is not None:
            pytest.skip(f"{block.id}: {reason}")
    (tmp_path / "configs").symlink_to(ROOT / "configs", target_is_directory=True)
    for m in block.markers:
        if m.startswith("setup "):
            _hrlctf(m[len("setup "):], tmp_path, f"{block.id} setup {m[6:]!r}")
    text = _apply_replacements(block)
    if block.lang == "python":
        _run([sys.executable, "-c", text], tmp_path, f"{block.id} (python block)")
        return
    skipped = []
    for command, marker in commands(text):
        if (reason := _skip_reason(marker)) is not None:
            skipped.append(f"{command!r}: {reason}")
            continue
        argv = substitute(shlex.split(command), marker)
        _hrlctf(shlex.join(argv), tmp_path, f"{block.id} {shlex.join(argv)!r}")
    if skipped and len(skipped) == len(commands(text)):
        pytest.skip("; ".join(skipped))


def test_the_docs_have_runnable_blocks_and_few_skips():
    """The extraction finds the docs' examples, and skipped commands stay rare."""
    n_run = n_skip = 0
    for param in CASES:
        b = param.values[0]
        if any(_skip_reason(m) for m in b.markers):
            n_skip += max(1, len(commands(b.text)))
            continue
        if b.lang == "python":
            n_run += 1
            continue
        for _command, marker in commands(b.text):
            if _skip_reason(marker) is not None:
                n_skip += 1
            else:
                n_run += 1
    assert n_run >= 25, n_run
    assert n_skip <= max(3, n_run // 5), (n_run, n_skip)


def test_marker_substitution():
    argv = shlex.split("hrlctf train --preset thesis --steps 5e6 --out r --set a=1")
    assert substitute(argv, "--steps 2e3 --set b=2 --games 4") == shlex.split(
        "hrlctf train --preset thesis --steps 2e3 --out r --set a=1 --set b=2 --games 4")
    assert commands("x\nhrlctf play --blue a \\\n  --red b   # test: --seed 1\npip install x && hrlctf config") == [
        ("hrlctf play --blue a --red b", "--seed 1"), ("hrlctf config", "")]
    assert _skip_reason("skip (needs a GPU)") == "needs a GPU" and _skip_reason("--steps 1") is None
