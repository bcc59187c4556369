"""Training configuration: validated dataclasses in the same system as the game config.

``TrainConfig`` holds the game (a full :class:`~hrlctf.game.config.GameConfig`), the network, PPO's
hyperparameters and the run settings; it reads from TOML (``preset = "thesis"`` first picks a training
preset, ``[game] preset = "scouts"`` a game preset) and takes ``key=value`` overrides such as ``ppo.lr=1e-4``,
``game.max_steps=100`` or ``game.preset=scouts``. A file holding only a game config (``hrlctf play --config``'s
kind) reads as the default training config playing that game (:func:`train_config_from_table`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from ..game.config import (
    PRESETS,
    ConfigError,
    GameConfig,
    ObsConfig,
    apply_overrides,
    check_types,
    from_dict,
    merge_tables,
    read_toml,
    require,
    to_dict,
)
from ..game.config import preset as game_preset
from .networks import NetConfig
from .shaping import ShapingConfig
from .switching import HCConfig
from .teacher import TeacherConfig

__all__ = [
    "PPOConfig",
    "SelfPlayConfig",
    "TrainConfig",
    "TRAIN_PRESETS",
    "train_preset",
    "GAME_KEYS",
    "training_game",
    "train_config_from_table",
    "load_train_config",
    "apply_train_overrides",
]


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (defaults: the thesis's values where it gives them, CleanRL's otherwise).

    One update uses ``num_envs × rollout_steps × agents`` samples (parameter sharing: every agent of the
    controlled team is a sample stream), ``epochs`` passes in minibatches of ``minibatch`` samples.

    ``after_death`` says what an agent's return is once it dies: ``"end"`` ends its stream there (a termination,
    no bootstrap: it sees none of the team's later rewards, the old code's and the thesis's convention);
    ``"team"`` keeps the stream going on the team's rewards until the game ends, valued by the mean value of
    its living teammates (its dead steps are not samples). With team rewards, ``"end"`` makes dying worth 0,
    which is a gain whenever the team is losing (the value is negative), so it teaches suicide against strong
    opponents; ``"team"`` removes that incentive.
    """

    lr: float = 2.5e-4
    lr_schedule: Literal["constant", "linear"] = "linear"
    gamma: float = 0.98
    gae_lambda: float = 0.98
    clip: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    epochs: int = 2
    minibatch: int = 256
    num_envs: int = 16
    rollout_steps: int = 64
    max_grad_norm: float = 0.5
    normalize_advantages: bool = True
    target_kl: float = 0.0
    after_death: Literal["end", "team"] = "end"

    def validate(self, name: str) -> None:
        """Raise :class:`ConfigError` naming ``name.<field>`` for the first field of a wrong type or out of range."""
        check_types(self, name)
        require(0.0 < self.lr <= 1.0, f"{name}.lr", "a number in (0, 1]", self.lr)
        require(0.0 < self.gamma <= 1.0, f"{name}.gamma", "a number in (0, 1]", self.gamma)
        require(0.0 <= self.gae_lambda <= 1.0, f"{name}.gae_lambda", "a number in [0, 1]", self.gae_lambda)
        require(0.0 < self.clip < 1.0, f"{name}.clip", "a number in (0, 1)", self.clip)
        require(0.0 <= self.vf_coef <= 100.0, f"{name}.vf_coef", "a number in [0, 100]", self.vf_coef)
        require(0.0 <= self.ent_coef <= 10.0, f"{name}.ent_coef", "a number in [0, 10]", self.ent_coef)
        require(1 <= self.epochs <= 100, f"{name}.epochs", "an integer in 1..100", self.epochs)
        require(1 <= self.minibatch <= 1 << 20, f"{name}.minibatch", "an integer >= 1", self.minibatch)
        require(1 <= self.num_envs <= 1 << 16, f"{name}.num_envs", "an integer in 1..65536", self.num_envs)
        require(1 <= self.rollout_steps <= 100_000, f"{name}.rollout_steps", "an integer >= 1", self.rollout_steps)
        require(0.0 < self.max_grad_norm <= 1e6, f"{name}.max_grad_norm", "a number > 0", self.max_grad_norm)
        require(0.0 <= self.target_kl <= 10.0, f"{name}.target_kl", "a number in [0, 10] (0 = off)", self.target_kl)
        require(self.after_death in ("end", "team"), f"{name}.after_death", "'end' or 'team'", self.after_death)


