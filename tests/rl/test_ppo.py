"""PPO pure functions against hand-computed values."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from hrlctf.rl.ppo import explained_variance, gae, ppo_loss  # noqa: E402


def test_gae_matches_hand_computation():
    # one stream, 3 steps, episode ends after step 1 (index 1); gamma = 0.9, lambda = 0.8
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [0.4], [0.3]])
    d = torch.tensor([[0.0], [1.0], [0.0]])
    last = torch.tensor([0.2])
    adv, ret = gae(r, v, d, last, gamma=0.9, lam=0.8)
    d2 = 2.0 + 0.9 * 0.2 - 0.3  # t=2 bootstraps from last_values
    d1 = 0.0 - 0.4  # t=1 ends the episode: no bootstrap
    d0 = 1.0 + 0.9 * 0.4 - 0.5
    a2 = d2
    a1 = d1
    a0 = d0 + 0.9 * 0.8 * a1
    assert adv[:, 0].tolist() == pytest.approx([a0, a1, a2])
    assert ret[:, 0].tolist() == pytest.approx([a0 + 0.5, a1 + 0.4, a2 + 0.3])


def test_gae_lambda_one_is_discounted_return_minus_value():
    torch.manual_seed(0)
    r = torch.randn(6, 3)
    v = torch.randn(6, 3)
    d = torch.zeros(6, 3)
    last = torch.randn(3)
    adv, ret = gae(r, v, d, last, gamma=0.97, lam=1.0)
    g = last.clone()
    for t in reversed(range(6)):
        g = r[t] + 0.97 * g
        assert torch.allclose(ret[t], g, atol=1e-5)


def test_truncation_bootstrap_by_reward():
    # a truncated end: the caller folds gamma * V(final) into the reward and marks done
    r = torch.tensor([[0.0]])
    v = torch.tensor([[1.0]])
    v_final = 3.0
    adv, ret = gae(r + 0.9 * v_final, v, torch.ones(1, 1), torch.tensor([100.0]), gamma=0.9, lam=0.95)
    assert ret.item() == pytest.approx(0.9 * 3.0)


def test_ppo_loss_hand_values():
    new = torch.tensor([math.log(0.6), math.log(0.1)])
    old = torch.tensor([math.log(0.5), math.log(0.2)])
    adv = torch.tensor([1.0, -1.0])
    v = torch.tensor([0.5, 0.0])
    ret = torch.tensor([1.0, 1.0])
    ent = torch.tensor([1.0, 0.5])
    out = ppo_loss(new, old, adv, v, ret, ent, clip=0.1, vf_coef=0.5, ent_coef=0.01, normalize_advantages=False)
    # ratios 1.2 (clipped to 1.1 for A>0) and 0.5 (clip 0.9 for A<0: min(-0.5, -0.9) = -0.9)
    pol = -(min(1.2 * 1, 1.1 * 1) + min(0.5 * -1, 0.9 * -1)) / 2
    val = 0.5 * ((0.5 - 1) ** 2 + (0 - 1) ** 2) / 2
    assert out.policy == pytest.approx(pol)
    assert out.value == pytest.approx(val)
    assert out.entropy == pytest.approx(0.75)
    assert out.total.item() == pytest.approx(pol + 0.5 * val - 0.01 * 0.75)
    assert out.clip_fraction == pytest.approx(1.0)
    # the mask drops the second sample
    m = ppo_loss(new, old, adv, v, ret, ent, 0.1, 0.5, 0.01, mask=torch.tensor([True, False]),
                 normalize_advantages=False)
    assert m.policy == pytest.approx(-1.1) and m.entropy == pytest.approx(1.0)


def test_entropy_bonus_has_a_gradient():
    logits = torch.zeros(4, 5, requires_grad=True)
    dist = torch.distributions.Categorical(logits=logits)
    a = torch.tensor([0, 1, 2, 3])
    logp = dist.log_prob(a)
    out = ppo_loss(logp, logp.detach(), torch.zeros(4), torch.zeros(4), torch.zeros(4), dist.entropy(),
                   clip=0.2, vf_coef=0.5, ent_coef=1.0, normalize_advantages=False)
    out.total.backward()
    # at uniform logits the entropy is maximal: its gradient vanishes, but a perturbation shows it acts
    logits2 = torch.tensor([[2.0, 0, 0, 0, 0]], requires_grad=True)
    d2 = torch.distributions.Categorical(logits=logits2)
    o2 = ppo_loss(d2.log_prob(torch.tensor([0])), d2.log_prob(torch.tensor([0])).detach(), torch.zeros(1),
                  torch.zeros(1), torch.zeros(1), d2.entropy(), 0.2, 0.5, 1.0, normalize_advantages=False)
    o2.total.backward()
    assert logits2.grad[0, 0] > 0  # minimising -entropy pushes the dominant logit down


def test_explained_variance():
    t = torch.tensor([1.0, 2.0, 3.0])
    assert explained_variance(t, t) == pytest.approx(1.0)
    assert explained_variance(torch.zeros(3), t) == pytest.approx(0.0)


def test_ppo_epochs_adds_its_time_split_and_the_trainer_reports_it():
    from dataclasses import replace

    import numpy as np

    from hrlctf.game.config import apply_overrides
    from hrlctf.rl.config import PPOConfig, train_preset
    from hrlctf.rl.ppo import PPOLoss, ppo_epochs
    from hrlctf.rl.trainer import Trainer

    w = torch.nn.Parameter(torch.ones(3))
    opt = torch.optim.SGD([w], lr=0.1)
    calls = []

    def loss_of(mb):
        calls.append(len(mb))
        return PPOLoss((w[0] * len(mb)) ** 2, 0.0, 0.0, 0.0, 0.0, 0.0)

    times = {"forward": 5.0}  # entries are added to, not replaced
    ppo = replace(PPOConfig(), epochs=2, minibatch=4)
    ppo_epochs(np.arange(10), loss_of, opt, lambda: None, ppo, np.random.default_rng(0), times)
    assert calls == [4, 4, 2, 4, 4, 2]
    assert set(times) == {"forward", "backward", "optimizer"} and times["forward"] > 5.0
    assert all(v > 0 for v in times.values())
    tr = Trainer(apply_overrides(train_preset("tiny"), ["ppo.num_envs=2", "ppo.rollout_steps=8"]), None)
    tr.collect()
    out = tr.update()
    split = [out[f"time_update_{k}_s"] for k in ("forward", "backward", "optimizer")]
    assert all(v > 0 for v in split) and sum(split) <= out["time_update_s"]
