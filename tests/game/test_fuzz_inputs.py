"""Seeded fuzzers of the game's inputs (issue 25, item 6): configs (TOML tables of game and training configs,
``--set`` strings through the CLI's loader) and map files (text mutations of a valid map).

Every input is either accepted (and then valid) or refused with a ``ConfigError`` / ``ValueError`` whose message is
one line; anything else fails. ``HRLCTF_FUZZ_EXAMPLES`` sets the inputs per fuzzer (default small, for CI);
``HRLCTF_FUZZ_REPORT=<file>`` appends one JSON line of counts per fuzzer (tried, accepted, clean errors, crashes,
hangs). :class:`Tally` is shared with the other fuzz modules.
"""

from __future__ import annotations

import atexit
import copy
import json
import os
import signal
import string
import tomllib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hrlctf.envs.config import load_config
from hrlctf.game.config import ConfigError, GameConfig, check_types, preset, to_dict
from hrlctf.game.maps import SHIPPED_MAPS_DIR, MapBank, check_map, read_map_file
from hrlctf.rl.config import TrainConfig, load_train_config, train_preset

#: Inputs per fuzzer (hypothesis ``max_examples``).
FUZZ_EXAMPLES = int(os.environ.get("HRLCTF_FUZZ_EXAMPLES", "25"))
#: Seconds one input may take before it counts as a hang.
HANG_S = 20
#: The same for a fuzzer's first input, which may also pay numba's compile on a cold cache (CI's clean clone took
#: over 20 s to compile the engine's step there, and the alarm then fired inside the compiler).
FIRST_HANG_S = 300


def fuzz_settings(examples: int | None = None) -> settings:
    """Derandomized, time-bounded hypothesis settings for a fuzzer."""
    return settings(derandomize=True, deadline=None, max_examples=examples or FUZZ_EXAMPLES, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much, HealthCheck.function_scoped_fixture])


class Hang(Exception):
    """An input ran longer than :data:`HANG_S`."""


