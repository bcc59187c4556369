"""Numbers at the edges of the envs' inputs (issue 25, item 5): seeds over the whole range ``[0, 2**64)``, actions of
any integer dtype and byte order, and clean errors for actions and options of the wrong kind."""

from __future__ import annotations

import numpy as np
import pytest

from hrlctf.envs.gym_env import CTFEnv
from hrlctf.envs.parallel import CTFParallelEnv
from hrlctf.envs.vector import CTFVectorEnv

TOP = 2**64 - 1
BAD_SEEDS = [2**64, -1, 1.0, 2.5, "3", True, None]


def test_vector_env_seeds_wrap_modulo_2_64() -> None:
    """Game i of a batch reset with ``seed`` plays as a one-game env reset with ``(seed + i) mod 2**64``."""
    env = CTFVectorEnv("tiny", num_envs=3, opponent="random")
    one = CTFVectorEnv("tiny", num_envs=1, opponent="random")
    for seed, want in ((2**63, [2**63, 2**63 + 1, 2**63 + 2]), (2**63 - 1, [2**63 - 1, 2**63, 2**63 + 1]),
                       (TOP, [TOP, 0, 1]), (np.uint64(TOP), [TOP, 0, 1]), (0, [0, 1, 2])):
        rng = np.random.default_rng(0)
        actions = rng.integers(0, 5, (8, 3, 1))
        obs = [env.reset(seed=seed)[0].copy()] + [env.step(a)[0].copy() for a in actions]
        for i, s in enumerate(want):
            o1 = [one.reset(seed=s)[0].copy()] + [one.step(a[i:i + 1])[0].copy() for a in actions]
            assert all(np.array_equal(a[i], b[0]) for a, b in zip(obs, o1, strict=True)), (seed, i)
    # the constructor's seed is checked the same way and used by the first reset
    built = CTFVectorEnv("tiny", num_envs=2, seed=TOP)
    built.reset()
    ref = CTFVectorEnv("tiny", num_envs=2)
    ref.reset(seed=TOP)
    assert built.state.rng.tolist() == ref.state.rng.tolist() and ref.state.rng.tolist() != [0, 0]
    for bad in BAD_SEEDS[:-1]:
        with pytest.raises(ValueError, match=r"^seed = .* is not allowed; expected an integer from 0 to 2\*\*64 - 1"):
            env.reset(seed=bad)
        with pytest.raises(ValueError, match=r"^seed = .* is not allowed"):
            CTFVectorEnv("tiny", num_envs=2, seed=bad)


@pytest.mark.parametrize("make", [lambda: CTFEnv(preset="tiny"), lambda: CTFParallelEnv(preset="tiny")])
def test_single_game_envs_take_every_seed(make) -> None:
    env, again = make(), make()
    for seed in (0, 2**63 - 1, 2**63, TOP, np.uint64(TOP), np.int8(5)):
        o1, _ = env.reset(seed=seed)
        o2, _ = again.reset(seed=int(seed))
        assert env.engine is not None
        s1 = env.state if isinstance(env, CTFEnv) else env.game
        assert s1.rng.tolist() != [0]
        if isinstance(env, CTFEnv):
            assert np.array_equal(o1, o2)
        else:
            assert all(np.array_equal(o1[a], o2[a]) for a in o1)
    for bad in BAD_SEEDS[:-1]:
        with pytest.raises(ValueError, match=r"^seed = .* is not allowed; expected an integer from 0 to 2\*\*64 - 1"):
            env.reset(seed=bad)


def test_gym_env_seed_matches_game_0_of_the_vector_env_at_the_top_of_the_range() -> None:
    gym_env = CTFEnv(preset="tiny", opponent="random")
    vec = CTFVectorEnv("tiny", num_envs=2, opponent="random")
    o, _ = gym_env.reset(seed=TOP)
    ov, _ = vec.reset(seed=TOP)
    assert np.array_equal(o, ov[0])
    rng = np.random.default_rng(1)
    for _ in range(15):
        a = rng.integers(0, 5, (2, 1))
        o, r, term, trunc, _ = gym_env.step(a[0])
        ov, rv, *_ = vec.step(a)
        if term or trunc:
            break
        assert np.array_equal(o, ov[0]) and r == pytest.approx(float(rv[0].sum()) if rv.ndim > 1 else rv[0])


