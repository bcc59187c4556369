"""Observation tests: channels, canonical orientation, partial observability, fog, crops, fast path."""

from __future__ import annotations

import numpy as np
import pytest

from hrlctf.game.config import GameConfig, MapConfig, ObsConfig, TeamConfig, preset
from hrlctf.game.engine import Engine
from hrlctf.game.observe import (
    EN_F,
    EN_G,
    N_CHANNELS,
    OBST,
    OWN_A,
    OWN_F,
    OWN_G,
    TERR,
    VIS,
    Observer,
    clock_plane,
    team_frames,
    to_world_actions,
)

from ..conftest import place, scenario


def _cfg(**kw) -> GameConfig:
    return preset("thesis").replace(map=MapConfig(bank_size=16), **kw)


def test_channels_of_a_known_state():
    eng, s = scenario(1, 1)
    place(s, [(2, 2), (6, 6)])
    f = team_frames(s, 0, True, np.zeros((1, N_CHANNELS, 9, 9), np.uint8))[0]
    assert f[OWN_G, 2, 2] == 1 and f[OWN_G].sum() == 1
    assert f[EN_G, 6, 6] == 1 and f[EN_G].sum() == 1
    assert f[OWN_F, 4, 0] == 1 and f[EN_F, 4, 8] == 1
    assert f[TERR, :, :4].all() and not f[TERR, :, 5:].any()
    assert f[VIS].all() and not f[OBST].any()


def test_red_sees_itself_on_the_same_side():
    eng = Engine(_cfg())
    s = eng.new_state(16, seeds=0)
    n = s.n_games
    b = team_frames(s, 0, True, np.zeros((n, N_CHANNELS, 20, 20), np.uint8))
    r = team_frames(s, 1, True, np.zeros((n, N_CHANNELS, 20, 20), np.uint8))
    rot = b[:, :, ::-1, ::-1]
    assert np.array_equal(r[:, OBST], rot[:, OBST])
    assert np.array_equal(r[:, OWN_G], rot[:, EN_G]) and np.array_equal(r[:, EN_G], rot[:, OWN_G])
    assert np.array_equal(r[:, OWN_F], rot[:, EN_F])
    # on a rotate-symmetric map the own territory is the same picture for both teams
    assert np.array_equal(r[:, TERR], b[:, TERR])
    # red's "right" in its frame is world "left"
    assert to_world_actions(np.array([0, 1, 2, 3, 4]), 1).tolist() == [0, 3, 4, 1, 2]


def test_incremental_fast_path_equals_full_rebuild():
    eng = Engine(_cfg(blue=TeamConfig(n_ground=4, n_air=2)))
    s = eng.new_state(32, seeds=5)
    fast = Observer(s, 1, full=True)
    fast.observe(s)
    rng = np.random.default_rng(0)
    for _ in range(120):
        res = eng.step(s, rng.integers(0, 5, (32, s.layout.n_units)))
        done = res.terminated | res.truncated
        eng.reset(s, done)
        got = fast.observe(s, done)
        want = team_frames(s, 1, True, np.zeros_like(got))
        assert np.array_equal(got, want)


def test_partial_observability_and_fog_memory():
    cfg_kw = dict(blue=TeamConfig(n_ground=1), red=TeamConfig(n_ground=1))
    eng, s = scenario(**cfg_kw)
    s.vision[:] = 2.0
    place(s, [(0, 0), (8, 8)])
    f = team_frames(s, 0, False, np.zeros((1, N_CHANNELS, 9, 9), np.uint8))[0]
    yy, xx = np.mgrid[:9, :9]
    disc = (yy**2 + xx**2) <= 4
    assert np.array_equal(f[VIS].astype(bool), disc)
    assert not f[:, ~disc].any(), "hidden cells carry nothing"
    assert f[EN_G].sum() == 0 and f[OWN_G, 0, 0] == 1
    assert f[EN_F].sum() == 0  # red flag at (4, 8) is hidden
    # fog memory: walk right; cells seen before keep their static channels
    obs = Observer(s, 0, full=False, fog_memory=True)
    first = obs.observe(s).copy()
    s.pos[0, 0] = (0, 4)
    later = obs.observe(s, np.zeros(1, np.bool_))
    assert later[0, TERR, 0, 0] == 1 and later[0, VIS, 0, 0] == 0
    assert first[0, TERR, 0, 6] == 0 and later[0, TERR, 0, 6] == 0  # red territory: not own
    assert later[0, VIS, 0, 6] == 1


def test_agent_crops_are_egocentric_and_padded():
    eng, s = scenario(2, 1)
    place(s, [(0, 0), (4, 4), (8, 8)])
    obs = Observer(s, 0, full=True, mode="agent", self_channel=True)
    o = obs.observe(s)
    assert o.shape == (1, 2, N_CHANNELS + 1, 17, 17)
    a0 = o[0, 0]
    assert a0[OWN_G, 8, 8] == 1 and a0[-1, 8, 8] == 1 and a0[-1].sum() == 1
    assert a0[OBST, :8, :].all() and a0[OBST, :, :8].all()  # off-map above/left reads as obstacle
    assert a0[EN_G, 16, 16] == 1  # the enemy at (8, 8) is 8 down, 8 right
    a1 = o[0, 1]
    assert not a1[OBST, 4:13, 4:13].any() and a1[OBST, :4].all() and a1[OBST, 13:].all()
    assert a1[OWN_G, 8, 8] == 1 and a1[OWN_G, 4, 4] == 1
    s.alive[0, 1] = False
    o = obs.observe(s, np.zeros(1, np.bool_))
    assert not o[0, 1].any(), "a dead agent sees nothing"


