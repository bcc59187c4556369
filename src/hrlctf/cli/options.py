"""The value checks of the command line's options, as argparse ``type=`` functions.

Each returns the parsed value or raises :class:`argparse.ArgumentTypeError` saying the value and the allowed
ones, so a bad value ends as argparse's one line ``hrlctf CMD: error: argument --opt: ...`` (exit 2) before the
command creates anything. Seeds go through :func:`hrlctf.game.rng.check_seed` (:func:`seed`), so every ``--seed``
takes the same integers. :func:`frame_bytes` and :data:`FRAME_MEMORY_LIMIT` bound what an animation or a map
sheet may need in memory.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterable

from ..game.rng import check_seed

__all__ = ["SEED_RANGE", "FPS_RANGE", "FRAME_MEMORY_LIMIT", "seed", "int_range", "number_range", "steps",
           "name_list", "opponent_list", "frame_bytes", "format_bytes"]

#: What every ``--seed`` takes (:func:`hrlctf.game.rng.check_seed`).
SEED_RANGE = "an integer from 0 to 2**64 - 1"

#: Frames per second of an animation: a GIF stores each frame's delay in hundredths of a second (Pillow, the GIF
#: writer of imageio), so 100 fps (a delay of 0.01 s) is the most it can show and 0.01 fps (100 s) is kept well
#: inside its largest delay (655.35 s); MP4s take the same range.
FPS_RANGE = (0.01, 100.0)

#: The most memory the frames of one animation (or one map sheet) may need: they are all held in memory while
#: the file is written, about twice over for an MP4.
FRAME_MEMORY_LIMIT = 2 * 1024**3

#: The most steps a ``--steps`` budget may ask for (:attr:`hrlctf.rl.config.TrainConfig.total_steps`'s bound).
MAX_STEPS_BUDGET = 10**13

ArgType = Callable[[str], object]


def _bad(text: str, expected: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(f"{text!r} is not allowed; expected {expected}")


def _integer(text: str) -> int | None:
    """``text`` as a decimal integer (ASCII digits, optional sign), else None."""
    t = text.strip()
    body = t[1:] if t[:1] in "+-" else t
    if not body or not body.isascii() or not body.isdigit():
        return None
    return int(t)


def _number(text: str) -> float | None:
    """``text`` as a finite decimal number (``5e6``, ``0.5``), else None."""
    t = text.strip()
    if not t.isascii() or not t or any(c not in "0123456789+-.eE_" for c in t):  # no inf, nan, 0x..., unicode
        return None
    try:
        x = float(t)
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def seed(text: str) -> int:
    """A ``--seed``: an integer in ``[0, 2**64)`` (:func:`~hrlctf.game.rng.check_seed`)."""
    value = _integer(text)
    try:
        return check_seed(value, "--seed")
    except ValueError:
        raise _bad(text, SEED_RANGE) from None


def int_range(lo: int, hi: int, note: str = "") -> ArgType:
    """A ``type=`` for integers from ``lo`` to ``hi``; ``note`` (e.g. ``"0: none"``) is added to the message."""
    expected = f"an integer from {lo} to {hi}"
    if note:
        expected += f" ({note})"

    def parse(text: str) -> int:
        value = _integer(text)
        if value is None or not lo <= value <= hi:
            raise _bad(text, expected)
        return value

    parse.__name__ = "integer"
    return parse


def number_range(lo: float, hi: float, lo_open: bool = False, unit: str = "") -> ArgType:
    """A ``type=`` for finite numbers from ``lo`` (excluded when ``lo_open``) to ``hi``."""
    expected = f"a number {'>' if lo_open else '>='} {lo:g} and <= {hi:g}" + (f" ({unit})" if unit else "")

    def parse(text: str) -> float:
        x = _number(text)
        if x is None or not (lo < x if lo_open else lo <= x) or x > hi:
            raise _bad(text, expected)
        return x

    parse.__name__ = "number"
    return parse


def steps(text: str | int) -> int:
    """A ``--steps`` budget: a finite number from 1 to 10**13 (``5e6``, ``2000``; a fraction is rounded up)."""
    if isinstance(text, int) and not isinstance(text, bool):
        value: float | None = text
    else:
        value = _integer(str(text))
        if value is None:
            value = _number(str(text))
    if value is None or not 1 <= value <= MAX_STEPS_BUDGET:
        raise _bad(str(text), "a finite number of steps from 1 to 1e13, such as 5e6")
    return math.ceil(value)


def name_list(allowed: Iterable[str], what: str) -> ArgType:
    """A ``type=`` for a comma-separated list of ``allowed`` names: at least one, each known, none twice."""
    names = tuple(allowed)

    def parse(text: str) -> tuple[str, ...]:
        out = [t.strip() for t in text.split(",") if t.strip()]
        expected = f"a comma-separated list of {what} from: {', '.join(names)}"
        if not out:
            raise _bad(text, expected)
        for n in out:
            if n not in names:
                raise argparse.ArgumentTypeError(f"{what[:-1] if what.endswith('s') else what} {n!r} is not "
                                                 f"allowed; expected {expected}")
        twice = sorted({n for n in out if out.count(n) > 1})
        if twice:
            raise argparse.ArgumentTypeError(f"{', '.join(map(repr, twice))} given twice in {text!r}; expected "
                                             f"each {what[:-1] if what.endswith('s') else what} at most once")
        return tuple(out)

    parse.__name__ = "list"
    return parse


def opponent_list(weights: bool) -> ArgType:
    """A ``type=`` for a comma-separated list of heuristic opponents (``random,patrol``; with ``weights``,
    ``random:2,patrol``): at least one, each known (:data:`~hrlctf.envs.opponents.OPPONENTS`, aliases allowed),
    none twice; returns the entries with canonical names."""

    def parse(text: str) -> tuple[str, ...]:
        from ..envs.opponents import OPPONENTS, opponent_name

        tokens = [t.strip() for t in text.split(",") if t.strip()]
        form = "NAME or NAME:WEIGHT (a finite weight > 0)" if weights else "NAME"
        expected = f"a comma-separated list of opponents, each {form}, from: {', '.join(OPPONENTS)}"
        if not tokens:
            raise _bad(text, expected)
        out: list[str] = []
        for tok in tokens:
            if not weights and ":" in tok:
                raise argparse.ArgumentTypeError(f"{tok!r} is not allowed; expected opponent names without "
                                                 f"weights (each is played on its own): {', '.join(OPPONENTS)}")
            try:
                name = opponent_name(tok)
            except ValueError as e:
                raise argparse.ArgumentTypeError(str(e)) from None
            _, sep, w = tok.partition(":")
            out.append(f"{name}:{w.strip()}" if sep else name)
        names = [o.partition(":")[0] for o in out]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise argparse.ArgumentTypeError(f"opponent {', '.join(map(repr, twice))} given twice in {text!r}; "
                                             "expected each opponent at most once")
        return tuple(out)

    parse.__name__ = "opponents"
    return parse


def frame_bytes(height: int, width: int, frames: int = 1) -> int:
    """The bytes of ``frames`` RGB pictures of ``height`` x ``width`` pixels."""
    return 3 * int(height) * int(width) * int(frames)


def format_bytes(n: float) -> str:
    """``n`` bytes for a message: ``1.5 GiB``, ``300 MiB``."""
    return f"{n / 1024**3:.1f} GiB" if n >= 1024**3 else f"{n / 1024**2:.0f} MiB"