@dataclass(frozen=True)
class SelfPlayConfig:
    """Self-play against frozen past checkpoints (``TrainConfig.self_play``; :mod:`hrlctf.rl.selfplay`).

    Per game per episode the opponent is, with probability ``weight``, a frozen snapshot of the learner's own
    network (drawn uniformly from the ``pool_size`` most recent snapshots; the initial network is the first, then
    one every ``snapshot_every`` iterations), and otherwise a heuristic of ``TrainConfig.opponents`` as usual.
    ``weight = 0`` (the default) turns self-play off. ``deterministic`` makes the snapshots take their most likely
    action (option, for an HC) instead of sampling.
    """

    weight: float = 0.0
    snapshot_every: int = 10
    pool_size: int = 5
    deterministic: bool = False

    @property
    def enabled(self) -> bool:
        """Whether any episode plays a past snapshot."""
        return self.weight > 0.0

    def validate(self, name: str) -> None:
        """Raise :class:`ConfigError` naming ``name.<field>`` for the first bad field."""
        require(isinstance(self.weight, int | float) and not isinstance(self.weight, bool)
               and 0.0 <= self.weight <= 1.0, f"{name}.weight", "a number in [0, 1] (0 = off)", self.weight)
        require(isinstance(self.snapshot_every, int) and not isinstance(self.snapshot_every, bool)
               and 1 <= self.snapshot_every <= 10**9, f"{name}.snapshot_every", "an integer >= 1 (iterations)",
               self.snapshot_every)
        require(isinstance(self.pool_size, int) and not isinstance(self.pool_size, bool)
               and 1 <= self.pool_size <= 1000, f"{name}.pool_size", "an integer in 1..1000", self.pool_size)
        require(isinstance(self.deterministic, bool), f"{name}.deterministic", "true or false", self.deterministic)


def _agent_game() -> GameConfig:
    g = game_preset("thesis")
    return g.replace(obs=replace(g.obs, mode="agent"))


