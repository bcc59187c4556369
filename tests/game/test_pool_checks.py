"""Hand-built map pools are checked wherever a pool enters (issue 25, item 4): ``Engine.set_pool`` / the engine's
constructor, ``CTFVectorEnv(pool=...)``, ``set_map_pool``, map files and banks loaded from the cache.

A property test breaks one map rule at a time in a random map of a random valid pool (refused, naming the map's
index and the rule) and plays random valid pools (accepted, a few steps played).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hrlctf.envs.vector import CTFVectorEnv
from hrlctf.game.config import GameConfig, MapConfig, TeamConfig, preset
from hrlctf.game.engine import Engine, MapPool, min_spawn_cells
from hrlctf.game.maps import (  # the cache's own writer, to plant a bad bank in it
    MapBank,
    MapError,
    _cache_key,
    _save_cache,
    cache_path,
    check_map,
    check_pool,
    generate_bank,
    load_bank,
)
from tests.game.test_fuzz_inputs import fuzz_settings, tally


def _cfg(h: int, w: int, symmetry: str = "rotate", n: int = 1, density: float = 0.2, size: int = 3,
         seed: int = 0) -> GameConfig:
    return GameConfig(map=MapConfig(height=h, width=w, symmetry=symmetry, obstacle_density=density, bank_size=size,
                                    bank_seed=seed),
                      blue=TeamConfig(n_ground=n), red=TeamConfig(n_ground=n), max_steps=20)


def _arrays(bank: MapBank) -> dict:
    return {f: getattr(bank, f).copy() for f in ("obstacles", "territory", "flags", "spawn")} | {
        "names": bank.names, "symmetry": bank.symmetry}


_RULES = ("flag off the map", "flag on an obstacle", "flag in enemy territory", "flags not connected",
          "spawn on an obstacle", "spawn in enemy territory", "spawn on a flag", "territory value",
          "obstacle value", "spawn value", "not symmetric", "nan", "flag wraps int16")

#: What the refusal of each broken rule says.
_SAYS = {
    "flag off the map": "outside the", "flag on an obstacle": "on an obstacle", "flag in enemy territory":
    "it must be in", "flags not connected": "not connected", "spawn on an obstacle": "on an obstacle",
    "spawn in enemy territory": "is not in", "spawn on a flag": "is on the", "territory value":
    "territory must be 0", "obstacle value": "obstacles must be 0 or 1", "spawn value": "spawn must be 0 or 1",
    "not symmetric": "symmetric", "nan": "holds nan", "flag wraps int16": "expected integers in -32768..32767",
}


def _break(bank: MapBank, i: int, rule: str, data: st.DataObject) -> dict:
    """The arrays of ``bank`` with map ``i`` breaking ``rule`` (symmetry "none" unless the rule is symmetry)."""
    a = _arrays(bank)
    a["symmetry"] = bank.symmetry if rule == "not symmetric" else "none"
    obs, terr, flags, spawn = a["obstacles"], a["territory"], a["flags"], a["spawn"]
    m, h, w = obs.shape
    t = data.draw(st.integers(0, 1), label="team")
    fr, fc = (int(x) for x in flags[i, t])
    if rule == "flag off the map":
        flags[i, t, data.draw(st.integers(0, 1))] = data.draw(st.sampled_from([-1, -300, h + w, 32767]))
    elif rule == "flag on an obstacle":
        obs[i, fr, fc] = 1
    elif rule == "flag in enemy territory":
        terr[i, fr, fc] = data.draw(st.sampled_from([1 - t, 2]))
    elif rule == "flags not connected":
        er, ec = (int(x) for x in flags[i, 1 - t])
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (1, 1), (-1, 1), (1, -1)):
            r, c = fr + dr, fc + dc
            if 0 <= r < h and 0 <= c < w and (r, c) != (er, ec):
                obs[i, r, c] = 1
        if abs(er - fr) + abs(ec - fc) == 1:  # adjacent flags stay connected: wall the pair instead
            obs[i] = 1
            obs[i, fr, fc] = obs[i, er, ec] = 0
            spawn[i] = 0
            spawn[i, t, fr, fc] = 0
            return a | {"expect": ("spawn", "not connected", "fewer than")}
    elif rule == "spawn on an obstacle":
        cells = np.argwhere(obs[i] == 1)
        if not len(cells):
            obs[i, 0, 0] = 1  # an obstacle only under the spawn cell: no other rule involves (0, 0)
            cells = np.array([[0, 0]])
            if (fr, fc) == (0, 0) or tuple(flags[i, 1 - t]) == (0, 0):
                return a | {"expect": ("on an obstacle",)}
        r, c = cells[data.draw(st.integers(0, len(cells) - 1))]
        spawn[i, t, r, c] = 1
    elif rule == "spawn in enemy territory":
        cells = np.argwhere((terr[i] != t) & (obs[i] == 0))
        cells = [(r, c) for r, c in cells if (r, c) not in {tuple(x) for x in flags[i].tolist()}]
        r, c = cells[data.draw(st.integers(0, len(cells) - 1))]
        spawn[i, t, r, c] = 1
        spawn[i, 1 - t, r, c] = 0
    elif rule == "spawn on a flag":
        spawn[i, t, fr, fc] = 1
    elif rule == "territory value":
        terr = a["territory"] = terr.astype(np.int64)
        terr[i, data.draw(st.integers(0, h - 1)), data.draw(st.integers(0, w - 1))] = data.draw(
            st.sampled_from([3, 7, 127, -1, -128]))
    elif rule == "obstacle value":
        obs[i, data.draw(st.integers(0, h - 1)), data.draw(st.integers(0, w - 1))] = data.draw(st.integers(2, 255))
    elif rule == "spawn value":
        spawn[i, t, data.draw(st.integers(0, h - 1)), data.draw(st.integers(0, w - 1))] = data.draw(
            st.integers(2, 255))
    elif rule == "not symmetric":
        cells = [(r, c) for r in range(h) for c in range(w) if (r, c) != (h - 1 - r, w - 1 - c)
                 and (bank.symmetry != "mirror" or c != w - 1 - c)]
        r, c = cells[data.draw(st.integers(0, len(cells) - 1))]
        obs[i, r, c] ^= 1
    elif rule == "nan":
        field = data.draw(st.sampled_from(["obstacles", "territory", "flags", "spawn"]))
        arr = a[field] = a[field].astype(np.float64)
        arr[(i,) + tuple(data.draw(st.integers(0, d - 1)) for d in arr.shape[1:])] = np.nan
    elif rule == "flag wraps int16":
        flags = a["flags"] = flags.astype(np.int64)
        flags[i, t, data.draw(st.integers(0, 1))] = data.draw(st.sampled_from([32768, 65536 + fr, -32769, 2**40]))
    return a


def _bank(a: dict) -> MapBank:
    return MapBank(a["obstacles"], a["territory"], a["flags"], a["spawn"], a["names"], a["symmetry"])


_POOLS = st.builds(lambda h, w, sym, d, n, s: _cfg(h, w, sym, 1, d, n, s), st.integers(5, 11), st.integers(5, 11),
                   st.sampled_from(["rotate", "mirror"]), st.sampled_from([0.0, 0.1, 0.3]), st.integers(1, 4),
                   st.integers(0, 2**20))


@fuzz_settings()
@given(cfg=_POOLS, rule=st.sampled_from(_RULES), data=st.data())
def test_a_pool_with_one_broken_rule_is_refused_naming_map_and_rule(cfg: GameConfig, rule: str,
                                                                    data: st.DataObject) -> None:
    bank = generate_bank(cfg.map, min_spawn=1)
    i = data.draw(st.integers(0, len(bank) - 1), label="map")
    a = _break(bank, i, rule, data)
    says = a.pop("expect", (_SAYS[rule],))
    t = tally("map pools (one rule broken)", allowed=(MapError,))
    ok, err = t.run(lambda: Engine(cfg, _bank(a)), names=says)
    assert not ok, f"{rule} in map {i} was accepted"
    msg = str(err)
    assert f"map {i}" in msg, msg


@fuzz_settings()
@given(cfg=_POOLS, n=st.integers(1, 3), seed=st.integers(0, 2**64 - 1), steps=st.integers(1, 6))
def test_a_valid_random_pool_is_accepted_and_played(cfg: GameConfig, n: int, seed: int, steps: int) -> None:
    bank = generate_bank(cfg.map, min_spawn=n)
    cfg = cfg.replace(blue=TeamConfig(n_ground=n), red=TeamConfig(n_ground=n))
    t = tally("map pools (valid)", allowed=())
    ok, eng = t.run(lambda: Engine(cfg, bank))
    assert ok
    for i in range(len(bank)):
        check_map(bank, i, n)
    state = eng.new_state(2, seeds=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        eng.step(state, rng.integers(0, 5, (2, 2 * n)))
        g = state.pos[state.alive & ~state.layout.is_air[None]]
        assert ((g >= 0) & (g < np.array(cfg.map.shape if hasattr(cfg.map, "shape") else
                                         (cfg.map.height, cfg.map.width)))).all()
    assert (state.map_id >= 0).all() and (state.map_id < len(bank)).all()


@fuzz_settings()
@given(cfg=_POOLS, rule=st.sampled_from(_RULES[:-2]), data=st.data())
def test_check_pool_agrees_with_check_map(cfg: GameConfig, rule: str, data: st.DataObject) -> None:
    """The vectorised pool check finds a bad map exactly when the per-map check does."""
    bank = generate_bank(cfg.map, min_spawn=1)
    a = _break(bank, data.draw(st.integers(0, len(bank) - 1)), rule, data)
    a.pop("expect", None)
    b = _bank(a)
    per_map = []
    for i in range(len(b)):
        try:
            check_map(b, i, 1)
        except MapError:
            per_map.append(i)
    try:
        check_pool(b, 1)
        first = None
    except MapError as e:
        first = int(str(e).split("map ", 2)[2].split(" ")[0])
    assert first == (per_map[0] if per_map else None)


def test_every_entry_of_a_pool_is_checked(tmp_path) -> None:
    """set_pool, the engine, the vector env's pool= and set_map_pool, and a planted cache file all refuse."""
    cfg = _cfg(9, 9, size=4)
    good = generate_bank(cfg.map)
    a = _arrays(good)
    a["obstacles"][2, a["flags"][2, 0, 0], a["flags"][2, 0, 1]] = 1
    a["symmetry"] = "none"
    bad = _bank(a)
    eng = Engine(cfg, good)
    for fn in (lambda: eng.set_pool(bad), lambda: eng.set_pool(MapPool.from_bank(bad)), lambda: Engine(cfg, bad),
               lambda: CTFVectorEnv(cfg, num_envs=2, pool=bad),
               lambda: CTFVectorEnv(cfg, num_envs=2, pool=good).set_map_pool(bad)):
        with pytest.raises(MapError, match=r"map pool: map 2 of 4 .*blue flag .* is on an obstacle"):
            fn()
    assert len(eng.pool) == 4 and eng.pool.bank is good  # the refused pool was not taken
    # a bank in the cache is checked too (its digest only proves it was not damaged, not that it is valid)
    mcfg = replace(cfg.map, cache_dir=str(tmp_path))
    key = _cache_key(mcfg, min_spawn_cells(cfg))
    bad_named = MapBank(bad.obstacles, bad.territory, bad.flags, bad.spawn, good.names, good.symmetry)
    _save_cache(bad_named, cache_path(mcfg, min_spawn_cells(cfg)), key)
    assert load_bank(mcfg, min_spawn_cells(cfg)) == bad_named
    with pytest.raises(MapError, match=r"map pool: map 2 of 4"):
        Engine(cfg.replace(map=mcfg))


