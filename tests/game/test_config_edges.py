"""Numbers and values at the edges of the game and training configs (issue 25, item 5): integral floats in integer
fields, unhashable presets, inline-table overrides, and requests too large for the machine's memory."""

from __future__ import annotations

from pathlib import Path

import pytest

import hrlctf.game.state as game_state
from hrlctf.envs.config import load_config
from hrlctf.envs.vector import CTFVectorEnv, game_bytes
from hrlctf.game.config import (
    ConfigError,
    GameConfig,
    MapConfig,
    RewardConfig,
    TeamConfig,
    UnitStats,
    apply_overrides,
    load_toml,
    preset,
)
from hrlctf.game.maps import bank_bytes, load_bank
from hrlctf.game.state import check_memory, physical_memory
from hrlctf.rl.config import (
    PPOConfig,
    TrainConfig,
    apply_train_overrides,
    load_train_config,
    train_config_from_table,
    train_preset,
)


def test_integral_floats_in_int_fields_become_ints_as_on_loading(tmp_path: Path) -> None:
    """The choice: an integral float (7.0) is converted to the int, as a TOML file's ``7.0`` is; 7.5 is refused."""
    cfg = GameConfig(max_steps=7.0, map=MapConfig(height=9.0, width=9, bank_size=3.0),
                     blue=TeamConfig(n_ground=2.0, ground=UnitStats(speed=2.0)), territory_bias=1)
    assert (cfg.max_steps, cfg.map.height, cfg.map.bank_size, cfg.blue.n_ground, cfg.blue.ground.speed) == (
        7, 9, 3, 2, 2)
    assert all(type(v) is int for v in (cfg.max_steps, cfg.map.height, cfg.blue.n_ground, cfg.blue.ground.speed))
    assert type(cfg.territory_bias) is float
    p = tmp_path / "c.toml"
    p.write_text("max_steps = 7.0\n[map]\nheight = 9.0\nwidth = 9\n")
    loaded = load_toml(p)
    assert type(loaded.max_steps) is int and loaded.max_steps == 7 and type(loaded.map.height) is int
    for bad, name in ((lambda: GameConfig(max_steps=7.5), "max_steps"),
                      (lambda: GameConfig(map=MapConfig(height=9.5)), "map.height"),
                      (lambda: GameConfig(red=TeamConfig(ground=UnitStats(period="2"))), "red.ground.period"),
                      (lambda: GameConfig(rewards=RewardConfig(kill=None)), "rewards.kill"),
                      (lambda: GameConfig(max_steps=float("nan")), "max_steps"),
                      (lambda: GameConfig(end_on_elimination=1), "end_on_elimination")):
        with pytest.raises(ConfigError, match=rf"^{name} = .* is not allowed; expected "):
            bad()


def test_train_config_converts_and_names_fields_too() -> None:
    cfg = TrainConfig(total_steps=7.0, seed=3.0, ppo=PPOConfig(epochs=3.0, num_envs=4.0),
                      game=TrainConfig().game.replace(max_steps=9.0))
    assert (cfg.total_steps, cfg.seed, cfg.ppo.epochs, cfg.ppo.num_envs, cfg.game.max_steps) == (7, 3, 3, 4, 9)
    assert all(type(v) is int for v in (cfg.total_steps, cfg.ppo.epochs, cfg.game.max_steps))
    for bad, name in ((lambda: TrainConfig(total_steps=7.5), "total_steps"),
                      (lambda: TrainConfig(ppo=PPOConfig(epochs="2")), "ppo.epochs"),
                      (lambda: TrainConfig(frame_stack=2.5), "frame_stack"),
                      (lambda: TrainConfig(opponents="random"), "opponents")):
        with pytest.raises(ConfigError, match=rf"^{name} = .* is not allowed"):
            bad()


