"""Seeded fuzzing of the ``hrlctf`` options (issue 25, item 5): random values (numbers with inf, nan, huge,
negative, floats for integers, odd strings, empty, unicode) for each numeric and list option of each command.

Every input must be either accepted (and hold an allowed value, or run to exit 0) or refused with exit 2 and one
``error:`` line naming the option (or the bad entry); never another exit code, a traceback or a hang. Commands
that would start long jobs (train, sweep, reproduce, the 3D commands) are fuzzed through their parser; ``play``,
``maps`` and ``eval`` run in-process on tiny games. ``HRLCTF_FUZZ_EXAMPLES`` sets the examples per test (default
30, ten times that for the parser: a few seconds each); with ``HRLCTF_FUZZ_REPORT=FILE`` each test appends its
counts (inputs tried, accepted, clean errors, crashes, hangs) to FILE as a JSON line.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import signal
import tempfile
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hrlctf.cli import build_parser, main
from hrlctf.cli.training import REPRODUCE_METHODS, REPRODUCE_SCALES, REPRODUCE_TARGETS
from hrlctf.envs.opponents import OPPONENTS, make_opponent
from hrlctf.game import render
from hrlctf.game.config import preset

EXAMPLES = int(os.environ.get("HRLCTF_FUZZ_EXAMPLES", "30"))
HANG_S = 60  # an input running longer than this counts as a hang

FUZZ = settings(derandomize=True, deadline=None, max_examples=EXAMPLES, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
FUZZ_PARSER = settings(FUZZ, max_examples=10 * EXAMPLES)  # a parse takes about a millisecond
PARSER = build_parser()

COUNTS: dict[str, Counter] = {}

EDGES = ["inf", "-inf", "+inf", "nan", "NaN", "-nan", "1e400", "-1e400", "1e308", "0", "-0", "1", "-1", "0.0", "1.5",
         "2", "3", "4", "100", "100.5", "101", "256", "257", "1024", "1025", "65536", "1000000", "1000001", "1e13",
         "1e14", str(2**62), str(2**63 - 1), str(2**63), str(2**64 - 1), str(2**64), str(10**30), "0x10", "1_000",
         "0b1", "1e", "e5", ".5", "5.", "+5", "--5", "1,2", " 7 ", "", " ", "\t", "٣", "１２", "½", "∞", "None",
         "true", "null", "[1]", "'", "\"", "\\", "\n", "\x00", "a" * 200]

VALUES = st.one_of(
    st.sampled_from(EDGES),
    st.integers(-(2**70), 2**70).map(str),
    st.integers(-5, 300).map(str),
    st.floats().map(repr),  # nan, inf, -0.0, 5e-324, 1.7976931348623157e+308
    st.floats(-10, 300).map(lambda x: f"{x:g}"),
    st.text(max_size=6),
)

OPPONENT_NAMES = [*OPPONENTS, "defense", "a*", "Random", " stay ", "nobody", "", "random:2"]
TOKENS = st.tuples(st.sampled_from(OPPONENT_NAMES), st.one_of(st.none(), VALUES)).map(
    lambda t: t[0] if t[1] is None else f"{t[0]}:{t[1]}")
SPECS = st.one_of(st.lists(TOKENS, max_size=3).map(",".join), VALUES)


def _record(test: str, kind: str) -> None:
    COUNTS.setdefault(test, Counter())[kind] += 1


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    path = os.environ.get("HRLCTF_FUZZ_REPORT")
    if path:
        with open(path, "a") as f:
            for test, c in COUNTS.items():
                f.write(json.dumps({"test": test, "tried": sum(c.values()), **c}) + "\n")


class _Hang(Exception):
    pass


@contextlib.contextmanager
def _time_limit(seconds: float):
    def fire(signum, frame):
        raise _Hang()

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1, err
    assert "Traceback" not in err, err
    return lines[0]


def _names(line: str, option: str, value: str) -> bool:
    """Whether the error ``line`` names ``option`` or one of the comma-separated entries of ``value``."""
    if option in line:
        return True
    parts = [p.strip() for p in value.split(",") if p.strip()] or [value]
    return any(repr(p)[1:-1] in line for p in parts)


# ------------------------------------------------------------------------------------------------------------------
# The parser of every command: what it accepts is in range, what it refuses is one line naming the option


def _int(lo: int, hi: int):
    return lambda v: type(v) is int and lo <= v <= hi


def _num(lo: float, hi: float, lo_open: bool = False):
    return lambda v: isinstance(v, float) and math.isfinite(v) and (lo < v if lo_open else lo <= v) and v <= hi


def _names_of(allowed, weights: bool = False):
    def ok(v) -> bool:
        names = [x.partition(":")[0] for x in v]
        if not (isinstance(v, tuple) and v and len(set(names)) == len(names) and set(names) <= set(allowed)):
            return False
        for x in v:
            _, sep, w = x.partition(":")
            if sep and not (weights and math.isfinite(float(w)) and float(w) > 0):
                return False
        return True

    return ok


SEED = _int(0, 2**64 - 1)
STEPS = _int(1, 10**13)
FPS = _num(0.01, 100)
FINETUNE = ["runs/x", "--out", "o", "--steps", "10"]

#: (command, its fixed arguments, option, attribute, what an accepted value must satisfy)
PARSER_CASES = [
    ("play", [], "--seed", "seed", SEED),
    ("play", [], "--fps", "fps", FPS),
    ("play", [], "--cell", "cell", _int(4, 256)),
    ("play", [], "--max-steps", "max_steps", _int(1, 1_000_000)),
    ("maps", [], "--seed", "seed", SEED),
    ("maps", [], "--n", "n", _int(1, 1_000_000)),
    ("maps", [], "--cols", "cols", _int(1, 1_000_000)),
    ("maps", [], "--cell", "cell", _int(2, 256)),
    ("train", [], "--steps", "steps", STEPS),
    ("train", [], "--seed", "seed", SEED),
    ("eval", ["ppo"], "--games", "games", _int(1, 1_000_000)),
    ("eval", ["ppo"], "--seed", "seed", SEED),
    ("eval", ["ppo"], "--opponents", "opponents", _names_of(OPPONENTS)),
    ("sweep", [], "--steps", "steps", STEPS),
    ("sweep", [], "--window", "window", _int(1, 10**6)),
    ("sweep", [], "--target", "target", _num(0, 1, lo_open=True)),
    ("sweep", [], "--workers", "workers", _int(1, 1024)),
    ("sweep", [], "--backend", "backend", lambda v: v in ("local", "ray")),
    ("reproduce", [], "--scale", "scale", lambda v: v in REPRODUCE_SCALES),
    ("reproduce", [], "--targets", "targets", _names_of(REPRODUCE_TARGETS)),
    ("reproduce", [], "--methods", "methods", _names_of(REPRODUCE_METHODS)),
    ("reproduce", [], "--replicates", "replicates", _int(1, 10**6)),
    ("reproduce", [], "--workers", "workers", _int(1, 1024)),
    ("reproduce", [], "--backend", "backend", lambda v: v in ("local", "ray")),
    ("sim3d", [], "--seed", "seed", SEED),
    ("sim3d", [], "--max-steps", "max_steps", _int(1, 1_000_000)),
    ("sim3d", [], "--width", "width", _int(16, 4096)),
    ("sim3d", [], "--height", "height", _int(16, 4096)),
    ("sim3d", [], "--fps", "fps", FPS),
    ("sim3d", [], "--speed", "speed", _num(0, 1000, lo_open=True)),
    ("sim3d-eval", [], "--games", "games", _int(1, 100_000)),
    ("sim3d-eval", [], "--seed", "seed", SEED),
    ("sim3d-finetune", FINETUNE, "--steps", "steps", STEPS),
    ("sim3d-finetune", FINETUNE, "--seed", "seed", SEED),
    ("sim3d-finetune", FINETUNE, "--num-envs", "num_envs", _int(1, 65536)),
    ("sim3d-finetune", FINETUNE, "--rollout-steps", "rollout_steps", _int(1, 100_000)),
    ("sim3d-finetune", FINETUNE, "--opponents", "opponents", _names_of(OPPONENTS, weights=True)),
]

LIST_OPTIONS = {"--opponents", "--targets", "--methods"}


@st.composite
def _parser_inputs(draw):
    case = draw(st.sampled_from(PARSER_CASES))
    value = draw(SPECS if case[2] == "--opponents" else VALUES)
    if case[2] in LIST_OPTIONS and case[2] != "--opponents" and draw(st.booleans()):
        allowed = REPRODUCE_TARGETS if case[2] == "--targets" else REPRODUCE_METHODS
        value = ",".join(draw(st.lists(st.sampled_from([*allowed, "", "x"]), max_size=4)))
    return case, value


@FUZZ_PARSER
@given(_parser_inputs())
def test_fuzz_every_option_through_the_parser(inp):
    (cmd, fixed, option, attr, ok), value = inp
    err = io.StringIO()
    try:
        with _time_limit(HANG_S), contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            ns = PARSER.parse_args([cmd, *fixed, f"{option}={value}"])
    except SystemExit as e:
        assert e.code == 2, (cmd, option, value, e.code)
        line = _one_error_line(err.getvalue())
        assert f"argument {option}:" in line, line
        _record("parser", "clean_error")
        return
    except _Hang:
        _record("parser", "hang")
        raise
    except BaseException:
        _record("parser", "crash")
        raise
    assert ok(getattr(ns, attr)), (cmd, option, value, getattr(ns, attr))
    _record("parser", "accepted")


# ------------------------------------------------------------------------------------------------------------------
# play, maps and eval run in-process on tiny games


PLAY = ["play", "--preset", "tiny", "--blue", "astar", "--red", "patrol", "--seed", "0", "--max-steps", "3",
        "--out", "m.gif"]
MAPS = ["maps", "--preset", "tiny", "--set", "map.bank_size=4", "--n", "4", "--out", "maps.png"]
EVAL = ["eval", "ppo", "--games", "1", "--out", "ev"]

#: (fixed arguments, option): the fuzzed option comes last, so it replaces a fixed one
MAIN_CASES = [(PLAY, "--seed"), (PLAY, "--fps"), (PLAY, "--cell"), (PLAY, "--max-steps"), (PLAY, "--blue"),
              (PLAY, "--red"), (MAPS, "--n"), (MAPS, "--cols"), (MAPS, "--cell"), (MAPS, "--seed")]
if os.environ.get("HRLCTF_FUZZ_EVAL", "1") != "0":
    MAIN_CASES.append((EVAL, "--opponents"))


@st.composite
def _main_inputs(draw):
    fixed, option = draw(st.sampled_from(MAIN_CASES))
    spec = option in ("--blue", "--red", "--opponents")
    value = draw(SPECS if spec else VALUES)
    if option == "--opponents":  # at most 3 opponents of 1 game each
        value = ",".join(value.split(",")[:3])
    return fixed, option, value


@pytest.fixture(scope="module")
def _workdir():
    old = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="hrlctf-fuzz-") as d:
        os.chdir(d)
        try:
            yield Path(d)
        finally:
            os.chdir(old)


@FUZZ
@given(_main_inputs())
def test_fuzz_play_maps_eval_in_process(_workdir, inp):
    fixed, option, value = inp
    if fixed is EVAL:
        pytest.importorskip("torch")
    for f in _workdir.glob("*.gif"):
        f.unlink()
    out, err = io.StringIO(), io.StringIO()
    saved = render.ffmpeg_exe
    render.ffmpeg_exe = lambda: None  # GIF only: fast and the same everywhere
    try:
        with _time_limit(HANG_S), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main([*fixed, f"{option}={value}"])
    except _Hang:
        _record("main", "hang")
        raise
    except BaseException:
        _record("main", "crash")
        raise
    finally:
        render.ffmpeg_exe = saved
    if rc == 0:
        assert "error:" not in err.getvalue(), err.getvalue()
        if fixed is PLAY:
            assert (_workdir / "m.gif").exists()
        _record("main", "accepted")
        return
    assert rc == 2, (fixed[0], option, value, rc, err.getvalue())
    line = _one_error_line(err.getvalue())
    assert _names(line, option, value), line
    _record("main", "clean_error")


# ------------------------------------------------------------------------------------------------------------------
# Opponent specs (``--blue``, ``--opponents``, a config's opponent pool) through the one parser


@FUZZ
@given(SPECS)
def test_fuzz_opponent_specs(spec):
    cfg = preset("tiny")
    try:
        with _time_limit(HANG_S):
            opp = make_opponent(spec, cfg, 1)
    except ValueError as e:
        msg = str(e)
        assert "\n" not in msg and ("opponent" in msg or "allowed" in msg), msg
        _record("opponent specs", "clean_error")
        return
    except _Hang:
        _record("opponent specs", "hang")
        raise
    except BaseException:
        _record("opponent specs", "crash")
        raise
    weights = getattr(opp, "weights", None)
    if weights is not None:
        assert all(math.isfinite(w) and w > 0 for w in weights) and math.isclose(sum(weights), 1.0)
    _record("opponent specs", "accepted")
