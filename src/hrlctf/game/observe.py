"""Observations: channelised team frames, visibility, fog memory and egocentric crops.

A team frame is ``C x H x W`` uint8 in the team's *canonical orientation*: red's frame is rotated
180 degrees so that every team sees its own territory on the left, and a policy trained as blue can
play red (actions are rotated back by :func:`to_world_actions`). Channels (:data:`CHANNELS`):
obstacle, own territory, own ground units, own UAVs, enemy ground units, enemy UAVs, own flag,
enemy flag, visible; an optional ``self`` channel marks the observing agent, and an optional ``clock``
channel (always last) shows the episode's elapsed fraction ``t / max_steps`` (:func:`clock_plane`).

All functions take plain arrays (or a :class:`GameState`) and write into caller-given buffers, so
a state built from outside (e.g. robots localised onto the grid) can be observed too.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit, prange

from .jit import serial_and_parallel
from .state import GameState

if TYPE_CHECKING:
    from .config import GameConfig

__all__ = [
    "CHANNELS",
    "N_CHANNELS",
    "team_frames",
    "team_visibility",
    "update_unit_channels",
    "agent_crops",
    "self_frames",
    "clock_plane",
    "to_world_actions",
    "to_canonical_actions",
    "canonical_pos",
    "Observer",
]

CHANNELS = (
    "obstacle",
    "own_territory",
    "own_ground",
    "own_air",
    "enemy_ground",
    "enemy_air",
    "own_flag",
    "enemy_flag",
    "visible",
)
N_CHANNELS = len(CHANNELS)
OBST, TERR, OWN_G, OWN_A, EN_G, EN_A, OWN_F, EN_F, VIS = range(N_CHANNELS)

#: Action rotation for the 180-degree canonical view: stay, up<->down, right<->left.
_ROT = np.array([0, 3, 4, 1, 2], dtype=np.int8)


def to_world_actions(actions: np.ndarray, team: int) -> np.ndarray:
    """Map actions given in ``team``'s canonical frame to world-frame actions."""
    return actions if team == 0 else _ROT[actions]


def to_canonical_actions(actions: np.ndarray, team: int) -> np.ndarray:
    """Map world-frame actions to ``team``'s canonical frame (the rotation is its own inverse)."""
    return actions if team == 0 else _ROT[actions]


def canonical_pos(pos: np.ndarray, team: int, shape: tuple[int, int]) -> np.ndarray:
    """World (row, col) positions as seen in ``team``'s canonical frame."""
    if team == 0:
        return pos
    h, w = shape
    out = np.array(pos, copy=True)
    out[..., 0] = h - 1 - out[..., 0]
    out[..., 1] = w - 1 - out[..., 1]
    return out


@njit(cache=True, inline="always")
def _unit_channel(team_u, air_u, team):
    if team_u == team:
        return OWN_A if air_u else OWN_G
    return EN_A if air_u else EN_G


@njit(cache=True)
def _visibility_game(i, pos, alive, unit_team, vision, team, vis):
    h = vis.shape[1]
    w = vis.shape[2]
    for r in range(h):
        for c in range(w):
            vis[i, r, c] = 0
    for u in range(pos.shape[1]):
        if unit_team[u] != team or not alive[i, u]:
            continue
        rad = vision[i, u]
        ri = int(rad)
        r0 = pos[i, u, 0]
        c0 = pos[i, u, 1]
        for dr in range(-ri, ri + 1):
            r = r0 + dr
            if r < 0 or r >= h:
                continue
            for dc in range(-ri, ri + 1):
                c = c0 + dc
                if c < 0 or c >= w:
                    continue
                if dr * dr + dc * dc <= rad * rad:
                    vis[i, r, c] = 1


