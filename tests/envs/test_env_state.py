"""Checkpointing the batched env stack: get_state / set_state resume exactly, also through torch.save."""

from __future__ import annotations

import numpy as np
import pytest

from hrlctf.envs.opponents import OPPONENTS, make_opponent
from hrlctf.envs.vector import CTFVectorEnv, state_from_tensors, state_to_tensors
from hrlctf.envs.wrappers import AdaptationSchedule, EpisodeStatistics, Fog, FrameStack, SensorNoise
from hrlctf.game.config import MapConfig, preset
from hrlctf.game.maps import load_bank

POOL = ["random", "patrol", "astar", "defend", "roomba"]
SMALL = ["map.bank_size=16"]
SCOUTS = SMALL + ["obs.fog_memory=true", 'obs.mode="agent"', "max_steps=30"]


def thesis_stack(overrides=SMALL, n=8):
    base = CTFVectorEnv("thesis", num_envs=n, opponent=POOL, overrides=overrides)
    return EpisodeStatistics(FrameStack(SensorNoise(base, p_miss=0.1, p_misplace=0.1), 4))


def scouts_stack():
    base = CTFVectorEnv("scouts", num_envs=8, opponent=POOL, overrides=SCOUTS)
    return EpisodeStatistics(FrameStack(SensorNoise(base, p_miss=0.1, p_misplace=0.1), 4))


def actions(env, rng, steps):
    shape = (env.num_envs, getattr(env, "unwrapped", env).n_agents)
    return [rng.integers(0, 5, shape) for _ in range(steps)]


def play(env, acts):
    """What the learner sees: obs, rewards, terminated, truncated, winners, final obs, adaptations."""
    rec = []
    for a in acts:
        obs, rew, term, trunc, info = env.step(a)
        rec.append(
            (
                obs.copy(),
                rew.copy(),
                term.copy(),
                trunc.copy(),
                info["winner"].copy(),
                None if info["final_obs"] is None else info["final_obs"].copy(),
                repr(info.get("adaptations")),
                repr(info.get("episode")),
            )
        )
    return rec