#: History checkpoints a run keeps by default (``TrainConfig.keep_checkpoints``, ``hrlctf train --keep``).
KEEP_CHECKPOINTS = 5


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on; saved as ``config.toml`` in the run folder.

    ``total_steps`` counts game steps summed over the batch (one batched env step = ``num_envs``).
    ``hc.library`` set makes the run train a hierarchical controller over those frozen sub-policies
    (:mod:`hrlctf.rl.hierarchy`). ``sub_reward`` trains on
    ``sub_reward_weight * sub-reward + (1 - sub_reward_weight) * env reward``
    (:mod:`hrlctf.rl.subrewards`; ``""`` = the env reward alone). ``shaping`` adds potential-based reward
    shaping (:mod:`hrlctf.rl.shaping`; off by default).
    ``opponents`` are sampled uniformly per game per episode; ``self_play`` mixes in frozen snapshots of the
    learner's own network (:class:`SelfPlayConfig`; off by default). ``teacher`` kickstarts flat PPO from a
    scripted teacher (:class:`~hrlctf.rl.teacher.TeacherConfig`; off by default). ``device``: ``auto`` picks CUDA when
    present. ``precision``: ``bf16`` runs forward and backward under bf16 autocast; ``auto`` picks bf16 only
    where the device supports it and a short measurement, cached per machine, finds it clearly faster than fp32
    (:func:`hrlctf.rl.device.auto_precision`), else fp32.
    """

    game: GameConfig = field(default_factory=_agent_game)
    net: NetConfig = field(default_factory=NetConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    shaping: ShapingConfig = field(default_factory=ShapingConfig)
    hc: HCConfig = field(default_factory=HCConfig)
    self_play: SelfPlayConfig = field(default_factory=SelfPlayConfig)
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    sub_reward: str = ""
    sub_reward_weight: float = 0.8
    team: Literal["blue", "red"] = "blue"
    opponents: tuple[str, ...] = ("random", "patrol", "astar")
    frame_stack: int = 4
    total_steps: int = 5_000_000
    seed: int = 0
    device: Literal["auto", "cpu", "cuda"] = "auto"
    precision: Literal["auto", "fp32", "bf16"] = "fp32"
    compile: bool = False
    checkpoint_every: int = 10
    #: Periodic checkpoints kept in ``<out>/checkpoints/step-<N>.pt`` (0: none), to evaluate a run at several points.
    keep_checkpoints: int = KEEP_CHECKPOINTS
    tensorboard: bool = True

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check every field (types first, converted as TOML loading does: :func:`~hrlctf.game.config.check_types`);
        raise :class:`ConfigError` naming the first bad one."""
        check_types(self)
        self.net.validate("net")
        self.ppo.validate("ppo")
        self.shaping.validate("shaping")
        self.hc.validate()
        self.self_play.validate("self_play")
        self.teacher.validate("teacher")
        if self.teacher.enabled and self.hc.enabled:
            raise ConfigError(f"teacher.policy = {self.teacher.policy!r} with hc.library set is not supported: a "
                              "heuristic teacher advises primitive actions, an HC chooses options; set teacher.policy "
                              "= '' or train flat PPO")
        require(isinstance(self.sub_reward_weight, int | float) and 0.0 <= self.sub_reward_weight <= 1.0,
               "sub_reward_weight", "a number in [0, 1]", self.sub_reward_weight)
        from .subrewards import resolve_sub_reward

        resolve_sub_reward(self.sub_reward)
        require(1 <= self.frame_stack <= 16, "frame_stack", "an integer in 1..16", self.frame_stack)
        require(1 <= self.total_steps <= 10**13, "total_steps", "an integer >= 1", self.total_steps)
        require(0 <= self.seed < 2**62, "seed", "an integer in 0..2**62-1", self.seed)
        require(1 <= self.checkpoint_every <= 10**9, "checkpoint_every", "an integer >= 1 (iterations)",
               self.checkpoint_every)
        require(isinstance(self.keep_checkpoints, int) and 0 <= self.keep_checkpoints <= 10**6, "keep_checkpoints",
                "an integer >= 0 (0: keep no history)", self.keep_checkpoints)
        if not self.opponents:
            raise ConfigError("opponents = [] is not allowed; expected at least one opponent name")
        from ..envs.opponents import OPPONENTS, opponent_name

        for name in self.opponents:
            try:
                opponent_name(name)
            except ValueError:
                raise ConfigError(f"opponents contains {name!r}; allowed: {', '.join(OPPONENTS)}, each optionally "
                                  "with a sampling weight (e.g. 'random:2')") from None
        obs = self.game.obs
        if obs.mode == "team" and not obs.self_channel:
            raise ConfigError(
                "game.obs.mode = 'team' without game.obs.self_channel gives every agent the same observation; "
                "the trainer needs per-agent observations: set game.obs.mode = 'agent' or game.obs.self_channel = true"
            )


def _thesis() -> TrainConfig:
    return TrainConfig()


def _thesis_net() -> TrainConfig:
    return TrainConfig(net=NetConfig(preset="thesis"))


def _tiny() -> TrainConfig:
    g = game_preset("tiny")
    g = g.replace(obs=ObsConfig(full=True, mode="agent"))
    return TrainConfig(
        game=g,
        opponents=("stay",),
        frame_stack=1,
        total_steps=20_000,
        ppo=PPOConfig(lr=1e-3, num_envs=32, rollout_steps=32, minibatch=256, epochs=4, gamma=0.95,
                      gae_lambda=0.95, lr_schedule="constant"),
        checkpoint_every=5,
        tensorboard=False,
    )


#: PPO settings measured to learn far faster than the thesis's on this game at the CPU scale (1 v 1 navigation to
#: the enemy flag: win rate 0.72 after 150k game steps, against 0.32 with the thesis's lr 2.5e-4, 2 epochs and
#: lambda 0.98): a larger step, more epochs, shorter credit assignment, a lighter value loss.
FAST_PPO = PPOConfig(lr=1e-3, epochs=4, gae_lambda=0.9, vf_coef=0.25, lr_schedule="constant")

