"""A full 3D match in one process: world, controllers, emulator and planner on one clock, optionally filmed.

:class:`Sim3DMatch` wires the components of Figure 3.9 together; they exchange only the messages of
:mod:`hrlctf.sim3d.messages`. Each runs at its own rate, counted in physics steps of ``sim.physics_dt``:

==============  ==============================  ===========================================
component       rate                            does
==============  ==============================  ===========================================
GPS + emulator  ``sim.gps_rate_hz``             fixes -> localisation -> interaction, Disable
planner         ``sim.planner_rate_hz``         statuses -> decision due? -> waypoints, faults
rovers          ``sim.ground_rate_hz``          waypoint following (wheel speeds)
UAVs            ``sim.uav_position_rate_hz``,   position loop, attitude loop (rotor thrusts)
                ``sim.uav_rate_hz``
cameras         ``speed / fps`` sim seconds      a video frame
==============  ==============================  ===========================================

The match starts from the 2D game's own reset (``Engine.new_state(1, seeds=seed)``): the same map and
spawn cells as the 2D game with that seed. It ends when the emulator says the game is over (capture,
elimination, or ``max_steps`` decisions), or, as a guard that can never hang, after
``max_steps * sim.decision_timeout`` simulated seconds plus a minute.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..game.config import GameConfig
from ..game.engine import Engine
from ..game.maps import MapBank
from ..game.state import GameState, StepResult
from ..nodes.bus import InprocBus
from ..nodes.links import LinkModel
from ..nodes.node import Clock, Lockstep, Node, Timer
from .bodies import RemoteBodies
from .config import SimConfig
from .controllers import GroundController, QuadController
from .emulator import CTFEmulator
from .graph import PHASES, ControllerNode, EmulatorNode, PlannerNode, WorldNode
from .messages import Fault, GameEvent, Outcome
from .planner import Planner, mount_policy
from .world import World

__all__ = ["Sim3DMatch", "MatchVideo", "run_match", "policy_seeds"]


def policy_seeds(seed: int) -> tuple[int, int]:
    """Independent seeds of the blue and red policies of the match with game seed ``seed``."""
    out = []
    for team in range(2):
        s = np.random.SeedSequence([int(seed), 1 + team]).generate_state(1, np.uint64)[0] >> np.uint64(2)
        out.append(int(s))
    return out[0], out[1]


@dataclass
class MatchVideo:
    """A video to film: ``camera`` (``overhead``, ``oblique`` or a UAV's ``<name>_cam``) into ``path``.

    ``speed`` simulated seconds per second of video, ``fps`` frames per second, ``width x height`` pixels.
    """

    path: str | Path
    camera: str = "overhead"
    width: int = 480
    height: int = 480
    fps: float = 20.0
    speed: float = 4.0
    hud: bool = True
    frames: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.speed, (int, float)) or not 0.05 <= self.speed <= 1000:
            raise ValueError(f"video speed = {self.speed!r} is not allowed; expected simulated seconds per video "
                             "second in 0.05..1000")
        if Path(self.path).suffix.lower() == ".mp4" and (self.width % 2 or self.height % 2):
            raise ValueError(f"an .mp4 needs an even width and height; got {self.width}x{self.height}")


class Sim3DMatch:
    """One 3D match of ``blue`` against ``red`` (policy specs for :func:`~hrlctf.sim3d.planner.mount_policy`).

    The game starts from ``engine.new_state(1, seeds=seed)`` (the 2D game's reset with that seed) unless
    ``state`` (one game, e.g. from :func:`hrlctf.game.engine.state_from_positions`) is given. The policies are
    seeded with ``seeds`` (blue, red), by default :func:`policy_seeds` of the game seed. With ``record``, every
    message of the graph goes to that MCAP file (:class:`~hrlctf.nodes.record.McapRecorder`), complete when
    :meth:`run` (or :meth:`close`) returns. With ``remote`` the controllers read their robots' sensors and drive
    them over topics (:mod:`hrlctf.sim3d.bodies`), as they do from a process of their own; the match is the same.
    """

    def __init__(self, cfg: GameConfig, blue: Any, red: Any, seed: int = 0, sim: SimConfig | None = None,
                 pool: MapBank | None = None, engine: Engine | None = None, offscreen: tuple[int, int] = (1280, 1280),
                 state: GameState | None = None, seeds: tuple[int, int] | None = None,
                 record: str | Path | None = None, remote: bool = False):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**62:
            raise ValueError(f"seed = {seed!r} is not allowed; expected an integer in 0..2**62-1")
        self.cfg = cfg
        self.sim = sim if sim is not None else SimConfig()
        self.seed = int(seed)
        self.engine = engine if engine is not None else Engine(cfg, pool, parallel=False)
        if state is None:
            state = self.engine.new_state(1, seeds=self.seed)
        elif state.n_games != 1 or state.shape != (cfg.map.height, cfg.map.width):
            raise ValueError(f"state must hold one {cfg.map.height}x{cfg.map.width} game; got {state.n_games} "
                             f"games of {state.shape[0]}x{state.shape[1]}")
        self.initial_state = state.copy()
        self.world = World(cfg, self.sim, state.obstacles[0], state.territory[0], state.flags[0], state.pos[0],
                           seed=self.seed, offscreen=offscreen)
        w = self.world
        self.emulator = CTFEmulator(self.engine, state, w.grid, w.names, self.sim)
        self.clock = Clock(self.sim.physics_dt)
        self.remote = bool(remote)
        if self.remote:  # the controllers drive the robots over topics, as from a process of their own
            spawn = World(cfg, self.sim, state.obstacles[0], state.territory[0], state.flags[0], state.pos[0],
                          seed=self.seed, offscreen=(64, 64))
            self.ground = GroundController(RemoteBodies(spawn, lambda: self.clock.time))
            self.quads = QuadController(RemoteBodies(spawn, lambda: self.clock.time))
        else:
            self.ground, self.quads = GroundController(w), QuadController(w)
        policies = [mount_policy(blue, cfg, 0), mount_policy(red, cfg, 1)]
        self.planner = Planner(self.engine, policies, w.grid, w.names, self.sim)
        # the node graph on the in-process bus (graph.py): the components talk only in messages
        #: the radio's model (None: a perfect link); its ``counts`` say what it did
        self.link_model = None if self.sim.links.perfect else LinkModel(self.sim.links, self.sim.physics_dt)
        self.bus = InprocBus(link=self.link_model, clock=self.clock)
        self.recorder = None
        if record is not None:  # every message from the first one (``nodes`` extra: mcap, cyclonedds)
            from ..nodes.record import McapRecorder

            self.recorder = McapRecorder(record)
            self.recorder.attach(self.bus)
        bus, clock = self.bus, self.clock
        self.world_node = WorldNode(bus, clock, w, serve=self.remote)
        self.nodes: list[Node] = [self.world_node]
        self.nodes += [ControllerNode(bus, clock, c, name) for c, name in
                       ((self.ground, "ground_controllers"), (self.quads, "uav_controllers")) if len(c)]
        self.emulator_node = EmulatorNode(bus, clock, self.emulator)
        self.planner_node = PlannerNode(bus, clock, self.planner,
                                        seeds if seeds is not None else policy_seeds(self.seed))
        self.nodes += [self.emulator_node, self.planner_node]
        bus.spin()  # the planner gets the map and the first snapshot and mounts the policies
        self.results: list[StepResult] = self.emulator_node.results
        self.on_decision: Callable[[Sim3DMatch], np.ndarray | None] | None = None
        self.lockstep = Lockstep(bus, clock, self.nodes, self.world_node.step)
        self._started = False
        self.max_sim_time = self.sim.max_sim_time(cfg.max_steps)

    @property
    def step_count(self) -> int:
        """Physics steps taken."""
        return self.clock.ticks

    # ---------------------------------------------------------------- messaging
    def decide(self, actions: np.ndarray | None = None) -> None:
        """Take the next decision now (the first one through :meth:`start`): the policies' actions, or ``actions``
        ((1, U) world frame), resolved into waypoints and sent to the controllers."""
        if not self._started:
            self.start(actions)
            return
        self.planner_node.decide(actions)
        self.bus.spin()

    # ---------------------------------------------------------------- running
    def start(self, actions: np.ndarray | None = None) -> None:
        """Take the first decision (``actions``: (1, U) world-frame actions instead of the policies')."""
        if not self._started:  # the nodes' start hooks by order, as a graph over DDS runs them
            self._started = True
            hooks = sorted((h for n in self.nodes for h in n.start_hooks), key=lambda h: h[0])
            for order in sorted({o for o, _ in hooks}):
                for o, hook in hooks:
                    if o != order:
                        continue
                    if hook == self.planner_node.first_decision:  # the first decision, with the caller's actions
                        self.planner_node.first_decision(actions)
                    else:
                        hook()
                self.bus.spin()

    def advance(self, until_decision: bool = True, frame_every: int = 0,
                on_frame: Callable[[], None] | None = None) -> bool:
        """Run the clock until the next decision is due (``until_decision``) or the game ends; returns True when
        the game is over. With ``frame_every`` > 0, ``on_frame`` is called every that many physics steps.

        When a decision is due it is closed in the emulator (its :class:`StepResult` is appended to
        :attr:`results`); with ``until_decision`` the caller takes the next one (:meth:`decide`, as :meth:`run`
        does), otherwise the planner does.
        """
        if not self._started:
            self.start()
        em = self.emulator
        closed = len(self.results)
        self.planner_node.autonomous = not until_decision
        extra = []
        if frame_every > 0 and on_frame is not None:
            extra.append(Timer(self.world_node, frame_every, PHASES["frame"], on_frame, "frame"))

        def stop() -> bool:
            return em.done or (until_decision and len(self.results) > closed)

        max_ticks = int(self.max_sim_time * 1e9) // self.clock.dt_ns
        try:
            self.lockstep.run(stop, max_ticks, extra)
        except RuntimeError as e:  # a guard: the emulator's step limit ends every game long before
            raise RuntimeError(f"the match ran {self.world.time:.0f} simulated seconds without ending; this is a "
                               f"bug ({e})") from None
        finally:
            self.planner_node.autonomous = False
        return em.done

    def run(self, videos: Sequence[MatchVideo] = (), progress: Callable[[Sim3DMatch], None] | None = None
            ) -> Outcome:
        """Play the match to its end, filming ``videos``; returns the :class:`Outcome`."""
        from .render import Camera, VideoWriter, check_rendering

        cams, writers = [], []
        t0 = time.perf_counter()
        try:
            if videos:
                check_rendering()
            for v in videos:
                cams.append(Camera(self.world, v.camera, v.width, v.height))
                writers.append(VideoWriter(v.path, v.fps))
            every = 0
            if videos:
                every = max(1, int(round(min(v.speed / v.fps for v in videos) / self.sim.physics_dt)))

            def frame() -> None:
                for v, c, wr in zip(videos, cams, writers, strict=True):
                    img = c.render()
                    if v.hud:
                        img = self._hud(img)
                    wr.append(img)
                    v.frames += 1

            if videos:
                frame()
            self.start()
            while not self.advance(until_decision=True, frame_every=every, on_frame=frame if videos else None):
                if progress is not None:
                    progress(self)
                self.decide()
            if videos:
                frame()
        except BaseException:
            if self.recorder is not None:
                self.recorder.abort()
            raise
        finally:
            for c in cams:
                c.close()
            for wr in writers:
                wr.close()
        out = self.outcome(time.perf_counter() - t0)
        self.close()
        return out

    def close(self) -> None:
        """Finish the recording, if there is one (:meth:`run` does this at the end of the match)."""
        if self.recorder is not None:
            self.recorder.close()

    def outcome(self, wall_time: float) -> Outcome:
        """The match's :class:`Outcome` (``wall_time``: seconds it took)."""
        return self.emulator.outcome(self.world.time, wall_time, len(self.planner.faults))

    @property
    def faults(self) -> list[Fault]:
        """The faults the planner flagged so far."""
        return self.planner.faults

    @property
    def events(self) -> list[GameEvent]:
        """The emulator's game events so far."""
        return self.emulator.events

    def _hud(self, img: np.ndarray) -> np.ndarray:
        from PIL import Image, ImageDraw

        em = self.emulator
        im = Image.fromarray(img)
        d = ImageDraw.Draw(im)
        alive = em.state.alive[0] & ~em.state.layout.is_air
        team = em.state.layout.team
        text = (f"t {self.world.time:6.1f} s  step {int(em.state.t[0])}/{self.cfg.max_steps}  "
                f"blue {int(alive[team == 0].sum())}  red {int(alive[team == 1].sum())}")
        if em.done:
            text += "  " + em.events[-1].detail if em.events else ""
        d.rectangle((0, 0, im.width, 14), fill=(0, 0, 0))
        d.text((4, 2), text, fill=(255, 255, 255))
        return np.asarray(im)


def run_match(cfg: GameConfig, blue: Any, red: Any, seed: int = 0, sim: SimConfig | None = None,
              videos: Sequence[MatchVideo] = (), pool: MapBank | None = None) -> tuple[Outcome, Sim3DMatch]:
    """Build and play one :class:`Sim3DMatch`; returns its outcome and the match (events, faults, results)."""
    size = max([1280] + [max(v.width, v.height) for v in videos])
    m = Sim3DMatch(cfg, blue, red, seed=seed, sim=sim, pool=pool, offscreen=(size, size))
    return m.run(videos), m
