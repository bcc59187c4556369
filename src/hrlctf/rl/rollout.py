"""The rollout's observations with every frame stored once.

:class:`~hrlctf.envs.wrappers.FrameStack` hands the policy ``k`` frames per agent stream, stacked on the channel
axis; keeping that stacked observation for every rollout step would hold each frame ``k`` times.
:class:`FrameRollout` keeps each stream's frames once, ``k - 1 + T`` of them for a rollout of ``T`` steps (the
``k - 1`` older frames of the first step's stack, then one new frame a step), and per step and stream the ``k``
frame slots its stack is made of, so it gives back exactly the stacked observations the policy saw.

:class:`RolloutBuffers` holds that and the other per-sample buffers of one PPO rollout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numba import prange

from ..game.jit import serial_and_parallel

__all__ = ["FrameRollout", "RolloutBuffers"]


def _stack_as_float(frames, rows, out):  # pragma: no cover - compiled by numba
    """``out[m, p, j*C + c] = frames[rows[m, j], p, c]``: sample ``m``'s ``k`` frames (channels last) side by side
    on the channel axis, as float32."""
    n, k = rows.shape
    hw, c = frames.shape[1], frames.shape[2]
    for m in prange(n):
        for j in range(k):
            src = frames[rows[m, j]]
            for p in range(hw):
                for ch in range(c):
                    out[m, p, j * c + ch] = src[p, ch]


_STACK_AS_FLOAT = serial_and_parallel(_stack_as_float, error_model="numpy", boundscheck=False)


class FrameRollout:
    """Frame-stacked observations ``(B, k*C, H, W)`` uint8 of ``steps`` rollout steps of ``streams`` sample streams,
    each frame stored once, channels last.

    :attr:`frames` ``(k - 1 + steps, B, H, W, C)`` holds the frames by slot; :attr:`slots` ``(steps, B, k)`` the
    slots of the ``k`` frames (oldest first) of stream ``b``'s stack at step ``t``. Fill it in step order with
    :meth:`store`: at ``t = 0`` the first ``k`` slots take the ``k`` channel blocks of the stacked observation (so a
    rollout continues the stacks of the one before it); at each later step only the newest block (the last ``C``
    channels) is stored and the stack slides on by one slot, except in the streams whose game was reset by the
    previous step, whose stack is that new first frame ``k`` times (as ``FrameStack`` restarts it). With ``k = 1``
    this is one slot per step. Read back with :meth:`step_obs` (one step) or :meth:`gather` (any flat sample
    indices ``t * B + b``, e.g. a minibatch), as uint8 in the channels-last memory format the networks convolve
    in, or with :meth:`gather_float` straight into a float32 buffer (one pass, no new allocation).
    """

    def __init__(self, steps: int, streams: int, k: int, obs_shape: tuple[int, int, int]) -> None:
        kc, h, w = (int(x) for x in obs_shape)
        if k < 1 or kc % k:
            raise ValueError(f"observations of {kc} channels do not stack k = {k} frames")
        self.steps, self.streams, self.k = int(steps), int(streams), int(k)
        self.channels = kc // k
        self.obs_shape = (kc, h, w)
        self.frames = torch.zeros((self.k - 1 + self.steps, self.streams, h, w, self.channels), dtype=torch.uint8)
        self.slots = torch.zeros((self.steps, self.streams, self.k), dtype=torch.int64)
        self._streams = torch.arange(self.streams)

    def store(self, t: int, obs: torch.Tensor, reset: np.ndarray | torch.Tensor | None = None) -> None:
        """Record step ``t``'s stacked observations ``obs`` ``(B, k*C, H, W)``. ``reset`` (``t > 0``): a bool mask
        ``(B,)`` of the streams whose game ended in step ``t - 1`` (``obs`` is their new episode's first frame,
        repeated); ignored at ``t = 0``, where the whole stack is stored."""
        k, c = self.k, self.channels
        if t == 0:
            self.frames[:k].copy_(obs.reshape(self.streams, k, c, *self.obs_shape[1:]).permute(1, 0, 3, 4, 2))
            self.slots[0] = torch.arange(k)
            return
        new = k - 1 + t
        self.frames[new].copy_(obs[:, (k - 1) * c:].permute(0, 2, 3, 1))
        self.slots[t, :, :-1] = self.slots[t - 1, :, 1:]
        self.slots[t, :, -1] = new
        if reset is not None:
            self.slots[t, torch.as_tensor(reset, dtype=torch.bool)] = new

    def _stacked(self, frames: torch.Tensor) -> torch.Tensor:
        """``(M, k, H, W, C)`` frames as ``(M, k*C, H, W)`` stacks, channels last (a copy)."""
        m, k, h, w, c = frames.shape
        return frames.permute(0, 2, 3, 1, 4).reshape(m, h, w, k * c).permute(0, 3, 1, 2)

    def step_obs(self, t: int) -> torch.Tensor:
        """The stacked observations ``(B, k*C, H, W)`` of step ``t`` (a copy, channels last)."""
        return self._stacked(self.frames[self.slots[t], self._streams[:, None]])

    def _rows(self, idx: torch.Tensor | np.ndarray) -> torch.Tensor:
        """The frame rows ``(M, k)`` (in ``frames`` flattened to ``(slots * B, H, W, C)``) of each sample's stack."""
        idx = torch.as_tensor(idx, dtype=torch.int64)
        t, b = idx // self.streams, idx % self.streams
        return self.slots[t, b] * self.streams + b[:, None]

    def gather(self, idx: torch.Tensor | np.ndarray) -> torch.Tensor:
        """The stacked observations ``(M, k*C, H, W)`` of the flat sample indices ``idx`` ``(M,)`` (``t * B + b``,
        the order of a ``(steps, B)`` buffer flattened); a copy, channels last."""
        rows = self._rows(idx)
        flat = self.frames.view(-1, *self.frames.shape[2:])
        return self._stacked(flat.index_select(0, rows.reshape(-1)).view(rows.shape[0], self.k, *flat.shape[1:]))

    def gather_float(self, idx: torch.Tensor | np.ndarray, out: torch.Tensor) -> torch.Tensor:
        """:meth:`gather` as float32, written into ``out`` (a contiguous float32 tensor of at least
        ``M * k*C * H * W`` elements, e.g. one reused for every minibatch): returns its first ``M`` stacks as
        ``(M, k*C, H, W)``, channels last. On more than one torch thread the copy runs on numba's threads."""
        rows = self._rows(idx)
        m = rows.shape[0]
        _, h, w = self.obs_shape
        kc = self.k * self.channels
        if out.dtype != torch.float32 or not out.is_contiguous() or out.numel() < m * kc * h * w:
            raise ValueError(f"out must be a contiguous float32 tensor of at least {m * kc * h * w} elements; got "
                             f"{out.dtype} {tuple(out.shape)}")
        dst = out.view(-1)[:m * kc * h * w].view(m, h * w, kc)
        kernel = _STACK_AS_FLOAT.parallel if torch.get_num_threads() > 1 else _STACK_AS_FLOAT.serial
        kernel(self.frames.view(-1, h * w, self.channels).numpy(), rows.numpy(), dst.numpy())
        return dst.view(m, h, w, kc).permute(0, 3, 1, 2)

    @property
    def nbytes(self) -> int:
        """Bytes held: the frames plus the slot indices."""
        return self.frames.nelement() * self.frames.element_size() + self.slots.nelement() * self.slots.element_size()


