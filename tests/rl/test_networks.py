"""Actor-critic networks: shapes, dtypes, the non-local block, FLOP counting, initialisation, validation."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from torch.nn.attention import SDPBackend, sdpa_kernel  # noqa: E402
from torch.utils.flop_counter import FlopCounterMode  # noqa: E402

from hrlctf.game.config import ConfigError  # noqa: E402
from hrlctf.rl.networks import ActorCritic, NetConfig, NonLocalBlock, build_network, param_count  # noqa: E402

PRESETS = ("compact", "thesis")
SHAPES = [(36, 39, 39), (36, 13, 13), (40, 39, 39), (9, 13, 13), (2, 7, 7), (9, 19, 39)]


def _obs(n: int, shape: tuple[int, int, int], seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 2, (n, *shape), generator=g, dtype=torch.uint8)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("shape", SHAPES)
def test_shapes_and_dtypes(preset, shape):
    net = build_network(NetConfig(preset=preset), shape, 5)
    assert isinstance(net, ActorCritic)
    assert net.obs_shape == shape and net.n_actions == 5 and net.cfg.preset == preset
    logits, value = net(_obs(3, shape))
    assert logits.shape == (3, 5) and value.shape == (3,)
    assert logits.dtype == torch.float32 and value.dtype == torch.float32
    assert torch.isfinite(logits).all() and torch.isfinite(value).all()


def test_reference_resolutions():
    """The thesis preset attends at 18x18 on the 39x39 crop (and ends at 4x4); compact at 7x7 (ends at 3x3)."""
    thesis = build_network(NetConfig(preset="thesis"), (36, 39, 39), 5)
    assert thesis.attention_hw == (18, 18) and thesis.feature_shape == (64, 4, 4)
    assert thesis.pre.conv1_depthwise.out_channels == 4 * 36 and thesis.pre.conv1_depthwise.groups == 36
    compact = build_network(NetConfig(), (36, 39, 39), 5)
    assert compact.attention_hw == (7, 7) and compact.feature_shape == (64, 3, 3)


@pytest.mark.parametrize("preset", PRESETS)
def test_float_input_and_leading_dims(preset):
    """uint8 and float inputs give the same result; (B, A, C, H, W) equals per-agent application."""
    shape = (36, 13, 13)
    net = build_network(NetConfig(preset=preset), shape, 4)
    obs = _obs(6, shape).reshape(2, 3, *shape)
    logits, value = net(obs)
    assert logits.shape == (2, 3, 4) and value.shape == (2, 3)
    lf, vf = net(obs.float())
    torch.testing.assert_close(lf, logits)
    torch.testing.assert_close(vf, value)
    for a in range(3):  # parameter sharing: the same module on each agent's batch alone
        la, va = net(obs[:, a])
        torch.testing.assert_close(la, logits[:, a], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(va, value[:, a], rtol=1e-5, atol=1e-6)


def test_wrong_observation_shape_is_rejected():
    net = build_network(NetConfig(), (36, 13, 13), 5)
    with pytest.raises(ValueError, match="expected observations"):
        net(_obs(2, (36, 15, 15)))


@pytest.mark.parametrize("preset", PRESETS)
def test_bf16_autocast_outputs_float32(preset):
    shape = (36, 39, 39)
    net = build_network(NetConfig(preset=preset), shape, 5)
    obs = _obs(4, shape)
    ref_logits, ref_value = net(obs)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        logits, value = net(obs)
    assert logits.dtype == torch.float32 and value.dtype == torch.float32
    assert logits.shape == (4, 5) and value.shape == (4,)
    torch.testing.assert_close(value, ref_value, rtol=0.1, atol=0.1)
    torch.testing.assert_close(logits, ref_logits, rtol=0.1, atol=0.02)


def test_nonlocal_zero_output_is_identity():
    block = NonLocalBlock(8, 4)
    with torch.no_grad():
        block.out.weight.zero_()
        block.out.bias.zero_()
    x = torch.randn(3, 8, 5, 6)
    assert torch.equal(block(x), x)
    assert torch.equal(block(x.contiguous(memory_format=torch.channels_last)), x)


def test_nonlocal_attention_rows_sum_to_one_and_paths_agree():
    block = NonLocalBlock(8, 4)
    x = torch.randn(3, 8, 5, 6)
    z, attn = block(x, return_attention=True)
    assert attn.shape == (3, 30, 30)
    assert (attn >= 0).all()
    torch.testing.assert_close(attn.sum(-1), torch.ones(3, 30))
    torch.testing.assert_close(block(x), z)
    # against a direct transcription of softmax(Q K^T / sqrt(d)) V, 1x1 back to C, residual
    t = x.flatten(2).transpose(1, 2)
    q, k, v = (t @ block.qkv.weight.T + block.qkv.bias).split(4, dim=-1)
    a = torch.softmax(q @ k.transpose(1, 2) / math.sqrt(4), dim=-1)
    want = x + ((a @ v) @ block.out.weight.T + block.out.bias).transpose(1, 2).reshape(3, 8, 5, 6)
    torch.testing.assert_close(z, want, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(attn, a)


@pytest.mark.parametrize("preset", PRESETS)
def test_network_attention_map(preset):
    net = build_network(NetConfig(preset=preset), (36, 39, 39), 5)
    attn = net.attention_map(_obs(2, (36, 39, 39)))
    p = net.attention_hw[0] * net.attention_hw[1]
    assert attn.shape == (2, p, p)
    torch.testing.assert_close(attn.sum(-1), torch.ones(2, p))


def test_flops_hand_counted():
    """Tiny configs: width 4, attention width 2, hidden 8, 3 actions, on a 2 x 7 x 7 input."""
    cfg = dict(width=4, attn_hidden=2, hidden=8)
    compact = build_network(NetConfig(**cfg), (2, 7, 7), 3)
    # conv1 2->4 k3 s3: 7 -> 2x2 | conv2 4->4 k3 s2 pad1: 2 -> 1x1 | non-local at 1 position (C 4, d 2)
    # | conv3 4->8 k3 s2 (padded): 1x1 | dense 8->8 | actor 8->3 | critic 8->1
    conv = 2 * (2 * 9 * 4 * 4) + 2 * (4 * 9 * 4 * 1) + 2 * (4 * 9 * 8 * 1)
    nonlocal_ = 2 * (1 * 4 * 3 * 2 + 1 * 1 * 2 + 1 * 1 * 2 + 1 * 2 * 4)
    dense = 2 * (8 * 8 + 8 * 3 + 8 * 1)
    assert conv + nonlocal_ + dense == 1704
    assert compact.flops_per_sample() == 1704
    thesis = build_network(NetConfig(preset="thesis", **cfg), (2, 7, 7), 3)
    # depthwise 2->8 (1 input channel per group) k4 s2: 7 -> 2x2 | pointwise 8->4 | non-local at 4 positions
    # | conv 4->64 k3 s2 (padded): 1x1 | conv 64->64 k2 s2 (padded): 1x1 | dense 64->8 | heads
    conv = 2 * (1 * 16 * 8 * 4) + 2 * (8 * 4 * 4) + 2 * (4 * 9 * 64) + 2 * (64 * 4 * 64)
    nonlocal_ = 2 * (4 * 4 * 3 * 2 + 16 * 2 + 16 * 2 + 4 * 2 * 4)
    dense = 2 * (64 * 8 + 8 * 3 + 8 * 1)
    assert thesis.flops_per_sample() == conv + nonlocal_ + dense == 40128


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("shape", [(36, 39, 39), (36, 13, 13)])
def test_flops_match_torch_flop_counter(preset, shape):
    net = build_network(NetConfig(preset=preset), shape, 5)
    net._pre = net.pre.forward  # the layers as the count defines them (not the dense convolution the thesis net runs)
    # the fused CPU attention kernel has no FLOP formula in torch's counter; its math form is counted
    with sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter, torch.no_grad():
        net(_obs(2, shape))
    assert counter.get_total_flops() == 2 * net.flops_per_sample()


def test_parameter_counts():
    compact = build_network(NetConfig(), (36, 39, 39), 5)
    thesis = build_network(NetConfig(preset="thesis"), (36, 39, 39), 5)
    # thesis: depthwise 144*16+144, pointwise 144*32+32, qkv 32*48+48, out 16*32+32, conv 32*64*9+64,
    # conv 64*64*4+64, dense 1024*128+128, actor 128*5+5, critic 128+1
    want = (144 * 16 + 144) + (144 * 32 + 32) + (32 * 48 + 48) + (16 * 32 + 32) + (32 * 64 * 9 + 64)
    want += (64 * 64 * 4 + 64) + (1024 * 128 + 128) + (128 * 5 + 5) + (128 + 1)
    assert param_count(thesis) == want == 176134
    # compact: conv 36*32*9+32, conv 32*32*9+32, qkv, out, conv 32*64*9+64, dense 576*128+128, heads
    want = (36 * 32 * 9 + 32) + (32 * 32 * 9 + 32) + (32 * 48 + 48) + (16 * 32 + 32) + (32 * 64 * 9 + 64)
    want += (576 * 128 + 128) + (128 * 5 + 5) + (128 + 1)
    assert param_count(compact) == want == 114902


def _assert_orthogonal(w: torch.Tensor, gain: float) -> None:
    """Orthonormal rows (or columns, for a tall matrix) scaled by ``gain``."""
    w = w.detach().flatten(1)
    gram = w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w
    torch.testing.assert_close(gram, gain**2 * torch.eye(gram.shape[0]), rtol=1e-4, atol=1e-4 * gain**2)


@pytest.mark.parametrize("preset", PRESETS)
def test_orthogonal_init_gains(preset):
    net = build_network(NetConfig(preset=preset), (36, 13, 13), 5)
    _assert_orthogonal(net.actor.weight, 0.01)
    assert net.actor.weight.std().item() < 0.002
    _assert_orthogonal(net.critic.weight, 1.0)
    hidden = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d | torch.nn.Linear)]
    assert len(hidden) == (9 if preset == "thesis" else 8)
    for m in hidden:
        assert torch.count_nonzero(m.bias) == 0
        if m is not net.actor and m is not net.critic:
            _assert_orthogonal(m.weight, math.sqrt(2.0))
    logits, _ = net(_obs(8, (36, 13, 13)))
    assert logits.abs().max().item() < 0.5  # near-uniform initial policy


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("preset", "resnet"),
        ("width", 0),
        ("width", 2000),
        ("width", 3.5),
        ("width", True),
        ("attn_hidden", 0),
        ("hidden", -1),
        ("hidden", 10_000),
    ],
)
def test_bad_config_raises_naming_field(field, value):
    cfg = NetConfig(**{field: value})
    with pytest.raises(ConfigError, match=rf"net\.{field}"):
        cfg.validate("net")
    with pytest.raises(ConfigError, match=rf"net\.{field}"):
        build_network(cfg, (36, 13, 13), 5)


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="obs_shape"):
        build_network(NetConfig(), (36, 13), 5)
    with pytest.raises(ValueError, match="obs_shape"):
        build_network(NetConfig(), (0, 13, 13), 5)
    with pytest.raises(ValueError, match="n_actions"):
        build_network(NetConfig(), (36, 13, 13), 0)


@pytest.mark.parametrize("preset", PRESETS)
def test_gradients_reach_every_parameter(preset):
    shape = (36, 39, 39)
    net = build_network(NetConfig(preset=preset), shape, 5)
    logits, value = net(_obs(8, shape))
    target = torch.randn(8)
    loss = torch.nn.functional.cross_entropy(logits, torch.arange(8) % 5) + (value - target).square().mean()
    loss.backward()
    for name, p in net.named_parameters():
        assert p.grad is not None, name
        assert torch.count_nonzero(p.grad) > 0, name


def test_state_dict_round_trip():
    shape = (9, 13, 13)
    a = build_network(NetConfig(preset="thesis"), shape, 3)
    b = build_network(NetConfig(preset="thesis"), shape, 3)
    b.load_state_dict(a.state_dict())
    obs = _obs(2, shape)
    torch.testing.assert_close(a(obs), b(obs))


@pytest.mark.parametrize("shape", [(36, 39, 39), (9, 3, 3)])  # the thesis game, and a map padded for one output
def test_the_thesis_separable_convolution_runs_as_the_dense_one_it_equals(shape):
    torch.manual_seed(3)
    net = build_network(NetConfig(preset="thesis"), shape, 5)
    for m in (net.pre.conv1_depthwise, net.pre.conv1_pointwise):
        torch.nn.init.normal_(m.bias)  # non-zero biases, so the composed bias is checked too
    x = net._input(_obs(6, shape))
    grads = []
    for layers in (net.pre, net._pre):  # the two layers in turn, then the composed convolution
        net.zero_grad()
        y = layers(x)
        (y * torch.linspace(-1, 1, y.numel()).view_as(y)).sum().backward()
        grads.append([p.grad.clone() for p in net.pre.parameters()])
        if layers is net.pre:
            want = y.detach()
    torch.testing.assert_close(y.detach(), want, rtol=1e-5, atol=1e-5)
    for a, b in zip(*grads, strict=True):  # sums over many positions: float rounding relative to their scale
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-4 * float(a.abs().max()))