@pytest.mark.parametrize("mode,self_channel", [("team", False), ("team", True), ("agent", False)])
def test_observer_shapes(mode, self_channel):
    cfg = _cfg(obs=ObsConfig(full=False, mode=mode, self_channel=self_channel),
               blue=TeamConfig(n_ground=3, n_air=1))
    eng = Engine(cfg)
    s = eng.new_state(3, seeds=0)
    o = Observer(s, 0, full=False, mode=mode, self_channel=self_channel).observe(s)
    c = N_CHANNELS + int(self_channel)
    expect = {"team": (3, c, 20, 20) if not self_channel else (3, 4, c, 20, 20),
              "agent": (3, 4, c, 39, 39)}[mode]
    assert o.shape == expect and o.dtype == np.uint8
    assert o.max() <= 1
    if mode == "team" and not self_channel:
        assert o[:, OWN_A].sum() == 3  # each game shows its one UAV


def test_refresh_keeps_fog_memory():
    eng = Engine(_cfg(obs=ObsConfig(full=False, fog_memory=True)))
    s = eng.new_state(2, seeds=0)
    obs = Observer(s, 0, full=False, fog_memory=True)
    obs.observe(s)
    rng = np.random.default_rng(0)
    for _ in range(10):
        eng.step(s, rng.integers(0, 5, (2, 8)))
        obs.observe(s, np.zeros(2, np.bool_))
    seen = obs.seen.copy()
    obs.refresh(s)
    assert np.array_equal(obs.seen, seen) and seen.sum() > 0


def test_clock_plane_is_a_thermometer_of_the_elapsed_fraction():
    out = np.full((4, 2, 5, 8), 7, np.uint8)  # (N, agents, H, W), 40 cells
    clock_plane(np.array([0, 50, 100, 250]), 200, out)
    assert not out[0].any()
    assert out[1].sum() == 2 * 10 and out[1, :, 1, :2].all() and not out[1, :, 1, 2:].any()
    assert out[2].sum() == 2 * 20 and out[2, :, :2].all() and out[2, :, 2, :4].all()
    assert not out[2, :, 2, 4:].any() and not out[2, :, 3:].any()
    assert out[3].all(), "past the limit the plane is full, never more"
    assert set(np.unique(out)) <= {0, 1}
    with pytest.raises(ValueError, match="max_steps"):
        clock_plane(np.zeros(1), 0, out[:1])


@pytest.mark.parametrize("mode,self_channel", [("team", False), ("team", True), ("agent", False), ("agent", True)])
def test_clock_channel_is_appended_and_leaves_the_rest(mode, self_channel):
    cfg = _cfg(obs=ObsConfig(mode=mode, self_channel=self_channel, clock=True))
    eng = Engine(cfg)
    s = eng.new_state(6, seeds=3)
    plain = Observer(s, 1, mode=mode, self_channel=self_channel)
    timed = Observer.for_game(s, 1, cfg)
    assert timed.clock_steps == cfg.max_steps == 200
    assert timed.shape[:-3] == plain.shape[:-3] and timed.shape[-3] == plain.shape[-3] + 1
    rng = np.random.default_rng(1)
    for step in range(60):
        res = eng.step(s, rng.integers(0, 5, (6, s.layout.n_units)))
        done = res.terminated | res.truncated
        eng.reset(s, done)
        want, got = plain.observe(s, done).copy(), timed.observe(s, done)
        assert np.array_equal(got[..., :-1, :, :], want), f"step {step}: the other channels changed"
        clock = got[..., -1, :, :].reshape(6, -1, got.shape[-2] * got.shape[-1]).sum(-1)
        cells = got.shape[-2] * got.shape[-1]
        expect = np.rint(np.asarray(s.t) * cells / 200).astype(int)
        if mode == "agent":
            alive = s.alive[:, s.layout.team_units(1)]
            assert np.array_equal(clock, np.where(alive, expect[:, None], 0)), "dead agents' crops stay zero"
        else:
            assert np.array_equal(clock, np.broadcast_to(expect[:, None], clock.shape))
    assert (np.asarray(s.t) > 0).any()


def test_clock_is_off_by_default_and_in_the_env_spaces():
    from hrlctf.envs.vector import CTFVectorEnv

    assert ObsConfig().clock is False
    cfg = _cfg(obs=ObsConfig(mode="agent", clock=True))
    env = CTFVectorEnv(cfg, num_envs=2, opponent="stay", seed=0)
    assert env.single_observation_space.shape == (4, N_CHANNELS + 1, 39, 39)
    obs, _ = env.reset(seed=0)
    assert env.single_observation_space.contains(obs[0])
    assert not obs[..., -1, :, :].any(), "t = 0: an empty clock"
    for _ in range(10):
        obs, *_ = env.step(np.zeros((2, 4), np.int64))
    assert np.array_equal(obs[:, :, -1].reshape(2, 4, -1).sum(-1), np.full((2, 4), round(10 * 39 * 39 / 200)))