@dataclass
class RolloutBuffers:
    """The ``(T, B)`` buffers of one rollout of ``T`` steps over ``B`` sample streams (games x agents), filled step
    by step by the trainer's ``collect`` and read by its ``update``.

    ``obs``: the stacked observations (each frame once); ``act``: the action (an HC's option); ``logp``: its
    log-probability; ``val``: the critic's value; ``rew``: the reward trained on (sub-reward mix, truncation
    bootstrap and shaping included); ``done``: whether the stream ended after the step; ``mask``: whether the agent
    was alive (a sample of the loss); ``start``: an HC decision point (every step for flat PPO).
    """

    obs: FrameRollout
    act: torch.Tensor
    logp: torch.Tensor
    val: torch.Tensor
    rew: torch.Tensor
    done: torch.Tensor
    mask: torch.Tensor
    start: torch.Tensor

    @classmethod
    def allocate(cls, steps: int, streams: int, k: int, obs_shape: tuple[int, int, int]) -> RolloutBuffers:
        """Zeroed buffers (``start`` all True) for ``k``-frame stacked observations ``obs_shape``."""
        t, b = steps, streams
        return cls(FrameRollout(t, b, k, obs_shape), torch.zeros((t, b), dtype=torch.int64), torch.zeros((t, b)),
                   torch.zeros((t, b)), torch.zeros((t, b)), torch.zeros((t, b)),
                   torch.zeros((t, b), dtype=torch.bool), torch.ones((t, b), dtype=torch.bool))