@njit(cache=True)
def _frame_game(i, obstacles, territory, flags, pos, alive, unit_team, is_air, vision, team, full, fog,
                vis, seen, out):
    h = obstacles.shape[1]
    w = obstacles.shape[2]
    if not full:
        _visibility_game(i, pos, alive, unit_team, vision, team, vis)
    flip = team == 1
    for r in range(h):
        for c in range(w):
            rr = h - 1 - r if flip else r
            cc = w - 1 - c if flip else c
            if full:
                v = 1
                s = 1
            else:
                v = vis[i, r, c]
                if fog:
                    if v:
                        seen[i, r, c] = 1
                    s = seen[i, r, c]
                else:
                    s = v
            out[i, OBST, rr, cc] = obstacles[i, r, c] if s else 0
            out[i, TERR, rr, cc] = 1 if (s and territory[i, r, c] == team) else 0
            out[i, OWN_G, rr, cc] = 0
            out[i, OWN_A, rr, cc] = 0
            out[i, EN_G, rr, cc] = 0
            out[i, EN_A, rr, cc] = 0
            out[i, OWN_F, rr, cc] = 0
            out[i, EN_F, rr, cc] = 0
            out[i, VIS, rr, cc] = v
    for t in range(2):
        r = flags[i, t, 0]
        c = flags[i, t, 1]
        if full or (seen[i, r, c] if fog else vis[i, r, c]):
            rr = h - 1 - r if flip else r
            cc = w - 1 - c if flip else c
            out[i, OWN_F if t == team else EN_F, rr, cc] = 1
    for u in range(pos.shape[1]):
        if not alive[i, u]:
            continue
        r = pos[i, u, 0]
        c = pos[i, u, 1]
        if full or vis[i, r, c]:
            rr = h - 1 - r if flip else r
            cc = w - 1 - c if flip else c
            out[i, _unit_channel(unit_team[u], is_air[u], team), rr, cc] = 1


def _frames(mask, obstacles, territory, flags, pos, alive, unit_team, is_air, vision, team, full, fog, vis, seen,
            out):
    for i in prange(pos.shape[0]):
        if mask[i]:
            _frame_game(i, obstacles, territory, flags, pos, alive, unit_team, is_air, vision, team, full, fog,
                        vis, seen, out)


_frames_kernel_serial, _frames_kernel = serial_and_parallel(_frames, name="frames")


@njit(cache=True)
def _update_units_serial(skip, prev_pos, prev_alive, pos, alive, unit_team, is_air, team, out):
    h = out.shape[2]
    w = out.shape[3]
    flip = team == 1
    for i in range(pos.shape[0]):
        if skip[i]:
            continue
        for u in range(pos.shape[1]):
            if prev_alive[i, u]:
                r = prev_pos[i, u, 0]
                c = prev_pos[i, u, 1]
                rr = h - 1 - r if flip else r
                cc = w - 1 - c if flip else c
                out[i, _unit_channel(unit_team[u], is_air[u], team), rr, cc] = 0
        for u in range(pos.shape[1]):
            if alive[i, u]:
                r = pos[i, u, 0]
                c = pos[i, u, 1]
                rr = h - 1 - r if flip else r
                cc = w - 1 - c if flip else c
                out[i, _unit_channel(unit_team[u], is_air[u], team), rr, cc] = 1


@njit(cache=True)
def _crops_kernel(frames, pos, alive, agents, team, out):
    n, c_in, h, w = frames.shape
    a_n = agents.shape[0]
    ch = out.shape[2]
    hh = out.shape[3]
    ww = out.shape[4]
    flip = team == 1
    for i in range(n):
        for a in range(a_n):
            u = agents[a]
            if not alive[i, u]:
                out[i, a] = 0
                continue
            r = pos[i, u, 0]
            c = pos[i, u, 1]
            ar = h - 1 - r if flip else r
            ac = w - 1 - c if flip else c
            # crop cell (y, x) shows frame cell (y - (h-1) + ar, x - (w-1) + ac)
            oy = ar - (h - 1)
            ox = ac - (w - 1)
            for k in range(ch):
                for y in range(hh):
                    fy = y + oy
                    for x in range(ww):
                        fx = x + ox
                        if fy < 0 or fy >= h or fx < 0 or fx >= w:
                            out[i, a, k, y, x] = 1 if k == OBST else 0
                        elif k < c_in:
                            out[i, a, k, y, x] = frames[i, k, fy, fx]
                        else:
                            out[i, a, k, y, x] = 1 if (fy == ar and fx == ac) else 0


@njit(cache=True)
def _visibility_kernel(pos, alive, unit_team, vision, team, vis):
    for i in range(pos.shape[0]):
        _visibility_game(i, pos, alive, unit_team, vision, team, vis)


def team_visibility(state: GameState, team: int, full: bool, out: np.ndarray | None = None) -> np.ndarray:
    """(N, H, W) uint8 mask of the world cells ``team`` sees now (all ones under full observability)."""
    n = state.n_games
    h, w = state.shape
    if out is None:
        out = np.empty((n, h, w), np.uint8)
    if full:
        out[:] = 1
    else:
        _visibility_kernel(state.pos, state.alive, state.layout.team, state.vision, team, out)
    return out


