"""The thesis's confidence switching rule (§4.2, Algorithm 6) through the real hierarchy and player code path.

Each test plays the thesis game (20 x 20, 4 v 4, 200 steps) with a :class:`PolicyPlayer` whose network is a
hierarchical controller over three untrained sub-policies, records where the switching rule made the HC decide
and which agents lived, and measures the mean segment length as the trainer logs it: living agent-steps per
decision. Every rule here is deterministic given the HC's probabilities, so the bounds below are exact
consequences of the rule, not statistical tolerances (the games' randomness only changes how long episodes are).
"""

from __future__ import annotations

import csv
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hrlctf.envs.opponents import make_opponent  # noqa: E402
from hrlctf.game.config import ConfigError, apply_overrides  # noqa: E402
from hrlctf.game.engine import Engine  # noqa: E402
from hrlctf.game.observe import Observer  # noqa: E402
from hrlctf.rl.config import train_config_from_table, train_preset  # noqa: E402
from hrlctf.rl.evaluate import play_games  # noqa: E402
from hrlctf.rl.hierarchy import SubPolicyLibrary  # noqa: E402
from hrlctf.rl.networks import NetConfig, build_network  # noqa: E402
from hrlctf.rl.policy import PolicyPlayer  # noqa: E402
from hrlctf.rl.switching import Confidence, HCConfig, confidence  # noqa: E402
from hrlctf.rl.trainer import Trainer  # noqa: E402

K = 3  # options: three sub-policies
THESIS = train_preset("thesis")  # the thesis game in the agent observation mode, 4 frames


class Recorder:
    """A player wrapper recording, per step, the living agents of its team and where its HC decided."""

    def __init__(self, player: PolicyPlayer) -> None:
        self.player = player
        self.alive: list[np.ndarray] = []
        self.decided: list[np.ndarray] = []

    def seed(self, seeds: np.ndarray) -> None:
        self.player.seed(seeds)

    def reset(self, state, mask=None) -> None:
        self.player.reset(state, mask)  # allocates the player's hierarchical actor: record its rule's decisions
        rule = self.player.hier.rule
        if getattr(rule, "recorded_by", None) is not self:
            step = rule.step

            def recording_step(probs: np.ndarray) -> np.ndarray:
                out = step(probs)
                self.decided.append(out.copy())
                return out

            rule.step, rule.recorded_by = recording_step, self

    def act(self, state) -> np.ndarray:
        self.alive.append(state.alive[:, state.layout.team_units(self.player.team)].copy())
        return self.player.act(state)

    def segment_length(self) -> float:
        """Living agent-steps per decision taken by a living agent (the trainer's ``hc_segment_length``)."""
        alive, decided = np.stack(self.alive), np.stack(self.decided)
        return float(alive.sum() / (decided & alive).sum())


def _obs_shape() -> tuple[int, int, int]:
    state = Engine(THESIS.game).new_state(1, seeds=np.zeros(1, np.uint64))
    shape = Observer.for_game(state, 0, THESIS.game).shape  # (A, C, H, W)
    return (shape[1] * THESIS.frame_stack, shape[2], shape[3])


def _hc_player(hc: HCConfig, logits: tuple[float, ...] | None = None) -> PolicyPlayer:
    """Blue's HC over three untrained sub-policies; ``logits``: the HC outputs these whatever it sees (its actor
    weights zeroed), else it is an untrained network (near-uniform outputs)."""
    torch.manual_seed(0)
    shape = _obs_shape()
    subs = [build_network(NetConfig(), shape, 5) for _ in range(K)]
    library = SubPolicyLibrary(["attack", "scout", "defend"], subs, [{} for _ in range(K)], shape,
                               THESIS.frame_stack)
    net = build_network(NetConfig(), shape, K)
    if logits is not None:
        with torch.no_grad():
            net.actor.weight.zero_()
            net.actor.bias.copy_(torch.tensor(logits))
    cfg = replace(THESIS, hc=replace(hc, library="untrained.pt"))
    return PolicyPlayer(net, cfg, THESIS.game, 0, library=library)


def _segments(hc: HCConfig, logits: tuple[float, ...] | None = None, games: int = 4) -> Recorder:
    rec = Recorder(_hc_player(hc, logits))
    play_games(THESIS.game, (rec, make_opponent("random", THESIS.game, 1)), games, seed=11, batch=games)
    return rec


UNIFORM = (0.0, 0.0, 0.0)
CONFIDENT = (float(np.log(0.96 * 2 / 0.04)), 0.0, 0.0)  # p = (0.96, 0.02, 0.02)


def test_an_untrained_hc_holds_its_option_for_long_segments_on_the_thesis_game():
    # the default rule (confidence, c_max 0.6, constant threshold): an untrained HC's confidence is ~0, far
    # below c_max, so it decides only at its episode's first step; today's code switched every ~1.5 steps
    rec = _segments(HCConfig())
    assert rec.segment_length() >= 10.0


def test_a_confident_hc_decides_every_step():
    assert confidence(np.array([0.96, 0.02, 0.02])) == pytest.approx(0.822, abs=1e-3)  # >= c_max = 0.6
    rec = _segments(HCConfig(), CONFIDENT)
    assert rec.segment_length() == 1.0  # today's code: every second step (u stays at the floor-adjusted bar)


