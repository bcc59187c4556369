"""Game configs and training configs mix: ``[game] preset``, game configs given to training, ``--set game.preset``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from hrlctf.game.config import ConfigError, load_toml, preset
from hrlctf.rl.config import (
    apply_train_overrides,
    load_train_config,
    train_config_from_table,
    train_preset,
    training_game,
)

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_game_preset_in_a_training_config_replaces_the_game_and_keeps_the_training_preset():
    cfg = train_config_from_table({"preset": "thesis-tuned", "game": {"preset": "scouts", "max_steps": 90,
                                                                      "obs": {"fog_memory": True}}})
    tuned = train_preset("thesis-tuned")
    assert cfg.ppo == tuned.ppo and cfg.shaping == tuned.shaping
    scouts = preset("scouts")
    assert (cfg.game.blue, cfg.game.red, cfg.game.max_steps) == (scouts.blue, scouts.red, 90)
    assert cfg.game.obs.mode == "agent" and cfg.game.obs.fog_memory and not cfg.game.obs.full


def test_training_game_is_the_game_preset_observed_per_agent():
    g = training_game("tiny")
    assert g.replace(obs=preset("tiny").obs) == preset("tiny") and g.obs.mode == "agent"
    with pytest.raises(ConfigError, match=r"game\.preset = 'tinyy' is not allowed; expected one of .*scouts"):
        training_game("tinyy")


def test_a_game_config_file_reads_as_the_default_training_config_playing_that_game():
    for name in ("scouts-fog.toml", "thesis-faster-stronger-red.toml"):
        cfg = load_train_config(file=CONFIGS / name)
        game = load_toml(CONFIGS / name)
        assert cfg.game == game.replace(obs=replace(game.obs, mode="agent"))
        assert cfg.ppo == train_preset("thesis").ppo


def test_a_game_only_preset_reads_as_a_game_config():
    assert train_config_from_table({"preset": "scouts"}).game == training_game("scouts")
    # thesis is both a training and a game preset: the training preset wins (its game is the thesis game anyway)
    assert train_config_from_table({"preset": "thesis"}) == train_preset("thesis")


def test_mixing_game_and_training_keys_at_the_top_level_names_them():
    with pytest.raises(ConfigError, match=r"mixes game keys \(max_steps\) with training keys \(seed\).*\[game\]"):
        train_config_from_table({"max_steps": 50, "seed": 1})
    with pytest.raises(ConfigError, match=r"preset = 'sub-attack' is not allowed in a game config"):
        train_config_from_table({"preset": "sub-attack", "red": {"strength_bias": 1.0}})
    with pytest.raises(ConfigError, match=r"game\.preset = 'nope' is not allowed"):
        train_config_from_table({"game": {"preset": "nope"}})


def test_set_game_preset_swaps_the_game_and_later_game_overrides_apply_on_top():
    cfg = apply_train_overrides(train_preset("tiny"), ["total_steps=100", "game.preset=scouts", "game.max_steps=60"])
    assert cfg.total_steps == 100 and cfg.game.max_steps == 60 and cfg.game.blue == preset("scouts").blue
    assert cfg.opponents == train_preset("tiny").opponents


def test_the_shipped_training_example_loads(tmp_path):
    cfg = load_train_config(file=CONFIGS / "train-scouts.toml", overrides=["total_steps=2000"])
    assert cfg.game.blue.n_air == 2 and cfg.game.obs.fog_memory and cfg.game.blue.air.vision == 5.0
    assert cfg.total_steps == 2000 and cfg.ppo == train_preset("thesis-tuned").ppo
    bad = tmp_path / "bad.toml"
    bad.write_text('[game]\npreset = "scouts"\n[game.obs]\nmode = "sideways"\n')
    with pytest.raises(ConfigError, match=r"game\.obs\.mode"):
        load_train_config(file=bad)
