"""The training commands: ``train``, ``library`` (sub-policies for an HC), ``sweep``, ``export``, ``reproduce``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..game.config import dump_toml
from . import options as opt
from .configs import parse_steps, train_config
from .output import write_text_atomically

#: :data:`hrlctf.rl.config.KEEP_CHECKPOINTS` (kept here so the parser needs no torch).
KEEP_CHECKPOINTS = 5

#: The target games of ``reproduce`` (:data:`hrlctf.experiments.adaptation.TARGETS`, named here without torch).
REPRODUCE_TARGETS = ("weak-fast", "fast", "strong-fast", "weak", "strong", "weak-slow", "slow", "strong-slow")

#: The scales and methods of ``reproduce`` (:data:`hrlctf.experiments.reproduce.SCALES` and ``METHODS``).
REPRODUCE_SCALES = ("tiny", "quick", "standard", "paper")
REPRODUCE_METHODS = ("confidence", "fixed", "ppo", "confidence-ft")

#: The most local worker processes of ``sweep`` and ``reproduce``.
MAX_WORKERS = 1024

#: ``keep_checkpoints``'s bound (:class:`hrlctf.rl.config.TrainConfig`).
MAX_KEEP = 10**6

__all__ = ["add_train", "add_library", "add_sweep", "add_export", "add_reproduce"]

Subparsers = Any  # argparse's private _SubParsersAction


def add_train(sub: Subparsers) -> None:
    """``hrlctf train``."""
    p = sub.add_parser(
        "train",
        help="train a PPO policy (needs the rl extra: pip install -e '.[rl]')",
        description="Train PPO for the blue team against heuristic opponents; writes a run folder.",
        epilog="example: hrlctf train --preset thesis --steps 5e6 --out runs/ppo-1",
    )
    p.add_argument("--preset", default=None, help="training preset: thesis (default), thesis-net, thesis-tuned, "
                                                  "thesis-kickstart, tiny, sub-attack, sub-scout, sub-defend "
                                                  "(Table 4.1's sub-policies)")
    p.add_argument("--config", default=None, help="a training config TOML file (may start with preset = ...)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. ppo.lr=1e-4 or game.max_steps=100 (repeatable)")
    p.add_argument("--steps", type=opt.steps, default=None,
                   help="total game steps from 1 to 1e13, e.g. 5e6 (sets total_steps; rounded up to whole "
                        "iterations of num_envs x rollout_steps)")
    p.add_argument("--seed", type=opt.seed, default=None, help="the run's seed (sets seed; default: the config's, 0)")
    p.add_argument("--keep", type=int, default=None, metavar="N",
                   help="keep the newest N periodic checkpoints (every checkpoint_every iterations) in "
                        f"<out>/checkpoints/step-<N>.pt to evaluate the run at several points; 0: none "
                        f"(default: {KEEP_CHECKPOINTS})")  # sets keep_checkpoints, saved with the run
    p.add_argument("--out", default="runs/ppo-1", help="run folder (default: runs/ppo-1)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint "
                                                         "(--steps N extends a finished one to N steps)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)


def _budget(tr: Any) -> str:
    """The steps ``tr.train()`` will reach, and how the budget was rounded up to whole iterations."""
    per_iter = tr.cfg.ppo.num_envs * tr.cfg.ppo.rollout_steps
    planned, asked = tr.planned_steps, tr.cfg.total_steps
    if planned == asked:
        return f"{asked:,} steps"
    return (f"{planned:,} steps ({asked:,} rounded up to {planned // per_iter:,} whole iterations of {per_iter:,} "
            f"= num_envs {tr.cfg.ppo.num_envs} x rollout_steps {tr.cfg.ppo.rollout_steps})")


def cmd_train(args: argparse.Namespace) -> int:
    """Train a new run in ``--out``, or continue it (``--resume``)."""
    from ..rl.checkpoint import checkpoint_file, has_checkpoint
    from ..rl.trainer import Trainer

    out = Path(args.out)
    if args.keep is not None and not 0 <= args.keep <= MAX_KEEP:
        raise ValueError(f"--keep {args.keep} is not allowed; expected an integer >= 0 (0: keep no history) and at "
                         f"most {MAX_KEEP}")
    if args.resume:
        if args.set or args.config or args.preset or args.seed is not None:
            raise ValueError("--resume continues with the run's saved config; drop --preset/--config/--set/--seed")
        tr = Trainer.resume(out)
        changes = {} if args.keep is None else {"keep_checkpoints": args.keep}
        if args.steps is not None:
            steps = parse_steps(args.steps, "5e6")
            if steps <= tr.global_step:
                raise ValueError(f"--steps {args.steps} is not allowed: {out} is already at step {tr.global_step:,}; "
                                 f"expected more steps than that to extend it")
            changes["total_steps"] = steps
        if changes:
            from dataclasses import replace

            tr.cfg = replace(tr.cfg, **changes)
            write_text_atomically(out / "config.toml", dump_toml(tr.cfg))  # the run's saved config stays the truth
        if args.steps is None and tr.global_step >= tr.cfg.total_steps:
            print(f"{out} already finished at step {tr.global_step:,}; pass --steps to extend")
            return 0
        print(f"resuming {out} at step {tr.global_step:,} (iteration {tr.iteration}), to {_budget(tr)}")
    else:
        if has_checkpoint(out):
            raise ValueError(f"{out} already holds a run; use --resume to continue it or another --out")
        if args.seed is not None:
            args.set = [*args.set, f"seed={args.seed}"]
        if args.keep is not None:
            args.set = [*args.set, f"keep_checkpoints={args.keep}"]
        cfg = train_config(args)
        tr = Trainer(cfg, out)
        print(f"training into {out}: {_budget(tr)}, net {cfg.net.preset}, "
              f"opponents {', '.join(cfg.opponents)}, device {tr.device}{' (bf16)' if tr.bf16 else ''}")
    rows = tr.train(progress=not args.no_progress)
    if rows:
        last = rows[-1]
        print(f"done: step {tr.global_step:,}, iteration {tr.iteration}, last win rate {last['win_rate']:.3f}, "
              f"{last['agent_samples_per_s']:,.0f} agent samples/s; checkpoint {checkpoint_file(out)}")
    return 0


def add_library(sub: Subparsers) -> None:
    """``hrlctf library``."""
    p = sub.add_parser(
        "library",
        help="bundle trained sub-policy runs into a sub-policy library for the hierarchical controller",
        description="Read the named sub-policy runs (checkpoints with their game, sub-reward, network and steps) and "
                    "write one library file; train an HC over it with --set hc.library=FILE.",
        epilog="example: hrlctf library attack=runs/attack scout=runs/scout defend=runs/defend --out lib.pt",
    )
    p.add_argument("runs", nargs="+", metavar="NAME=RUN", help="a sub-policy name and its run folder (repeatable)")
    p.add_argument("--out", default="subpolicies.pt", help="library file (default: subpolicies.pt)")
    p.set_defaults(func=cmd_library)


def cmd_library(args: argparse.Namespace) -> int:
    """Bundle the ``NAME=RUN`` sub-policy runs into one library file."""
    from ..rl.hierarchy import SubPolicyLibrary

    runs: dict[str, str] = {}
    for item in args.runs:
        name, sep, run = item.partition("=")
        if not sep or not name or not run:
            raise ValueError(f"{item!r} is not allowed; expected NAME=RUN_FOLDER, e.g. attack=runs/attack")
        if name in runs:
            raise ValueError(f"sub-policy {name!r} is given twice")
        runs[name] = run
    lib = SubPolicyLibrary.from_runs(runs)
    path = lib.save(args.out)
    for name, meta in zip(lib.names, lib.meta, strict=True):
        g = meta["game"]
        print(f"  {name}: {g['blue']['n_ground']} v {g['red']['n_ground']} against {', '.join(meta['opponents'])}, "
              f"sub-reward {meta['sub_reward'] or 'env'}, {meta['steps']:,} steps")
    print(f"wrote {path} ({len(lib)} sub-policies, observations {lib.obs_shape})")
    return 0


def add_sweep(sub: Subparsers) -> None:
    """``hrlctf sweep``."""
    p = sub.add_parser(
        "sweep",
        help="a full-factorial hyperparameter sweep with heat maps of win rate and training time (Figure 4.3)",
        description="Train one run per combination of the --grid values for the same budget and write sweep.csv, "
                    "sweep.json and, for two keys, fig4_3_sweep.png. Defaults: the thesis's factorials, "
                    "ppo.minibatch x ppo.lr (--method ppo) or the confidence rule's hc.c_max x hc.c_delta (--method "
                    "hc, needs --set hc.library=FILE). Finished runs are skipped on a rerun.",
        epilog="example: hrlctf sweep --method ppo --steps 2e5 --out runs/sweep-ppo",
    )
    p.add_argument("--method", choices=["ppo", "hc"], default="ppo", help="which default grid (default: ppo)")
    p.add_argument("--preset", default=None, help="training preset of the base config (default: thesis)")
    p.add_argument("--config", default=None, help="a training config TOML file for the base config")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override the base config")
    p.add_argument("--steps", type=opt.steps, default=None, help="game steps per run from 1 to 1e13 (e.g. 2e5)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a swept key and its values (repeatable; default: the method's factorial)")
    p.add_argument("--window", type=opt.int_range(1, 10**6), default=64,
                   help="episodes of the moving win rate, 1 to 1000000 (default: 64)")
    p.add_argument("--target", type=opt.number_range(0.0, 1.0, lo_open=True), default=0.5,
                   help="win rate that counts as trained, > 0 and <= 1 (default: 0.5)")
    p.add_argument("--workers", type=opt.int_range(1, MAX_WORKERS), default=1,
                   help=f"local worker processes, 1 to {MAX_WORKERS} (default: 1)")
    p.add_argument("--backend", choices=("local", "ray"), default="local", help="local (default) or ray")
    p.add_argument("--address", default="", help="Ray cluster address for --backend ray")
    p.add_argument("--out", default="runs/sweep", help="output folder (default: runs/sweep)")
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args: argparse.Namespace) -> int:
    """Train one run per combination of the grid and print the table."""
    from ..experiments.sweep import DEFAULT_GRIDS, parse_grid, sweep

    base = train_config(args)
    if args.method == "hc" and not base.hc.enabled:
        raise ValueError("--method hc sweeps a hierarchical controller: give its sub-policies with "
                         "--set hc.library=FILE (from hrlctf library)")
    grid = parse_grid(args.grid) if args.grid else DEFAULT_GRIDS[args.method]
    _check_grid(base, grid)
    rows = sweep(base, grid, args.out, window=args.window, target=args.target, backend=args.backend,
                 workers=args.workers, address=args.address)
    print((Path(args.out) / "sweep.csv").read_text())
    best = max(rows, key=lambda r: r["win_rate"])
    print(f"best win rate {best['win_rate']:.3f} with {', '.join(f'{k}={v}' for k, v in best['combo'].items())}; "
          f"results in {args.out}")
    return 0


def _check_grid(base: Any, grid: dict[str, list[str]]) -> None:
    """Every combination of ``grid`` applied to ``base`` (a :class:`~hrlctf.game.config.ConfigError` naming a bad
    key or value), before the sweep creates its folder."""
    import itertools

    from ..game.config import apply_overrides

    for values in itertools.product(*grid.values()):
        apply_overrides(base, [f"{k}={v}" for k, v in zip(grid, values, strict=True)])


def add_export(sub: Subparsers) -> None:
    """``hrlctf export``."""
    p = sub.add_parser(
        "export",
        help="strip a run to a small policy file for playing (network, config, an HC's sub-policies)",
        description="Write the playable part of a run (training config, network, an HC's embedded sub-policy "
                    "library, and its step counts) to one file that play, eval and sim3d read like a run folder.",
        epilog="example: hrlctf export runs/ppo-1 --out ppo-1.pt",
    )
    p.add_argument("run", help="run folder or checkpoint file")
    p.add_argument("--out", required=True, help="policy file to write (.pt)")
    p.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    """Write the playable part of a run to a policy file."""
    from ..rl.pretrained import export_policy

    path = export_policy(args.run, args.out, source=args.run)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


def add_reproduce(sub: Subparsers) -> None:
    """``hrlctf reproduce``."""
    p = sub.add_parser(
        "reproduce",
        help="the thesis's adaptation experiment end to end: sub-policies, HCs, PPO, 8 targets, Table 4.2",
        description="Train the sub-policies, the confidence and fixed-step HCs and flat PPO in the source game, adapt "
                    "each online to the target games, and write Table 4.2 (report/table.md, .csv, report.json). "
                    "Finished runs are skipped, so rerunning the command resumes an interrupted reproduction.",
        epilog="example: hrlctf reproduce --scale quick --out runs/reproduce",
    )
    p.add_argument("--scale", choices=REPRODUCE_SCALES, default="quick",
                   help="tiny (a few minutes; the tests' scale), quick (the default: about 35-45 minutes on a "
                        "2-core CPU, 12x12 field), standard (the thesis game itself, 20x20, 4 source and 4 adaptation "
                        "replicates: hours; rerun the same command to resume), paper (the thesis's budgets and "
                        "network: a GPU or cluster job)")
    p.add_argument("--out", default="runs/reproduce", help="output folder (default: runs/reproduce)")
    p.add_argument("--targets", type=opt.name_list(REPRODUCE_TARGETS, "targets"), default=None,
                   help="comma-separated subset of the 8 targets, each once (default: all): "
                        f"{', '.join(REPRODUCE_TARGETS)} (the red team weaker / stronger and slower / faster than "
                        "in the source game)")
    p.add_argument("--methods", type=opt.name_list(REPRODUCE_METHODS, "methods"), default=None,
                   help="comma-separated subset of confidence,fixed,ppo,confidence-ft (default: confidence,fixed,ppo; "
                        "confidence-ft: the confidence HC adapted with its sub-policies fine-tuned)")
    p.add_argument("--replicates", type=opt.int_range(1, 10**6), default=None,
                   help="replicates per method and target (1 or more)")
    p.add_argument("--backend", choices=("local", "ray"), default="local", help="local (default) or ray")
    p.add_argument("--workers", type=opt.int_range(1, MAX_WORKERS), default=None,
                   help="worker processes of the local backend (default: the scale's; quick: 2)")
    p.add_argument("--address", default="", help="Ray cluster address for --backend ray (default: a local Ray)")
    p.set_defaults(func=cmd_reproduce)


def cmd_reproduce(args: argparse.Namespace) -> int:
    """The adaptation experiment end to end."""
    from ..experiments.reproduce import SCALES, scale_config
    from ..experiments.reproduce import reproduce as run_reproduction

    over: dict[str, Any] = {"backend": args.backend, "ray_address": args.address}
    if args.targets:
        over["targets"] = tuple(args.targets)
    if args.methods:
        over["methods"] = tuple(args.methods)
    if args.workers is not None:
        over["workers"] = args.workers
    if args.replicates is not None:
        over["replicates"] = args.replicates
        scale = SCALES[args.scale].source_replicates if args.scale in SCALES else 1
        over["source_replicates"] = min(args.replicates, scale)
    cfg = scale_config(args.scale, **over)
    rep = run_reproduction(cfg, args.out)
    print((Path(args.out) / "report" / "table.md").read_text())
    print(f"done in {rep['minutes']:.1f} min; report in {Path(args.out) / 'report'}")
    return 0