def test_a_pool_of_maps_with_too_few_spawn_cells_names_the_map() -> None:
    cfg = _cfg(7, 7, size=3)
    bank = generate_bank(cfg.map)
    a = _arrays(bank)
    keep = np.argwhere(a["spawn"][1, 0])[0]
    a["spawn"][1, 0] = 0
    a["spawn"][1, 0, keep[0], keep[1]] = 1
    a["symmetry"] = "none"
    with pytest.raises(MapError, match=r"map pool: map 1 of 3 has 1 spawn cells for a team; 2 needed"):
        Engine(cfg.replace(blue=TeamConfig(n_ground=2), red=TeamConfig(n_ground=2)), _bank(a))


def test_a_pool_spawn_list_that_does_not_match_its_masks_is_refused() -> None:
    cfg = _cfg(7, 7, size=2)
    pool = MapPool.from_bank(generate_bank(cfg.map))
    cells = pool.spawn_cells.copy()
    cells[0, 0, 0] = 0
    with pytest.raises(MapError.__mro__[1], match="spawn_cells / spawn_count do not match"):
        Engine(cfg, MapPool(pool.bank, cells, pool.spawn_count))


def test_flag_coordinates_never_wrap_to_int16() -> None:
    bank = generate_bank(_cfg(7, 7, size=1).map)
    for v in (32768, 65536 + 3, -32769, 2**40, np.uint64(2**63)):
        flags = bank.flags.astype(object)
        flags[0, 0, 0] = v
        with pytest.raises(MapError, match=r"MapBank.flags \(map 0\) holds .*; expected integers in -32768..32767"):
            MapBank(bank.obstacles, bank.territory, np.array(flags.tolist()), bank.spawn, bank.names, bank.symmetry)
    with pytest.raises(MapError, match=r"MapBank.obstacles .*holds 0.5"):
        MapBank(bank.obstacles * 0.5, bank.territory, bank.flags, bank.spawn, bank.names, bank.symmetry)
    with pytest.raises(MapError, match="MapBank.territory has dtype"):
        MapBank(bank.obstacles, bank.territory.astype(str), bank.flags, bank.spawn, bank.names, bank.symmetry)


