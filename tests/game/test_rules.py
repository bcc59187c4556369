"""Rule tests of the engine: moves, conflicts, combat frequencies, capture, end, rewards, invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hrlctf.game.config import GameConfig, MapConfig, TeamConfig, UnitStats, preset
from hrlctf.game.engine import Engine, interact
from hrlctf.game.state import BLUE, DRAW, RED

from ..conftest import place, scenario

STAY, UP, RIGHT, DOWN, LEFT = range(5)

WALLED_9x9 = """
symmetry: rotate
.........
..#......
.........
.........
B.......R
.........
.........
......#..
.........
"""


def tol(p: float, n: int, z: float = 4.5) -> float:
    """Binomial tolerance for a frequency of ``n`` trials with probability ``p``."""
    return z * math.sqrt(max(p * (1 - p), 1e-12) / n) + 1.0 / n


def step_all(eng, state, acts):
    a = np.broadcast_to(np.asarray(acts, np.int8), (state.n_games, state.layout.n_units)).copy()
    return eng.step(state, a)


# ---------------------------------------------------------------------------- combat


@pytest.mark.parametrize(
    "bias, p_defender, p_intruder",
    [(1.0, 0.5, 0.0), (2.0, 2 / 3, 0.0), (0.0, 0.0, 0.0)],
)
def test_lone_intruder_vs_lone_defender(bias, p_defender, p_intruder):
    n = 4000
    eng, s = scenario(1, 1, n_games=n, territory_bias=bias)
    place(s, [(2, 2), (2, 3)])  # blue defender at home, red intruder next to it in blue territory
    _, res = interact(s, bias)
    surv_b = 1 - res.died[:, 0].mean()
    surv_r = 1 - res.died[:, 1].mean()
    # exact eq. 3.1: defender F = bias, E = 1; intruder F = 0, E = 1 + bias
    assert abs(surv_b - p_defender) <= tol(p_defender, n)
    assert abs(surv_r - p_intruder) <= tol(p_intruder, n)


def test_two_defenders_vs_one_intruder_matches_formula():
    n = 4000
    eng, s = scenario(2, 1, n_games=n, territory_bias=1.0)
    place(s, [(2, 2), (3, 3), (2, 3)])
    _, res = interact(s, 1.0)
    p = 2 / 3  # each defender: F = 1 (the other) + 1 (home), E = 1
    for k in (0, 1):
        assert abs((1 - res.died[:, k].mean()) - p) <= tol(p, n)
    # intruder: F = 0, E = 2 + 1 -> always dies; both defenders credited
    assert res.died[:, 2].all()
    assert (res.killers[:, 2] == np.uint64(0b011)).all()


def test_strength_bias_and_attack_range():
    n = 4000
    red = TeamConfig(n_ground=1, strength_bias=1.0)
    eng, s = scenario(blue=TeamConfig(n_ground=1), red=red, n_games=n, territory_bias=1.0)
    place(s, [(2, 2), (2, 3)])
    _, res = interact(s, 1.0)
    p = 1 / 3  # blue: F = 0 + 1 (home), E = 2 (red strength 1 + bias 1)
    assert abs((1 - res.died[:, 0].mean()) - p) <= tol(p, n)
    # out of range: distance 2 is not < 2
    place(s, [(2, 2), (2, 4)])
    _, res = interact(s, 1.0)
    assert not res.died.any()


def test_unit_on_own_flag_counts_as_home():
    n = 4000
    eng, s = scenario(1, 1, n_games=n, territory_bias=1.0)
    place(s, [(4, 0), (4, 1)])  # blue on its own flag; red next to it
    _, res = interact(s, 1.0)
    assert abs((1 - res.died[:, 0].mean()) - 0.5) <= tol(0.5, n)
    assert res.died[:, 1].all()


def test_interact_is_pure():
    eng, s = scenario(1, 1, n_games=8)
    place(s, [(2, 2), (2, 3)])
    before = s.copy()
    interact(s, 1.0)
    for name in ("pos", "alive", "rng", "t"):
        assert np.array_equal(getattr(before, name), getattr(s, name))


# ---------------------------------------------------------------------------- moves


def test_conflict_both_stay_and_no_swap():
    eng, s = scenario(1, 1)
    place(s, [(2, 2), (2, 4)])
    step_all(eng, s, [RIGHT, LEFT])  # both claim (2, 3)
    assert s.pos[0].tolist() == [[2, 2], [2, 4]]
    eng, s = scenario(1, 1, territory_bias=1e6)  # huge bias: nobody dies in blue territory... blue is home
    place(s, [(2, 2), (2, 3)])
    step_all(eng, s, [RIGHT, LEFT])  # swap attempt
    assert s.pos[0].tolist() == [[2, 2], [2, 3]]


def test_following_unit_enters_vacated_cell_and_cycles_stay():
    eng, s = scenario(2, 1)
    place(s, [(2, 1), (2, 2), (8, 8)])
    step_all(eng, s, [RIGHT, RIGHT, STAY])
    assert s.pos[0, :2].tolist() == [[2, 2], [2, 3]]
    # a 2x2 rotation of four units never passes through each other: all stay
    eng, s = scenario(4, 1)
    place(s, [(0, 0), (0, 1), (1, 1), (1, 0), (8, 8)])
    step_all(eng, s, [RIGHT, DOWN, LEFT, UP, STAY])
    assert s.pos[0, :4].tolist() == [[0, 0], [0, 1], [1, 1], [1, 0]]


def test_random_conflict_rule_is_fair_between_teams():
    n = 4000
    eng, s = scenario(1, 1, n_games=n, move_conflict="random")
    place(s, [(2, 2), (2, 4)])
    step_all(eng, s, [RIGHT, LEFT])
    blue_won = (s.pos[:, 0, 1] == 3).mean()
    red_won = (s.pos[:, 1, 1] == 3).mean()
    assert blue_won + red_won == pytest.approx(1.0)
    assert abs(blue_won - 0.5) <= tol(0.5, n)


def test_conflict_resolution_is_symmetric_between_teams():
    # the same contested situation with the teams' roles exchanged gives the exchanged result
    eng, s = scenario(2, 2)
    place(s, [(0, 2), (5, 5), (0, 4), (6, 5)])
    step_all(eng, s, [RIGHT, DOWN, LEFT, UP])
    a = s.pos[0].tolist()
    eng, s = scenario(2, 2)
    place(s, [(0, 4), (6, 5), (0, 2), (5, 5)])
    step_all(eng, s, [LEFT, UP, RIGHT, DOWN])
    b = s.pos[0].tolist()
    assert a[:2] == b[2:] and a[2:] == b[:2]


def test_edges_obstacles_speed_and_period():
    blue = TeamConfig(n_ground=1, ground=UnitStats(speed=3))
    eng, s = scenario(blue=blue, red=TeamConfig(n_ground=1), text=WALLED_9x9)
    place(s, [(1, 0), (8, 8)])
    step_all(eng, s, [RIGHT, STAY])  # walks straight, stops before the obstacle at (1, 2)
    assert s.pos[0, 0].tolist() == [1, 1]
    place(s, [(3, 0), (8, 8)])
    step_all(eng, s, [RIGHT, STAY])
    assert s.pos[0, 0].tolist() == [3, 3]
    place(s, [(0, 0), (8, 8)])
    step_all(eng, s, [UP, STAY])  # map edge
    assert s.pos[0, 0].tolist() == [0, 0]
    slow = TeamConfig(n_ground=1, ground=UnitStats(period=2))
    eng, s = scenario(blue=slow, red=TeamConfig(n_ground=1))
    place(s, [(0, 0), (8, 8)])
    cols = []
    for _ in range(4):
        step_all(eng, s, [RIGHT, STAY])
        cols.append(int(s.pos[0, 0, 1]))
    assert cols == [1, 1, 2, 2]


def test_fast_unit_run_ends_on_the_enemy_flag():
    fast = TeamConfig(n_ground=1, ground=UnitStats(speed=3))
    eng, s = scenario(blue=fast, red=TeamConfig(n_ground=1))
    place(s, [(4, 7), (0, 0)])  # one cell before red's flag at (4, 8): the run stops on it
    res = step_all(eng, s, [RIGHT, STAY])
    assert s.pos[0, 0].tolist() == [4, 8] and res.terminated[0] and s.winner[0] == BLUE
    eng, s = scenario(blue=TeamConfig(n_ground=1), red=fast)
    place(s, [(8, 8), (4, 2)])  # red runs left 3 cells but stops on blue's flag at (4, 0) after 2
    step_all(eng, s, [STAY, LEFT])
    assert s.pos[0, 1].tolist() == [4, 0] and s.winner[0] == RED
    # its own flag does not stop a run
    eng, s = scenario(blue=fast, red=TeamConfig(n_ground=1))
    place(s, [(3, 0), (0, 8)])
    step_all(eng, s, [DOWN, STAY])
    assert s.pos[0, 0].tolist() == [6, 0]


def test_uavs_fly_over_obstacles_never_die_or_capture():
    blue = TeamConfig(n_ground=1, n_air=1)  # default UAV speed: 3 cells per step
    eng, s = scenario(blue=blue, red=TeamConfig(n_ground=2), text=WALLED_9x9, n_games=200)
    # UAV at (1,1) flies right over the obstacle at (1,2) onto a red ground unit's cell (1,4)
    place(s, [(8, 0), (1, 1), (1, 4), (7, 8)])
    step_all(eng, s, [STAY, RIGHT, STAY, STAY])
    assert s.pos[:, 1].tolist() == [[1, 4]] * 200
    # a UAV on the enemy flag next to enemy ground units: no capture, no death
    place(s, [(0, 0), (4, 8), (3, 8), (5, 8)])
    res = step_all(eng, s, [STAY, STAY, STAY, STAY])
    assert s.alive[:, 1].all() and not res.terminated.any()
    # a UAV and a ground unit may occupy the same cell
    place(s, [(6, 3), (3, 3), (0, 8), (8, 8)])
    step_all(eng, s, [STAY, DOWN, STAY, STAY])
    assert s.pos[0, 1].tolist() == [6, 3] and s.pos[0, 0].tolist() == [6, 3]


# ---------------------------------------------------------------------------- end and rewards


def test_capture_ends_the_game_with_rewards():
    eng, s = scenario(1, 1)
    place(s, [(4, 7), (0, 0)])
    res = step_all(eng, s, [RIGHT, STAY])
    assert res.terminated[0] and not res.truncated[0]
    assert s.winner[0] == BLUE and s.reason[0] == 1
    assert res.captured_by[0].tolist() == [-1, 0]
    assert res.team_reward[0].tolist() == [1.0, -1.0]
    assert res.agent_reward[0].tolist() == [1.0, -1.0]
    # the finished game is left untouched until reset
    res = step_all(eng, s, [LEFT, STAY])
    assert not res.terminated[0] and s.pos[0, 0].tolist() == [4, 8]


def test_simultaneous_captures_are_a_draw():
    eng, s = scenario(1, 1)
    place(s, [(4, 7), (4, 1)])
    res = step_all(eng, s, [RIGHT, LEFT])
    assert res.terminated[0] and s.winner[0] == DRAW


def test_elimination_ends_the_game_and_kill_rewards():
    eng, s = scenario(1, 1, n_games=200, territory_bias=1.0)
    place(s, [(2, 2), (2, 3)])
    res = step_all(eng, s, [STAY, STAY])
    assert res.died[:, 1].all() and res.terminated.all()
    assert set(np.unique(s.winner)) <= {BLUE, DRAW}
    blue_alive = s.alive[:, 0]
    assert (s.winner[blue_alive] == BLUE).all() and (s.winner[~blue_alive] == DRAW).all()
    np.testing.assert_allclose(res.team_reward[blue_alive, 0], 0.25)
    eng, s = scenario(1, 1, n_games=50, end_on_elimination=False)
    place(s, [(2, 2), (2, 3)])
    res = step_all(eng, s, [STAY, STAY])
    assert not res.terminated.any()


def test_step_limit_truncates_as_draw():
    eng, s = scenario(1, 1, max_steps=3)
    place(s, [(0, 0), (8, 8)])
    for k in range(3):
        res = step_all(eng, s, [STAY, STAY])
        assert res.truncated[0] == (k == 2)
    assert not res.terminated[0] and s.winner[0] == DRAW and s.reason[0] == 3


def test_individual_rewards_credit_killers_and_capturer():
    from hrlctf.game.config import RewardConfig

    rw = RewardConfig(team_weight=0.0, individual_weight=1.0, death=-0.5)
    eng, s = scenario(2, 1, n_games=100, rewards=rw, end_on_elimination=False)
    place(s, [(2, 2), (3, 3), (2, 3)])
    res = step_all(eng, s, [STAY, STAY, STAY])
    assert res.died[:, 2].all()
    # each blue unit gets half a kill (plus -0.5 if it died too)
    expect = 0.125 + np.where(res.died[:, :2], -0.5, 0.0)
    np.testing.assert_allclose(res.agent_reward[:, :2], expect)
    # the red unit died (-0.5) and gets the full kill credit for each blue unit it took with it
    np.testing.assert_allclose(res.agent_reward[:, 2], -0.5 + 0.25 * res.died[:, :2].sum(axis=1))


def test_bad_actions_are_rejected():
    eng, s = scenario(1, 1)
    with pytest.raises(ValueError, match="shape"):
        eng.step(s, np.zeros((1, 3), np.int8))
    with pytest.raises(ValueError, match="0..4"):
        eng.step(s, np.full((1, 2), 5, np.int8))
    with pytest.raises(ValueError, match="dtype"):
        eng.step(s, np.zeros((1, 2), np.float32))


# ---------------------------------------------------------------------------- invariants


def _small_thesis(**kw) -> GameConfig:
    c = preset("thesis")
    return c.replace(map=MapConfig(bank_size=16), **kw)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), conflict=st.sampled_from(["stay", "random"]),
       air=st.integers(0, 2), speed=st.integers(1, 3))
def test_invariants_under_random_play(seed, conflict, air, speed):
    team = TeamConfig(n_ground=4, n_air=air, ground=UnitStats(speed=speed))
    cfg = _small_thesis(move_conflict=conflict, blue=team, red=TeamConfig(n_ground=3, n_air=air))
    eng = Engine(cfg)
    s = eng.new_state(8, seeds=seed)
    rng = np.random.default_rng(seed)
    ground = ~s.layout.is_air
    for _ in range(60):
        was_alive = s.alive.copy()
        was_done = s.done.copy()
        eng.step(s, rng.integers(0, 5, (8, s.layout.n_units)))
        h, w = s.shape
        assert (s.pos >= 0).all() and (s.pos[..., 0] < h).all() and (s.pos[..., 1] < w).all()
        for i in range(8):
            gp = s.pos[i, ground & s.alive[i]]
            assert not s.obstacles[i, gp[:, 0], gp[:, 1]].any()
            assert len({tuple(p) for p in gp.tolist()}) == len(gp), "two ground units share a cell"
            ap = s.pos[i, s.layout.is_air & s.alive[i]]
            assert len({tuple(p) for p in ap.tolist()}) == len(ap), "two UAVs share a cell"
        assert not (s.alive & ~was_alive).any(), "a dead unit came back to life"
        assert s.alive[:, s.layout.is_air].all()
        if s.done.any():
            mask = s.done & ~was_done
            assert (s.winner[mask] >= 0).all()
            eng.reset(s, s.done)


def test_trajectory_depends_only_on_seed_and_actions():
    cfg = _small_thesis()
    eng = Engine(cfg)
    rng = np.random.default_rng(1)
    acts = rng.integers(0, 5, (80, 8))
    single = eng.new_state(1, seeds=[12345])
    batch = eng.new_state(7, seeds=np.array([1, 2, 3, 12345, 5, 6, 7]))
    for k in range(80):
        other = rng.integers(0, 5, (7, 8))
        other[3] = acts[k]
        eng.step(single, acts[k][None])
        eng.step(batch, other)
        assert np.array_equal(single.pos[0], batch.pos[3])
        assert np.array_equal(single.alive[0], batch.alive[3])
        for st_ in (single, batch):
            if st_.done.any():
                eng.reset(st_, st_.done)
    # parallel kernel agrees with the serial one
    a = Engine(cfg, parallel=False).new_state(64, seeds=3)
    b = Engine(cfg, parallel=True).new_state(64, seeds=3)
    ea, eb = Engine(cfg, parallel=False), Engine(cfg, parallel=True)
    for _ in range(40):
        act = rng.integers(0, 5, (64, 8))
        ea.step(a, act)
        eb.step(b, act)
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.alive, b.alive)


def test_red_wins_are_possible_and_outcomes_recorded():
    eng, s = scenario(1, 1)
    place(s, [(0, 0), (4, 1)])
    step_all(eng, s, [STAY, LEFT])
    assert s.winner[0] == RED


def test_state_built_from_outside_can_be_interacted_and_observed():
    from hrlctf.game.engine import state_from_positions
    from hrlctf.game.maps import default_territory
    from hrlctf.game.observe import N_CHANNELS, OWN_G, team_frames

    cfg = GameConfig(map=MapConfig(height=9, width=9, bank_size=1), blue=TeamConfig(n_ground=1),
                     red=TeamConfig(n_ground=1), territory_bias=1.0)
    obst = np.zeros((9, 9), np.uint8)
    terr = default_territory(9, 9, "rotate")
    flags = np.array([[4, 0], [4, 8]])
    s = state_from_positions(cfg, obst, terr, flags, pos=[(2, 2), (2, 3)], seeds=0)
    _, res = interact(s, cfg.territory_bias)
    assert res.died[0, 1]  # the lone intruder always dies at bias 1
    frame = team_frames(s, 0, True, np.zeros((1, N_CHANNELS, 9, 9), np.uint8))
    assert frame[0, OWN_G, 2, 2] == 1
    eng = Engine(cfg, parse_map_for(cfg))
    eng.step(s, np.zeros((1, 2), np.int8))
    assert s.t[0] == 1
    obst[2, 2] = 1
    with pytest.raises(ValueError, match="obstacle"):
        state_from_positions(cfg, obst, terr, flags, pos=[(2, 2), (2, 3)])
    with pytest.raises(ValueError, match="share a cell"):
        state_from_positions(cfg, np.zeros((9, 9)), terr, flags, pos=[(2, 3), (2, 3)])
    with pytest.raises(ValueError, match="off the"):
        state_from_positions(cfg, np.zeros((9, 9)), terr, flags, pos=[(9, 3), (2, 3)])
    with pytest.raises(ValueError, match="pos has shape"):
        state_from_positions(cfg, np.zeros((9, 9)), terr, flags, pos=[(1, 1)])


def parse_map_for(cfg):
    from hrlctf.game.maps import parse_map

    from ..conftest import OPEN_9x9

    return parse_map(OPEN_9x9, "open")


def test_enemies_without_strength_cannot_kill_and_negative_strength_is_refused():
    from hrlctf.game.config import ConfigError

    n = 500
    weak = TeamConfig(n_ground=1, ground=UnitStats(strength=0.0))
    eng, s = scenario(blue=TeamConfig(n_ground=1), red=weak, n_games=n, territory_bias=1.0)
    place(s, [(2, 2), (2, 3)])
    _, res = interact(s, 1.0)
    assert not res.died[:, 0].any(), "a strength-0 enemy is no threat (E = 0)"
    assert res.died[:, 1].all() and (res.killers[:, 1] == np.uint64(1)).all()
    with pytest.raises(ConfigError, match="red.strength_bias"):
        GameConfig(red=TeamConfig(strength_bias=-1.5))


def test_own_flag_is_home_even_on_a_neutral_cell():
    from hrlctf.game.engine import state_from_positions
    from hrlctf.game.maps import default_territory

    cfg = GameConfig(map=MapConfig(height=9, width=9, bank_size=1), blue=TeamConfig(n_ground=1),
                     red=TeamConfig(n_ground=1), territory_bias=1.0)
    terr = default_territory(9, 9, "rotate")
    n = 4000
    flags = np.array([[4, 4], [4, 8]])  # blue's flag on the neutral centre cell
    s = state_from_positions(cfg, np.zeros((n, 9, 9)), np.repeat(terr[None], n, 0), np.repeat(flags[None], n, 0),
                             pos=np.repeat(np.array([[(4, 4), (4, 5)]]), n, 0), seeds=0)
    _, res = interact(s, 1.0)
    assert abs((1 - res.died[:, 0].mean()) - 0.5) <= tol(0.5, n)
