"""Actor-critic networks for per-agent egocentric observations (thesis §4.1, Figure 4.1).

Input: a uint8 tensor ``(..., C_in, H, W)`` in {0, 1} -- for the 20x20 ``thesis`` map the egocentric crop is
39x39 and ``C_in = 4 frames x 9 channels = 36`` (40 with the self channel). Any ``C_in`` and any spatial size
work; the leading dimensions (a batch, or batch x agents under parameter sharing) are flattened and restored.
Output: actor logits ``(..., n_actions)`` and critic value ``(...)``, both float32 (also under bf16 autocast).

Two presets (:class:`NetConfig`), both "conv encoder -> non-local block -> conv -> dense -> two heads":

``thesis`` -- the reference network::

    depthwise conv C_in -> 4*C_in, k4 s2 (depth multiplier 4)  \\ separable conv
    pointwise 1x1 -> width, ReLU                                 /   39x39 -> 18x18
    NonLocalBlock(width, attn_hidden)                                 at 18x18 (324 positions)
    conv width -> 64 k3 s2, ReLU                                      18x18 -> 8x8
    conv 64 -> 64 k2 s2, ReLU                                          8x8 -> 4x4
    flatten -> dense hidden, ReLU -> actor (n_actions), critic (1)

``compact`` -- the same design at a lower resolution, for faster training on a CPU (its speed beside the
thesis preset's: ``benchmarks/network_throughput.py``, docs/performance.md)::

    conv C_in -> width k3 s3 (non-overlapping 3x3 patches), ReLU      39x39 -> 13x13
    conv width -> width k3 s2 pad 1, ReLU                             13x13 -> 7x7
    NonLocalBlock(width, attn_hidden)                                 at 7x7 (49 positions)
    conv width -> 2*width k3 s2, ReLU                                  7x7 -> 3x3
    flatten -> dense hidden, ReLU -> actor (n_actions), critic (1)

On a 39x39 crop every compact feature map stays centred on the agent (13, 7, 3 cells). Where a training step's
time goes, and what was done about it: docs/performance.md ("PPO iteration").

Convolutions use no padding (as the reference's "valid" convolutions; compact's second one pads 1) unless an
input is smaller than the kernel, in which case just enough zero padding is added for one output: small maps
(a 7x7 map gives 13x13 crops) therefore work with the same layers. Weights use orthogonal initialisation
(gain sqrt(2) for hidden layers, 0.01 for the actor head, 1 for the critic head) and zero biases, as is
standard for PPO.

Nothing is CPU-specific: the input is converted to channels-last float inside ``forward`` (oneDNN and cuDNN
convolutions are fastest in that layout), so the model runs unchanged on CUDA, under
``torch.autocast(..., dtype=torch.bfloat16)`` and under ``torch.compile``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from ..game.config import ConfigError, require

__all__ = ["NetConfig", "NonLocalBlock", "ActorCritic", "build_network", "param_count", "PRESETS", "ENCODER_PARTS",
           "tie_encoders", "encoders_tied", "encoders_equal"]

#: The network presets.
PRESETS = ("compact", "thesis")

#: Output channels of the thesis preset's two later convolutions (fixed by the reference network).
THESIS_CONV_CHANNELS = 64


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


@dataclass(frozen=True)
class NetConfig:
    """Network architecture.

    ``preset`` picks the layer layout (module docstring); ``width`` is the first convolution's filters (the
    non-local block works at this width), ``attn_hidden`` the non-local block's query/key/value width and
    ``hidden`` the shared dense layer before the actor and critic heads.
    """

    preset: Literal["compact", "thesis"] = "compact"
    width: int = 32
    attn_hidden: int = 16
    hidden: int = 128

    def validate(self, name: str) -> None:
        """Raise :class:`~hrlctf.game.config.ConfigError` naming ``name.<field>`` for the first bad field."""
        require(self.preset in PRESETS, f"{name}.preset", f"one of {', '.join(PRESETS)}", self.preset)
        require(_is_int(self.width) and 1 <= self.width <= 1024, f"{name}.width", "an integer in 1..1024", self.width)
        require(
            _is_int(self.attn_hidden) and 1 <= self.attn_hidden <= 1024,
            f"{name}.attn_hidden",
            "an integer in 1..1024",
            self.attn_hidden,
        )
        require(
            _is_int(self.hidden) and 1 <= self.hidden <= 8192, f"{name}.hidden", "an integer in 1..8192", self.hidden
        )


def _pad_out(n: int, k: int, s: int, pad: int = 0) -> tuple[int, int]:
    """Padding and output size of a convolution over ``n`` cells: ``pad``, or just enough for one output."""
    p = max(pad, (k - n + 1) // 2)
    out = (n + 2 * p - k) // s + 1
    if out < 1:  # cannot happen with the padding rule above; kept as a guard
        raise ValueError(f"convolution k{k} s{s} over {n} cells leaves no output")
    return p, out


class NonLocalBlock(nn.Module):
    """Embedded-Gaussian non-local block (Wang et al. 2018) with scaled dot-product attention.

    For a feature map ``x`` of ``channels`` channels at N = H*W positions: ``q, k, v`` are 1x1 convolutions of
    ``x`` (``hidden`` channels each), ``y = softmax(q k^T / sqrt(hidden)) v`` and ``z = x + W_z y``, with ``W_z``
    a 1x1 convolution back to ``channels`` (residual). The 1x1 convolutions are applied as linear layers over
    the positions: ``qkv`` (query, key and value fused) and ``out`` (``W_z``). The attention runs in
    :func:`torch.nn.functional.scaled_dot_product_attention` (fused kernels on CPU and CUDA, which never hold the
    ``N x N`` map); only when the map is requested is it computed explicitly. The two agree to float rounding.
    """

    def __init__(self, channels: int, hidden: int) -> None:
        super().__init__()
        self.channels = channels
        self.hidden = hidden
        self.qkv = nn.Linear(channels, 3 * hidden)
        self.out = nn.Linear(hidden, channels)

    def forward(
        self, x: torch.Tensor, return_attention: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """``z`` (same shape as ``x``: ``(B, channels, H, W)``); with ``return_attention`` also the attention
        map ``(B, N, N)`` over the ``N = H*W`` positions in row-major order (each row sums to 1)."""
        b, c, h, w = x.shape
        tokens = x.permute(0, 2, 3, 1).reshape(b, h * w, c)  # a view when x is channels-last
        q, k, v = self.qkv(tokens).split(self.hidden, dim=-1)
        scale = 1.0 / math.sqrt(self.hidden)
        attn = None
        if return_attention:
            attn = torch.softmax((q * scale) @ k.transpose(1, 2), dim=-1)
            y = attn @ v
        elif x.is_cuda or q.dtype == torch.float32:
            y = F.scaled_dot_product_attention(q[:, None], k[:, None], v[:, None], scale=scale)[:, 0]
        else:  # under CPU autocast (bf16 q, k, v) the fused kernel runs in float32: its bf16 backward is slow there
            with torch.autocast("cpu", enabled=False):
                y = F.scaled_dot_product_attention(q[:, None].float(), k[:, None].float(), v[:, None].float(),
                                                   scale=scale)[:, 0]
        z = (tokens + self.out(y)).reshape(b, h, w, c).permute(0, 3, 1, 2)  # channels-last (B, C, H, W)
        if return_attention:
            return z, attn  # type: ignore[return-value]
        return z

    def flops(self, n: int) -> int:
        """Multiply-adds x2 at ``n`` positions: q/k/v and output projections, q k^T and attention x v."""
        c, d = self.channels, self.hidden
        return 2 * (n * c * 3 * d + n * n * d + n * n * d + n * d * c)


class ActorCritic(nn.Module):
    """Convolutional encoder with a non-local block, a shared dense layer, and separate actor and critic heads.

    ``obs_shape`` is ``(C_in, H, W)`` of one agent's observation; ``n_actions`` the actor's outputs (5 moves,
    or the number of options for a hierarchical controller).
    """

    def __init__(self, cfg: NetConfig, obs_shape: tuple[int, int, int], n_actions: int) -> None:
        super().__init__()
        cfg.validate("net")
        if len(obs_shape) != 3 or not all(int(v) == v and v >= 1 for v in obs_shape):
            raise ValueError(f"obs_shape must be (C_in, H, W) with positive sizes; got {obs_shape!r}")
        if not (_is_int(n_actions) and n_actions >= 1):
            raise ValueError(f"n_actions must be a positive integer; got {n_actions!r}")
        self.cfg = cfg
        self.obs_shape: tuple[int, int, int] = (int(obs_shape[0]), int(obs_shape[1]), int(obs_shape[2]))
        self.n_actions = int(n_actions)
        c, h, w = self.obs_shape
        self._flops = 0
        self._hw = (h, w)

        relu = nn.ReLU
        if cfg.preset == "thesis":
            pre = [
                ("conv1_depthwise", self._conv(c, 4 * c, 4, 2, groups=c)),  # depth multiplier 4
                ("conv1_pointwise", self._conv(4 * c, cfg.width, 1, 1)),
                ("relu1", relu(inplace=True)),
            ]
            self.pre = nn.Sequential(OrderedDict(pre))
            self.attention = self._nonlocal(cfg.width, cfg.attn_hidden)
            post = [
                ("conv2", self._conv(cfg.width, THESIS_CONV_CHANNELS, 3, 2)),
                ("relu2", relu(inplace=True)),
                ("conv3", self._conv(THESIS_CONV_CHANNELS, THESIS_CONV_CHANNELS, 2, 2)),
                ("relu3", relu(inplace=True)),
            ]
            last = THESIS_CONV_CHANNELS
        else:
            pre = [
                ("conv1", self._conv(c, cfg.width, 3, 3)),
                ("relu1", relu(inplace=True)),
                ("conv2", self._conv(cfg.width, cfg.width, 3, 2, pad=1)),
                ("relu2", relu(inplace=True)),
            ]
            self.pre = nn.Sequential(OrderedDict(pre))
            self.attention = self._nonlocal(cfg.width, cfg.attn_hidden)
            post = [("conv3", self._conv(cfg.width, 2 * cfg.width, 3, 2)), ("relu3", relu(inplace=True))]
            last = 2 * cfg.width
        self.post = nn.Sequential(OrderedDict(post))
        #: Spatial size ``(H, W)`` at which the non-local block attends.
        self.attention_hw: tuple[int, int] = self._attn_hw
        #: Shape ``(C, H, W)`` of the last convolution's output, flattened into the dense layer.
        self.feature_shape: tuple[int, int, int] = (last, *self._hw)
        self.dense = self._linear(last * self._hw[0] * self._hw[1], cfg.hidden)
        self.actor = self._linear(cfg.hidden, self.n_actions)
        self.critic = self._linear(cfg.hidden, 1)
        self._init_weights()

    # ------------------------------------------------------------------ construction helpers
    def _conv(self, cin: int, cout: int, k: int, s: int, groups: int = 1, pad: int = 0) -> nn.Conv2d:
        (ph, oh), (pw, ow) = _pad_out(self._hw[0], k, s, pad), _pad_out(self._hw[1], k, s, pad)
        self._flops += 2 * (cin // groups) * k * k * cout * oh * ow
        self._hw = (oh, ow)
        return nn.Conv2d(cin, cout, k, s, padding=(ph, pw), groups=groups)

    def _nonlocal(self, channels: int, hidden: int) -> NonLocalBlock:
        block = NonLocalBlock(channels, hidden)
        self._attn_hw = self._hw
        self._flops += block.flops(self._hw[0] * self._hw[1])
        return block

    def _linear(self, fin: int, fout: int) -> nn.Linear:
        self._flops += 2 * fin * fout
        return nn.Linear(fin, fout)

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d | nn.Linear):
                nn.init.orthogonal_(m.weight, math.sqrt(2.0))
                nn.init.zeros_(m.bias)
        nn.init.orthogonal_(self.actor.weight, 0.01)
        nn.init.orthogonal_(self.critic.weight, 1.0)

    # ------------------------------------------------------------------ forward
    def _input(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.dim() < 4 or tuple(obs.shape[-3:]) != self.obs_shape:
            raise ValueError(
                f"expected observations (..., {', '.join(map(str, self.obs_shape))}); got {tuple(obs.shape)}"
            )
        return obs.reshape(-1, *self.obs_shape).contiguous(memory_format=torch.channels_last).float()

    def _pre(self, x: torch.Tensor) -> torch.Tensor:
        """``pre``. For the thesis preset the separable convolution runs as the one dense convolution it equals:
        kernel ``W[o, c] = sum_m P[o, 4c + m] D[4c + m]`` (D the depthwise, P the pointwise weights) and bias
        ``b_P + P b_D``, composed from the two layers' parameters at every call, so gradients reach both (the
        same function, to float rounding, in one well-vectorised convolution instead of a memory-bound depthwise
        pass and a 1x1 one)."""
        if self.cfg.preset != "thesis":
            return self.pre(x)
        dw, pw = self.pre.conv1_depthwise, self.pre.conv1_pointwise
        c = dw.in_channels
        d = dw.weight.view(c, dw.out_channels // c, *dw.kernel_size)
        p = pw.weight.view(pw.out_channels, c, dw.out_channels // c)
        weight = torch.einsum("ocm,cmhw->ochw", p, d).contiguous(memory_format=torch.channels_last)
        bias = pw.bias + pw.weight.flatten(1) @ dw.bias
        return F.relu(F.conv2d(x, weight, bias, dw.stride, dw.padding))

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """The shared features ``(N, hidden)`` after the dense layer and its ReLU, for ``N`` flattened samples."""
        x = self.post(self.attention(self._pre(self._input(obs))))
        return F.relu(self.dense(x.flatten(1)))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Actor logits ``(..., n_actions)`` and critic value ``(...)``, float32, for observations
        ``(..., C_in, H, W)`` (uint8 in {0, 1}, or any real dtype)."""
        lead = obs.shape[:-3]
        feat = self.encode(obs)
        logits = self.actor(feat).float().reshape(*lead, self.n_actions)
        value = self.critic(feat).float().reshape(lead)
        return logits, value

    def attention_map(self, obs: torch.Tensor) -> torch.Tensor:
        """The non-local block's attention ``(N, P, P)`` over its ``P = attention_hw[0] * attention_hw[1]``
        positions (row-major), for ``N`` flattened samples; every row sums to 1."""
        _, attn = self.attention(self._pre(self._input(obs)), return_attention=True)
        return attn.float()

    def flops_per_sample(self) -> int:
        """Floating-point operations of one forward pass for one sample, counted analytically per layer.

        Counting: 2 x multiply-adds. A convolution costs ``2 * (C_in / groups) * k * k * C_out * H_out * W_out``;
        a linear layer ``2 * in * out``; the non-local block at ``N`` positions with ``C`` channels and hidden
        width ``d`` costs ``2 * (3 N C d + N^2 d + N^2 d + N d C)`` (q/k/v projections, q k^T, attention x v,
        output projection). Biases, ReLUs, the softmax, the 1/sqrt(d) scaling, the residual add and the
        uint8-to-float conversion are not counted. A training sample (forward + backward) is ~3x this.
        This matches :class:`torch.utils.flop_counter.FlopCounterMode` on the forward pass.
        """
        return self._flops