def team_frames(state: GameState, team: int, full: bool, out: np.ndarray, fog_memory: bool = False,
                seen: np.ndarray | None = None, mask: np.ndarray | None = None,
                parallel: bool = False) -> np.ndarray:
    """Write ``team``'s canonical frames (N, C, H, W) uint8 for the games in ``mask`` into ``out``.

    Under partial observability (``full=False``) a team sees the union of its alive units' vision
    discs; with ``fog_memory`` the static map of cells in ``seen`` (updated here; clear it at reset)
    stays visible.
    """
    n = state.n_games
    h, w = state.shape
    if mask is None:
        mask = np.ones(n, np.bool_)
    vis = np.empty((n, h, w), np.uint8) if not full else np.empty((1, 1, 1), np.uint8)
    if seen is None:
        seen = np.zeros((1, 1, 1), np.uint8)
        fog_memory = False
    fn = _frames_kernel if parallel else _frames_kernel_serial
    fn(mask, state.obstacles, state.territory, state.flags, state.pos, state.alive, state.layout.team,
       state.layout.is_air, state.vision, team, full, fog_memory, vis, seen, out)
    return out


def update_unit_channels(prev_pos: np.ndarray, prev_alive: np.ndarray, state: GameState, team: int,
                         out: np.ndarray, skip: np.ndarray) -> None:
    """Fast path under full observability: move the unit marks of ``out`` from the previous to the
    current positions (games in ``skip`` are left alone: rebuild them with :func:`team_frames`)."""
    _update_units_serial(skip, prev_pos, prev_alive, state.pos, state.alive, state.layout.team,
                         state.layout.is_air, team, out)


def agent_crops(frames: np.ndarray, state: GameState, team: int, out: np.ndarray,
                self_channel: bool = False) -> np.ndarray:
    """Egocentric crops (N, A, C', 2H-1, 2W-1) of ``team``'s agents, centred on each agent.

    Off-map cells read as obstacle; a dead agent's crop is all zeros. With ``self_channel`` the last
    channel marks the agent's own cell (the centre).
    """
    agents = state.layout.team_units(team).astype(np.int64)
    _crops_kernel(frames, state.pos, state.alive, agents, team, out)
    return out


def self_frames(frames: np.ndarray, state: GameState, team: int, out: np.ndarray) -> np.ndarray:
    """Per-agent team frames (N, A, C+1, H, W): the team frame plus a channel marking the agent."""
    agents = state.layout.team_units(team)
    h, w = state.shape
    out[:, :, : frames.shape[1]] = frames[:, None]
    out[:, :, frames.shape[1]] = 0
    cp = canonical_pos(state.pos[:, agents], team, (h, w))
    ii, aa = np.nonzero(state.alive[:, agents])
    out[ii, aa, frames.shape[1], cp[ii, aa, 0], cp[ii, aa, 1]] = 1
    return out


def clock_plane(t: np.ndarray, max_steps: int, out: np.ndarray) -> np.ndarray:
    """Write the clock channel of games at steps ``t`` (N,) into ``out`` (N, ..., H, W) (any axes between the
    batch axis and the plane, e.g. agents): the first ``round(t / max_steps * H * W)`` cells of the plane in
    row-major order are 1, the rest 0 -- a thermometer code of the elapsed fraction of the episode, in {0, 1}
    like every other channel, that a convolutional encoder reads at a resolution of one cell
    (``max_steps / (H * W)`` steps).

    It makes the policy time-aware (Pardo et al. 2018, "Time limits in reinforcement learning"): with a step
    limit the return depends on the remaining time, which no frame shows otherwise.
    """
    if max_steps < 1:
        raise ValueError(f"max_steps = {max_steps!r} is not allowed; expected an integer >= 1")
    n = out.shape[0]
    h, w = out.shape[-2:]
    cells = h * w
    filled = np.rint(np.clip(np.asarray(t, np.float64), 0, max_steps) * (cells / max_steps)).astype(np.int64)
    plane = np.arange(cells)[None, :] < filled.reshape(n, 1)
    out[:] = plane.reshape(n, *([1] * (out.ndim - 3)), h, w)
    return out


