"""What a dead agent's sample stream does (``ppo.after_death``).

``"end"``: the stream ends at the agent's death (a termination, no bootstrap). ``"team"``: it goes on collecting
the team's rewards until the game ends, and the agent's value on its dead steps is the mean value of its living
teammates (:func:`dead_take_team_values`; potentials likewise, :func:`hrlctf.rl.shaping.dead_take_team_mean`).
Dead agents' samples are masked out of the loss either way.
"""

from __future__ import annotations

import numpy as np
import torch

from .shaping import dead_take_team_mean

__all__ = ["dead_take_team_values", "stream_ends"]


def dead_take_team_values(values: torch.Tensor, alive: np.ndarray, n_agents: int) -> torch.Tensor:
    """``values`` (games x agents, flattened) with each dead agent's entry replaced by the mean value of its
    game's living agents (``ppo.after_death = "team"``), or by 0 in a game where nobody lives."""
    v = values.reshape(-1, n_agents).numpy()
    return torch.from_numpy(dead_take_team_mean(v, alive.reshape(-1, n_agents)).reshape(-1))


def stream_ends(game_over: np.ndarray, died: np.ndarray, team_after_death: bool) -> np.ndarray:
    """``(games, agents)`` whether each agent's stream ends after the step: when its game is over (``game_over``
    ``(games,)``), or, unless ``team_after_death``, when it died in the step (``died`` ``(games, agents)``)."""
    if team_after_death:
        return np.repeat(game_over[:, None], died.shape[1], 1)
    return game_over[:, None] | died
