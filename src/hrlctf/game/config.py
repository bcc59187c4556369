"""Validated game configuration: dataclasses, presets, TOML files and ``key=value`` overrides.

One configuration system is used from the CLI down to the engine. Every field is typed; building a
config from a mapping (``from_dict``), a TOML file (``load_toml``) or overrides (``apply_overrides``)
rejects unknown keys, wrong types and out-of-range values with a :class:`ConfigError` that names the
field and what is allowed.
"""

from __future__ import annotations

import dataclasses
import functools
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

__all__ = [
    "ConfigError",
    "UnitStats",
    "TeamConfig",
    "MapConfig",
    "RewardConfig",
    "ObsConfig",
    "GameConfig",
    "PRESETS",
    "preset",
    "from_dict",
    "check_types",
    "to_dict",
    "load_toml",
    "read_toml",
    "merge_tables",
    "dump_toml",
    "apply_overrides",
    "MAX_UNITS",
    "MAX_DECISIONS",
]

#: Upper bound on the total number of units in one game (kill attribution uses a 64-bit mask).
MAX_UNITS = 64

#: Upper bound on ``UnitStats.decisions`` (actions a unit takes per game step).
MAX_DECISIONS = 4


class ConfigError(ValueError):
    """A configuration value is missing, misspelt, of the wrong type or out of range."""


def require(cond: bool, name: str, allowed: str, value: Any) -> None:
    """Raise :class:`ConfigError` "``name`` = ``value`` is not allowed; expected ``allowed``" unless ``cond``."""
    if not cond:
        raise ConfigError(f"{name} = {value!r} is not allowed; expected {allowed}")


@dataclass(frozen=True)
class UnitStats:
    """Capabilities of one unit type of one team.

    ``speed`` is the number of cells moved per acting step (a unit walks straight and stops before a
    blocked cell); ``period`` makes a unit act only every ``period``-th step (slower units);
    ``decisions`` is the number of independent actions a unit takes per game step (faster units: after each
    of its moves combat, capture and the game end are resolved and its team's policy decides again on the
    new state, so it can turn or stop between them; :meth:`hrlctf.game.engine.Engine.step`).
    ``vision`` is a Euclidean radius (a cell is seen when its distance is ``<= vision``) and
    ``attack_range`` is a strict Euclidean bound (``< attack_range``; 2 covers the 8 neighbours).
    """

    speed: int = 1
    period: int = 1
    strength: float = 1.0
    vision: float = 5.0
    attack_range: float = 2.0
    decisions: int = 1

    def validate(self, name: str) -> None:
        """Raise :class:`ConfigError` naming ``name.<field>`` for the first field of a wrong type (integral floats
        become integers, as on loading: :func:`check_types`) or out of range."""
        check_types(self, name)
        require(1 <= self.speed <= 8, f"{name}.speed", "an integer in 1..8", self.speed)
        require(1 <= self.period <= 16, f"{name}.period", "an integer in 1..16", self.period)
        require(0.0 <= self.strength <= 1e6, f"{name}.strength", "a number >= 0", self.strength)
        require(0.0 <= self.vision <= 1e4, f"{name}.vision", "a number >= 0", self.vision)
        require(0.0 <= self.attack_range <= 1e4, f"{name}.attack_range", "a number >= 0", self.attack_range)
        require(1 <= self.decisions <= MAX_DECISIONS, f"{name}.decisions", f"an integer in 1..{MAX_DECISIONS}",
                self.decisions)


def _default_air() -> UnitStats:
    return UnitStats(speed=3, period=1, strength=0.0, vision=7.0, attack_range=0.0)