def build_network(cfg: NetConfig, obs_shape: tuple[int, int, int], n_actions: int) -> ActorCritic:
    """The actor-critic network of ``cfg`` for observations of ``obs_shape`` = ``(C_in, H, W)``."""
    if not isinstance(cfg, NetConfig):
        raise ConfigError(f"net = {cfg!r} is not allowed; expected a NetConfig")
    return ActorCritic(cfg, obs_shape, n_actions)


def param_count(model: nn.Module) -> int:
    """Number of parameters (scalars) of ``model``."""
    return sum(p.numel() for p in model.parameters())


# ---------------------------------------------------------------------------------------------- shared encoders
#: The submodules of an :class:`~hrlctf.rl.networks.ActorCritic` that form its encoder (shared); the rest
#: (``actor``, ``critic``) are a sub-policy's own heads.
ENCODER_PARTS = ("pre", "attention", "post", "dense")


def _check_shapes(nets: Sequence[nn.Module]) -> None:
    first = nets[0]
    for i, net in enumerate(nets[1:], 1):
        for part in ENCODER_PARTS:
            a = [tuple(p.shape) for p in getattr(first, part).parameters()]
            b = [tuple(p.shape) for p in getattr(net, part).parameters()]
            if a != b:
                raise ConfigError(f"network {i}'s encoder part {part!r} has shapes {b}, network 0's {a}: a shared "
                                  "encoder needs one net config and one observation shape for every sub-policy")