def test_the_pool_check_is_cheap_for_the_generated_bank() -> None:
    cfg = preset("thesis")
    bank = load_bank(cfg.map, min_spawn=min_spawn_cells(cfg))
    check_pool(bank, 4)
    start = time.perf_counter()
    check_pool(bank, 4)
    assert time.perf_counter() - start < 1.0  # about 20 ms on one core for 2000 maps of 20x20


def test_positions_built_from_outside_never_wrap_either() -> None:
    """state_from_positions refuses flags and positions that int16 cannot hold (65536 + 4 would become row 4)."""
    from hrlctf.game.engine import state_from_positions
    from hrlctf.game.maps import default_territory

    cfg = _cfg(9, 9)
    obst, terr = np.zeros((9, 9), np.uint8), default_territory(9, 9, "rotate")
    flags, pos = np.array([[4, 0], [4, 8]]), np.array([(2, 2), (2, 3)])
    assert state_from_positions(cfg, obst, terr, flags, pos).flags[0].tolist() == flags.tolist()
    for name, kw in (("flags", {"flags": np.array([[65536 + 4, 0], [4, 8]])}),
                     ("pos", {"pos": np.array([(2, 2), (2, -65536 + 3)])}),
                     ("pos", {"pos": np.array([(2.5, 2), (2, 3)])}),
                     ("obstacles", {"obst": np.full((9, 9), 256)}),
                     ("territory", {"terr": np.full((9, 9), np.nan)})):
        args = {"obst": obst, "terr": terr, "flags": flags, "pos": pos} | kw
        with pytest.raises(ValueError, match=rf"^{name} holds .*; expected integers in"):
            state_from_positions(cfg, args["obst"], args["terr"], args["flags"], args["pos"])


