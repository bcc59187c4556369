"""The checks a training checkpoint's contents pass before a resume restores them.

:func:`check_state` compares a checkpoint with the state dict of the trainer about to restore it (built from the
same config, so it has the entries, tensor shapes and dtypes the checkpoint must have) and refuses, with one
line naming the file and the entry, missing entries, counters that are not integers or are out of range
(``iteration``, ``global_step`` and ``episodes`` below 0, ``global_step`` beyond the run's budget), tensors of
another shape or dtype, NaN or infinite weights and optimiser state, and random-generator states that do not
restore. :func:`restoring` turns whatever else goes wrong while restoring into the same kind of one-line
:class:`~hrlctf.rl.checkpoint.CheckpointError`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .checkpoint import CheckpointError

__all__ = ["check_state", "check_trainer_state", "restoring", "COUNTERS"]

#: The trainer's counters: non-negative integers.
COUNTERS = ("iteration", "global_step", "episodes")
_OPTIMISERS = ("optimizer", "sub_optimizer")
_GROUP_KEYS = ("lr", "betas", "eps", "weight_decay", "amsgrad")  # what Adam's step reads from its param group
_RNGS = ("torch_rng", "sample_rng")
_SELF_RESTORED = ("env", "hc", "teacher", "self_play", "config", "net")  # checked by their own loaders


def _what(x: Any) -> str:
    if isinstance(x, torch.Tensor):
        return f"a {x.dtype} tensor of shape {tuple(x.shape)}"
    return f"a {type(x).__name__}" if isinstance(x, (dict, list, tuple)) else f"{type(x).__name__} {x!r:.40}"


def _fail(file: Path, name: str, x: Any, expected: str) -> CheckpointError:
    return CheckpointError(f"checkpoint {str(file)!r}: {name} is {_what(x)}; expected {expected}")


def _match(x: Any, t: Any, name: str, file: Path, finite: bool, loose: bool = False) -> None:
    """``x`` has the structure of template ``t`` (dict keys, list lengths, tensor shapes and dtypes, number types);
    floating tensors and numbers finite when ``finite``. ``loose``: only the dict keys and the types (tensors of
    any shape, lists of any length), for the states whose loaders check the rest."""
    if isinstance(t, torch.Tensor):
        if not isinstance(x, torch.Tensor) or x.dtype != t.dtype or (x.shape != t.shape and not loose):
            raise _fail(file, name, x, f"a {t.dtype} tensor" if loose else _what(t))
        if finite and x.is_floating_point() and not bool(torch.isfinite(x).all()):
            raise _fail(file, name, x, "finite values (it holds NaN or infinity)")
    elif isinstance(t, dict):
        if not isinstance(x, dict):
            raise _fail(file, name, x, "a dict")
        for k, v in t.items():
            if k not in x:
                raise CheckpointError(f"checkpoint {str(file)!r} lacks {name}.{k}")
            _match(x[k], v, f"{name}.{k}", file, finite, loose)
    elif isinstance(t, (list, tuple)):
        if not isinstance(x, (list, tuple)) or (len(x) != len(t) and not loose):
            raise _fail(file, name, x, "a list" if loose else f"a list of {len(t)}")
        if len(x) == len(t):
            for i, (a, b) in enumerate(zip(x, t, strict=True)):
                _match(a, b, f"{name}[{i}]", file, finite, loose)
    elif isinstance(t, bool):
        if not isinstance(x, bool):
            raise _fail(file, name, x, "true or false")
    elif isinstance(t, int):
        if type(x) is not int:
            raise _fail(file, name, x, "an integer")
    elif isinstance(t, float):
        if type(x) not in (int, float) or (finite and not math.isfinite(x)):
            raise _fail(file, name, x, "a finite number")
    elif isinstance(t, str) and not isinstance(x, str):
        raise _fail(file, name, x, "a string")


def _check_optimizer(x: Any, t: dict[str, Any], params: list[torch.Tensor], name: str, file: Path) -> None:
    """An optimiser state dict (Adam's): one param group per the template's, holding its parameter ids, a finite
    learning rate; per-parameter state of the parameters' shapes and dtypes (scalars: finite, >= 0)."""
    if not isinstance(x, dict) or not isinstance(x.get("state"), dict) or not isinstance(x.get("param_groups"), list):
        raise _fail(file, name, x, "an optimiser state dict (state, param_groups)")
    _check_adam_state(x["state"], len(params), name, file, complete=name == "optimizer")
    groups = x["param_groups"]
    if len(groups) != len(t["param_groups"]):
        raise _fail(file, f"{name}.param_groups", groups, f"a list of {len(t['param_groups'])}")
    for i, (g, tg) in enumerate(zip(groups, t["param_groups"], strict=True)):
        if not isinstance(g, dict) or g.get("params") != tg["params"]:
            raise _fail(file, f"{name}.param_groups[{i}]", g, f"a param group of parameters {tg['params']}")
        for k in _GROUP_KEYS:
            if k in tg:
                if k not in g:
                    raise CheckpointError(f"checkpoint {str(file)!r} lacks {name}.param_groups[{i}].{k}")
                _match(g[k], tg[k], f"{name}.param_groups[{i}].{k}", file, finite=True)
        for k, v in g.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            if not math.isfinite(v) or v < 0:
                raise _fail(file, f"{name}.param_groups[{i}].{k}", v, "a finite number >= 0")
    for pid, st in x["state"].items():
        if type(pid) is not int or not 0 <= pid < len(params) or not isinstance(st, dict):
            raise _fail(file, f"{name}.state", x["state"], f"per-parameter state of parameters 0..{len(params) - 1}")
        for k, v in st.items():
            where = f"{name}.state.{pid}.{k}"
            if not isinstance(v, torch.Tensor):
                continue
            if v.dim() == 0:
                if v.is_floating_point() and not (math.isfinite(float(v)) and float(v) >= 0):
                    raise _fail(file, where, v, "a finite number >= 0")
                continue
            p = params[pid]
            _match(v, p.detach().cpu(), where, file, finite=True)


def _check_adam_state(state: dict[Any, Any], n: int, name: str, file: Path, complete: bool) -> None:
    """Every parameter's state has the same entries, ``step`` among them; with ``complete`` (the network's own
    optimiser, whose every parameter gets a gradient) a state after the first update covers every parameter."""
    keys = {frozenset(v) if isinstance(v, dict) else None for v in state.values()}
    if len(keys) > 1 or any(k is None or "step" not in k for k in keys):
        raise _fail(file, f"{name}.state", state, "the same entries (step, moments) for every parameter")
    if complete and state and set(state) != set(range(n)):
        lacking = sorted(set(range(n)) - set(state))[:5]
        raise CheckpointError(f"checkpoint {str(file)!r}: {name}.state lacks the state of parameters {lacking}; "
                              f"expected all {n} or none")


def _check_counters(ck: dict[str, Any], budget: int, file: Path) -> None:
    for k in COUNTERS:
        v = ck[k]
        if type(v) is not int or v < 0:
            raise _fail(file, k, v, "an integer >= 0")
    if ck["global_step"] > budget:
        raise CheckpointError(f"checkpoint {str(file)!r}: global_step {ck['global_step']:,} is beyond the run's "
                              f"budget of {budget:,} steps (total_steps rounded up to whole iterations)")


def _check_rngs(ck: dict[str, Any], np_rng: np.random.Generator, file: Path) -> None:
    for k in _RNGS:
        try:
            torch.Generator().set_state(ck[k])
        except (RuntimeError, TypeError, ValueError) as e:
            raise _fail(file, k, ck[k], f"a torch generator state ({str(e).splitlines()[0][:80]})") from None
    text = ck["numpy_rng"]
    try:
        type(np_rng.bit_generator)().state = json.loads(text)
    except (TypeError, ValueError, KeyError, OverflowError) as e:
        raise _fail(file, "numpy_rng", text, f"the JSON of a {type(np_rng.bit_generator).__name__} state "
                    f"({type(e).__name__})") from None


def check_state(ck: dict[str, Any], template: dict[str, Any], file: Path, *, budget: int,
                optimizers: dict[str, torch.optim.Optimizer], np_rng: np.random.Generator) -> None:
    """Check checkpoint ``ck`` (read from ``file``) against ``template``, the state dict of the trainer that will
    restore it: the same entries; the counters integers >= 0, ``global_step <= budget``; the optimisers' state
    (``optimizers``: the entry -> the live optimiser) and every other entry the trainer restores itself (weights,
    an HC's library, each self-play snapshot, the observation, the running returns) of the template's structure,
    shapes and dtypes, and finite; the random-generator states restorable (``np_rng``: the trainer's numpy
    generator). The env's, an HC's and a teacher's states are checked by their own loaders."""
    missing = [k for k in template if k not in ck and k not in ("run_id", "hrlctf")]
    if missing:
        raise CheckpointError(f"checkpoint {str(file)!r} lacks {', '.join(missing)}; it cannot resume this run")
    _check_counters(ck, budget, file)
    for k, opt in optimizers.items():
        params = [p for g in opt.param_groups for p in g["params"]]
        _check_optimizer(ck[k], template[k], params, k, file)
    _check_rngs(ck, np_rng, file)
    for k, t in template.items():
        if k in COUNTERS or k in _OPTIMISERS or k in _RNGS or k in ("numpy_rng", "run_id", "hrlctf", "format",
                                                                    "format_version"):
            continue
        if k in _SELF_RESTORED:
            if not isinstance(ck[k], type(t)):
                raise _fail(file, k, ck[k], f"a {type(t).__name__}")
            if k == "self_play":
                _check_snapshots(ck[k], template["model"], file)
            elif k not in ("config", "net"):
                _match(ck[k], t, k, file, finite=False, loose=True)
            continue
        _match(ck[k], t, k, file, finite=True)


def check_trainer_state(trainer: Any, ck: dict[str, Any], file: Path) -> None:
    """:func:`check_state` of checkpoint ``ck`` for the :class:`~hrlctf.rl.trainer.Trainer` ``trainer`` (built to
    resume it): its state dict, optimisers and budget (``total_steps`` rounded up to whole iterations)."""
    cfg = trainer.cfg
    per_iter = cfg.ppo.num_envs * cfg.ppo.rollout_steps
    optimizers = {"optimizer": trainer.opt}
    if trainer.sub_opt is not None:
        optimizers["sub_optimizer"] = trainer.sub_opt
    check_state(ck, trainer.state_dict(), file, budget=-(-cfg.total_steps // per_iter) * per_iter,
                optimizers=optimizers, np_rng=trainer.np_rng)


def _check_snapshots(pool: dict[str, Any], model: dict[str, torch.Tensor], file: Path) -> None:
    snaps = pool.get("snapshots")
    if not isinstance(snaps, dict):
        raise _fail(file, "self_play.snapshots", snaps, "a dict of snapshot weights")
    for tag, w in snaps.items():
        _match(w, model, f"self_play.snapshots.{tag}", file, finite=True)


@contextmanager
def restoring(file: Path, what: str = "its state") -> Iterator[None]:
    """Turn any error but a :class:`CheckpointError` raised while restoring ``what`` from checkpoint ``file`` into
    a one-line :class:`CheckpointError` naming the file (a CheckpointError gets the file's name in front)."""
    try:
        yield
    except CheckpointError as e:
        text = str(e)
        raise CheckpointError(text if str(file) in text else f"checkpoint {str(file)!r}: {text}") from None
    except Exception as e:  # a malformed entry the checks above let through: never a traceback
        first = str(e).splitlines()[0][:200] if str(e) else ""
        raise CheckpointError(f"checkpoint {str(file)!r}: {what} cannot be restored: {type(e).__name__}: "
                              f"{first}") from e  # the cause stays attached for debugging; the CLI prints one line
