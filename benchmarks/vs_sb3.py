"""hrlctf's PPO against Stable-Baselines3's PPO on the same game, observations, network, shapes and precision.

Both train the blue team of the thesis game (agent-mode observations, 4 stacked frames: 36 x 39 x 39 uint8, the
same frames from the same ``FrameStack`` wrapper) against the ``random, patrol, astar`` mix, with one policy
shared by the 4 agents of 16 games (64 sample streams), 64-step rollouts, 2 epochs of minibatch 256, fp32, the
same threads. SB3 runs hrlctf's network: its encoder (convolutions, non-local block, dense layer) is SB3's
features extractor and SB3's action and value heads are single linear layers on it (``net_arch=[]``), which is
the network's own head layout. The two differ in what PPO does around the network, which is what is compared:
rollout storage (SB3 keeps float32 observations, hrlctf each uint8 frame once), per-step Python, the update loop.
SB3 treats each agent as an env whose episode ends with its game; hrlctf also masks dead agents, so its updates
see at most as many samples (the samples/s below count the rollout's agent-steps for both).

Prints the agent samples/s of each (after a warm-up iteration, best of ``--repeats`` timed runs of
``--iterations`` iterations) and the ratio, and writes ``benchmarks/results/vs_sb3.json``. Needs
``stable-baselines3`` (``pip install -e ".[ecosystem]"``). Run:
``python benchmarks/vs_sb3.py [--net compact|thesis] [--iterations N] [--repeats N] [--threads N]``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from _common import machine_info, thesis_shapes_config, write_report
from hrlctf.envs.vector import CTFVectorEnv
from hrlctf.envs.wrappers import FrameStack
from hrlctf.rl.networks import NetConfig, build_network
from hrlctf.rl.trainer import Trainer

try:
    from stable_baselines3 import PPO
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.vec_env import VecEnv
except ImportError:  # pragma: no cover - depends on the environment
    raise SystemExit('benchmarks/vs_sb3.py needs stable-baselines3: pip install -e ".[ecosystem]"') from None


class AgentStreams(VecEnv):
    """The controlled team's agents of a batch of games as SB3 envs (``games x agents`` streams, game-major)."""

    def __init__(self, env: Any) -> None:
        self.env = env
        obs, _ = env.reset()
        self.games, self.agents = obs.shape[:2]
        space = gym.spaces.Box(0, 1, obs.shape[2:], np.uint8)
        self.render_mode = None
        super().__init__(self.games * self.agents, space, gym.spaces.Discrete(5))
        self._first = obs
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs = self._first if self._first is not None else self.env.reset()[0]
        self._first = None
        return obs.reshape(self.num_envs, *obs.shape[2:])

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.games, self.agents)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rew, term, trunc, _ = self.env.step(self._actions)
        dones = np.repeat(term | trunc, self.agents)
        return obs.reshape(self.num_envs, *obs.shape[2:]), rew.reshape(-1), dones, [{} for _ in range(self.num_envs)]

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name)] * self.num_envs

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
        return []

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        return [False] * self.num_envs


class Encoder(BaseFeaturesExtractor):
    """hrlctf's network up to its dense layer (``ActorCritic.encode``) as an SB3 features extractor."""

    def __init__(self, observation_space: gym.spaces.Box, net: NetConfig) -> None:
        body = build_network(net, tuple(observation_space.shape), 5)
        super().__init__(observation_space, net.hidden)
        self.body = body

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.body.encode(obs)


def time_hrlctf(net: str, iterations: int) -> float:
    """Agent samples/s of hrlctf's PPO (one warm-up iteration, then ``iterations``)."""
    tr = Trainer(thesis_shapes_config(net), None)
    tr.iterate()
    t0 = time.perf_counter()
    for _ in range(iterations):
        tr.iterate()
    return iterations * tr.cfg.ppo.num_envs * tr.cfg.ppo.rollout_steps * tr.n_agents / (time.perf_counter() - t0)


def time_sb3(net: str, iterations: int) -> float:
    """Agent samples/s of SB3's PPO on the same game and network (one warm-up iteration, then ``iterations``)."""
    cfg = thesis_shapes_config(net)
    p = cfg.ppo
    base = CTFVectorEnv(cfg.game, num_envs=p.num_envs, team=cfg.team, opponent=list(cfg.opponents), seed=cfg.seed)
    env = AgentStreams(FrameStack(base, cfg.frame_stack))
    model = PPO("CnnPolicy", env, n_steps=p.rollout_steps, batch_size=p.minibatch, n_epochs=p.epochs,
                learning_rate=p.lr, gamma=p.gamma, gae_lambda=p.gae_lambda, clip_range=p.clip, ent_coef=p.ent_coef,
                vf_coef=p.vf_coef, max_grad_norm=p.max_grad_norm, device="cpu", seed=cfg.seed, verbose=0,
                policy_kwargs={"features_extractor_class": Encoder, "features_extractor_kwargs": {"net": cfg.net},
                               "net_arch": [], "normalize_images": False})
    per_iter = p.rollout_steps * env.num_envs
    model.learn(per_iter)
    t0 = time.perf_counter()
    model.learn(iterations * per_iter, reset_num_timesteps=False)
    return iterations * per_iter / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    """Run the comparison and write its JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--net", default="compact", choices=("compact", "thesis"))
    ap.add_argument("--iterations", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    ours, theirs = [], []
    for r in range(args.repeats):  # interleaved, so a slow phase of the machine hits both
        ours.append(time_hrlctf(args.net, args.iterations))
        theirs.append(time_sb3(args.net, args.iterations))
        print(f"repeat {r + 1}: hrlctf {ours[-1]:,.0f}, SB3 {theirs[-1]:,.0f} agent samples/s", flush=True)
    best_ours, best_theirs = max(ours), max(theirs)
    print(f"{args.net} network, fp32, {args.threads} threads: hrlctf {best_ours:,.0f} agent samples/s, "
          f"SB3 {best_theirs:,.0f}: {best_ours / best_theirs:.2f}x")
    import stable_baselines3

    report = {"benchmark": "vs_sb3", "net": args.net, "threads": args.threads, "iterations": args.iterations,
              "hrlctf_samples_per_s": ours, "sb3_samples_per_s": theirs, "ratio_of_best": best_ours / best_theirs,
              "machine": machine_info(torch=torch.__version__, sb3=stable_baselines3.__version__)}
    out = args.out or str(Path(__file__).parent / "results" / f"vs_sb3-{args.net}.json")
    write_report(report, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