@pytest.mark.parametrize("value", ["[1]", "{a = 1}", "1", "true", "1.5"])
def test_a_preset_that_is_not_a_name_is_a_clean_error(tmp_path: Path, value: str) -> None:
    p = tmp_path / "c.toml"
    for text, load, msg in (
        (f"preset = {value}\n", lambda: load_toml(p), "preset = .* is not allowed; expected one of default"),
        (f"preset = {value}\n", lambda: load_train_config(file=p), r"preset = .* is not allowed"),
        (f"[game]\npreset = {value}\n", lambda: load_train_config(file=p), "game.preset = .* is not allowed"),
    ):
        p.write_text(text)
        with pytest.raises(ConfigError, match=msg):
            load()
    with pytest.raises(ConfigError, match="preset"):
        preset([1])
    with pytest.raises(ConfigError, match="preset"):
        train_preset([1])
    with pytest.raises(ConfigError, match="preset"):
        train_config_from_table({"preset": [1]})


def test_an_inline_table_override_merges_like_a_toml_table(tmp_path: Path) -> None:
    tiny = preset("tiny")
    merged = apply_overrides(tiny, ["map={height=9}"])
    assert merged.map.height == 9
    assert (merged.map.width, merged.map.bank_size, merged.map.obstacle_density) == (7, 64, 0.05)  # kept
    p = tmp_path / "c.toml"
    p.write_text('preset = "tiny"\n[map]\nheight = 9\n')
    assert load_config(file=p) == merged
    deep = apply_overrides(tiny, ["blue={ground={speed=2}, n_air=1}"])
    assert deep.blue.ground.speed == 2 and deep.blue.n_air == 1 and deep.blue.n_ground == 1
    assert deep.blue.ground.vision == tiny.blue.ground.vision
    assert load_config("tiny", None, ["map={height=9}"]) == merged
    with pytest.raises(ConfigError, match="unknown key 'map.nope'"):
        apply_overrides(tiny, ["map={nope=1}"])
    t = train_preset("tiny")
    tt = apply_train_overrides(t, ["game.map={height=9}", "ppo={lr=0.01}"])
    assert tt.game.map.width == t.game.map.width and tt.game.map.height == 9
    assert tt.ppo.lr == 0.01 and tt.ppo.epochs == t.ppo.epochs and tt.ppo.num_envs == t.ppo.num_envs


def test_memory_estimates_refuse_what_does_not_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    """A bank or a batch larger than physical memory is refused up front with its estimate (nothing allocated)."""
    assert physical_memory() > 2**28
    big = MapConfig(height=256, width=256, bank_size=1_000_000)
    assert bank_bytes(big) > 100 * 2**30
    with pytest.raises(ConfigError, match=r"^map.bank_size = 1000000 is not allowed here: .* about \d+\.\d GiB "
                                          r"but this machine has \d+\.\d GiB"):
        load_bank(big, use_cache=False)
    with pytest.raises(ConfigError, match=r"^num_envs = 100000000 is not allowed here: 100000000 games of 20x20 .* "
                                          r"about \d+\.\d GiB"):
        CTFVectorEnv("thesis", num_envs=10**8)
    # what fits is unaffected; with a machine of 1 MiB even the small requests are refused (estimates are real)
    env = CTFVectorEnv("tiny", num_envs=4)
    assert env.reset(seed=0)[0].shape[0] == 4
    assert 0 < game_bytes(preset("thesis")) < 2**20
    monkeypatch.setattr(game_state.os, "sysconf", lambda name: 256 if name == "SC_PHYS_PAGES" else 4096)
    assert physical_memory() == 2**20
    with pytest.raises(ConfigError, match="num_envs = 1000 is not allowed here"):
        CTFVectorEnv("tiny", num_envs=1000)
    with pytest.raises(ConfigError, match="map.bank_size = 2000 is not allowed here"):
        load_bank(MapConfig(bank_size=2000), use_cache=False)
    check_memory(2**19, "x", 1, "a test")
    with pytest.raises(ConfigError, match=r"^x = 1 is not allowed here: a test would need about 0.0 GiB"):
        check_memory(2**21, "x", 1, "a test")
