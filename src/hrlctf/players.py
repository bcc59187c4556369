"""Players by name: the one resolver of the command line, the 3D simulation and evaluation.

A player has the interface of the heuristic opponents (``seed / reset / act(state)``, see :class:`PolicySource`).
A name is one of

* a heuristic of :mod:`hrlctf.envs.opponents` (``astar``), or a comma-separated mixture (``random,patrol:2``);
* a policy shipped with hrlctf (:data:`hrlctf.rl.pretrained.PRETRAINED`: ``hrl``, ``hrl-fixed``, ``ppo``);
* a run folder of ``hrlctf train``, a checkpoint file or a policy file of ``hrlctf export`` (``.pt``).

Trained policies need the ``rl`` extra (PyTorch); this module imports it only when one is played. The kinds are
tried in the order of :data:`POLICY_SOURCES`; :func:`register_policy_source` adds more. :func:`open_policy`
reads a trained policy once and then makes players of it for any game and side.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from .envs.config import TEAMS
from .envs.opponents import OPPONENTS, make_opponent, opponent_name
from .game.config import GameConfig
from .rl.checkpoint import checkpoint_file
from .rl.pretrained import PRETRAINED, pretrained_path

if TYPE_CHECKING:  # pragma: no cover
    from .game.state import GameState
    from .rl.policy import TrainedPolicy

__all__ = [
    "PolicySource",
    "PolicyResolver",
    "POLICY_SOURCES",
    "register_policy_source",
    "known_policies",
    "resolve_policy",
    "policy_path",
    "Policy",
    "open_policy",
    "open_policies",
    "as_player",
]


class PolicySource(Protocol):
    """A player: the interface of :class:`hrlctf.envs.opponents.Opponent`.

    ``act`` returns world-frame actions (N, units of its team) int8 for the team it was made for.
    """

    def seed(self, seeds: np.ndarray) -> None: ...

    def reset(self, state: GameState, mask: np.ndarray) -> None: ...

    def act(self, state: GameState) -> np.ndarray: ...


@dataclass(frozen=True)
class PolicyResolver:
    """One kind of player.

    ``resolve(name, cfg, team)`` returns a :class:`PolicySource` for ``name`` or None when the name is
    not of this kind; ``names()`` lists the names (or forms, e.g. ``"runs/<run>"``) it accepts and
    ``hint`` says more about them, for error messages.
    """

    kind: str
    resolve: Callable[[str, GameConfig, int], PolicySource | None]
    names: Callable[[], Iterable[str]]
    hint: str = ""


def _is_heuristic(name: str) -> bool:
    """Whether ``name`` is a heuristic or a comma-separated mixture of them (weights are checked when built)."""
    tokens = [t for t in name.split(",") if t.strip()]
    if not tokens:
        return False
    for tok in tokens:
        try:
            opponent_name(tok.partition(":")[0])
        except ValueError:
            return False
    return True


def _heuristic(name: str, cfg: GameConfig, team: int) -> PolicySource | None:
    """A heuristic opponent by name, or a comma-separated mixture (``random,patrol:2``)."""
    return make_opponent(name, cfg, team) if _is_heuristic(name) else None


def _is_shipped(name: str) -> bool:
    return name in PRETRAINED and not Path(name).exists()


def _run_file(name: str) -> Path | None:
    """``name`` as a path when it is a run folder holding a checkpoint or a ``.pt`` file, else None."""
    path = Path(name)
    if path.is_dir():
        return path if checkpoint_file(path).exists() else None
    return path if path.is_file() and path.suffix == ".pt" else None


def _need_torch(name: str) -> None:
    try:
        import torch  # noqa: F401
    except ImportError:
        raise ValueError(f"policy {name!r} is a trained network, which needs the rl extra (PyTorch): "
                         'pip install -e ".[rl]"') from None


def _load(name: str, path: Path) -> TrainedPolicy:
    _need_torch(name)
    from .rl.policy import load_policy

    return load_policy(path)


def _pretrained(name: str, cfg: GameConfig, team: int) -> PolicySource | None:
    """A policy shipped with hrlctf (``hrl``, ``hrl-fixed``, ``ppo``; needs the ``rl`` extra)."""
    return _load(name, pretrained_path(name)).player(cfg, team) if _is_shipped(name) else None


def _trained(name: str, cfg: GameConfig, team: int) -> PolicySource | None:
    """A trained policy from a run folder (``runs/ppo-1``) or a checkpoint / policy file."""
    path = _run_file(name)
    return None if path is None else _load(name, path).player(cfg, team)


#: Resolvers tried in order by :func:`resolve_policy`.
POLICY_SOURCES: list[PolicyResolver] = [
    PolicyResolver("heuristic", _heuristic, lambda: list(OPPONENTS),
                   hint="or a comma-separated mixture such as random,patrol:2"),
    PolicyResolver("pretrained", _pretrained, lambda: list(PRETRAINED), hint="(shipped: hrl, hrl-fixed, ppo)"),
    PolicyResolver("trained", _trained, lambda: ["runs/<run>"], hint="or a run folder / checkpoint.pt of hrlctf train"),
]


def register_policy_source(resolver: PolicyResolver, first: bool = False,
                           sources: list[PolicyResolver] | None = None) -> None:
    """Add a kind of player (to ``sources``, default :data:`POLICY_SOURCES`); ``first`` makes it win over the
    earlier ones."""
    sources = POLICY_SOURCES if sources is None else sources
    if first:
        sources.insert(0, resolver)
    else:
        sources.append(resolver)


def known_policies(sources: list[PolicyResolver] | None = None) -> list[str]:
    """All names (or name forms) the resolvers in ``sources`` (default :data:`POLICY_SOURCES`) accept."""
    out: list[str] = []
    for r in POLICY_SOURCES if sources is None else sources:
        out += [n for n in r.names() if n not in out]
    return out


def resolve_policy(name: str | Path, cfg: GameConfig, team: int, deterministic: bool = False,
                   sources: list[PolicyResolver] | None = None) -> PolicySource:
    """The player called ``name`` playing ``team`` (0 blue, 1 red) under ``cfg``, from the first resolver of
    ``sources`` (default :data:`POLICY_SOURCES`) that knows it. ``deterministic``: a trained policy takes its most
    likely actions. Raises ``ValueError`` listing the known names when none knows ``name``."""
    name = str(name)
    if deterministic and policy_path(name) is not None:
        return open_policy(name, deterministic=True).player(cfg, team)
    sources = POLICY_SOURCES if sources is None else sources
    for r in sources:
        p = r.resolve(name, cfg, team)
        if p is not None:
            return p
    known = ", ".join(known_policies(sources)) + "".join(f" ({r.hint})" for r in sources if r.hint)
    raise ValueError(f"unknown policy {name!r} for --{TEAMS[team]}; known policies: {known}")


def policy_path(name: str) -> Path | None:
    """The policy file behind ``name`` when it is a trained policy (a shipped policy's name, a run folder or a
    ``.pt`` file), else ``None`` (a heuristic or an unknown name)."""
    if _is_heuristic(name):
        return None
    return pretrained_path(name) if _is_shipped(name) else _run_file(name)


@dataclass
class Policy:
    """A player name resolved once: a trained policy is read from its file here, not once per game or side."""

    name: str
    trained: TrainedPolicy | None = None
    deterministic: bool = False

    @property
    def game(self) -> GameConfig | None:
        """The game a trained policy was trained on (the field size and units it can play); None otherwise."""
        return None if self.trained is None else self.trained.train_cfg.game

    def player(self, cfg: GameConfig, team: int) -> PolicySource:
        """A fresh player of this policy for ``team`` of ``cfg``."""
        if self.trained is not None:
            return self.trained.player(cfg, team, self.deterministic)
        return resolve_policy(self.name, cfg, team)

    __call__ = player


def open_policy(name: str | Path, deterministic: bool = False) -> Policy:
    """``name`` resolved once (see :class:`Policy`); a trained policy's checkpoint is read and checked here."""
    name = str(name)
    path = policy_path(name)
    return Policy(name, None if path is None else _load(name, path), deterministic)


def open_policies(*names: str | Path) -> tuple[Policy, ...]:
    """:func:`open_policy` of each of ``names``, a name given twice (``--blue runs/x --red runs/x``) read once."""
    opened: dict[str, Policy] = {}
    for n in names:
        if str(n) not in opened:
            opened[str(n)] = open_policy(n)
    return tuple(opened[str(n)] for n in names)


def as_player(spec: Any, cfg: GameConfig, team: int, deterministic: bool = False) -> PolicySource:
    """A player for ``team`` from ``spec``: a name (see the module docstring), a :class:`Policy`, or an object
    with ``seed``, ``reset`` and ``act`` (returned as is). Raises ``ValueError`` naming what is allowed."""
    if isinstance(spec, (str, Path)):
        return resolve_policy(spec, cfg, team, deterministic)
    if isinstance(spec, Policy):
        return spec.player(cfg, team)
    for attr in ("seed", "reset", "act"):
        if not callable(getattr(spec, attr, None)):
            raise ValueError(f"policy {spec!r} has no {attr}() method; expected a heuristic name, a run folder "
                             "or an object with seed(), reset() and act(state)")
    return spec
