"""Resolving an env's game config and team: what the env constructors and the command line accept.

:func:`load_config` is the one loader of a config from a preset or a TOML file plus ``key=value`` overrides (for
game configs and, with ``base`` and ``presets``, any config dataclass such as training configs);
:func:`resolve_config` is the constructors' form (a config, a preset name or a ``.toml`` path).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from ..game.config import ConfigError, GameConfig, apply_overrides, load_toml, preset

__all__ = ["TEAMS", "team_index", "load_config", "resolve_config"]

TEAMS = ("blue", "red")


def load_config(preset_name: str | None = None, file: str | Path | None = None, overrides: Iterable[str] = (),
                *, base: Any = None, presets: Callable[[str], Any] = preset, default: str = "thesis") -> Any:
    """The config of the TOML ``file`` (read over ``base``, default a :class:`GameConfig`; it may start from one of
    ``presets``) or else the preset ``preset_name`` (None: ``default``), then the ``overrides``."""
    if file is not None:
        cfg = load_toml(file, base=base, presets=presets)
    else:
        cfg = presets(default if preset_name is None else preset_name)
    overrides = list(overrides)
    return apply_overrides(cfg, overrides) if overrides else cfg


def resolve_config(config: GameConfig | str | None, overrides: tuple[str, ...] | list[str] = (),
                   preset_name: str | None = None, default: str | None = None) -> GameConfig:
    """A :class:`GameConfig` from a config, a preset name or a TOML path, with overrides applied.

    ``preset_name`` is the keyword form used by the Gymnasium/PettingZoo constructors (``preset=``);
    giving both it and ``config`` is an error. ``default`` names the preset used when neither is given.
    """
    if config is not None and preset_name is not None:
        raise ValueError("give either config= or preset=, not both")
    if config is None:
        config = preset_name if preset_name is not None else default
    if isinstance(config, str):
        toml = config.endswith(".toml")
        return load_config(None if toml else config, config if toml else None, overrides)
    if config is None:
        cfg = GameConfig()
    elif isinstance(config, GameConfig):
        cfg = config
    else:
        raise ConfigError(f"config = {config!r} is not allowed; expected a GameConfig, a preset name or a .toml path")
    return apply_overrides(cfg, list(overrides)) if overrides else cfg


def team_index(team: int | str) -> int:
    """0 for ``"blue"``/0, 1 for ``"red"``/1; anything else is a ``ValueError``."""
    if team in (0, "blue"):
        return 0
    if team in (1, "red"):
        return 1
    raise ValueError(f"team = {team!r} is not allowed; expected 'blue' (0) or 'red' (1)")
