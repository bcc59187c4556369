"""Recording a match to MCAP: every topic that carried traffic, readable by rosbags' reader and by mcap_ros2, the
events equal to the match's; from the CLI; a failed match leaves no file."""

from __future__ import annotations

import os
from collections import defaultdict
from dataclasses import replace

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")
pytest.importorskip("mcap_ros2", reason="the nodes extra is not installed (pip install -e '.[nodes]')")

from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from hrlctf.cli import main  # noqa: E402
from hrlctf.game.config import preset  # noqa: E402
from hrlctf.nodes.record import ros2msg_schema  # noqa: E402
from hrlctf.sim3d.match import Sim3DMatch  # noqa: E402


def _cfg(name: str, steps: int):
    c = preset(name)
    return c.replace(max_steps=steps, map=replace(c.map, bank_size=4))


def _events(path):
    """(stamp ns, kind, robot, row, col, detail) of every /ctf/events message, read with mcap_ros2."""
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.kind, m.robot, m.row, m.col, m.detail)
                for _, _, _, m in r.iter_decoded_messages(topics=["/ctf/events"])]


def _expected(out):
    return [(round(e.t * 1e9), e.kind, e.robot, e.cell[0], e.cell[1], e.detail) for e in out.events]


def test_a_recorded_match_reads_back_with_rosbags_and_mcap_ros2(tmp_path):
    path = tmp_path / "match.mcap"
    m = Sim3DMatch(_cfg("scouts", 5), "astar", "patrol", seed=1, record=path)
    published = defaultdict(int)
    m.bus.tap(lambda topic, msg: published.__setitem__(topic, published[topic] + 1))
    out = m.run()
    assert path.is_file() and not list(tmp_path.glob("*.part"))
    assert _events(path) == _expected(out)
    with Reader(path) as bag:
        counts = defaultdict(int)
        for c in bag.connections:
            counts[c.topic] += c.msgcount
        # everything published after the recorder was attached, plus what was published before the tap (the map,
        # the first state, the first statuses: retained, recorded first)
        assert set(counts) == set(published) | {"/ctf/map"} and all(counts[t] >= n for t, n in published.items())
        store = get_typestore(Stores.ROS2_HUMBLE)
        for c in bag.connections:
            if c.msgtype not in store.types:
                store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        faults = [store.deserialize_cdr(raw, c.msgtype) for c, _, raw in
                  bag.messages(connections=[c for c in bag.connections if c.topic == "/ctf/outcome"])]
        (o,) = faults
        assert (o.winner, o.reason, o.decisions) == (out.winner, out.reason, out.decisions)
        stamps = [t for _, t, _ in bag.messages()]
        assert stamps == sorted(stamps) and stamps[-1] == round(m.world.time * 1e9)


def test_the_schema_is_the_definitions_with_their_dependencies():
    text = ros2msg_schema("sensor_msgs/msg/NavSatFix")
    blocks = text.split("=" * 80 + "\n")
    assert blocks[0].startswith("# ROS 2 sensor_msgs/msg/NavSatFix")
    assert [b.splitlines()[0] for b in blocks[1:]] == ["MSG: std_msgs/Header", "MSG: sensor_msgs/NavSatStatus",
                                                      "MSG: builtin_interfaces/Time"]


def test_a_failed_match_leaves_no_file(tmp_path):
    path = tmp_path / "broken.mcap"
    m = Sim3DMatch(_cfg("tiny", 5), "astar", "patrol", seed=0, record=path)

    def boom(*a, **k):
        raise RuntimeError("the world broke")

    m.world_node.step = boom
    m.lockstep.physics = boom
    with pytest.raises(RuntimeError, match="the world broke"):
        m.run()
    assert not path.exists() and not list(tmp_path.iterdir())


def test_the_cli_records_the_match(tmp_path, capsys):
    """(A launch over DDS records too: tests/sim3d/test_sim3d_launch.py compares its recording with the match.)"""
    path = tmp_path / "cli.mcap"
    assert main(["sim3d", "--preset", "tiny", "--seed", "2", "--no-video", "--record", str(path),
                 "--max-steps", "6"]) == 0
    assert f"wrote {path}" in capsys.readouterr().out
    ref = Sim3DMatch(preset("tiny").replace(max_steps=6), "astar", "patrol", seed=2).run()  # the CLI's game
    assert _events(path) == _expected(ref) and len(_expected(ref)) > 3
