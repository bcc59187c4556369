"""Seeded fuzzers of the envs' actions and reset arguments (issue 25, item 6): random dtypes (byte orders
included), shapes, values, seeds and options for the vector, Gymnasium and PettingZoo envs.

Each input is accepted (and the env then plays on as a reference env given the same input in native int64 does)
or refused with a one-line ``ValueError`` naming the argument; the counts go to ``HRLCTF_FUZZ_REPORT`` (see
:mod:`tests.game.test_fuzz_inputs`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from hrlctf.envs.gym_env import CTFEnv
from hrlctf.envs.parallel import CTFParallelEnv
from hrlctf.envs.vector import CTFVectorEnv
from tests.game.test_fuzz_inputs import fuzz_settings, tally

_DTYPES = ["i1", "u1", "<i2", ">i2", "<u2", ">u2", "<i4", ">i4", "<u4", ">u4", "<i8", ">i8", "<u8", ">u8",
           "<f4", ">f8", "?", "O", "U1", "c8"]
_VALUES = st.one_of(st.integers(0, 4), st.integers(-3, 8), st.sampled_from([2**31, 2**40, 255, -128, 2**63]))


def _array(values: list[int], dtype: str, shape: tuple[int, ...]) -> Any:
    """``values`` (reshaped when they fit) as ``dtype``; None when numpy cannot represent them."""
    try:
        with np.errstate(all="ignore"):
            a = np.array(values, dtype=object)
            if a.size == int(np.prod(shape)):
                a = a.reshape(shape)
            return a.astype(dtype)
    except (OverflowError, ValueError, TypeError):
        return None


_SHAPE_CHANGE = st.sampled_from(["same"] * 5 + ["list"] * 2 + ["drop", "extra", "flat", "scalar", "ragged", "none"])
# the envs built once (the same inputs through every example; each step is checked against a reference copy)
_ENVS: dict[str, Any] = {}


def _env(kind: str) -> tuple[Any, Any]:
    if kind not in _ENVS:
        make = {"vector": lambda: CTFVectorEnv("thesis", num_envs=2, opponent="random"),
                "gym": lambda: CTFEnv(preset="thesis", opponent="random"),
                "parallel": lambda: CTFParallelEnv(preset="tiny")}[kind]
        _ENVS[kind] = (make(), make())
        for e in _ENVS[kind]:  # compile the kernels here, outside the fuzzer's hang alarm
            e.reset(seed=0)
            e.step(e.action_space.sample() if kind != "parallel" else {a: 0 for a in e.agents})
    return _ENVS[kind]


def _shaped(values: list[int], dtype: str, shape: tuple[int, ...], change: str) -> Any:
    if change == "same":
        return _array(values, dtype, shape)
    if change == "drop":
        return _array(values[:-1], dtype, (len(values) - 1,))
    if change == "extra":
        return _array(values + [0], dtype, (len(values) + 1,))
    if change == "flat":
        return _array(values, dtype, (len(values),))
    if change == "list":
        return [int(v) for v in values] if len(shape) == 1 else np.array(values, dtype=object).reshape(shape).tolist()
    if change == "scalar":
        return values[0]
    if change == "ragged":
        return [values, [values[0]]]
    return None


@fuzz_settings()
@given(kind=st.sampled_from(["vector", "gym"]),
       values=st.lists(st.integers(0, 4), min_size=8, max_size=8) | st.lists(_VALUES, min_size=8, max_size=8),
       dtype=st.sampled_from(_DTYPES), change=_SHAPE_CHANGE, seed=st.integers(0, 2**64 - 1))
def test_fuzz_vector_and_gym_actions(kind: str, values: list[int], dtype: str, change: str, seed: int) -> None:
    env, ref = _env(kind)
    shape = (2, 4) if kind == "vector" else (4,)
    values = values[: int(np.prod(shape))]
    env.reset(seed=seed)
    ref.reset(seed=seed)
    action = _shaped(values, dtype, shape, change)
    t = tally(f"actions ({kind})", allowed=(ValueError,))
    ok, out = t.run(lambda: env.step(action), names=("action",))
    native = np.array(values, dtype=object).reshape(shape)
    same = change == "same" or (change == "flat" and kind == "gym")
    expected = all(0 <= v <= 4 for v in values) and ((same and np.dtype(dtype).kind in "iu") or change == "list")
    assert ok == expected, (action, out)
    if ok:  # accepted: exactly what the same moves as native integers do
        want = ref.step(native.astype(np.int64))
        assert np.array_equal(out[0], want[0]) and np.array_equal(np.asarray(out[1]), np.asarray(want[1]))


_NAMES = st.sampled_from(["blue_ground_0", "red_ground_0"] * 4 + ["blue_air_0", "nobody", "", 0, None])


@fuzz_settings()
@given(entries=st.lists(st.tuples(_NAMES, st.integers(0, 4) | _VALUES,
                                  st.sampled_from(_DTYPES + ["int"] * 4 + ["list"])), max_size=3),
       kind=st.sampled_from(["dict"] * 4 + ["list", "none", "str"]), seed=st.integers(0, 2**64 - 1))
def test_fuzz_pettingzoo_actions(entries: list[tuple[Any, int, str]], kind: str, seed: int) -> None:
    env, ref = _env("parallel")
    env.reset(seed=seed)
    ref.reset(seed=seed)
    actions: dict[Any, Any] = {}
    for name, v, dtype in entries:
        actions[name] = v if dtype == "int" else [v] if dtype == "list" else _array([v], dtype, ())
    arg = {"dict": actions, "list": list(actions.items()), "none": None, "str": "blue_ground_0"}[kind]
    t = tally("actions (pettingzoo)", allowed=(ValueError,))
    ok, out = t.run(lambda: env.step(arg), names=("action", "agent"))

    def fine(name: Any, a: Any) -> bool:
        arr = np.asarray(a)
        return (name in ("blue_ground_0", "red_ground_0") and arr.size == 1 and arr.dtype.kind in "iu"
                and 0 <= int(arr.reshape(())) <= 4)

    assert ok == (kind == "dict" and all(fine(n, a) for n, a in actions.items())), (arg, out)
    if ok:
        plain = {n: int(np.asarray(a).reshape(())) for n, a in actions.items()}
        want = ref.step(plain)
        assert set(out[0]) == set(want[0]) and all(np.array_equal(out[0][a], want[0][a]) for a in want[0])


_SEEDS = st.one_of(st.integers(-2**65, 2**65), st.sampled_from([0, 2**63 - 1, 2**63, 2**64 - 1, 2**64]),
                   st.floats(allow_nan=True), st.booleans(), st.none(), st.text(max_size=3),
                   st.integers(0, 2**64 - 1).map(np.uint64), st.integers(-2**63, 2**63 - 1).map(np.int64))
_OPTIONS = st.one_of(st.none(), st.dictionaries(st.sampled_from(["map_id", "map_ids", "x", ""]),
                                                st.one_of(st.integers(-3, 70), st.lists(st.integers(-2, 70),
                                                                                        max_size=3),
                                                          st.floats(), st.text(max_size=2), st.none()), max_size=2),
                     st.lists(st.integers(), max_size=2), st.text(max_size=3), st.integers())


@fuzz_settings()
@given(kind=st.sampled_from(["vector", "gym", "parallel"]), seed=_SEEDS, options=_OPTIONS)
def test_fuzz_reset_arguments(kind: str, seed: Any, options: Any) -> None:
    env, _ = _env(kind)
    t = tally(f"reset arguments ({kind})", allowed=(ValueError,))
    ok, out = t.run(lambda: env.reset(seed=seed, options=options), names=("seed", "options", "map_id", "option"))
    if ok:
        assert seed is None or (not isinstance(seed, bool | float | str) and 0 <= int(seed) < 2**64)
        assert options is None or isinstance(options, dict)
        obs = out[0]
        assert obs is not None
        state = env.state if kind != "parallel" else env.game
        assert (state.map_id >= 0).all() and (state.map_id < len(env.engine.pool)).all() and not state.done.any()