class Observer:
    """Builds one team's observations for a batch, keeping buffers and using the incremental fast
    path under full observability.

    ``mode="team"`` returns (N, C, H, W) (or (N, A, C+1, H, W) with ``self_channel``);
    ``mode="agent"`` returns (N, A, C(+1), 2H-1, 2W-1). ``clock_steps`` > 0 appends the clock channel
    (:func:`clock_plane` of ``state.t`` over ``clock_steps``, the game's step limit; zeros in a dead agent's
    crop). Returned arrays are the observer's own buffers, overwritten by the next call: copy them to keep them.
    Build one from a game's configuration with :meth:`for_game`.
    """

    def __init__(self, state: GameState, team: int, full: bool = True, mode: str = "team",
                 fog_memory: bool = False, self_channel: bool = False, parallel: bool = False,
                 clock_steps: int = 0):
        if mode not in ("team", "agent"):
            raise ValueError(f"obs.mode = {mode!r} is not allowed; expected 'team' or 'agent'")
        if isinstance(clock_steps, bool) or not isinstance(clock_steps, int | np.integer) or clock_steps < 0:
            raise ValueError(f"clock_steps = {clock_steps!r} is not allowed; expected an integer >= 0")
        self.clock_steps = int(clock_steps)
        self.team = team
        self.full = full
        self.mode = mode
        self.fog_memory = fog_memory and not full
        self.self_channel = self_channel
        self.parallel = parallel
        n = state.n_games
        h, w = state.shape
        self.n_agents = int(state.layout.team_units(team).size)
        self.frames = np.zeros((n, N_CHANNELS, h, w), np.uint8)
        self.seen = np.zeros((n, h, w), np.uint8)
        self.prev_pos = np.zeros_like(state.pos)
        self.prev_alive = np.zeros_like(state.alive)
        c = N_CHANNELS + (1 if self_channel else 0)
        clock = 1 if self.clock_steps else 0
        if mode == "agent":
            self.out = np.zeros((n, self.n_agents, c + clock, 2 * h - 1, 2 * w - 1), np.uint8)
            self._crops = self.out[:, :, :c]
        elif self_channel:
            self.out = np.zeros((n, self.n_agents, c + clock, h, w), np.uint8)
            self._crops = self.out[:, :, :c]
        else:
            self.out = self.frames if not clock else np.zeros((n, c + clock, h, w), np.uint8)

    @classmethod
    def for_game(cls, state: GameState, team: int, cfg: GameConfig, parallel: bool = False,
                 **overrides: object) -> Observer:
        """The observer that ``cfg`` (a :class:`~hrlctf.game.config.GameConfig`) prescribes for ``team``:
        ``cfg.obs``'s fields, and the clock channel over ``cfg.max_steps`` when ``cfg.obs.clock``.
        ``overrides`` replace single arguments (e.g. ``self_channel=True``)."""
        o = cfg.obs
        args = {"full": o.full, "mode": o.mode, "fog_memory": o.fog_memory, "self_channel": o.self_channel,
                "parallel": parallel, "clock_steps": cfg.max_steps if o.clock else 0}
        args.update(overrides)
        return cls(state, team, **args)

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of one game's observation (without the batch axis)."""
        return tuple(self.out.shape[1:])

    def refresh(self, state: GameState) -> np.ndarray:
        """Rebuild every frame from ``state`` (e.g. after positions were changed from outside) without
        forgetting the episode's fog memory."""
        return self.observe(state, None, keep_memory=True)

    def observe(self, state: GameState, rebuild: np.ndarray | None = None, keep_memory: bool = False) -> np.ndarray:
        """Observations for the current state. ``rebuild`` marks games whose episode just (re)started
        (their fog memory is cleared unless ``keep_memory``); ``None`` rebuilds everything."""
        n = state.n_games
        if rebuild is None:
            rebuild = np.ones(n, np.bool_)
        if self.fog_memory and not keep_memory:
            self.seen[rebuild] = 0
        if self.full:
            if rebuild.any():
                team_frames(state, self.team, True, self.frames, mask=rebuild, parallel=self.parallel)
            if not rebuild.all():
                update_unit_channels(self.prev_pos, self.prev_alive, state, self.team, self.frames, rebuild)
            self.prev_pos[:] = state.pos
            self.prev_alive[:] = state.alive
        else:
            team_frames(state, self.team, False, self.frames, self.fog_memory, self.seen, parallel=self.parallel)
        if self.mode == "agent":
            agent_crops(self.frames, state, self.team, self._crops, self.self_channel)
        elif self.self_channel:
            self_frames(self.frames, state, self.team, self._crops)
        if self.clock_steps:
            self._add_clock(state)
        return self.out

    def _add_clock(self, state: GameState) -> None:
        clock = self.out[..., -1, :, :]
        if self.mode == "team" and not self.self_channel:
            self.out[:, :-1] = self.frames
        clock_plane(state.t, self.clock_steps, clock)
        if self.mode == "agent":  # a dead agent's crop stays all zeros
            dead = ~state.alive[:, state.layout.team_units(self.team)]
            clock[dead] = 0
