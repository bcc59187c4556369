"""Asymmetric random maps (``map.asymmetric``): connected, checked, asymmetric, deterministic, cached; the partial
games of the reproduction draw a mix of them (thesis §4.3.2)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hrlctf.game.config import ConfigError, MapConfig
from hrlctf.game.maps import (
    MapBank,
    asymmetric_maps,
    check_map,
    check_pool,
    generate_bank,
    generate_map,
    load_bank,
)
from hrlctf.game.maps.bank import _image
from hrlctf.game.paths import bfs_distances


def _reach(obs: np.ndarray, r: int, c: int) -> np.ndarray:
    free = np.ascontiguousarray(obs == 0, dtype=np.uint8)
    dist = np.empty(obs.shape, dtype=np.int32)
    bfs_distances(free, r, c, dist, np.empty(obs.size, dtype=np.int32))
    return dist >= 0


def _symmetric(bank: MapBank, i: int, symmetry: str) -> bool:
    return bool(np.array_equal(bank.obstacles[i], _image(bank.obstacles[i], symmetry)))


@pytest.mark.parametrize("h,w,density", [(12, 12, 0.15), (20, 20, 0.15), (7, 7, 0.05), (11, 13, 0.3)])
def test_asymmetric_maps_are_connected_checked_and_asymmetric(h: int, w: int, density: float) -> None:
    cfg = MapConfig(height=h, width=w, obstacle_density=density, bank_size=40, bank_seed=3, asymmetric=1.0)
    bank = generate_bank(cfg, min_spawn=4)
    assert bank.symmetry == "none"
    check_pool(bank, 4)  # every rule but symmetry
    for i in range(len(bank)):
        check_map(bank, i, 4)
        obs = bank.obstacles[i]
        for t in (0, 1):  # every spawn cell and both flags lie in the one free area
            reach = _reach(obs, *(int(x) for x in bank.flags[i, 1 - t]))
            assert reach[tuple(bank.flags[i, t])]
            assert reach[bank.spawn[i, t] == 1].all()
        # the cover is the generator's: within max(1, 2 %) cells of the rounded target
        assert abs(int(obs.sum()) - round(density * h * w)) <= max(1, round(0.02 * h * w))
    n_asym = sum(not (_symmetric(bank, i, "rotate") or _symmetric(bank, i, "mirror")) for i in range(len(bank)))
    if density >= 0.1:  # a few obstacles may happen to look symmetric; with 15 % cover none of 40 does
        assert n_asym == len(bank)
    else:
        assert n_asym >= len(bank) // 2


def test_asymmetric_maps_are_deterministic_per_seed() -> None:
    cfg = MapConfig(height=12, width=12, bank_size=16, bank_seed=7, asymmetric=1.0)
    assert generate_bank(cfg) == generate_bank(cfg)
    assert generate_bank(cfg) != generate_bank(replace(cfg, bank_seed=8))
    one = generate_map(cfg, 5, asymmetric=True)
    assert one == generate_map(cfg, 5, asymmetric=True)
    assert one.symmetry == "none" and not np.array_equal(one.obstacles, generate_map(cfg, 5).obstacles)
    check_map(one, 0)
    # a bank of n maps is a prefix of a bank of n + k
    assert generate_bank(replace(cfg, bank_size=8)) == generate_bank(cfg).subset(slice(0, 8))


def test_mixed_bank_spreads_the_share_and_keeps_fair_maps_unchanged() -> None:
    cfg = MapConfig(height=12, width=12, bank_size=20, bank_seed=1, asymmetric=0.5)
    which = asymmetric_maps(cfg)
    assert which.sum() == 10 and not which[:-1:2].any() and which[1::2].all()  # alternating
    assert asymmetric_maps(replace(cfg, asymmetric=0.25)).sum() == 5
    assert not asymmetric_maps(replace(cfg, asymmetric=0.0)).any()
    mixed = generate_bank(cfg)
    fair = generate_bank(replace(cfg, asymmetric=0.0))
    assert mixed.symmetry == "none" and fair.symmetry == "rotate"
    check_pool(mixed)
    idx = np.flatnonzero(~which)
    assert mixed.subset(idx).obstacles.tolist() == fair.subset(idx).obstacles.tolist()
    assert all(_symmetric(mixed, int(i), "rotate") for i in idx)
    assert not any(_symmetric(mixed, int(i), "rotate") for i in np.flatnonzero(which))


def test_asymmetric_bank_is_cached_under_its_own_key(tmp_path) -> None:
    cfg = MapConfig(height=10, width=10, bank_size=12, asymmetric=0.5, cache_dir=str(tmp_path))
    first = load_bank(cfg)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    assert load_bank(cfg) == first == generate_bank(cfg)
    fair = load_bank(replace(cfg, asymmetric=0.0))
    assert len(list(tmp_path.glob("*.npz"))) == 2 and fair.symmetry == "rotate" and fair != first


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_asymmetric_share_out_of_range_is_one_line_error(bad: float) -> None:
    with pytest.raises(ConfigError, match=r"map\.asymmetric = .*(0\.\.1|finite)"):
        MapConfig(asymmetric=bad).validate("map")


def test_partial_games_use_a_mix_and_source_games_stay_fair() -> None:
    from hrlctf.experiments.reproduce import scale_config, source_game, sub_policy_config
    from hrlctf.rl.config import SUB_POLICY_ASYMMETRIC, SUB_POLICY_GAMES, train_preset

    assert 0.0 < SUB_POLICY_ASYMMETRIC < 1.0
    for scale in ("tiny", "quick"):
        cfg = scale_config(scale)
        assert source_game(cfg).map.asymmetric == 0.0  # Table 4.1: symmetrical maps
        for name in SUB_POLICY_GAMES:
            assert sub_policy_config(cfg, name).game.map.asymmetric == SUB_POLICY_ASYMMETRIC
            assert train_preset(f"sub-{name}").game.map.asymmetric == SUB_POLICY_ASYMMETRIC
    assert train_preset("thesis").game.map.asymmetric == 0.0
    g = sub_policy_config(scale_config("tiny"), "scout").game
    bank = load_bank(g.map)
    assert bank.symmetry == "none" and 0 < asymmetric_maps(g.map).sum() < len(bank)
