"""The emulator as a node (thesis Figure 3.15): the referee of the 3D match on the bus.

:class:`EmulatorNode` wraps :class:`~hrlctf.sim3d.emulator.CTFEmulator`: it localises each tick's GPS fixes, runs
combat and capture, sends Disable to robots that die (again until their status confirms it), publishes the map
once and a snapshot after every change, and closes decisions on request.

With ``save_to`` it writes its referee state (the game state's arrays, the open decision's accumulated events,
the robots' GPS history, the events so far, the decision number, the decisions' results, the Disables and whether
each is confirmed) to that file after every change, whole or not at all (:func:`~hrlctf.atomic_file.atomic_file`;
``np.savez`` without pickles). A restarted emulator given ``resume=True`` reads it back, publishes the map, the
snapshot, the last decision's result (and the outcome, if the game is over) again, and goes on from there.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic_file import atomic_file
from ..game.state import StepResult
from ..nodes.bus import Bus
from ..nodes.node import BadMessage, Clock, Node
from ..nodes.topics import GAME, robot_topic
from . import wire
from .emulator import CTFEmulator
from .messages import Disable

__all__ = ["EmulatorNode"]


class EmulatorNode(Node):
    """The game (:class:`CTFEmulator`): localises each tick's GPS fixes, runs combat and capture, sends Disable to
    robots that die, publishes the map once and a snapshot after every change, and closes decisions on request.
    ``on_result(result)`` is called with every closed decision's :class:`StepResult`. A Disable is confirmed by
    the robot's status (``enabled`` false) and sent again every ``sim.ack_timeout`` s until it is. ``save_to`` and
    ``resume``: the saved referee state (module docstring)."""

    def __init__(self, bus: Bus, clock: Clock, emulator: CTFEmulator, name: str = "emulator",
                 save_to: str | Path | None = None, resume: bool = False):
        super().__init__(name, bus, clock)
        self.save_to = Path(save_to) if save_to is not None else None
        self.emulator = emulator
        names = emulator.names
        self._map = self.publisher(GAME["/ctf/map"])
        self._state = self.publisher(GAME["/ctf/state"])
        self._events = self.publisher(GAME["/ctf/events"])
        self._result = self.publisher(GAME["/ctf/decision/result"])
        self._outcome = self.publisher(GAME["/ctf/outcome"])
        self._disable = {n: self.publisher(robot_topic(n, "disable")) for n in names}
        self._index = {n: k for k, n in enumerate(names)}
        self._fixes: list[Any] = [None] * len(names)
        self._pending = 0
        self.decision = 0
        self.results: list[StepResult] = []
        for n in names:
            self.subscribe(robot_topic(n, "gps/fix"), self._fix)
        self.subscribe(GAME["/ctf/decision/close"], self._close)
        #: robot -> (Disable message, when last sent): sent again every ``sim.ack_timeout`` s until a status
        #: says the robot is disabled
        self.unconfirmed: dict[str, tuple[Any, float]] = {}
        #: robot -> (first sent, confirmed) times of each Disable
        self.disabled: dict[str, tuple[float, float | None]] = {}
        for n in names:
            self.subscribe(robot_topic(n, "status"), self._on_status)
        self.faults = 0
        self.subscribe(GAME["/ctf/faults"], self._count_fault)
        self._t0 = time.perf_counter()
        self._result_at = (0, 0.0)  # the last result's step counter and time, to publish it again
        #: robot -> the Disable it was sent (to send it again)
        self._sent: dict[str, Disable] = {}
        self._live = not resume  # resumed, it takes no fix nor close before its process has rejoined the match
        if resume:  # what it published before, once the restarted process has the clock (its start hook)
            if self.save_to is None or not self.save_to.exists():
                raise FileNotFoundError(f"{name}: no saved referee state to resume from ({self.save_to})")
            self.load(self.save_to)
            #: the digest (:func:`~hrlctf.sim3d.wire.snapshot_digest`) of the state it resumed from
            self.resumed = wire.snapshot_digest(wire.snapshot(emulator.state, self.decision, 0.0))
            self.start_hooks.append((0, self._announce))
        else:
            self._announce()

    def _announce(self) -> None:
        """Publish the map and the snapshot (and, resumed, the last result and outcome); save the state."""
        self._live = True
        em = self.emulator
        self._map.publish(wire.field_map(em.state, em.grid, em.names, self.clock.time))
        self._snapshot()
        if self.results:
            self._publish_result()
        self._save()

    # ------------------------------------------------------------------ the saved referee state
    def _save(self) -> None:
        if self.save_to is None:
            return
        arrays, meta = self.emulator.state_dict()
        u = self.emulator.state.layout.n_units
        for f in dataclasses.fields(StepResult):
            rows = [getattr(r, f.name)[0] for r in self.results]
            empty = getattr(StepResult.empty(1, u), f.name)
            arrays[f"results.{f.name}"] = np.stack(rows) if rows else empty[:0]
        meta["node"] = {"decision": self.decision, "faults": self.faults, "elapsed": time.perf_counter() - self._t0,
                        "result_at": list(self._result_at),
                        "sent": {r: [d.t, d.reason] for r, d in self._sent.items()},
                        "unconfirmed": {r: last for r, (_, last) in self.unconfirmed.items()},
                        "disabled": {r: list(v) for r, v in self.disabled.items()}}
        buf = io.BytesIO()
        np.savez(buf, **arrays, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8))
        with atomic_file(self.save_to) as f:
            f.write(buf.getvalue())

    @staticmethod
    def saved_summary(path: str | Path) -> dict[str, Any] | None:
        """What a saved referee state says of the match (``decisions`` closed, ``kills`` by team, simulated
        ``time`` of its last fix, ``events``); None when there is no readable file."""
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(z["meta"].tobytes())
            return {"decisions": int(meta["node"]["decision"]), "kills": tuple(meta["kills"]),
                    "time": float(meta["time"]), "events": len(meta["events"])}
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile):
            return None

    def load(self, path: str | Path) -> None:
        """Read the referee state :meth:`_save` wrote (a ``ValueError`` naming the file and what does not fit)."""
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            meta = json.loads(arrays.pop("meta").tobytes())
            node = meta.pop("node")
            results = {k.split(".", 1)[1]: arrays.pop(k) for k in list(arrays) if k.startswith("results.")}
            self.emulator.load_state_dict(arrays, meta)
            n = int(node["decision"])
            self.results = [StepResult(**{f: v[i:i + 1].copy() for f, v in results.items()}) for i in range(n)]
            self.decision, self.faults = n, int(node["faults"])
            self._t0 = time.perf_counter() - float(node["elapsed"])
            self._result_at = (int(node["result_at"][0]), float(node["result_at"][1]))
            self._sent = {r: Disable(r, float(t), str(why)) for r, (t, why) in node["sent"].items()}
            self.unconfirmed = {r: (wire.disable_msg(self._sent[r]), float(last))
                                for r, last in node["unconfirmed"].items()}
            self.disabled = {r: (float(a), None if b is None else float(b)) for r, (a, b) in node["disabled"].items()}
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as e:
            raise ValueError(f"{path}: not a saved referee state of this match ({e})") from None

    def _count_fault(self, m: Any) -> None:
        self.faults += 1

    def _snapshot(self) -> None:
        self._state.publish(wire.snapshot(self.emulator.state, self.decision, self.clock.time))

    def _fix(self, m: Any) -> None:
        if not self._live:
            return
        k = self._index.get(m.header.frame_id)
        if k is None:
            raise BadMessage(f"a GPS fix of unknown robot {m.header.frame_id!r}")
        if not all(math.isfinite(v) for v in (m.latitude, m.longitude, m.altitude)):
            raise BadMessage(f"a GPS fix of {m.header.frame_id} at ({m.latitude}, {m.longitude}, {m.altitude}) is "
                             "not a finite point")
        if self._fixes[k] is not None and self._fixes[k].header.stamp != m.header.stamp:
            self._localise()  # a newer tick began before the last one was complete
        if self._fixes[k] is None:
            self._pending += 1
        self._fixes[k] = m
        if self._pending == len(self._fixes):
            self._localise()

    def _on_status(self, m: Any) -> None:
        if m.robot in self.unconfirmed and not m.enabled:
            del self.unconfirmed[m.robot]
            self.disabled[m.robot] = (self.disabled[m.robot][0], self.clock.time)
            self._save()

    def _resend_disables(self) -> None:
        t = self.clock.time
        for robot, (msg, last) in list(self.unconfirmed.items()):
            if t - last >= self.emulator.sim.ack_timeout - 1e-9:
                self.unconfirmed[robot] = (msg, t)
                self._disable[robot].publish(msg)

    def _localise(self) -> None:
        self._resend_disables()
        fixes = [wire.fix_of(m) for m in self._fixes if m is not None]
        self._fixes = [None] * len(self._fixes)
        self._pending = 0
        em = self.emulator
        was_done = em.done
        out = em.update(fixes)
        self._send(out)
        if em.done and not was_done:  # the game ended during the decision: close it now (it saves)
            self._snapshot()
            self.close()
        elif out:
            self._save()  # saved before the snapshot is seen: a restart resumes from what others saw
            self._snapshot()

    def _send(self, out: list) -> None:
        for m in out:
            if isinstance(m, Disable):
                msg = wire.disable_msg(m)
                self._sent[m.robot] = m
                self.unconfirmed[m.robot] = (msg, self.clock.time)
                self.disabled.setdefault(m.robot, (self.clock.time, None))
                self._disable[m.robot].publish(msg)
            else:
                self._events.publish(wire.event_msg(m))

    def _close(self, m: Any) -> None:
        if not self._live:
            return
        if m.decision == self.decision - 1:  # the one just closed, asked again: its result again (it may have been
            self._publish_result()          # lost with an emulator that died, or be on its way)
            return
        if m.decision != self.decision:
            raise BadMessage(f"DecisionClose for decision {m.decision}; decision {self.decision} is open")
        self.close()

    def close(self) -> None:
        """Close the open decision: one 2D step (:meth:`CTFEmulator.end_decision`), its Disables and events, the
        snapshot, then its :class:`DecisionResult`."""
        em = self.emulator
        res, out = em.end_decision()
        self._send(out)
        self.results.append(res)
        self.decision += 1
        self._result_at = (int(em.state.t[0]), self.clock.time)
        self._save()
        self._snapshot()
        self._publish_result()

    def _publish_result(self) -> None:
        """The last closed decision's result (and the outcome once the game is over)."""
        em = self.emulator
        self._result.publish(wire.result_msg(self.results[-1], self.decision - 1, *self._result_at))
        if em.done:
            out = em.outcome(self._result_at[1], time.perf_counter() - self._t0, self.faults)
            self._outcome.publish(wire.outcome_msg(out))
