"""The emulator's saved referee state: written after every change, whole, without pickles; an emulator made anew
from the same config and seed and resumed from it holds the same game, decision, results, Disables and events;
a damaged or foreign file is refused naming the file."""

from __future__ import annotations

import os
from dataclasses import fields, replace

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")

from hrlctf.game.config import preset  # noqa: E402
from hrlctf.nodes.bus import InprocBus  # noqa: E402
from hrlctf.nodes.node import Clock  # noqa: E402
from hrlctf.sim3d.emulator import CTFEmulator  # noqa: E402
from hrlctf.sim3d.emulator_node import EmulatorNode  # noqa: E402
from hrlctf.sim3d.match import Sim3DMatch  # noqa: E402


def _resumed(m: Sim3DMatch, path) -> EmulatorNode:
    """A new emulator of ``m``'s game, resumed from ``path``."""
    em = CTFEmulator(m.engine, m.initial_state, m.world.grid, m.world.names, m.sim)
    clock = Clock(m.sim.physics_dt)
    return EmulatorNode(InprocBus(clock=clock), clock, em, save_to=path, resume=True)


def test_a_resumed_emulator_holds_the_game_it_saved(tmp_path):
    c = preset("thesis")
    m = Sim3DMatch(c.replace(max_steps=40, map=replace(c.map, bank_size=4)), "astar", "astar", seed=3)
    path = tmp_path / "referee.npz"
    node = m.emulator_node
    node.save_to = path
    saves = []
    real = node._save
    node._save = lambda: (saves.append(m.clock.time), real())[1]
    m.planner_node.autonomous = True
    m.start()
    m.lockstep.run(lambda: bool(node.disabled) and node.decision >= 3, 10**5)  # kills and decisions behind it
    d, k = node.decision, len(node.emulator.events)
    m.lockstep.run(lambda: len(node.emulator.events) > k, 10**5)  # mid-decision, after a cell changed
    assert node.decision == d
    assert len(saves) > node.decision  # after every change, not only at the decisions
    node._save()
    back = _resumed(m, path)
    a, am = node.emulator.state_dict()
    b, bm = back.emulator.state_dict()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a), \
        [k for k in a if not np.array_equal(a[k], b[k], equal_nan=True)]
    assert am == bm and am["events"]  # the events, kill counts, GPS history and clock
    assert back.decision == node.decision >= 3
    assert len(back.results) == len(node.results) and all(
        np.array_equal(getattr(r, f.name), getattr(s, f.name)) for r, s in zip(back.results, node.results, strict=True)
        for f in fields(r))
    assert back.disabled == node.disabled and back.unconfirmed.keys() == node.unconfirmed.keys()
    assert back.faults == node.faults and back._result_at == node._result_at
    published = []
    for topic in ("/ctf/state", "/ctf/decision/result"):
        back.bus.subscribe(topic, *_type_qos(topic), published.append)
    for _, hook in back.start_hooks:  # it announces itself once its process has the clock
        hook()
    back.bus.spin()
    assert [type(x).__name__ for x in published] == ["GameSnapshot", "DecisionResult"]
    assert published[0].decision == node.decision and published[1].decision == node.decision - 1


def _type_qos(topic: str):
    from hrlctf.nodes.topics import GAME

    return GAME[topic].type, GAME[topic].qos


def test_a_missing_damaged_or_foreign_state_is_refused_naming_the_file(tmp_path):
    c = preset("thesis")
    m = Sim3DMatch(c.replace(max_steps=4, map=replace(c.map, bank_size=4)), "astar", "patrol", seed=0)
    path = tmp_path / "referee.npz"
    with pytest.raises(FileNotFoundError, match="no saved referee state to resume from"):
        _resumed(m, path)
    m.emulator_node.save_to = path
    m.emulator_node._save()
    _resumed(m, path)  # its own loads
    small = preset("tiny")
    with pytest.raises(ValueError, match=r"referee.npz: not a saved referee state of this match \(saved emulator "
                                         r"state: state.obstacles is uint8\[1, 20, 20\]; expected uint8\[1, "):
        em = CTFEmulator(type(m.engine)(small, parallel=False), type(m.engine)(small, parallel=False).new_state(1),
                         _grid(small, m), _names(small), m.sim)
        clock = Clock(m.sim.physics_dt)
        EmulatorNode(InprocBus(clock=clock), clock, em, save_to=path, resume=True)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="referee.npz: not a saved referee state of this match"):
        _resumed(m, path)


def _grid(cfg, m):
    from hrlctf.sim3d.world import FieldGrid

    return FieldGrid(m.sim, cfg.map.height, cfg.map.width)


def _names(cfg):
    from hrlctf.game.engine import Engine
    from hrlctf.sim3d.world import robot_names

    return robot_names(Engine(cfg, parallel=False).new_state(1).layout)