@dataclass(frozen=True)
class TeamConfig:
    """Composition and capabilities of one team.

    ``strength_bias`` is added to the strength of each of the team's ground units in combat; it is
    the "stronger"/"weaker" adaptation knob of the thesis.
    """

    n_ground: int = 4
    n_air: int = 0
    ground: UnitStats = field(default_factory=UnitStats)
    air: UnitStats = field(default_factory=_default_air)
    strength_bias: float = 0.0

    def validate(self, name: str) -> None:
        """Raise :class:`ConfigError` naming ``name.<field>`` for the first field of a wrong type (integral floats
        become integers, as on loading: :func:`check_types`) or out of range."""
        check_types(self, name)
        require(0 <= self.n_ground <= MAX_UNITS, f"{name}.n_ground", f"an integer in 0..{MAX_UNITS}", self.n_ground)
        require(0 <= self.n_air <= MAX_UNITS, f"{name}.n_air", f"an integer in 0..{MAX_UNITS}", self.n_air)
        require(self.n_ground + self.n_air >= 1, f"{name}.n_ground + n_air", "at least 1 unit", 0)
        require(-1e6 <= self.strength_bias <= 1e6, f"{name}.strength_bias", "a finite number", self.strength_bias)
        self.ground.validate(f"{name}.ground")
        self.air.validate(f"{name}.air")
        eff = self.ground.strength + self.strength_bias
        require(eff >= 0.0, f"{name}.strength_bias", f"a bias with ground.strength + strength_bias >= 0 "
               f"(here {self.ground.strength} + {self.strength_bias})", self.strength_bias)


@dataclass(frozen=True)
class MapConfig:
    """Where the maps of a game come from.

    With ``files`` empty, maps are drawn from a bank of ``bank_size`` random fair maps generated from
    ``bank_seed`` (cached on disk under ``cache_dir``; ``""`` means the user cache folder). Otherwise
    the listed plain-text map files form the pool. ``symmetry`` is the fairness transform mapping the
    blue half onto the red half: ``"rotate"`` (180 degrees) or ``"mirror"`` (left-right). ``asymmetric`` is the
    share (0..1) of the random maps drawn without symmetry (connected, every other map rule kept; see
    :mod:`hrlctf.game.maps.generate`); 0, the default, gives fair maps only.
    """

    height: int = 20
    width: int = 20
    symmetry: Literal["rotate", "mirror"] = "rotate"
    obstacle_density: float = 0.15
    bank_size: int = 2000
    bank_seed: int = 0
    files: tuple[str, ...] = ()
    cache_dir: str = ""
    asymmetric: float = 0.0

    def validate(self, name: str) -> None:
        """Raise :class:`ConfigError` naming ``name.<field>`` for the first field of a wrong type (integral floats
        become integers, as on loading: :func:`check_types`) or out of range."""
        check_types(self, name)
        require(5 <= self.height <= 256, f"{name}.height", "an integer in 5..256", self.height)
        require(5 <= self.width <= 256, f"{name}.width", "an integer in 5..256", self.width)
        require(
            0.0 <= self.obstacle_density <= 0.6, f"{name}.obstacle_density", "a number in 0..0.6",
            self.obstacle_density,
        )
        require(1 <= self.bank_size <= 1_000_000, f"{name}.bank_size", "an integer in 1..1000000", self.bank_size)
        require(0 <= self.bank_seed < 2**63, f"{name}.bank_seed", "an integer in 0..2**63-1", self.bank_seed)
        require(0.0 <= self.asymmetric <= 1.0, f"{name}.asymmetric", "a number in 0..1", self.asymmetric)


@dataclass(frozen=True)
class RewardConfig:
    """Reward weights (defaults: thesis Table 4.1, source/target game).

    Team rewards are events seen from each team. An agent's reward is
    ``team_weight * team_reward + individual_weight * own_credit`` where the own credit is the
    capture reward for the capturing unit, ``kill`` split over the units that had the victim in
    range, and ``death`` for the unit that died.
    """

    capture: float = 1.0
    flag_lost: float = -1.0
    kill: float = 0.25
    death: float = 0.0
    step: float = 0.0
    team_weight: float = 1.0
    individual_weight: float = 0.0

    def validate(self, name: str) -> None:
        """Raise :class:`ConfigError` naming ``name.<field>`` for the first field of a wrong type (integral floats
        become integers, as on loading: :func:`check_types`) or out of range."""
        check_types(self, name)
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            require(abs(v) <= 1e6, f"{name}.{f.name}", "a finite number with |x| <= 1e6", v)