def _thesis_tuned() -> TrainConfig:
    """The thesis game and compact network with the flat-PPO settings that learned best on the CPU (see
    docs/performance.md): dead agents keep the team's rewards (``after_death = "team"``), a death costs the team
    0.25 in training (the thesis reward does not punish being eliminated, which the win rate counts as a loss),
    attack shaping 1 with a dead agent's potential 0, and larger, shorter-horizon updates."""
    base = TrainConfig()
    g = base.game
    game = g.replace(rewards=replace(g.rewards, death=-0.25))
    ppo = PPOConfig(lr=5e-4, lr_schedule="constant", epochs=4, gae_lambda=0.9, vf_coef=0.25, after_death="team")
    return replace(base, game=game, ppo=ppo, shaping=ShapingConfig(attack=1.0, dead="zero"))


def _thesis_kickstart() -> TrainConfig:
    """``thesis-tuned`` with the clock channel (``game.obs.clock``), kickstarted (:mod:`hrlctf.rl.teacher`) by
    the ``watch-raid`` heuristic: the distillation weight starts at 3 and falls linearly over 3M game steps (so
    it is still about 2 after an hour, 0.96M steps, on 2 CPU cores), except on the samples of a game's first
    30 steps (``early_steps``), which keep the weight 6 (``early_coef``): the hold against A*'s rush is where
    the teacher is best and the learner worst. What it reaches, and how the preset got here, is in
    docs/performance.md (Learning)."""
    base = _thesis_tuned()
    game = base.game.replace(obs=replace(base.game.obs, clock=True))
    teacher = TeacherConfig(policy="watch-raid", coef=3.0, decay_steps=3_000_000, early_steps=30, early_coef=6.0)
    return replace(base, game=game, teacher=teacher)


#: Table 4.1's partial games: (blue ground units, red ground units, red policies, sub-reward).
SUB_POLICY_GAMES = {
    "attack": (2, 4, ("patrol",), "attack"),
    "scout": (1, 2, ("patrol",), "scout"),
    "defend": (1, 4, ("astar",), "defend"),
}


#: The share of asymmetric maps in the partial games' banks (``map.asymmetric``): thesis §4.3.2 trained the
#: sub-policies "with randomized maps (including asymmetric ones)" without a share; half keeps the fair maps the
#: source and target games are played on as common as the asymmetric ones, which teach a sub-policy that the two
#: halves of a map need not look alike.
SUB_POLICY_ASYMMETRIC = 0.5


def _sub_policy(name: str) -> TrainConfig:
    n_blue, n_red, red, sub = SUB_POLICY_GAMES[name]
    g = _agent_game()
    g = g.replace(blue=replace(g.blue, n_ground=n_blue), red=replace(g.red, n_ground=n_red),
                  map=replace(g.map, asymmetric=SUB_POLICY_ASYMMETRIC))
    # scouting is navigation to the enemy flag: the attack potential (path length to the enemy flag, not in Table
    # 4.1) speeds it up without changing its optimum (potential-based); its measured effect is in docs/hierarchy.md
    shaping = ShapingConfig(attack=1.0) if name == "scout" else ShapingConfig()
    return TrainConfig(game=g, opponents=red, sub_reward=sub, ppo=FAST_PPO, shaping=shaping, total_steps=1_000_000)


TRAIN_PRESETS = {
    "thesis": _thesis,
    "thesis-net": _thesis_net,
    "thesis-tuned": _thesis_tuned,
    "thesis-kickstart": _thesis_kickstart,
    "tiny": _tiny,
    "sub-attack": lambda: _sub_policy("attack"),
    "sub-scout": lambda: _sub_policy("scout"),
    "sub-defend": lambda: _sub_policy("defend"),
}


def train_preset(name: str) -> TrainConfig:
    """The named training preset: ``thesis`` (thesis game, compact network), ``thesis-net`` (thesis game
    and network), ``thesis-tuned`` (thesis game, compact network, the best flat-PPO settings measured on the
    CPU), ``thesis-kickstart`` (``thesis-tuned`` with the clock channel and a decaying distillation loss towards
    the ``watch-raid`` heuristic), ``tiny`` (1 v 1 against ``stay`` on 7x7: a learning smoke test), and
    ``sub-attack``, ``sub-scout``, ``sub-defend`` (Table 4.1's partial games and sub-rewards, for a sub-policy
    library)."""
    if not isinstance(name, str) or name not in TRAIN_PRESETS:
        raise ConfigError(f"preset = {name!r} is not allowed; expected one of {', '.join(TRAIN_PRESETS)}")
    return TRAIN_PRESETS[name]()


