"""The configuration system: validation with named fields, TOML round trips, overrides, presets."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hrlctf.game.config import (
    PRESETS,
    ConfigError,
    GameConfig,
    TeamConfig,
    apply_overrides,
    dump_toml,
    from_dict,
    load_toml,
    preset,
    to_dict,
)

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_round_trip_through_toml(name, tmp_path):
    cfg = preset(name)
    p = tmp_path / "c.toml"
    p.write_text(dump_toml(cfg))
    assert load_toml(p) == cfg


def test_thesis_preset_is_the_thesis_game():
    c = preset("thesis")
    assert (c.blue.n_ground, c.red.n_ground, c.blue.n_air) == (4, 4, 0)
    assert c.territory_bias == 2.0 and c.max_steps == 200 and c.obs.full
    assert (c.rewards.capture, c.rewards.flag_lost, c.rewards.kill) == (1.0, -1.0, 0.25)
    s = preset("scouts")
    assert (s.blue.n_ground, s.blue.n_air, s.max_steps, s.obs.full) == (4, 2, 150, False)


@pytest.mark.parametrize(
    "override, named",
    [
        ("blue.nground=3", "blue.nground"),
        ("max_steps=-1", "max_steps"),
        ("max_steps=1.5", "max_steps"),
        ("max_steps=true", "max_steps"),
        ("map.height=0", "map.height"),
        ("map.symmetry=diagonal", "map.symmetry"),
        ("blue.ground.speed=0", "blue.ground.speed"),
        ("territory_bias=-1", "territory_bias"),
        ("obs.mode=pixels", "obs.mode"),
        ("red.n_ground=65", "red.n_ground"),
        ("rewards.kil=1", "rewards.kil"),
        ("nosuch.key=1", "nosuch"),
        ("max_steps", "key=value"),
        ("obs.full=1", "obs.full"),
    ],
)
def test_bad_values_name_the_field(override, named):
    with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
        apply_overrides(preset("thesis"), [override])


def test_overrides_and_toml_presets(tmp_path):
    c = apply_overrides(preset("thesis"), ["red.ground.speed=2", "map.files=['arena']", 'obs.mode="agent"'])
    assert c.red.ground.speed == 2 and c.map.files == ("arena",) and c.obs.mode == "agent"
    p = tmp_path / "x.toml"
    p.write_text('preset = "scouts"\nmax_steps = 99\n[blue]\nn_air = 1\n')
    c = load_toml(p)
    assert c.max_steps == 99 and c.blue.n_air == 1 and c.red.n_air == 2 and not c.obs.full
    p.write_text("max_steps = [\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_toml(p)
    with pytest.raises(ConfigError, match="does not exist"):
        load_toml(tmp_path / "missing.toml")
    p.write_text('preset = "nope"\n')
    with pytest.raises(ConfigError, match="preset"):
        load_toml(p)
    with pytest.raises(ConfigError, match="at least 1 unit"):
        GameConfig(blue=TeamConfig(n_ground=0, n_air=0))


@pytest.mark.parametrize("path", sorted(p for p in CONFIGS.glob("*.toml")
                                        if not p.name.startswith(("launch-", "hitl-"))), ids=lambda p: p.name)
def test_shipped_example_configs_load(path):
    """``train-*.toml`` are training configs; every other shipped config but the launch files (``launch-*.toml``,
    tests/sim3d/test_sim3d_launch.py) is a game config. Both kinds load as a training config (``hrlctf train
    --config`` takes a game config too)."""
    from hrlctf.rl.config import TrainConfig, load_train_config

    if not path.name.startswith("train-"):
        assert isinstance(load_toml(path), GameConfig)
    assert isinstance(load_train_config(file=path), TrainConfig)


@settings(max_examples=40, deadline=None)
@given(
    speed=st.integers(1, 8), period=st.integers(1, 16), n=st.integers(0, 8), bias=st.floats(0, 10),
    steps=st.integers(1, 10_000), conflict=st.sampled_from(["stay", "random"]),
)
def test_dict_round_trip(speed, period, n, bias, steps, conflict):
    c = apply_overrides(preset("default"), [
        f"blue.ground.speed={speed}", f"red.ground.period={period}", f"red.n_air={n}",
        f"territory_bias={bias!r}", f"max_steps={steps}", f"move_conflict={conflict}",
    ])
    assert from_dict(GameConfig, to_dict(c)) == c


def test_impossible_games_fail_at_once_with_a_clear_error():
    from hrlctf.envs.vector import CTFVectorEnv

    with pytest.raises(ConfigError, match="spawn|min_spawn|cells"):
        CTFVectorEnv("thesis", overrides=["map.height=5", "map.width=5", "blue.n_ground=20", "map.bank_size=4"])
    with pytest.raises(ConfigError, match="obstacle_density"):
        apply_overrides(preset("thesis"), ["map.obstacle_density=0.9"])


@pytest.mark.parametrize("build, named", [
    (lambda: GameConfig(move_conflict="rnd"), "move_conflict"),
    (lambda: GameConfig(blue=TeamConfig(n_ground=2.5)), "blue.n_ground"),
    (lambda: preset("thesis").replace(max_steps="100"), "max_steps"),
    (lambda: GameConfig(obs=__import__("hrlctf.game.config", fromlist=["ObsConfig"]).ObsConfig(mode="foo")),
     "obs.mode"),
])
def test_configs_built_in_python_are_type_checked(build, named):
    with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
        build()
