"""``play_match`` draws a hierarchical controller's current sub-policy on its units (the ``hrlctf play`` GIFs)."""

from __future__ import annotations

import numpy as np

from hrlctf.envs import match
from hrlctf.players import resolve_policy
from hrlctf.rl.policy import load_policy
from hrlctf.rl.pretrained import pretrained_path


def test_hc_frames_carry_its_options_and_flat_frames_do_not(monkeypatch):
    trained = load_policy(pretrained_path("hrl"))
    cfg = trained.train_cfg.game
    seen: list[dict | None] = []
    real = match.render_frame

    def spy(*args, **kwargs):
        seen.append(kwargs.get("options"))
        return real(*args, **kwargs)

    monkeypatch.setattr(match, "render_frame", spy)
    cfg_short = cfg.replace(max_steps=6)
    hc = trained.player(cfg_short, 0)
    res = match.play_match(cfg_short, hc, resolve_policy("stay", cfg_short, 1), seed=0, cell=8)
    assert len(res.frames) == len(seen) and seen[0] is None  # the initial frame: nothing acted yet
    names = set(hc.library.names)
    blue = range(cfg.blue.n_ground + cfg.blue.n_air)
    for opts in seen[1:]:
        assert opts is not None and set(opts) == set(blue)
        assert all(0 <= k < len(names) and name in names for k, name in opts.values())
    current = hc.current_options()
    assert current == [opts_k for _, opts_k in sorted(seen[-1].items())]
    seen.clear()
    match.play_match(cfg_short, resolve_policy("astar", cfg_short, 0), resolve_policy("stay", cfg_short, 1), seed=0,
                     cell=8)
    assert all(o is None for o in seen)
    assert np.asarray(res.frames[-1]).dtype == np.uint8
