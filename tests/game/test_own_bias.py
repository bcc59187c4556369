"""Combat counts a unit's own team strength bias (``GameConfig.own_bias``, gym-cap's ``_interaction``)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hrlctf.game.config import ConfigError, GameConfig, MapConfig, TeamConfig, UnitStats
from hrlctf.game.engine import Engine, interact, state_from_positions
from hrlctf.game.rng import uniform
from hrlctf.game.state import GameState

H = W = 5


def tol(p: float, n: int) -> float:
    """A 4-sigma binomial bound on an observed survival rate of ``n`` games with true rate ``p`` (false-alarm
    rate about 6e-5 per check)."""
    return 4.0 * np.sqrt(p * (1.0 - p) / n)


def lone_duel(red_cell: tuple[int, int], own_bias: bool | None, n: int, seed: int = 7) -> tuple[GameState, np.ndarray]:
    """``n`` games of one blue unit at (2, 2) next to one red unit at ``red_cell``; red has strength bias +1,
    territory bias 2; columns 0-2 are blue territory, 3-4 red. Returns the state and the survival of (blue, red).
    ``own_bias=None`` plays the defaults (the option not named anywhere)."""
    opt = {} if own_bias is None else {"own_bias": own_bias}
    cfg = GameConfig(map=MapConfig(height=H, width=W), blue=TeamConfig(n_ground=1),
                     red=TeamConfig(n_ground=1, strength_bias=1.0), territory_bias=2.0, **opt)
    terr = np.zeros((H, W), np.int8)
    terr[:, 3:] = 1
    flags = np.array([[4, 0], [0, 4]])
    pos = np.array([[2, 2], list(red_cell)])
    state = state_from_positions(cfg, np.zeros((n, H, W), np.uint8), np.repeat(terr[None], n, 0),
                                 np.repeat(flags[None], n, 0), np.repeat(pos[None], n, 0), seeds=seed)
    _, res = interact(state, cfg.territory_bias, **opt)
    return state, 1.0 - res.died.mean(axis=0)


N = 20_000


@pytest.mark.parametrize("own_bias, p_red", [(True, 3 / 4), (False, 2 / 3)])
def test_lone_strong_defender_at_home(own_bias, p_red):
    # red at home (3 > 2 is red territory): F = 1 (own bias) + 2 (territory), E = 1 -> 3/4 (gym-cap); 2/3 without
    _, surv = lone_duel((2, 3), own_bias, N)
    assert abs(surv[1] - p_red) <= tol(p_red, N), surv
    # blue is in its own territory too: F = 0 + 2, E = 1 + 1 (red's strength with its bias) -> 1/2 either way
    assert abs(surv[0] - 0.5) <= tol(0.5, N), surv


@pytest.mark.parametrize("own_bias, p_red", [(True, 1 / 4), (False, 0.0)])
def test_lone_strong_raider_in_enemy_territory(own_bias, p_red):
    # red in blue territory: F = 1 (own bias), E = 1 + 2 (territory) -> 1/4 (gym-cap); F = 0 -> certain death without
    _, surv = lone_duel((2, 1), own_bias, N)
    if p_red == 0.0:
        assert surv[1] == 0.0
    else:
        assert abs(surv[1] - p_red) <= tol(p_red, N), surv
    assert abs(surv[0] - 0.5) <= tol(0.5, N), surv  # blue at home: F = 2, E = 2


def test_by_default_a_strong_lone_unit_survives_as_in_the_old_simulation():
    _, home = lone_duel((2, 3), None, N, seed=1)
    _, raid = lone_duel((2, 1), None, N, seed=2)
    assert abs(home[1] - 3 / 4) <= tol(3 / 4, N), home
    assert abs(raid[1] - 1 / 4) <= tol(1 / 4, N), raid


def test_default_is_the_old_simulations_rule_and_the_option_is_checked():
    assert GameConfig().own_bias is True
    state, _ = lone_duel((2, 3), True, 1)
    assert state.strength_bias[0].tolist() == [0.0, 1.0] and state.strength[0].tolist() == [1.0, 2.0]
    with pytest.raises(ConfigError, match="own_bias = 1 is not allowed; expected true or false"):
        GameConfig(own_bias=1)
    state, _ = lone_duel((2, 3), True, 4)
    with pytest.raises(ValueError, match="own_bias"):
        interact(state, 2.0, "yes")


# ------------------------------------------------------------------ the engine: bias 0 plays the same game


def _play(cfg: GameConfig, pool, n: int = 48, steps: int = 120, seed: int = 3) -> list[np.ndarray]:
    eng = Engine(cfg, pool, parallel=False)
    state = eng.new_state(n, seeds=seed)
    rng = np.random.default_rng(seed)
    trace = []
    for _ in range(steps):
        res = eng.step(state, rng.integers(0, 5, (n, state.layout.n_units)).astype(np.int8))
        trace += [state.pos.copy(), state.alive.copy(), state.rng.copy(), state.winner.copy(), res.died.copy(),
                  res.killers.copy(), res.agent_reward.copy(), res.captured_by.copy()]
        eng.reset(state, state.done)
    return trace


def test_engine_trajectories_identical_for_bias_zero():
    base = GameConfig(map=MapConfig(height=9, width=9, bank_size=8), blue=TeamConfig(n_ground=3, n_air=1),
                      red=TeamConfig(n_ground=3), territory_bias=2.0, max_steps=40)
    pool = Engine(base).pool
    on = _play(base.replace(own_bias=True), pool)
    off = _play(base.replace(own_bias=False), pool)
    assert all(np.array_equal(a, b) for a, b in zip(on, off, strict=True))
    # with a bias the option changes the game (the engine passes the state's biases down)
    strong = base.replace(red=TeamConfig(n_ground=3, strength_bias=1.0))
    on = _play(strong.replace(own_bias=True), pool)
    off = _play(strong.replace(own_bias=False), pool)
    assert not all(np.array_equal(a, b) for a, b in zip(on, off, strict=True))


def test_adapting_a_bias_updates_the_bias_combat_counts():
    from hrlctf.envs.vector import CTFVectorEnv

    env = CTFVectorEnv(GameConfig(map=MapConfig(height=9, width=9, bank_size=4), blue=TeamConfig(n_ground=2),
                                  red=TeamConfig(n_ground=2)), num_envs=3, opponent="stay")
    env.reset(seed=0)
    red = env.layout.team_units(1)
    env.adapt("red", games=np.array([True, False, True]), strength_bias=1.0)
    assert env.state.strength_bias[:, red].tolist() == [[1.0, 1.0], [0.0, 0.0], [1.0, 1.0]]
    env.adapt("red", strength=2.0)  # the base strength changes, the bias stays
    assert env.state.strength[:, red].tolist() == [[3.0, 3.0], [2.0, 2.0], [3.0, 3.0]]
    assert env.state.strength_bias[:, red].tolist() == [[1.0, 1.0], [0.0, 0.0], [1.0, 1.0]]
    assert (env.state.strength_bias[:, env.layout.team_units(0)] == 0.0).all()


# ------------------------------------------------------------------ property: the kernel is eq. 3.1 with/without


def reference_combat(state: GameState, territory_bias: float, own_bias: bool):
    """Eq. 3.1 in plain Python, the kernel's draw order: ``own_bias=False`` is the rule as it was before the option
    (F = the other friendly units only), ``True`` adds the unit's own team bias to F."""
    s = state.copy()
    n, u = s.n_games, s.layout.n_units
    team, air = s.layout.team, s.layout.is_air
    died = np.zeros((n, u), np.bool_)
    killers = np.zeros((n, u), np.uint64)
    for i in range(n):
        for j in range(u):
            if air[j] or not s.alive[i, j]:
                continue
            f = e = 0.0
            mask = 0
            rj, cj = int(s.pos[i, j, 0]), int(s.pos[i, j, 1])
            for k in range(u):
                if k == j or air[k] or not s.alive[i, k]:
                    continue
                dr, dc = float(s.pos[i, k, 0] - rj), float(s.pos[i, k, 1] - cj)
                rr = s.attack_range[i, k]
                if dr * dr + dc * dc < rr * rr:
                    if team[k] == team[j]:
                        f += float(s.strength[i, k])
                    elif s.strength[i, k] > 0.0:
                        e += float(s.strength[i, k])
                        mask |= 1 << k
            if e <= 0.0:
                continue
            if own_bias:
                f += float(s.strength_bias[i, j])
            t = team[j]
            home = s.territory[i, rj, cj] == t or (rj == s.flags[i, t, 0] and cj == s.flags[i, t, 1])
            if home:
                f += territory_bias
            else:
                e += territory_bias
            p = f / (f + e) if f + e > 0.0 else 0.0
            if uniform(s.rng, i) >= p:
                died[i, j] = True
                killers[i, j] = np.uint64(mask)
        s.alive[i] &= ~died[i]
    return s, died, killers