def assert_same(a, b, where="state"):
    """Deep equality of plain data, with numpy dtypes compared too."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), where
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        assert np.array_equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{where}: keys {sorted(set(a) ^ set(b))}"
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} vs {b!r}"


def assert_same_run(ref, got):
    assert len(ref) == len(got)
    for t, (r, g) in enumerate(zip(ref, got, strict=True)):
        for name, x, y in zip(("obs", "rew", "term", "trunc", "winner", "final_obs", "adapt", "ep"), r, g, strict=True):
            if isinstance(x, np.ndarray):
                assert x.dtype == y.dtype and np.array_equal(x, y), f"step {t}: {name} differs"
            else:
                assert x == y, f"step {t}: {name} differs"


@pytest.mark.parametrize("overrides", [SMALL, SMALL + ["max_steps=20"]], ids=["thesis", "short-episodes"])
def test_wrapped_stack_resumes_exactly(overrides):
    env = thesis_stack(overrides)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    play(env, actions(env, rng, 37))
    saved = env.get_state()
    acts = actions(env, rng, 60)
    ref = play(env, acts)
    if len(overrides) > 1:
        assert sum(int((r[2] | r[3]).sum()) for r in ref) >= 16, "autoresets exercised"
    fresh = thesis_stack(overrides)
    fresh.reset(seed=12345)
    fresh.set_state(saved)
    assert_same_run(ref, play(fresh, acts))
    assert_same(env.get_state(), fresh.get_state())
    assert fresh.summary() == env.summary()


def test_torch_round_trip_is_exact(tmp_path):
    torch = pytest.importorskip("torch")
    env = thesis_stack(SMALL + ["max_steps=20"])
    env.reset(seed=4)
    rng = np.random.default_rng(1)
    play(env, actions(env, rng, 37))
    saved = env.get_state()
    path = tmp_path / "env.pt"
    torch.save(state_to_tensors(saved), path)
    loaded = state_from_tensors(torch.load(path, weights_only=True))
    assert_same(saved, loaded)  # dtypes exact, uint64 random streams included
    assert loaded["game"]["rng"].dtype == np.uint64 and loaded["game"]["rng"].max() > 2**63
    acts = actions(env, rng, 60)
    ref = play(env, acts)
    fresh = thesis_stack(SMALL + ["max_steps=20"])
    fresh.reset(seed=777)
    fresh.set_state(loaded)
    assert_same_run(ref, play(fresh, acts))


def test_tensor_helpers_keep_every_dtype_and_plain_values(tmp_path):
    torch = pytest.importorskip("torch")
    d = {
        "a": {
            str(k): np.arange(6).astype(k).reshape(2, 3)
            for k in ("bool", "uint8", "int8", "int16", "uint16", "int32", "uint32", "int64", "float32", "float64")
        },
        "big": np.array([0, 2**64 - 1, 2**63 + 7], np.uint64),
        "scalar": np.array(5, np.int32),
        "empty": np.zeros((0, 4), np.int16),
        "list": [1, 2.5, "x", True, [np.float32(1.5)]],
    }
    torch.save(state_to_tensors(d), tmp_path / "d.pt")
    back = state_from_tensors(torch.load(tmp_path / "d.pt", weights_only=True))
    d["list"][4][0] = 1.5  # numpy scalars come back as Python scalars
    assert_same(d, back)
    with pytest.raises(TypeError, match="object"):
        state_to_tensors({"x": object()})


def test_scouts_agent_mode_fog_memory_with_pending_adaptation():
    env = scouts_stack()
    base = env.unwrapped
    assert not base.config.obs.full and base.config.blue.n_air > 0
    env.reset(seed=5)
    rng = np.random.default_rng(2)
    play(env, actions(env, rng, 33))
    base.adapt("red", speed=2, when="reset")  # applied to each game at its next episode start
    play(env, actions(env, rng, 4))
    games = np.arange(8) % 2 == 0
    base.adapt("blue", unit="air", vision=2.0, games=games)  # reported in the next step's info
    assert base._scheduled and base._scheduled[0][0].any(), "an adaptation is pending at save time"
    saved = env.get_state()
    assert saved["observer"]["seen"].any() and "out" in saved["observer"]
    acts = actions(env, rng, 60)
    ref = play(env, acts)
    assert not base._scheduled, "the pending adaptation was applied during the replayed steps"
    assert ref[0][6] != "None"
    fresh = scouts_stack()
    fresh.reset(seed=99)
    fresh.set_state(saved)
    assert_same_run(ref, play(fresh, acts))
    assert fresh.unwrapped.config == base.config
    assert_same(env.get_state(), fresh.get_state())


def test_fog_and_adaptation_schedule_resume_exactly():
    def stack():
        base = CTFVectorEnv("scouts", num_envs=6, opponent="roomba", overrides=SMALL + ["max_steps=25"])
        sched = [(40, {"team": "red", "speed": 2}), (70, {"team": "red", "unit": "air", "vision": 1.0})]
        return AdaptationSchedule(Fog(base, vision=3.0), sched)

    env = stack()
    env.reset(seed=8)
    rng = np.random.default_rng(3)
    play(env, actions(env, rng, 37))
    saved = env.get_state()
    acts = actions(env, rng, 60)
    ref = play(env, acts)
    assert env._next == 2
    fresh = stack()  # never reset: buffers are allocated lazily
    fresh.set_state(saved)
    assert_same_run(ref, play(fresh, acts))
    assert fresh._next == 2 and fresh.steps == env.steps


def test_composition_change_and_map_pool_change_are_restored():
    def make():
        return CTFVectorEnv("thesis", num_envs=6, opponent=["astar", "patrol"], overrides=SMALL + ["max_steps=20"])

    env = make()
    env.reset(seed=1)
    rng = np.random.default_rng(4)
    for a in actions(env, rng, 7):
        env.step(a)
    env.set_composition("red", n_ground=3)
    pending = env.get_state()  # composition pending, a reset is due
    env.reset(seed=2)
    env.set_map_pool(MapConfig(bank_size=8, bank_seed=11))
    for a in actions(env, rng, 12):
        env.step(a)
    saved = env.get_state()
    acts = actions(env, rng, 40)
    ref = play(env, acts)
    fresh = make()
    fresh.set_state(saved)
    assert fresh.layout.n_ground == (4, 3) and len(fresh.engine.pool) == 8
    assert_same_run(ref, play(fresh, acts))

    fresh = make()
    fresh.reset(seed=0)
    fresh.set_state(pending)
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(np.zeros((6, 4), np.int64))
    fresh.reset(seed=2)
    assert fresh.layout.n_ground == (4, 3)


@pytest.mark.parametrize("name", [*OPPONENTS, "sampler"])
def test_opponent_state_round_trip(name):
    cfg = preset("thesis")
    spec = POOL if name == "sampler" else name
    env = CTFVectorEnv(cfg, num_envs=5, opponent="random", overrides=SMALL + ["max_steps=15"])
    opp = make_opponent(spec, env.config, 1)
    env.reset(seed=6)
    opp.seed(np.arange(5) + 6)
    opp.reset(env.state)
    rng = np.random.default_rng(5)
    for _ in range(9):
        env.step(rng.integers(0, 5, (5, 4)))
        opp.act(env.state)
    saved_env, saved_opp = env.get_state(), opp.get_state()
    ref = []
    for _ in range(20):
        ref.append(opp.act(env.state))
        env.step(rng.integers(0, 5, (5, 4)))
    env.set_state(saved_env)
    twin = make_opponent(spec, env.config, 1)  # never used: nothing allocated yet
    twin.set_state(saved_opp)
    rng = np.random.default_rng(5)
    for _ in range(9):
        rng.integers(0, 5, (5, 4))
    for t in range(20):
        assert np.array_equal(twin.act(env.state), ref[t]), f"step {t}"
        env.step(rng.integers(0, 5, (5, 4)))
    # an unallocated state restored into a used opponent drops its buffers again
    used = make_opponent(spec, env.config, 1)
    used.set_state(make_opponent(spec, env.config, 1).get_state())
    assert used._n == -1 and used.rng is None and not hasattr(used, "_episode")


def test_mismatches_raise_naming_them_and_change_nothing():
    env = thesis_stack()
    env.reset(seed=0)
    env.step(np.zeros((8, 4), np.int64))
    saved = env.get_state()

    with pytest.raises(ValueError, match="num_envs"):
        thesis_stack(n=4).set_state(saved)
    scouts = EpisodeStatistics(
        FrameStack(
            SensorNoise(CTFVectorEnv("scouts", num_envs=8, opponent=POOL, overrides=SMALL), p_miss=0.1, p_misplace=0.1),
            4,
        )
    )
    with pytest.raises(ValueError, match=r"config mismatch.*blue\.n_air"):
        scouts.set_state(saved)
    with pytest.raises(ValueError, match=r"config mismatch.*map\.bank_seed"):
        thesis_stack(SMALL + ["map.bank_seed=3"]).set_state(saved)
    other_bank = load_bank(MapConfig(bank_size=16, bank_seed=9), min_spawn=4)
    other = CTFVectorEnv("thesis", num_envs=8, opponent=POOL, overrides=SMALL, pool=other_bank)
    with pytest.raises(ValueError, match="map pool mismatch"):
        EpisodeStatistics(FrameStack(SensorNoise(other, p_miss=0.1, p_misplace=0.1), 4)).set_state(saved)
    base = CTFVectorEnv("thesis", num_envs=8, opponent=POOL, overrides=SMALL)
    with pytest.raises(ValueError, match="wrapper stack mismatch"):
        base.set_state(saved)
    with pytest.raises(ValueError, match="wrapper stack mismatch"):
        FrameStack(SensorNoise(base, p_miss=0.1, p_misplace=0.1), 4).set_state(saved)
    with pytest.raises(ValueError, match="wrapper stack mismatch"):
        FrameStack(EpisodeStatistics(SensorNoise(base, p_miss=0.1, p_misplace=0.1)), 4).set_state(saved)
    with pytest.raises(ValueError, match="FrameStack mismatch: k"):
        EpisodeStatistics(FrameStack(SensorNoise(base, p_miss=0.1, p_misplace=0.1), 2)).set_state(saved)
    with pytest.raises(ValueError, match="SensorNoise mismatch: p_miss"):
        EpisodeStatistics(FrameStack(SensorNoise(base, p_miss=0.2, p_misplace=0.1), 4)).set_state(saved)
    astar = CTFVectorEnv("thesis", num_envs=8, opponent="astar", overrides=SMALL)
    with pytest.raises(ValueError, match="opponent mismatch"):
        EpisodeStatistics(FrameStack(SensorNoise(astar, p_miss=0.1, p_misplace=0.1), 4)).set_state(saved)
    fewer = CTFVectorEnv("thesis", num_envs=8, opponent=POOL[:4], overrides=SMALL)
    with pytest.raises(ValueError, match="opponent mismatch"):
        EpisodeStatistics(FrameStack(SensorNoise(fewer, p_miss=0.1, p_misplace=0.1), 4)).set_state(saved)
    blue = CTFVectorEnv("thesis", num_envs=8, team="red", opponent=POOL, overrides=SMALL)
    with pytest.raises(ValueError, match="team mismatch"):
        EpisodeStatistics(FrameStack(SensorNoise(blue, p_miss=0.1, p_misplace=0.1), 4)).set_state(saved)

    # a refused state leaves the target untouched
    target = thesis_stack()
    target.reset(seed=1)
    before = target.get_state()
    bad = dict(saved, pool_digest="0" * 64)
    with pytest.raises(ValueError, match="map pool mismatch"):
        target.set_state(bad)
    assert_same(before, target.get_state())