@dataclass(frozen=True)
class ObsConfig:
    """What a team observes.

    ``full=True`` shows the whole map; otherwise a team sees the union of its alive units' vision
    discs, hidden cells carrying zeros and ``visible = 0``. ``fog_memory`` keeps the static map
    (obstacles, territory, flags) of cells once seen. ``mode="team"`` gives one C x H x W frame per
    team; ``mode="agent"`` an egocentric C x (2H-1) x (2W-1) crop per agent (off-map = obstacle).
    ``self_channel`` adds a channel marking the observing agent (team mode then gives one frame
    per agent). ``clock`` adds a last channel showing the elapsed fraction of the episode (``t /
    max_steps`` as a thermometer code, :func:`hrlctf.game.observe.clock_plane`), which makes a policy
    time-aware; off by default, so the shipped policies' observations are unchanged.
    """

    full: bool = True
    fog_memory: bool = False
    mode: Literal["team", "agent"] = "team"
    self_channel: bool = False
    clock: bool = False

    def validate(self, name: str) -> None:
        """Raise :class:`ConfigError` naming ``name.<field>`` for the first field of a wrong type."""
        check_types(self, name)


@dataclass(frozen=True)
class GameConfig:
    """The complete rules of one CTF game. Defaults are the old simulation's; see :data:`PRESETS`.

    ``territory_bias`` is added in combat (thesis eq. 3.1) to a unit's friendly strength ``F`` on its own
    territory, else to the enemy strength ``E``. ``own_bias`` says whether a unit also counts its own team's
    ``strength_bias`` in ``F`` (as gym-cap's combat did; the default: a lone unit of a team with bias +1 at home
    with territory bias 2 survives one enemy with probability 3/4, a lone raider 1/4); ``False`` counts only the
    other friendly units (2/3 and 0 there). With both teams' bias 0 the two are the same game.
    """

    map: MapConfig = field(default_factory=MapConfig)
    blue: TeamConfig = field(default_factory=TeamConfig)
    red: TeamConfig = field(default_factory=TeamConfig)
    territory_bias: float = 1.0
    own_bias: bool = True
    max_steps: int = 150
    end_on_elimination: bool = True
    move_conflict: Literal["stay", "random"] = "stay"
    rewards: RewardConfig = field(default_factory=RewardConfig)
    obs: ObsConfig = field(default_factory=ObsConfig)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check every field; raise :class:`ConfigError` naming the first bad one."""
        check_types(self)
        self.map.validate("map")
        self.blue.validate("blue")
        self.red.validate("red")
        self.rewards.validate("rewards")
        self.obs.validate("obs")
        require(0.0 <= self.territory_bias <= 1e6, "territory_bias", "a number >= 0", self.territory_bias)
        require(1 <= self.max_steps <= 1_000_000, "max_steps", "an integer in 1..1000000", self.max_steps)
        total = self.n_units
        require(total <= MAX_UNITS, "blue + red units", f"at most {MAX_UNITS} units in all", total)

    @property
    def n_units(self) -> int:
        """Total number of units of both teams."""
        return self.blue.n_ground + self.blue.n_air + self.red.n_ground + self.red.n_air

    def team(self, t: int) -> TeamConfig:
        """The config of team ``t`` (0 = blue, 1 = red)."""
        if t not in (0, 1):
            raise ConfigError(f"team = {t!r} is not allowed; expected 0 (blue) or 1 (red)")
        return self.blue if t == 0 else self.red

    def replace(self, **changes: Any) -> GameConfig:
        """A copy with top-level fields replaced (validated)."""
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------------------------
# Generic (de)serialisation with field-naming errors.

T = TypeVar("T")


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return " or ".join(repr(a) for a in get_args(tp))
    if origin is tuple:
        return "a list of " + _type_name(get_args(tp)[0])
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(tp, str(tp))


def _convert(tp: Any, value: Any, name: str) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{name} = {value!r} is not allowed; expected a table of {sorted(_fields(tp))}")
        return from_dict(tp, value, prefix=name)
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{name} = {value!r} is not allowed; expected {_type_name(tp)}")
        return value
    if origin in (typing.Union, types.UnionType):
        errors = []
        for arg in get_args(tp):
            if arg is type(None):
                if value is None:
                    return None
                continue
            try:
                return _convert(arg, value, name)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0] if errors else f"{name} = {value!r} is not allowed")
    if origin is tuple:
        if isinstance(value, str) or not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name} = {value!r} is not allowed; expected {_type_name(tp)}")
        (elem,) = get_args(tp)[:1]
        return tuple(_convert(elem, v, f"{name}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} = {value!r} is not allowed; expected true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"{name} = {value!r} is not allowed; expected an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name} = {value!r} is not allowed; expected a number")
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{name} = {value!r} is not allowed; expected a finite number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} = {value!r} is not allowed; expected a string")
        return value
    raise ConfigError(f"{name}: unsupported field type {tp!r}")  # pragma: no cover - programming error


def check_types(obj: Any, prefix: str = "") -> None:
    """Check that every field of a config dataclass (recursively) has its declared type or allowed value,
    so configs built in Python are held to the same rules as TOML files and overrides.

    Values are converted as TOML loading converts them, in place: an integral float in an integer field
    (``7.0``) becomes ``7``, an integer in a float field a float, a list in a tuple field a tuple; anything else
    of the wrong type is a :class:`ConfigError` naming the field (``prefix.name``)."""
    for name, tp in _fields(type(obj)).items():
        value = getattr(obj, name)
        full = f"{prefix}.{name}" if prefix else name
        if dataclasses.is_dataclass(tp):
            if not isinstance(value, tp):
                raise ConfigError(f"{full} = {value!r} is not allowed; expected a {tp.__name__}")
            check_types(value, full)
        else:
            conv = _convert(tp, value, full)
            if type(conv) is not type(value) or conv != value:
                object.__setattr__(obj, name, conv)  # frozen dataclasses: the converted, equal value


@functools.cache
def _fields(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def from_dict(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    """Build the dataclass ``cls`` from a nested mapping, validating every key and value."""
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or cls.__name__} must be a table, got {data!r}")
    fields = _fields(cls)
    kwargs = {}
    for key, value in data.items():
        name = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            raise ConfigError(f"unknown key {name!r}; allowed keys here: {', '.join(sorted(fields))}")
        kwargs[key] = _convert(fields[key], value, name)
    return cls(**kwargs)  # GameConfig validates everything it contains on construction


def to_dict(obj: Any) -> dict[str, Any]:
    """A plain nested dict of a config dataclass (tuples become lists), ready for TOML or JSON."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return conv(obj)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)  # pragma: no cover


