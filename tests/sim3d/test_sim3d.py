"""The MuJoCo 3D simulation: world, controllers, emulator, planner, a full match with video, rendering."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported: headless rendering
pytest.importorskip("mujoco", reason="the sim3d extra is not installed (pip install -e '.[sim3d]')")

import mujoco  # noqa: E402

from hrlctf.game.config import ConfigError, GameConfig, MapConfig, TeamConfig, preset  # noqa: E402
from hrlctf.game.engine import Engine, state_from_positions  # noqa: E402
from hrlctf.game.maps import MapError, parse_map  # noqa: E402
from hrlctf.sim3d import messages  # noqa: E402
from hrlctf.sim3d.config import SimConfig, sim_config  # noqa: E402
from hrlctf.sim3d.controllers import GroundController, QuadController  # noqa: E402
from hrlctf.sim3d.emulator import CTFEmulator  # noqa: E402
from hrlctf.sim3d.match import MatchVideo, Sim3DMatch, run_match  # noqa: E402
from hrlctf.sim3d.messages import Ack, GpsFix, Waypoint  # noqa: E402
from hrlctf.sim3d.planner import Planner, mount_policy, resolve_moves  # noqa: E402
from hrlctf.sim3d.world import FieldGrid, Geodesy, build_world  # noqa: E402

MAP_9 = """
symmetry: rotate
.........
..#......
..#...##.
.........
B...#...R
.........
.##...#..
......#..
.........
"""


def _cfg(n_ground: int = 1, n_air: int = 0, red_ground: int | None = None, **kw) -> GameConfig:
    rg = n_ground if red_ground is None else red_ground
    return GameConfig(map=MapConfig(height=9, width=9, bank_size=1), blue=TeamConfig(n_ground=n_ground, n_air=n_air),
                      red=TeamConfig(n_ground=rg, n_air=n_air), **kw)


@pytest.fixture(scope="module")
def bank():
    return parse_map(MAP_9, "sim3d-test")


def _world(bank, cfg, cells, sim=None):
    return build_world(cfg, sim or SimConfig(), bank.obstacles[0], bank.territory[0], bank.flags[0], np.array(cells))


def _tiny_cfg(max_steps: int) -> GameConfig:
    c = preset("tiny")
    return c.replace(max_steps=max_steps, map=MapConfig(height=7, width=7, obstacle_density=0.05, bank_size=4))


# --------------------------------------------------------------------------------------------- world


def test_world_matches_the_map(bank):
    cfg = _cfg(2, 1)
    cells = [(4, 1), (3, 0), (0, 0), (4, 7), (5, 8), (8, 8)]
    sim = SimConfig(cell_size=1.5, origin_x=10.0, origin_y=-4.0)
    w = _world(bank, cfg, cells, sim)
    m = w.model
    h, wd = bank.obstacles.shape[1:]
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) or "" for i in range(m.ngeom)]
    obstacle_geoms = {n for n in names if n.startswith("obstacle_")}
    expected = {f"obstacle_{r}_{c}" for r, c in zip(*np.nonzero(bank.obstacles[0]), strict=True)}
    assert obstacle_geoms == expected
    for n in expected:
        r, c = (int(v) for v in n.split("_")[1:])
        gid = names.index(n)
        x, y = w.cell_center(r, c)
        assert np.allclose(m.geom_pos[gid][:2], (x, y))
        assert np.allclose(m.geom_size[gid][:2], (0.75, 0.75))  # fills the 1.5 m cell
        assert (w.to_cell(x, y)) == (r, c)
    for t, team in enumerate(("blue", "red")):
        gid = names.index(f"flag_{team}")
        r, c = bank.flags[0, t]
        assert np.allclose(m.geom_pos[gid][:2], w.cell_center(r, c))
        assert m.geom_contype[gid] == 0  # a flag is not an obstacle
    # the territory planes cover every cell exactly once, each with its cell's territory
    covered = np.full((h, wd), -1)
    for n in names:
        if n.startswith("territory_"):
            gid = names.index(n)
            t = int(n.split("_")[1])
            (x, y), (sx, sy) = m.geom_pos[gid][:2], m.geom_size[gid][:2]
            r0, c0 = w.to_cell(x - sx + 0.01, y + sy - 0.01)
            r1, c1 = w.to_cell(x + sx - 0.01, y - sy + 0.01)
            assert (covered[r0:r1 + 1, c0:c1 + 1] == -1).all()
            covered[r0:r1 + 1, c0:c1 + 1] = t
    assert np.array_equal(covered, bank.territory[0])
    p = w.positions()
    for k, (r, c) in enumerate(cells):
        assert np.allclose(p[k, :2], w.cell_center(r, c), atol=1e-6)
    assert w.names == ["blue_g0", "blue_g1", "blue_a0", "red_g0", "red_g1", "red_a0"]
    # the field's south-west corner is the origin; row 0 is the north edge
    assert w.grid.bounds() == (10.0, 10.0 + 9 * 1.5, -4.0, -4.0 + 9 * 1.5)
    assert w.to_cell(10.01, -4 + 9 * 1.5 - 0.01) == (0, 0)


def test_geodesy_round_trip_and_scale():
    g = Geodesy(40.0, -88.0)
    lat, lon = g.to_latlon(np.array([0.0, 100.0]), np.array([0.0, 50.0]))
    x, y = g.to_xy(lat, lon)
    assert np.allclose(x, [0, 100], atol=1e-6) and np.allclose(y, [0, 50], atol=1e-6)
    assert lat[1] - 40.0 == pytest.approx(50 / 111_195, rel=1e-3)  # about 111 km per degree


def test_bad_world_inputs_give_clear_errors(bank):
    cfg = _cfg(1)
    with pytest.raises(ConfigError, match=r"sim.cell_size = 0.3 .*0.6\.\.50"):
        SimConfig(cell_size=0.3)
    with pytest.raises(ConfigError, match="sim.interaction = 'often' is not allowed; expected 'change' or 'decision'"):
        sim_config(["interaction=often"])
    with pytest.raises(ConfigError, match="unknown key 'sim.speed'"):
        sim_config(["speed=3"])
    assert sim_config(["cell_size=2", "gps_noise=0.1"]).cell_size == 2.0
    with pytest.raises(ConfigError, match="sim.uav_altitude"):
        SimConfig(uav_altitude=0.5)
    with pytest.raises(MapError, match="starts on an obstacle at \\(row 1, col 2\\)"):
        _world(bank, cfg, [(1, 2), (4, 7)])
    with pytest.raises(MapError, match="both start at"):
        _world(bank, _cfg(2, red_ground=1), [(4, 1), (4, 1), (4, 7)])
    flags = bank.flags[0].copy()
    flags[0] = (1, 2)
    with pytest.raises(MapError, match="blue flag at \\(row 1, col 2\\) stands on an obstacle"):
        build_world(cfg, SimConfig(), bank.obstacles[0], bank.territory[0], flags, np.array([(4, 1), (4, 7)]))
    with pytest.raises(ConfigError, match="the map is 9x9 but map.height x map.width = 7x7"):
        build_world(_tiny_cfg(10), SimConfig(), bank.obstacles[0], bank.territory[0], bank.flags[0],
                    np.array([(4, 1), (4, 7)]))


# --------------------------------------------------------------------------------------------- controllers


def _drive(w, ground=None, quad=None, until=None, seconds=10.0):
    sim = w.sim
    pg, pp, pa = (sim.period_steps(r) for r in (sim.ground_rate_hz, sim.uav_position_rate_hz, sim.uav_rate_hz))
    n = 0
    end = w.time + seconds
    while w.time < end:
        if ground is not None and n % pg == 0:
            ground.update()
        if quad is not None and n % pp == 0:
            quad.update_position()
        if quad is not None and n % pa == 0:
            quad.update_attitude()
        if until is not None and until():
            return True
        w.step(1)
        n += 1
    return False


def _wp(w, name, seq, r, c, z=0.0):
    x, y = w.cell_center(r, c)
    return Waypoint(name, seq, float(x), float(y), z, (r, c), w.time)


@pytest.mark.parametrize("drive", ["differential", "skid"])
def test_ground_robot_reaches_a_sequence_of_waypoints(bank, drive):
    w = _world(bank, _cfg(1), [(4, 1), (4, 7)], SimConfig(ground_drive=drive))
    g = GroundController(w)
    route = [(4, 2), (3, 2), (3, 3), (5, 3), (5, 1)]  # straight, left turn, right turn, two cells back, a U-turn
    tol = w.sim.waypoint_tolerance * w.sim.cell_size
    for seq, cell in enumerate(route):
        assert g.command(_wp(w, "blue_g0", seq, *cell)).accepted
        t0 = w.time
        assert _drive(w, ground=g, until=lambda: bool(g.reached[0]), seconds=6.0), f"did not reach {cell}"
        assert w.time - t0 < 6.0
        assert np.hypot(*(w.positions()[0, :2] - np.array(w.cell_center(*cell)))) < tol
    st = g.statuses()[0]
    assert st.reached and not st.stalled and st.seq == len(route) - 1
    assert 7.0 * 0.95 < st.odometry < 7.0 * 1.5  # the encoders saw the 7 m driven (and some wheel slip)
    # once there it stays there
    _drive(w, ground=g, seconds=1.0)
    assert np.hypot(*(w.positions()[0, :2] - np.array(w.cell_center(5, 1)))) < tol


def test_uav_takes_off_holds_altitude_and_reaches_waypoints(bank):
    cfg = _cfg(1, n_air=1)
    w = _world(bank, cfg, [(4, 1), (7, 1), (4, 7), (1, 7)])
    q = QuadController(w)
    _drive(w, quad=q, seconds=0.5)
    assert w.positions()[1, 2] < 0.1  # no waypoint: it stays on the ground
    alt = w.sim.uav_altitude
    assert q.command(_wp(w, "blue_a0", 1, 7, 1, alt)).accepted
    assert _drive(w, quad=q, until=lambda: bool(q.reached[0]), seconds=5.0), "no take-off"
    heights = []
    for _ in range(20):
        _drive(w, quad=q, seconds=0.1)
        heights.append(w.positions()[1, 2])
    assert max(abs(h - alt) for h in heights) < 0.1
    for seq, cell in enumerate([(7, 4), (1, 4), (1, 1)], start=2):  # over the obstacles at (6..7, 6) and more
        assert q.command(_wp(w, "blue_a0", seq, *cell, alt)).accepted
        assert _drive(w, quad=q, until=lambda: bool(q.reached[0]), seconds=6.0), f"did not reach {cell}"
        p = w.positions()[1]
        assert np.hypot(*(p[:2] - np.array(w.cell_center(*cell)))) < 0.12 and abs(p[2] - alt) < 0.15
    _drive(w, quad=q, seconds=1.5)
    quat = w.quaternions()[1]
    assert math.degrees(2 * math.asin(min(1.0, np.linalg.norm(quat[1:3])))) < 3  # level when hovering
    assert np.linalg.norm(w.velocities()[1]) < 0.1


def test_controllers_reject_unreachable_waypoints(bank):
    w = _world(bank, _cfg(1, n_air=1), [(4, 1), (7, 1), (4, 7), (1, 7)])
    g, q = GroundController(w), QuadController(w)
    a = g.command(Waypoint("blue_g0", 1, 100.0, 3.0, 0.0, (0, 0), 0.0))
    assert not a.accepted and "off the field (x in 0..9, y in 0..9 m)" in a.reason
    x, y = w.cell_center(1, 2)
    a = g.command(Waypoint("blue_g0", 2, float(x), float(y), 0.0, (1, 2), 0.0))
    assert not a.accepted and "inside the obstacle at (row 1, col 2)" in a.reason
    assert q.command(Waypoint("blue_a0", 3, float(x), float(y), 2.0, (1, 2), 0.0)).accepted  # UAVs fly over it
    a = q.command(Waypoint("blue_a0", 4, float(x), float(y), 0.0, (1, 2), 0.0))
    assert not a.accepted and "height" in a.reason
    a = g.command(Waypoint("blue_g7", 5, 1.0, 1.0, 0.0, (0, 0), 0.0))
    assert not a.accepted and "no ground robot named 'blue_g7'" in a.reason


# --------------------------------------------------------------------------------------------- emulator


def _fixes(grid: FieldGrid, names, cells, rng, jitter: float):
    x, y = grid.cell_center(cells[:, 0], cells[:, 1])
    x = x + rng.uniform(-jitter, jitter, x.shape) * grid.cell_size
    y = y + rng.uniform(-jitter, jitter, y.shape) * grid.cell_size
    lat, lon = grid.geodesy.to_latlon(x, y)
    return [GpsFix(n, 0.0, float(a), float(b), 0.0) for n, a, b in zip(names, lat, lon, strict=True)]


def test_emulator_localisation_and_combat_equal_the_2d_engine(bank):
    cfg = _cfg(3, red_ground=3, territory_bias=2.0)
    eng = Engine(cfg, bank)
    sim = SimConfig(interaction="decision")
    grid = FieldGrid(sim, 9, 9)
    names = [f"u{k}" for k in range(6)]
    rng = np.random.default_rng(0)
    deaths = 0
    for seed in range(12):
        s2 = eng.new_state(1, seeds=seed)
        # crowd the units around the middle so that they fight
        s2.pos[0] = [(3, 3), (4, 3), (5, 4), (3, 5), (4, 5), (5, 5)]
        em = CTFEmulator(eng, s2, grid, names, sim)
        for _ in range(4):
            if s2.done[0]:
                break
            acts = rng.integers(0, 5, (1, 6)).astype(np.int8)
            res2 = eng.step(s2, acts)
            em.update(_fixes(grid, names, s2.pos[0], rng, jitter=0.3))  # within 0.2 of the centre: localised
            res3, _ = em.end_decision()
            assert np.array_equal(em.state.pos, s2.pos)
            assert np.array_equal(res3.died, res2.died) and np.array_equal(em.state.alive, s2.alive)
            assert np.array_equal(res3.captured_by, res2.captured_by)
            assert np.allclose(res3.team_reward, res2.team_reward)
            assert (em.state.winner[0], em.state.reason[0], em.state.t[0]) == (s2.winner[0], s2.reason[0], s2.t[0])
            deaths += int(res2.died.sum())
    assert deaths >= 5  # the comparison covered real combat


def test_emulator_localisation_hysteresis_and_occupancy(bank):
    cfg = _cfg(2, red_ground=1)
    eng = Engine(cfg, bank)
    sim = SimConfig(localisation_margin=0.1)
    grid = FieldGrid(sim, 9, 9)
    s = state_from_positions(cfg, bank.obstacles[0], bank.territory[0], bank.flags[0],
                             np.array([(4, 1), (4, 2), (4, 7)]))
    em = CTFEmulator(eng, s, grid, ["a", "b", "c"], sim)

    def fix(name, x, y):
        lat, lon = grid.geodesy.to_latlon(x, y)
        return GpsFix(name, 0.0, float(lat), float(lon), 0.0)

    x1, y1 = grid.cell_center(4, 1)
    em.localise([fix("a", x1 + 0.55, y1)])  # just across the edge into (4, 2): too shallow, and (4, 2) is held
    assert tuple(em.cells[0]) == (4, 1)
    em.localise([fix("a", x1 + 1.0, y1)])  # the centre of (4, 2), still held by b
    assert tuple(em.cells[0]) == (4, 1)
    ev = em.localise([fix("a", x1 + 1.0, y1), fix("b", x1 + 2.0, y1)])  # b leaves first in the same update
    assert [tuple(c) for c in em.cells[:2]] == [(4, 2), (4, 3)] and len(ev) == 2
    ox, oy = grid.cell_center(1, 2)
    em.localise([fix("b", ox, oy)])  # an obstacle cell is never entered by a ground unit
    assert tuple(em.cells[1]) == (4, 3)
    with pytest.raises(ValueError, match="unknown robot 'zz'"):
        em.localise([fix("zz", ox, oy)])


# --------------------------------------------------------------------------------------------- planner


def test_planner_resolves_moves_with_the_engine_rules(bank):
    cfg = _cfg(2, red_ground=1)
    eng = Engine(cfg, bank)
    s = state_from_positions(cfg, bank.obstacles[0], bank.territory[0], bank.flags[0],
                             np.array([(3, 3), (5, 3), (4, 7)]))
    # both blue units claim (4, 3): with move_conflict "stay" both stay; red steps left
    t = resolve_moves(eng, s, np.array([[3, 1, 4]], np.int8))
    assert t.tolist() == [[3, 3], [5, 3], [4, 6]]
    assert s.pos[0].tolist() == [[3, 3], [5, 3], [4, 7]]  # the state is untouched
    t = resolve_moves(eng, s, np.array([[1, 0, 4]], np.int8))
    assert t.tolist() == [[2, 3], [5, 3], [4, 6]]
    with pytest.raises(ValueError, match="unknown policy 'nope'"):
        mount_policy("nope", cfg, 0)
    with pytest.raises(ValueError, match=r"has no seed\(\) method"):
        mount_policy(object(), cfg, 0)


def test_planner_flags_a_stuck_robot_and_moves_on(bank):
    cfg = _cfg(1).replace(max_steps=3)
    s = state_from_positions(cfg, bank.obstacles[0], bank.territory[0], bank.flags[0], np.array([(4, 1), (4, 7)]))
    sim = SimConfig(stall_time=1.0, decision_timeout=4.0)
    m = Sim3DMatch(cfg, "astar", "stay", seed=0, sim=sim, engine=Engine(cfg, bank), state=s)
    wheels = m.world.wheel_act[0]
    m.world.model.actuator_ctrlrange[wheels] = 0.0  # blue's motors are dead: it can never move
    out = m.run()
    assert out.decisions == 3 and out.reason == "time limit" and out.winner == 2
    kinds = {f.kind for f in m.faults if f.robot == "blue_g0"}
    assert kinds == {"stalled"}
    assert out.sim_time < 3 * 4.0  # a stalled robot ends the wait before the timeout


# --------------------------------------------------------------------------------------------- matches


def test_dead_robots_stop_and_are_disabled(bank):
    cfg = _cfg(1, territory_bias=1.0).replace(max_steps=6)
    # a lone blue intruder beside a red defender in red territory: F = 0, so it dies at the first interaction
    s = state_from_positions(cfg, bank.obstacles[0], bank.territory[0], bank.flags[0], np.array([(3, 6), (3, 7)]))
    m = Sim3DMatch(cfg, "astar", "stay", seed=1, engine=Engine(cfg, bank), state=s)
    m.start()
    m.advance()
    assert not m.emulator.alive[0]
    kill = [e for e in m.events if e.kind == "kill"]
    assert kill and kill[0].robot == "blue_g0" and "red_g0" in kill[0].detail
    w = m.world
    assert not w.enabled[0] and not m.ground.enabled[0]
    assert np.all(w.data.ctrl[w.wheel_act[0]] == 0.0)
    assert not m.ground.command(_wp(w, "blue_g0", 99, 3, 5)).accepted
    p0 = w.positions()[0].copy()
    _drive(w, ground=m.ground, seconds=1.5)
    assert np.linalg.norm(w.positions()[0] - p0) < 0.02
    assert np.linalg.norm(w.velocities()[0]) < 0.02
    assert m.emulator.done and m.emulator.state.winner[0] == 1 and m.emulator.state.reason[0] == 2  # elimination


def test_full_match_completes_with_video(tmp_path):
    cfg = _tiny_cfg(8)
    vid = MatchVideo(tmp_path / "m.gif", width=64, height=64, fps=10, speed=10.0)
    out, m = run_match(cfg, "astar", "patrol", seed=3, videos=[vid])
    assert out.winner in (0, 1, 2) and out.reason in ("capture", "elimination", "time limit")
    assert 1 <= out.decisions <= 8 and out.sim_time > 1.0 and out.real_time_factor > 0
    assert (tmp_path / "m.gif").stat().st_size > 1000 and vid.frames >= 3
    import imageio.v3 as iio

    frames = iio.imread(tmp_path / "m.gif", index=None)
    assert frames.shape[1:3] == (64, 64) and frames.shape[0] >= 3
    assert len({f.tobytes() for f in frames}) > 1  # the robots move
    assert out.events[-1].kind == "end"
    # deterministic: the same seed gives the same match
    out2, _ = run_match(cfg, "astar", "patrol", seed=3)
    assert (out2.winner, out2.reason, out2.decisions, out2.sim_time) == (out.winner, out.reason, out.decisions,
                                                                          out.sim_time)
    assert [(e.kind, e.robot, e.cell) for e in out2.events] == [(e.kind, e.robot, e.cell) for e in out.events]


def test_match_with_uavs_writes_an_mp4_from_a_uav_camera(tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="imageio-ffmpeg is not installed")
    cfg = _tiny_cfg(3)
    cfg = cfg.replace(blue=TeamConfig(n_ground=1, n_air=1), red=TeamConfig(n_ground=1, n_air=1))
    vids = [MatchVideo(tmp_path / "top.mp4", width=64, height=64, fps=10, speed=10.0),
            MatchVideo(tmp_path / "uav.mp4", camera="blue_a0_cam", width=48, height=48, fps=10, speed=10.0,
                       hud=False)]
    out, m = run_match(cfg, "astar", "roomba", seed=5, videos=vids)
    assert out.decisions == 3 or out.reason != "time limit"
    assert (tmp_path / "top.mp4").stat().st_size > 500 and (tmp_path / "uav.mp4").stat().st_size > 500
    assert m.world.positions()[m.world.air, 2].min() > 1.5  # both UAVs took off and fly at altitude
    with pytest.raises(ValueError, match="even width and height"):
        MatchVideo(tmp_path / "x.mp4", width=63)
    with pytest.raises(ValueError, match="camera 'nope' is not in the world"):
        from hrlctf.sim3d.render import Camera

        Camera(m.world, "nope")


def test_rendering_works_headless(bank):
    from hrlctf.sim3d.render import Camera, check_rendering

    assert check_rendering() in ("egl", "osmesa", "glfw")
    w = _world(bank, _cfg(1, n_air=1), [(4, 1), (7, 1), (4, 7), (1, 7)])
    cam = Camera(w, "overhead", 72, 72)
    img = cam.render()
    cam.close()
    assert img.shape == (72, 72, 3) and img.dtype == np.uint8
    assert img.std() > 10  # territories, obstacles and robots, not a blank frame
    # blue territory on the left, red on the right (north up, as the 2D map)
    left, right = img[30:40, 5:15].mean((0, 1)), img[30:40, 57:67].mean((0, 1))
    assert left[2] > left[0] and right[0] > right[2]


def test_messages_round_trip():
    msgs = [GpsFix("a", 1.0, 40.1, -88.2, 0.1), Ack("a", 3, False, "off the field"),
            messages.GameEvent(2.0, "kill", "a", (1, 2), "by b"),
            messages.Outcome(0, "capture", 5, 10.0, 1.0, (1, 0), (1, 1), 0,
                             (messages.GameEvent(2.0, "end", "", (-1, -1), "x"),))]
    for msg in msgs:
        d = messages.to_dict(msg)
        assert messages.from_dict(d) == msg
    with pytest.raises(ValueError, match="message type 'Nope' is not allowed"):
        messages.from_dict({"type": "Nope"})
    with pytest.raises(ValueError, match="Ack has no field 'colour'"):
        messages.from_dict({"type": "Ack", "colour": 1})


def test_planner_needs_two_policies(bank):
    cfg = _cfg(1)
    eng = Engine(cfg, bank)
    with pytest.raises(ValueError, match="needs 2 policies"):
        Planner(eng, ["astar"], FieldGrid(SimConfig(), 9, 9), ["a", "b"])


def test_noisy_gps_is_filtered_and_localisation_does_not_flicker():
    cfg = _tiny_cfg(10)
    sim = SimConfig(gps_noise=0.1)
    out, m = run_match(cfg, "astar", "patrol", seed=3, sim=sim)
    assert out.faults == 0
    for name in m.world.names:
        moves = [e for e in out.events if e.kind == "cell" and e.robot == name]
        assert len(moves) <= out.decisions  # speed 1: at most one new cell per decision, no flicker
    # the controllers' estimate is much closer to the truth than a raw fix
    est = m.ground._est
    truth = m.world.positions()[m.world.ground]
    assert est is not None and np.abs(est[:, :2] - truth[:, :2]).max() < 0.12


def test_a_missing_gl_backend_says_what_to_install(monkeypatch):
    from hrlctf.sim3d import render

    monkeypatch.setattr(render, "_checked", {})
    monkeypatch.setenv("MUJOCO_GL", "vulkan")
    with pytest.raises(render.RenderError, match="MUJOCO_GL = 'vulkan' is not allowed; expected egl or osmesa"):
        render.check_rendering()
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(render, "_PROBE", "raise ImportError('libOSMesa.so.8: cannot open shared object file')")
    with pytest.raises(render.RenderError, match=r"MUJOCO_GL=osmesa \(ImportError: libOSMesa.*apt-get install -y "
                                                 r"libosmesa6"):
        render.check_rendering(timeout=30)
    monkeypatch.setattr(render, "_PROBE", "import time; time.sleep(30)")
    with pytest.raises(render.RenderError, match="did not answer within 1 s"):
        render.check_rendering(timeout=1)


def test_a_match_can_never_run_forever(bank):
    cfg = _cfg(1).replace(max_steps=50)
    m = Sim3DMatch(cfg, "stay", "stay", seed=0, engine=Engine(cfg, bank))
    m.max_sim_time = 3.0  # the guard (normally max_steps * decision_timeout + 60 s)
    with pytest.raises(RuntimeError, match="without ending; this is a bug"):
        m.run()


def test_a_team_of_uavs_only_flies(bank):
    cfg = GameConfig(map=MapConfig(height=9, width=9, bank_size=1), blue=TeamConfig(n_ground=0, n_air=2),
                     red=TeamConfig(n_ground=1))
    w = _world(bank, cfg, [(4, 1), (3, 1), (4, 7)])
    assert w.names == ["blue_a0", "blue_a1", "red_g0"] and w.wheel_speeds().shape == (1, 2)
    q = QuadController(w)
    for seq, k in enumerate(w.air):
        r, c = (4, 3) if seq == 0 else (3, 3)
        assert q.command(_wp(w, w.names[k], seq, r, c, 2.0)).accepted
    assert _drive(w, quad=q, until=lambda: bool(q.reached.all()), seconds=6.0)


def test_corrupted_waypoints_are_detected_and_sent_again():
    """Bit errors on the radio (sim.links.corrupt): an acknowledgement whose echo differs from the waypoint sent
    is a ``corrupt`` fault, and the waypoint goes again under a new number; none is executed twice."""
    from hrlctf.nodes.links import LinkConfig

    cfg = _tiny_cfg(6)
    m = Sim3DMatch(cfg, "astar", "patrol", seed=3, sim=SimConfig(links=LinkConfig(corrupt=0.3, seed=1)))
    sent = []
    m.bus.tap(lambda topic, msg: sent.append((msg.robot, msg.seq)) if topic.endswith("/waypoint") else None)
    out = m.run()
    assert out.decisions >= 1 and m.link_model.counts["corrupted"] > 0
    corrupt = [f for f in m.faults if f.kind == "corrupt"]
    assert corrupt
    for f in corrupt:  # each one was followed by a waypoint to that robot under a newer number
        acked = int(f.detail.split("#")[1].split()[0])
        assert any(r == f.robot and seq > acked for r, seq in sent), (f, sent)
    executed = [e for n in m.nodes if hasattr(n, "executed") for e in n.executed]
    assert len(executed) == len(set(executed))


def test_a_waypoint_corrupted_every_time_is_given_up_after_three_new_numbers():
    m = Sim3DMatch(_tiny_cfg(6), "astar", "patrol", seed=3)
    p = m.planner
    wp = p.decide(m.emulator.state, 0.0)[0]
    first = wp
    for i in range(4):  # every answer echoes another number
        out = p.on_ack(Ack(wp.robot, wp.seq + 1, True, "", wp.x, wp.y, wp.z), 0.1 * (i + 1))
        if i < 3:
            assert len(out) == 1 and out[0].seq > wp.seq and (out[0].x, out[0].y, out[0].cell) == \
                (first.x, first.y, first.cell)
            wp = out[0]
        else:
            assert out == []
    kinds = [f.kind for f in p.faults if f.robot == first.robot]
    assert kinds.count("corrupt") == 4 and kinds.count("rejected") == 1  # 1 + 3 new numbers, then given up
    assert p.acks[first.robot].accepted is False and "corrupted 4 times" in p.acks[first.robot].reason