def test_engine_seeds_are_integers_from_0_to_2_64() -> None:
    cfg = _cfg(7, 7, size=2)
    eng = Engine(cfg)
    top = eng.new_state(2, seeds=2**64 - 1)
    same = eng.new_state(2, seeds=np.array([2**64 - 1, 0], np.uint64))
    assert top.rng.tolist() == same.rng.tolist()
    assert eng.new_state(2, seeds=[2**64 - 1, 0]).rng.tolist() == top.rng.tolist()
    for bad, msg in ((-1, "seeds = -1 is not allowed"), (2**64, "seeds = 18446744073709551616"),
                     (np.array([1, -2]), "seeds contains -2"), (np.array([1.0, 2.0]), "seeds has dtype float64"),
                     ([0, 2**64], "seeds\\[1\\] = 18446744073709551616"), (np.arange(3), "seeds has shape")):
        with pytest.raises(ValueError, match=rf"^{msg}"):
            eng.new_state(2, seeds=bad)


def test_the_pool_check_goes_through_a_large_bank_in_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    import hrlctf.game.maps.checks as checks

    monkeypatch.setattr(checks, "_CHUNK", 2)
    a = _arrays(generate_bank(_cfg(7, 7, size=5).map))
    a["spawn"][3, 0, a["flags"][3, 1, 0], a["flags"][3, 1, 1]] = 1
    a["symmetry"] = "none"
    with pytest.raises(MapError, match=r"^map pool: map 3 of 5 \(map 'random-0-3': blue spawn cell .* is not in blue"):
        check_pool(_bank(a))
    a["spawn"][3] = generate_bank(_cfg(7, 7, size=5).map).spawn[3]
    check_pool(_bank(a))