def dump_toml(obj: Any) -> str:
    """Serialise a config dataclass to TOML text that :func:`load_toml` reads back identically."""
    d = to_dict(obj)
    lines: list[str] = []

    def emit(table: dict[str, Any], path: str) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        if path:
            lines.append(f"\n[{path}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {_toml_value(v)}")
        for k, v in table.items():
            if isinstance(v, dict):
                emit(v, f"{path}.{k}" if path else k)

    emit(d, "")
    return "\n".join(lines).lstrip() + "\n"


def merge_tables(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``base`` with the keys of ``over`` laid over it, nested tables merged key by key (neither is changed)."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_tables(out[k], v)
        else:
            out[k] = v
    return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """The TOML table of a file, or a :class:`ConfigError` naming the file."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8-sig"))  # a leading UTF-8 BOM is dropped
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"config file {str(path)!r} is not valid TOML: {e}") from None


def load_toml(path: str | Path, base: Any = None, presets: typing.Callable[[str], Any] | None = None) -> Any:
    """Read a config from a TOML file: a :class:`GameConfig` unless ``base`` (another config
    dataclass instance) says otherwise.

    The file may start from a preset with a top-level ``preset = "thesis"`` key (looked up with
    ``presets``, default :func:`preset`); its other keys override the preset (or ``base``, or the
    defaults).
    """
    data = read_toml(path)
    cls = type(base) if base is not None else GameConfig
    if "preset" in data:
        base = (presets or preset)(data.pop("preset"))
    base_dict = to_dict(base if base is not None else cls())
    return from_dict(cls, merge_tables(base_dict, data))


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(cfg: T, overrides: list[str] | tuple[str, ...]) -> T:
    """Apply ``dotted.key=value`` overrides to any config dataclass (values in TOML syntax; bare
    words are strings) and validate the result. An inline table (``map={height=9}``) merges into the
    current table key by key, as a table of a TOML file does."""
    d = to_dict(cfg)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not allowed; expected key=value, e.g. max_steps=100")
        key, text = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        node = d
        for i, p in enumerate(parts[:-1]):
            if not isinstance(node.get(p), dict):
                where = ".".join(parts[: i + 1])
                allowed = ", ".join(sorted(k for k, v in node.items() if isinstance(v, dict)))
                raise ConfigError(f"unknown key {where!r}; allowed tables here: {allowed}")
            node = node[p]
        if parts[-1] not in node:
            raise ConfigError(f"unknown key {key!r}; allowed keys here: {', '.join(sorted(node))}")
        value = _parse_value(text.strip())
        if isinstance(value, dict) and isinstance(node[parts[-1]], dict):
            value = merge_tables(node[parts[-1]], value)  # an inline table merges, as a TOML file's table does
        node[parts[-1]] = value
    return from_dict(type(cfg), d)


# --------------------------------------------------------------------------------------------
# Presets


def _thesis() -> GameConfig:
    """Thesis source game (Table 4.1): 4v4 ground units, full observability, bias 2, 200 steps."""
    return GameConfig(
        blue=TeamConfig(n_ground=4),
        red=TeamConfig(n_ground=4),
        territory_bias=2.0,
        max_steps=200,
        obs=ObsConfig(full=True),
    )


def _scouts() -> GameConfig:
    """4 UGV + 2 UAV per team under partial observability, 150 steps (the old simulation's game)."""
    return GameConfig(
        blue=TeamConfig(n_ground=4, n_air=2),
        red=TeamConfig(n_ground=4, n_air=2),
        territory_bias=1.0,
        max_steps=150,
        obs=ObsConfig(full=False),
    )


def _tiny() -> GameConfig:
    """1 v 1 on a 7x7 map with few obstacles: for fast learning tests and demos."""
    return GameConfig(
        map=MapConfig(height=7, width=7, obstacle_density=0.05, bank_size=64),
        blue=TeamConfig(n_ground=1),
        red=TeamConfig(n_ground=1),
        max_steps=40,
    )


PRESETS: dict[str, typing.Callable[[], GameConfig]] = {
    "default": GameConfig,
    "thesis": _thesis,
    "scouts": _scouts,
    "tiny": _tiny,
}


def preset(name: str) -> GameConfig:
    """The named preset: one of :data:`PRESETS` (``default``, ``thesis``, ``scouts``, ``tiny``)."""
    if not isinstance(name, str) or name not in PRESETS:
        raise ConfigError(f"preset = {name!r} is not allowed; expected one of {', '.join(PRESETS)}")
    return PRESETS[name]()