def tie_encoders(nets: Sequence[nn.Module]) -> None:
    """Make every network of ``nets`` use the encoder modules of ``nets[0]`` (:data:`ENCODER_PARTS`): afterwards
    their encoder parameters are the same tensors. The heads are untouched. Refuses encoders of other shapes."""
    if not nets:
        raise ValueError("tie_encoders needs at least one network")
    _check_shapes(nets)
    for net in nets[1:]:
        for part in ENCODER_PARTS:
            setattr(net, part, getattr(nets[0], part))


def encoders_tied(nets: Sequence[nn.Module]) -> bool:
    """Whether every network of ``nets`` holds the encoder modules of ``nets[0]`` (the same objects)."""
    return all(getattr(n, part) is getattr(nets[0], part) for n in nets[1:] for part in ENCODER_PARTS)


def encoders_equal(nets: Sequence[nn.Module]) -> bool:
    """Whether every network of ``nets`` has encoder weights equal to those of ``nets[0]`` (bit for bit)."""
    try:
        _check_shapes(nets)
    except ConfigError:
        return False
    for net in nets[1:]:
        for part in ENCODER_PARTS:
            mine, first = getattr(net, part).state_dict(), getattr(nets[0], part).state_dict()
            if any(not torch.equal(mine[k], first[k]) for k in first):
                return False
    return True