def test_the_published_code_rule_switches_every_one_to_two_steps_on_a_uniform_hc():
    # theta = u after a switch: with u constant the next step does not switch (u < u fails), the one after
    # does (theta was raised by c_delta): 2 for a living agent (a death cuts a segment short); with an untrained
    # HC's fluctuating u, between 1 and 2
    assert 1.9 < _segments(HCConfig(switching="confidence-code"), UNIFORM).segment_length() <= 2.0
    assert 1.0 < _segments(HCConfig(switching="confidence-code")).segment_length() < 2.0


def test_a_dynamic_threshold_bounds_a_hold():
    # c = 0, theta from 0.4 down by 0.02 per held step: it reaches 0 after 20 holds, so the 21st step decides
    rec = _segments(HCConfig(c_max=0.4, c_delta=0.02), UNIFORM)
    alive, decided = np.stack(rec.alive), np.stack(rec.decided)
    gaps = []
    for g in range(alive.shape[1]):
        for a in range(alive.shape[2]):
            t = np.flatnonzero(decided[:, g, a] & alive[:, g, a])
            gaps += np.diff(t).tolist()
    assert gaps and set(gaps) <= {20, 21} and 21 in gaps
    rule = Confidence(c_max=0.4, c_delta=0.02)
    rule.allocate(1, 1)
    steps = [bool(rule.step(np.full((1, 1, K), 1 / K))[0, 0]) for _ in range(43)]
    assert np.flatnonzero(steps).tolist() == [0, 21, 42]


def test_the_threshold_is_set_at_each_episode_start_and_after_each_decision():
    rule = Confidence(c_max=0.5, c_delta=0.1)
    rule.allocate(2, 1)
    low = np.full((2, 1, K), 1 / K)
    assert rule.step(low).all() and (rule.theta == 0.5).all()  # the first step decides
    assert not rule.step(low).any() and rule.theta[:, 0] == pytest.approx([0.4, 0.4])
    rule.reset(np.array([False, True]))
    assert rule.step(low).tolist() == [[False], [True]] and rule.theta[:, 0] == pytest.approx([0.3, 0.5])
    sure = np.tile(np.array([0.98, 0.01, 0.01]), (2, 1, 1))
    assert rule.step(sure).all() and (rule.theta == 0.5).all()


def test_config_errors_name_the_field_and_the_allowed_values():
    for kwargs, field, allowed in ((dict(c_max=1.5), "hc.c_max", r"\[0, 1\]"),
                                   (dict(c_delta=-0.1), "hc.c_delta", r"\[0, 1\]"),
                                   (dict(switching="confidence-code", code_c_delta=2.0), "hc.code_c_delta",
                                    r"\[0, 1\]"),
                                   (dict(switching="sometimes"), "hc.switching", "confidence, confidence-code")):
        with pytest.raises(ConfigError, match=f"{field} = .*{allowed}"):
            HCConfig(**kwargs).validate()
    # one rule's parameter set under another rule is refused, never silently ignored
    with pytest.raises(ConfigError, match="hc.c_floor = 0.2 .* belongs to hc.switching = 'confidence-code'"):
        train_config_from_table({"hc": {"c_floor": 0.2}})
    with pytest.raises(ConfigError, match="hc.c_max = 0.3 is not allowed with hc.switching = 'confidence-code'"):
        HCConfig(switching="confidence-code", c_max=0.3).validate()
    with pytest.raises(ConfigError, match="hc.c_delta = 0.05 is not allowed with hc.switching = 'fixed'"):
        HCConfig(switching="fixed", c_delta=0.05).validate()
    # configs of older checkpoints (c_delta = 0.01 and c_floor = 0.1 under every rule) still load
    old = HCConfig(switching="confidence", c_delta=0.01, c_floor=0.10)
    old.validate()
    assert isinstance(old.rule(), Confidence) and old.rule().c_delta == 0.01
    HCConfig(switching="fixed", c_delta=0.01, c_floor=0.10).validate()


def test_a_short_training_run_logs_the_mean_segment_length(tmp_path):
    cfg = apply_overrides(train_preset("tiny"), ["game.map.bank_size=8", "ppo.num_envs=4", "ppo.rollout_steps=16",
                                                 "ppo.minibatch=32"])
    runs = {}
    for i, name in enumerate(("attack", "scout")):
        Trainer(replace(cfg, sub_reward=name, seed=i), tmp_path / name).train(progress=False, max_iterations=1)
        runs[name] = tmp_path / name
    lib = SubPolicyLibrary.from_runs(runs).save(tmp_path / "library.pt")
    tr = Trainer(replace(cfg, hc=HCConfig(library=str(lib))), tmp_path / "hc")
    rows = tr.train(progress=False, max_iterations=8)  # 8 x 4 games x 16 steps = 512 game steps
    with open(tmp_path / "hc" / "progress.csv", newline="") as f:
        logged = [float(r["hc_segment_length"]) for r in csv.DictReader(f)]
    assert len(logged) == 8 and logged == pytest.approx([r["hc_segment_length"] for r in rows], nan_ok=True)
    # the last iteration's value is its living agent-steps per decision, read off the rollout buffers
    alive, start = tr.buf_mask.numpy() > 0, tr.buf_start.numpy()
    assert logged[-1] == pytest.approx(alive.sum() / (start & alive).sum())
    # an untrained HC under the default rule decides about once per episode, not every 1.5 steps
    assert np.nanmean(logged) > 3.0
