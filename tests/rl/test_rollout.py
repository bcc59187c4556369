"""The rollout buffer that stores each frame once (:class:`hrlctf.rl.rollout.FrameRollout`)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from hrlctf.game.config import apply_overrides  # noqa: E402
from hrlctf.rl.config import train_preset  # noqa: E402
from hrlctf.rl.rollout import FrameRollout  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402


def small_game(k: int, steps: int = 10, num_envs: int = 3, max_steps: int = 7, seed: int = 0):
    """The thesis game (4 agents a team) on a 9x9 map with 7-step games: every rollout holds resets."""
    return apply_overrides(train_preset("thesis"), [
        "game.map.height=9", "game.map.width=9", "game.map.bank_size=4", f"game.max_steps={max_steps}",
        f"ppo.num_envs={num_envs}", f"ppo.rollout_steps={steps}", "ppo.minibatch=64", f"frame_stack={k}",
        f"seed={seed}"])


def spy_on_policy(tr: Trainer) -> tuple[list[torch.Tensor], list[int]]:
    """Record the stacked observation the policy acts on at every step, and how many games each step reset."""
    seen: list[torch.Tensor] = []
    resets: list[int] = []
    sample, step = tr._sample, tr.env.step

    def sample_spy(obs):
        seen.append(obs.clone())
        return sample(obs)

    def step_spy(actions):
        out = step(actions)
        resets.append(len(out[4]["final_idx"]))
        return out

    tr._sample = sample_spy
    tr.env.step = step_spy
    return seen, resets


def check_rollout(tr: Trainer, seen: list[torch.Tensor]) -> None:
    """Every step's and every sample's rebuilt observation is the one the policy saw."""
    buf = tr.buf_obs
    t_n, b_n = tr.cfg.ppo.rollout_steps, tr.cfg.ppo.num_envs * tr.n_agents
    assert len(seen) == t_n
    for t in range(t_n):  # the policy saw them as float32 (from the buffer) on the CPU
        assert torch.equal(buf.step_obs(t).to(seen[t].dtype), seen[t]), t
    want = torch.stack(seen).reshape(t_n * b_n, *tr.obs_shape).to(torch.uint8)
    order = torch.from_numpy(np.random.default_rng(0).permutation(t_n * b_n))
    assert torch.equal(buf.gather(order), want[order])
    assert torch.equal(buf.gather(order[:7]), want[order[:7]])  # a minibatch
    out = torch.full((t_n * b_n * want[0].numel(),), -1.0)
    for take in (order, order[:7]):  # straight into a reused float buffer, channels last
        got = buf.gather_float(take, out)
        assert got.dtype == torch.float32 and got.is_contiguous(memory_format=torch.channels_last)
        assert torch.equal(got, want[take].float())
    assert all(x.dtype == torch.float32 and x.is_contiguous(memory_format=torch.channels_last) for x in seen)


@settings(max_examples=5, deadline=None)
@given(k=st.integers(1, 4), num_envs=st.integers(1, 3), max_steps=st.integers(3, 8), seed=st.integers(0, 99))
def test_rebuilt_observations_are_what_the_policy_saw(k, num_envs, max_steps, seed):
    tr = Trainer(small_game(k, num_envs=num_envs, max_steps=max_steps, seed=seed), None)
    seen, resets = spy_on_policy(tr)
    tr.collect()  # episodes end inside the rollout (games of at most max_steps < rollout_steps steps)
    assert sum(resets) > 0
    check_rollout(tr, seen)
    tr.update()
    seen.clear()
    resets.clear()
    tr.collect()  # the second rollout starts from the first one's last stacks (carry-over)
    check_rollout(tr, seen)


def test_carry_over_keeps_older_frames_of_the_first_stack():
    tr = Trainer(small_game(4, steps=5, max_steps=20), None)
    seen, _ = spy_on_policy(tr)
    tr.collect()
    seen.clear()
    tr.collect()
    check_rollout(tr, seen)
    c = tr.obs_shape[0] // 4
    # at t = 0 of the second rollout some stacks hold different frames: all k come from that stack
    blocks = seen[0].reshape(-1, 4, c, *tr.obs_shape[1:])
    assert any(not torch.equal(blocks[:, 0], blocks[:, j]) for j in (1, 2, 3))
    assert (tr.buf_obs.slots[0] == torch.arange(4)).all()


def test_frame_stack_one_is_one_slot_per_step():
    tr = Trainer(small_game(1), None)
    seen, resets = spy_on_policy(tr)
    tr.collect()
    assert sum(resets) > 0
    check_rollout(tr, seen)
    t_n, b_n = tr.cfg.ppo.rollout_steps, tr.cfg.ppo.num_envs * tr.n_agents
    c, h, w = tr.obs_shape
    assert tuple(tr.buf_obs.frames.shape) == (t_n, b_n, h, w, c)  # channels last
    assert (tr.buf_obs.slots[..., 0] == torch.arange(t_n)[:, None]).all()


@pytest.mark.parametrize("k", [1, 3, 4])
def test_the_buffer_holds_k_minus_one_plus_t_frames_per_stream(k):
    tr = Trainer(small_game(k, steps=12), None)
    t_n, b_n = 12, tr.cfg.ppo.num_envs * tr.n_agents
    kc, h, w = tr.obs_shape
    frames = tr.buf_obs.frames
    assert tuple(frames.shape) == (k - 1 + t_n, b_n, h, w, kc // k)
    assert frames.dtype == torch.uint8
    assert frames.nbytes == (k - 1 + t_n) * b_n * (kc // k) * h * w  # a stacked buffer: k * t_n frames per stream
    assert tr.buf_obs.nbytes == frames.nbytes + t_n * b_n * k * 8  # plus the int64 slot indices


@settings(max_examples=60, deadline=None)
@given(k=st.integers(1, 4), steps=st.integers(1, 9), streams=st.integers(1, 4), data=st.data())
def test_frame_rollout_matches_a_reference_frame_stack(k, steps, streams, data):
    """Against stacks kept by hand: the first stack arbitrary, then slide by one frame, or restart on a reset."""
    c, h, w = 2, 3, 3
    seed = data.draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    buf = FrameRollout(steps, streams, k, (k * c, h, w))
    stacks = [list(rng.integers(0, 256, (k, c, h, w), dtype=np.uint8)) for _ in range(streams)]
    want = []
    for t in range(steps):
        reset = None
        if t > 0:
            reset = np.array(data.draw(st.lists(st.booleans(), min_size=streams, max_size=streams)))
            for b in range(streams):
                f = rng.integers(0, 256, (c, h, w), dtype=np.uint8)
                stacks[b] = [f] * k if reset[b] else stacks[b][1:] + [f]
        obs = np.stack([np.concatenate(s) for s in stacks])
        want.append(obs)
        buf.store(t, torch.from_numpy(obs), reset)
    want_t = torch.from_numpy(np.stack(want))
    for t in range(steps):
        assert torch.equal(buf.step_obs(t), want_t[t])
    idx = np.arange(steps * streams)[::-1].copy()
    assert torch.equal(buf.gather(idx), want_t.reshape(-1, k * c, h, w)[torch.from_numpy(idx)])
    before = torch.get_num_threads()
    for threads in (1, 2):  # numba's serial and parallel copies
        torch.set_num_threads(threads)
        try:
            got = buf.gather_float(idx, torch.empty(idx.size * k * c * h * w + 5))
        finally:
            torch.set_num_threads(before)
        assert torch.equal(got, want_t.reshape(-1, k * c, h, w)[torch.from_numpy(idx)].float())


def test_gather_float_refuses_a_buffer_it_cannot_fill():
    buf = FrameRollout(2, 2, 2, (4, 3, 3))
    for bad in (torch.empty(10), torch.empty(8 * 36, dtype=torch.float64), torch.empty(16 * 36)[::2]):
        with pytest.raises(ValueError, match="contiguous float32 tensor of at least 144 elements"):
            buf.gather_float(np.arange(4), bad)


def test_rejects_channels_that_do_not_stack():
    with pytest.raises(ValueError, match="do not stack"):
        FrameRollout(4, 2, 3, (8, 5, 5))