#: The top-level keys of a game config; a TOML table holding only these (and perhaps ``preset``) is a game config.
GAME_KEYS = frozenset(f.name for f in dataclasses.fields(GameConfig))


def training_game(name: str) -> GameConfig:
    """The game preset ``name`` as training plays it: observed per agent (``obs.mode = "agent"``, the trainer's
    convention; a ``[game.obs]`` table can still change it)."""
    if not isinstance(name, str) or name not in PRESETS:
        raise ConfigError(f"game.preset = {name!r} is not allowed; expected one of {', '.join(PRESETS)}")
    g = game_preset(name)
    return g.replace(obs=replace(g.obs, mode="agent"))


def train_config_from_table(data: dict[str, Any], source: str = "the config") -> TrainConfig:
    """The :class:`TrainConfig` of a TOML table.

    A top-level ``preset`` names a training preset; ``[game] preset = "NAME"`` replaces its game with the game
    preset ``NAME`` (:func:`training_game`) before the table's other ``game`` keys apply. A table whose keys are
    all game keys (:data:`GAME_KEYS`, e.g. ``[obs]``, ``[blue.ground]``), or whose ``preset`` is a game preset
    but no training preset (``scouts``, ``default``), is a game config: it reads as ``[game]`` of the default
    training config. Mixing game keys and training keys at the top level is a :class:`ConfigError`.
    """
    data = dict(data)
    name = data.get("preset")
    game_keys = sorted(k for k in data if k in GAME_KEYS)
    game_only = isinstance(name, str) and name in PRESETS and name not in TRAIN_PRESETS
    if game_keys or game_only:
        other = sorted(k for k in data if k not in GAME_KEYS and k != "preset")
        if other:
            raise ConfigError(
                f"{source} mixes game keys ({', '.join(game_keys)}) with training keys ({', '.join(other)}); a "
                "training config holds the game under [game], e.g. [game] preset = \"scouts\" and [game.obs]"
            )
        if name is not None and (not isinstance(name, str) or name not in PRESETS):
            raise ConfigError(f"preset = {name!r} is not allowed in a game config (keys {', '.join(game_keys)}); "
                              f"expected one of {', '.join(PRESETS)}")
        data = {"game": data}
    cfg = train_preset(data.pop("preset")) if "preset" in data else TrainConfig()
    game = data.get("game")
    if isinstance(game, dict) and "preset" in game:
        game = dict(game)
        cfg = replace(cfg, game=training_game(game.pop("preset")))
        data["game"] = game
    return from_dict(TrainConfig, merge_tables(to_dict(cfg), data))


def apply_train_overrides(cfg: TrainConfig, overrides: Iterable[str]) -> TrainConfig:
    """``key=value`` overrides of a training config in order; ``game.preset=NAME`` replaces the whole game
    (:func:`training_game`), so later ``game.*`` overrides apply on top of it."""
    pending: list[str] = []
    for item in overrides:
        key, _, value = item.partition("=")
        if key.strip() == "game.preset":
            cfg = apply_overrides(cfg, pending) if pending else cfg
            pending = []
            cfg = replace(cfg, game=training_game(value.strip().strip("\"'")))
        else:
            pending.append(item)
    return apply_overrides(cfg, pending) if pending else cfg


def load_train_config(preset_name: str | None = None, file: str | Path | None = None,
                      overrides: Iterable[str] = ()) -> TrainConfig:
    """The training config of the TOML ``file`` (:func:`train_config_from_table`) or else of the training preset
    ``preset_name`` (None: ``thesis``), then the ``overrides`` (:func:`apply_train_overrides`)."""
    if file is not None:
        cfg = train_config_from_table(read_toml(file), source=f"config file {str(file)!r}")
    else:
        cfg = train_preset("thesis" if preset_name is None else preset_name)
    return apply_train_overrides(cfg, overrides)
