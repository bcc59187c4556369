"""Sub-policies that share one feature encoder (thesis §4.1: "a shared feature encoder to allow the sub-policies
to share features for improved encoding density"), trained by round-robin multi-task PPO.

The encoder of an :class:`~hrlctf.rl.networks.ActorCritic` is everything before its two heads: the convolutions
and the non-local block (``pre``, ``attention``, ``post``) and the dense layer (``dense``); each sub-policy keeps
its own ``actor`` and ``critic`` heads. :func:`tie_encoders` makes several networks hold the *same* encoder modules
(one set of tensors).

:class:`SharedEncoderTraining` trains ``K`` sub-policies so: one :class:`~hrlctf.rl.trainer.Trainer` per
sub-policy (its own partial game, sub-reward, opponents, rollouts and run folder ``<out>/<name>``), their networks
tied to one encoder. A *round* is one PPO iteration (collect, then update) of every sub-policy in turn; each
sub-policy keeps its own Adam over its whole network (its heads and the shared encoder), so the encoder's Adam
moments are per task and every update moves the encoder by that task's gradient only, as independent training
would, while the features are common. The round's state is saved as one file, ``<out>/shared_encoder.pt``
(written atomically after every ``checkpoint_every`` rounds of the first sub-policy's config, and at the end),
holding every trainer's checkpoint; each run folder also gets its usual ``checkpoint.pt`` after it, so
:meth:`~hrlctf.rl.hierarchy.SubPolicyLibrary.from_runs` reads the folders as any sub-policy runs. A kill at any
point resumes from the group file exactly: the trainers are rebuilt, restored, and their encoders re-tied.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ..game.config import ConfigError
from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .checkpoint_state import check_trainer_state, restoring
from .config import TrainConfig
from .networks import ENCODER_PARTS, encoders_equal, encoders_tied, tie_encoders
from .trainer import Trainer

__all__ = ["ENCODER_PARTS", "GROUP_FILE", "GROUP_FORMAT", "tie_encoders", "encoders_tied", "encoders_equal",
           "SharedEncoderTraining"]

#: The group checkpoint of a shared-encoder training, in its output folder.
GROUP_FILE = "shared_encoder.pt"
GROUP_FORMAT = "hrlctf-shared-encoder"


def _rebuild_optimizer(tr: Trainer) -> None:
    """A new Adam over ``tr.net``'s (now tied) parameters, carrying the old one's state and settings."""
    state = tr.opt.state_dict()
    group = tr.opt.param_groups[0]
    tr.opt = torch.optim.Adam(tr.net.parameters(), lr=group["lr"], eps=group["eps"])
    tr.opt.load_state_dict(state)
    tr.forward = torch.compile(tr.net) if tr.cfg.compile else tr.net


class SharedEncoderTraining:
    """Round-robin multi-task PPO of the sub-policies ``cfgs`` (name -> training config) with one shared encoder,
    in ``out`` (module docstring). Resumes from ``<out>/shared_encoder.pt`` when it exists."""

    def __init__(self, cfgs: Mapping[str, TrainConfig], out: str | Path) -> None:
        if not cfgs:
            raise ConfigError("a shared-encoder training needs at least one sub-policy config")
        for name, cfg in cfgs.items():
            if cfg.hc.enabled or cfg.self_play.weight > 0:
                raise ConfigError(f"sub-policy {name!r}: a shared encoder trains sub-policies (no hc, no self_play)")
            if cfg.net != next(iter(cfgs.values())).net:
                raise ConfigError(f"sub-policy {name!r} has net = {cfg.net}, another {next(iter(cfgs.values())).net}: "
                                  "a shared encoder needs one network config")
        self.names = list(cfgs)
        self.out = Path(out)
        self.file = self.out / GROUP_FILE
        self.round = 0
        group = load_checkpoint(self.file, kind=GROUP_FORMAT) if self.file.exists() else None
        if group is not None and list(group.get("names", [])) != self.names:
            raise CheckpointError(f"{self.file} trains sub-policies {group.get('names')}, not {self.names}")
        self.trainers: dict[str, Trainer] = {}
        for name, cfg in cfgs.items():
            folder = self.out / name
            if group is None:
                self.trainers[name] = Trainer(cfg, folder)
                continue
            ck = group["runs"][name]
            with restoring(self.file, f"sub-policy {name!r}"):
                tr = Trainer(cfg, folder, _resuming=True)
                check_trainer_state(tr, ck, self.file)
                tr.load_state_dict(ck)
                tr.run_id = str(ck["run_id"])
            tr.progress.truncate(tr.iteration)
            self.trainers[name] = tr
        nets = [tr.net for tr in self.trainers.values()]
        if group is not None:
            if not encoders_equal(nets):
                raise CheckpointError(f"{self.file}: the sub-policies' saved encoders differ; it was not written by a "
                                      "shared-encoder training")
            self.round = int(group["round"])
            torch.set_rng_state(group["torch_rng"])
        tie_encoders(nets)
        for tr in self.trainers.values():
            _rebuild_optimizer(tr)

    @property
    def nets(self) -> list[nn.Module]:
        """The sub-policies' networks, in the order of the configs (their encoders tied)."""
        return [tr.net for tr in self.trainers.values()]

    def done(self) -> bool:
        """Whether every sub-policy has reached its budget (``total_steps``)."""
        return all(tr.global_step >= tr.cfg.total_steps for tr in self.trainers.values())

    def round_robin(self) -> dict[str, dict[str, float]]:
        """One round: one PPO iteration of each unfinished sub-policy in turn; their logged rows by name."""
        rows = {name: tr.iterate() for name, tr in self.trainers.items() if tr.global_step < tr.cfg.total_steps}
        self.round += 1
        return rows

    def train(self, max_rounds: int | None = None,
              log: Callable[[int, dict[str, dict[str, float]]], None] | None = None) -> int:
        """Rounds until every sub-policy is at its budget (or ``max_rounds`` more rounds), saving every
        ``checkpoint_every`` rounds and at the end; returns the rounds run. ``log(round, rows)`` after each round."""
        every = next(iter(self.trainers.values())).cfg.checkpoint_every
        ran = 0
        while not self.done() and (max_rounds is None or ran < max_rounds):
            rows = self.round_robin()
            ran += 1
            if log is not None:
                log(self.round, rows)
            if self.round % every == 0:
                self.save()
        self.save()
        return ran

    def state_dict(self) -> dict[str, Any]:
        """The group checkpoint: every trainer's state (each with its copy of the shared encoder) and the round."""
        return {"format": GROUP_FORMAT, "format_version": 1, "names": list(self.names), "round": self.round,
                "torch_rng": torch.get_rng_state(),
                "runs": {name: tr.state_dict() for name, tr in self.trainers.items()}}

    def save(self) -> Path:
        """Write the group file atomically, then each run folder's own checkpoint (for the library)."""
        path = save_checkpoint(self.state_dict(), self.file)
        for tr in self.trainers.values():
            tr.save()
            tr.progress.flush()
        return path
