"""Policy files: a run's network stripped for playing, and the pretrained policies shipped with hrlctf.

:func:`export_policy` keeps of a run's checkpoint only what playing needs (training config, network shape
and weights, an HC's embedded sub-policy library) plus where it came from (steps, episodes, iteration), written
atomically in the checkpoint format, so :func:`~hrlctf.rl.policy.load_player`, ``hrlctf play`` and ``hrlctf eval``
read it like a run folder. ``hrlctf export RUN --out policy.pt`` does this from the command line.

:data:`PRETRAINED` names the policy files inside the package (``hrlctf/pretrained/``), trained by
``hrlctf reproduce --scale quick`` (the source runs; see docs/hierarchy.md for their figures), so
``hrlctf play --blue hrl --red astar`` works right after install. They were trained on the quick scale's game
(the thesis rules on a 12x12 field, 100-step games); ``play`` and ``eval`` use that game when none is given.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

# torch-free at import, so the CLI can list the shipped names without the rl extra

__all__ = ["PRETRAINED", "export_policy", "pretrained_path"]

#: Shipped policy name -> (file in ``hrlctf/pretrained``, description).
PRETRAINED: dict[str, tuple[str, str]] = {
    "hrl": ("quick-confidence-hc.pt", "HC over attack / scout / defend sub-policies, confidence-code switching"),
    "hrl-fixed": ("quick-fixed-hc.pt", "fixed-step (4) HC over the same sub-policies"),
    "ppo": ("quick-ppo.pt", "flat PPO"),
}

_KEEP = ("format", "format_version", "hrlctf", "config", "net", "model", "library")
_PROVENANCE = ("global_step", "episodes", "iteration")


def export_policy(run: str | Path, path: str | Path, **provenance: Any) -> Path:
    """Write the playable part of run ``run`` (a folder or checkpoint file) to ``path``; returns ``path``.

    ``provenance`` (e.g. ``source="runs/x"``) is stored beside the run's step, episode and iteration counts under
    ``"provenance"``. The optimiser, RNG and env states are dropped, so the file cannot resume training.
    """
    from .checkpoint import open_run, save_checkpoint

    ck = open_run(run).data
    data = {k: ck[k] for k in _KEEP if k in ck}
    data["provenance"] = {**{k: int(ck[k]) for k in _PROVENANCE if k in ck}, **{k: str(v) for k, v in
                                                                               provenance.items()}}
    return save_checkpoint(data, path)


def pretrained_path(name: str) -> Path:
    """The shipped policy file called ``name`` (one of :data:`PRETRAINED`)."""
    from .checkpoint import CheckpointError
    if name not in PRETRAINED:
        raise CheckpointError(f"pretrained policy {name!r} does not exist; expected one of {', '.join(PRETRAINED)}")
    path = Path(str(resources.files("hrlctf") / "pretrained" / PRETRAINED[name][0]))
    if not path.exists():
        raise CheckpointError(f"pretrained policy {name!r} is missing from this installation ({path}); reinstall "
                              "hrlctf or train your own with hrlctf reproduce --scale quick")
    return path