@st.composite
def duels(draw):
    h, w = draw(st.integers(5, 7)), draw(st.integers(5, 7))
    nb, nr = draw(st.integers(1, 3)), draw(st.integers(1, 3))
    air = draw(st.integers(0, 1))
    biases = st.sampled_from([0.0, 0.5, 1.0, 2.0])
    stats = st.builds(UnitStats, strength=st.sampled_from([0.0, 1.0, 1.5]),
                      attack_range=st.sampled_from([0.0, 1.5, 2.0, 3.0]))
    blue = TeamConfig(n_ground=nb, n_air=air, ground=draw(stats), strength_bias=draw(biases))
    red = TeamConfig(n_ground=nr, ground=draw(stats), strength_bias=draw(biases))
    tb = draw(st.sampled_from([0.0, 1.0, 2.0]))
    cfg = GameConfig(map=MapConfig(height=h, width=w), blue=blue, red=red, territory_bias=tb)
    u = cfg.n_units
    n = 3
    cells = draw(st.lists(st.permutations(range(h * w)).map(lambda p: p[:u]), min_size=n, max_size=n))
    pos = np.array([[(c // w, c % w) for c in game] for game in cells])
    terr = np.array(draw(st.lists(st.lists(st.integers(0, 2), min_size=h * w, max_size=h * w), min_size=n,
                                  max_size=n)), np.int8).reshape(n, h, w)
    flags = np.array(draw(st.lists(st.tuples(st.integers(0, h - 1), st.integers(0, w - 1)), min_size=2 * n,
                                   max_size=2 * n))).reshape(n, 2, 2)
    alive = np.array(draw(st.lists(st.booleans(), min_size=n * u, max_size=n * u))).reshape(n, u)
    seed = draw(st.integers(0, 2**64 - 1))
    state = state_from_positions(cfg, np.zeros((n, h, w), np.uint8), terr, flags, pos, alive, seeds=seed)
    return cfg, state


@settings(max_examples=150, deadline=None)
@given(duels(), st.booleans())
def test_combat_kernel_matches_eq_3_1_with_and_without_own_bias(case, own_bias):
    cfg, state = case
    new, res = interact(state, cfg.territory_bias, own_bias)
    ref, died, killers = reference_combat(state, cfg.territory_bias, own_bias)
    assert np.array_equal(res.died, died)
    assert np.array_equal(res.killers, killers)
    assert np.array_equal(new.alive, ref.alive)
    assert np.array_equal(new.rng, ref.rng)