@contextmanager
def _alarm(seconds: int) -> Iterator[None]:
    def fire(signum: int, frame: Any) -> None:
        raise Hang(f"no answer after {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


class Tally:
    """Counts a fuzzer's outcomes and checks each: accepted, or a clean one-line error of ``allowed`` types."""

    def __init__(self, name: str, allowed: tuple[type[BaseException], ...] = (ConfigError, ValueError)):
        self.name, self.allowed = name, allowed
        self.counts = {"tried": 0, "accepted": 0, "clean_errors": 0, "crashes": 0, "hangs": 0}

    def run(self, fn: Callable[[], Any], names: tuple[str, ...] = ()) -> tuple[bool, Any]:
        """Run ``fn``: ``(True, result)`` when it is accepted, ``(False, error)`` for a clean error (a message of one
        line naming one of ``names`` when given); a crash or a hang fails the test."""
        self.counts["tried"] += 1
        try:
            with _alarm(FIRST_HANG_S if self.counts["tried"] == 1 else HANG_S):
                result = fn()
        except Hang:
            self.counts["hangs"] += 1
            raise
        except self.allowed as e:
            msg = str(e)
            if "\n" in msg or not msg or (names and not any(n in msg for n in names)):
                self.counts["crashes"] += 1
                raise AssertionError(f"unclear error message {msg!r} (expected one line naming one of {names})") from e
            self.counts["clean_errors"] += 1
            return False, e
        except Exception:
            self.counts["crashes"] += 1
            raise
        self.counts["accepted"] += 1
        return True, result

    def report(self) -> None:
        """Append the counts to ``$HRLCTF_FUZZ_REPORT`` (when set)."""
        path = os.environ.get("HRLCTF_FUZZ_REPORT")
        if path and self.counts["tried"]:
            with open(path, "a") as f:
                f.write(json.dumps({"fuzzer": self.name, **self.counts}) + "\n")


_TALLIES: dict[str, Tally] = {}


def tally(name: str, allowed: tuple[type[BaseException], ...] = (ConfigError, ValueError)) -> Tally:
    """The :class:`Tally` of fuzzer ``name`` (made on first use; all are reported when the process exits)."""
    if name not in _TALLIES:
        _TALLIES[name] = Tally(name, allowed)
    return _TALLIES[name]


@atexit.register
def _report_all() -> None:
    for t in _TALLIES.values():
        t.report()


# --------------------------------------------------------------------------------------------- configs

_KEYS = ["preset", "max_steps", "territory_bias", "end_on_elimination", "move_conflict", "map", "blue", "red",
         "rewards", "obs", "height", "width", "bank_size", "bank_seed", "symmetry", "files", "n_ground", "n_air",
         "ground", "speed", "vision", "full", "mode", "game", "ppo", "lr", "num_envs", "epochs", "total_steps", "seed",
         "opponents", "frame_stack", "device", "precision", "net", "team", "capture", "x", ""]
_SCALARS = st.one_of(
    st.integers(-2**70, 2**70), st.sampled_from([0, 1, 2, 7, 150, 2**31, 2**63, -1]),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([7.0, 0.5, 1e300, -0.0]),
    st.booleans(), st.text(max_size=8), st.sampled_from(["thesis", "tiny", "scouts", "rotate", "agent", "random"]),
)
_VALUES = st.recursive(_SCALARS, lambda inner: st.lists(inner, max_size=3)
                       | st.dictionaries(st.sampled_from(_KEYS), inner, max_size=3), max_leaves=8)
_TABLES = st.dictionaries(st.sampled_from(_KEYS), _VALUES, max_size=4)


def _toml(v: Any) -> str:
    """``v`` as a TOML value (inline tables for dicts)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"


def _toml_text(table: dict[str, Any]) -> str:
    return "\n".join(f"{json.dumps(k)} = {_toml(v)}" for k, v in table.items()) + "\n"


def _leaves(d: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for k, v in d.items():
        out += _leaves(v, prefix + (k,)) if isinstance(v, dict) else [prefix + (k,)]
    return out


_GAME_TABLE = to_dict(preset("tiny"))
_TRAIN_TABLE = to_dict(train_preset("tiny"))


@st.composite
def _config_tables(draw: st.DrawFn, kind: str) -> dict[str, Any]:
    """A random table, or a valid config's table with one to three leaves replaced by random values."""
    if draw(st.booleans()):
        return draw(_TABLES)
    table = copy.deepcopy(_GAME_TABLE if kind == "game" else _TRAIN_TABLE)
    leaves = _leaves(table)
    for _ in range(draw(st.integers(1, 3))):
        *path, last = draw(st.sampled_from(leaves))
        node = table
        for p in path:
            node = node[p]
        node[last] = draw(_VALUES | _near(node[last]))
    return table


def _near(v: Any) -> st.SearchStrategy[Any]:
    """Values near ``v`` (often still valid): a flipped bool, an integer a step away or as a float, a scaled number."""
    if isinstance(v, bool):
        return st.booleans()
    if isinstance(v, int):
        return st.integers(v - 2, v + 2) | st.just(float(v))
    if isinstance(v, float):
        return st.floats(min(0.0, v), abs(v) * 2 + 1e-3)
    return st.just(v)


@fuzz_settings()
@given(data=st.data(), kind=st.sampled_from(["game", "train"]))
def test_fuzz_config_files(tmp_path_factory: pytest.TempPathFactory, data: st.DataObject, kind: str) -> None:
    """Random TOML tables as game and training config files: a valid config or one clean error."""
    table = data.draw(_config_tables(kind))
    path = tmp_path_factory.mktemp("cfg") / "c.toml"
    path.write_text(_toml_text(table))
    t = tally(f"config files ({kind})")
    load = (lambda: load_config(file=path)) if kind == "game" else (lambda: load_train_config(file=path))
    ok, cfg = t.run(load)
    if ok:
        assert isinstance(cfg, GameConfig if kind == "game" else TrainConfig)
        check_types(cfg)
        cfg.validate()


_SET_KEYS = st.sampled_from(["max_steps", "map", "map.height", "map.files", "blue.n_ground", "blue.ground.speed",
                             "obs", "obs.mode", "territory_bias", "rewards.capture", "preset", "nope", "map.x",
                             "game.max_steps", "game.map", "game.preset", "ppo.lr", "ppo", "opponents", "seed",
                             "total_steps", ""])
_LIKELY = st.sampled_from(["9", "2", "100", "0.5", "true", "false", "agent", '"agent"', "{height=9}", "{n_ground=2}",
                          '["random"]', "scouts", "1e-3", "7.0", "{lr=0.01}"])
_SET_VALUES = st.one_of(_VALUES.map(_toml), st.text(alphabet=string.printable, max_size=12), _LIKELY, _LIKELY)


@fuzz_settings()
@given(items=st.lists(st.tuples(_SET_KEYS, st.sampled_from(["="] * 4 + [" = ", "", "=="]), _SET_VALUES), max_size=3),
       kind=st.sampled_from(["game", "train"]))
def test_fuzz_set_overrides(items: list[tuple[str, str, str]], kind: str) -> None:
    """Random ``--set`` strings through the loaders the CLI uses: a valid config or one clean error."""
    overrides = [k + sep + v for k, sep, v in items]
    t = tally(f"--set overrides ({kind})")
    if kind == "game":
        ok, cfg = t.run(lambda: load_config("tiny", None, overrides))
    else:
        ok, cfg = t.run(lambda: load_train_config("tiny", None, overrides))
    if ok:
        check_types(cfg)
        cfg.validate()


# --------------------------------------------------------------------------------------------- map files

_ARENA = (SHIPPED_MAPS_DIR / "tiny.txt").read_text()
_MUTATIONS = ["insert", "delete", "replace", "swap_lines", "dup_line", "bom", "truncate"]


def _mutate(text: str, ops: list[tuple[str, int, str]]) -> str:
    for op, pos, ch in ops:
        lines = text.split("\n")
        p = pos % (len(text) + 1)
        if op == "insert":
            text = text[:p] + ch + text[p:]
        elif op == "delete":
            text = text[:p] + text[p + 1:]
        elif op == "replace":
            text = text[:p] + ch + text[p + 1:]
        elif op == "swap_lines" and len(lines) > 1:
            i = pos % (len(lines) - 1)
            lines[i], lines[i + 1] = lines[i + 1], lines[i]
            text = "\n".join(lines)
        elif op == "dup_line":
            i = pos % len(lines)
            text = "\n".join(lines[: i + 1] + lines[i:])
        elif op == "bom":
            text = "\ufeff" + text
        elif op == "truncate":
            text = text[:p]
    return text


@fuzz_settings()
@given(ops=st.lists(st.tuples(st.sampled_from(_MUTATIONS), st.integers(0, 10_000),
                              st.sampled_from(list("#.BRbr n:;x\t\n\r\x00é") + ["symmetry: none", "size: 9x9",
                                                                                 "territory:", "name: q"])),
                    min_size=1, max_size=4),
       raw=st.booleans())
def test_fuzz_map_files(tmp_path_factory: pytest.TempPathFactory, ops: list[tuple[str, int, str]], raw: bool) -> None:
    """Random text mutations of a valid map file: a map that passes every rule, or one clean MapError."""
    path = tmp_path_factory.mktemp("map") / "m.txt"
    text = _mutate(_ARENA, ops)
    if raw:  # bytes that are not UTF-8 now and then
        path.write_bytes(text.encode("utf-8", "surrogatepass")[:-1] + b"\xff" if text else b"\xff")
    else:
        path.write_text(text, encoding="utf-8")
    t = tally("map files")
    ok, bank = t.run(lambda: read_map_file(path), names=(str(path),))
    if ok:
        assert isinstance(bank, MapBank) and len(bank) == 1
        check_map(bank, 0)


def test_map_file_with_a_bom_is_read(tmp_path: Path) -> None:
    """A UTF-8 byte order mark before a valid map file is dropped, not reported as a bad header."""
    plain, bom = tmp_path / "plain.txt", tmp_path / "bom.txt"
    plain.write_text(_ARENA, encoding="utf-8")
    bom.write_bytes(b"\xef\xbb\xbf" + _ARENA.encode())
    a, b = read_map_file(plain), read_map_file(bom)
    assert a.names == ("plain",) and b.names == ("bom",)
    assert all((getattr(a, f) == getattr(b, f)).all() for f in ("obstacles", "territory", "flags", "spawn"))


def test_config_file_with_a_bom_is_read(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_bytes(b"\xef\xbb\xbfmax_steps = 9\n")
    assert load_config(file=p).max_steps == 9
    assert tomllib.loads("max_steps = 9\n")["max_steps"] == 9