@pytest.mark.parametrize("dtype", [">i8", "<i8", ">i4", ">u2", "u1", "i1", ">u8", np.uint64, np.int16])
def test_actions_of_any_integer_dtype_and_byte_order_play_as_native(dtype) -> None:
    gym_env, ref = CTFEnv(preset="thesis"), CTFEnv(preset="thesis")
    vec, vref = CTFVectorEnv("thesis", num_envs=2), CTFVectorEnv("thesis", num_envs=2)
    par, pref = CTFParallelEnv(preset="tiny"), CTFParallelEnv(preset="tiny")
    for e in (gym_env, ref, vec, vref, par, pref):
        e.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.integers(0, 5, (2, 4))
        o1, r1, *_ = gym_env.step(np.array(a[0], dtype=dtype))
        o2, r2, *_ = ref.step(a[0].astype(np.int64))
        assert np.array_equal(o1, o2) and r1 == r2
        v1, *_ = vec.step(np.array(a, dtype=dtype))
        v2, *_ = vref.step(a)
        assert np.array_equal(v1, v2)
        p1 = par.step({n: np.array(a[0, k], dtype=dtype) for k, n in enumerate(par.agents)})
        p2 = pref.step({n: int(a[0, k]) for k, n in enumerate(pref.agents)})
        assert all(np.array_equal(p1[0][n], p2[0][n]) for n in p2[0])
        if not par.agents:
            par.reset(seed=3)
            pref.reset(seed=3)


def test_bad_actions_name_the_agent_and_the_allowed_values() -> None:
    gym_env = CTFEnv(preset="thesis")
    gym_env.reset(seed=0)
    for action, msg in ((np.array([0, 0, 9, 0], ">i8"), r"action\[2\] = 9 is not allowed; allowed actions are 0..4"),
                        (np.array([0, 0, 0, 2**40], "<u8"), r"action\[3\] = 1099511627776 is not allowed"),
                        (np.array([0.0, 1.0, 2.0, 3.0]), "dtype float64; expected shape"),
                        (np.array([0, 1, 2], ">i2"), "shape"), ([[0, 1], [2]], "not allowed")):
        with pytest.raises(ValueError, match=msg):
            gym_env.step(action)
    vec = CTFVectorEnv("thesis", num_envs=2)
    vec.reset(seed=0)
    bad = np.zeros((2, 4), ">i8")
    bad[1, 2] = -3
    with pytest.raises(ValueError, match=r"^actions contains -3 at \[1, 2\] \(game, unit\); allowed actions are 0..4"):
        vec.step(bad)
    with pytest.raises(ValueError, match="actions has dtype float"):
        vec.step(np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"^actions is not an array"):
        vec.step([[0, 1], [2]])
    par = CTFParallelEnv(preset="tiny")
    par.reset(seed=0)
    for action, msg in ((np.array(7, ">i8"), "action of blue_ground_0 = 7 is not allowed; expected 0..4"),
                        (1.0, "action of blue_ground_0 = 1.0 is not allowed; expected one integer"),
                        (True, "action of blue_ground_0 = True"), ([[1], [2, 3]], "action of blue_ground_0")):
        with pytest.raises(ValueError, match=msg):
            par.step({"blue_ground_0": action})


def test_pettingzoo_actions_and_options_of_the_wrong_kind_are_value_errors() -> None:
    par = CTFParallelEnv(preset="tiny")
    with pytest.raises(ValueError, match=r"^options = \[1\] is not allowed; expected None or a dict"):
        par.reset(options=[1])
    with pytest.raises(ValueError, match=r"^options = 'map_id' is not allowed"):
        par.reset(options="map_id")
    par.reset(seed=0, options=None)
    for actions in (None, [1, 2], "up", 3):
        with pytest.raises(ValueError, match=r"^actions = .* is not allowed; expected a dict \{agent name: move"):
            par.step(actions)
    par.step({})
    gym_env, vec = CTFEnv(preset="tiny"), CTFVectorEnv("tiny", num_envs=2)
    for env in (gym_env, vec):
        for options in ([1], "map_id", 3):
            with pytest.raises(ValueError, match=r"^options = .* is not allowed; expected None or a dict"):
                env.reset(seed=0, options=options)
        env.reset(seed=0, options=None)
        env.reset(seed=0, options={})
