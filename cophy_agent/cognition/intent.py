"""Intent commands: C = text_encoder(command), a compliance check per command and a report.

A command replaces the cognitive vector C (the agent's ``command`` config field or the ``command``
argument of ``compute_trajectory`` / ``forward``); selection then keeps the candidates that match it best
(``command_top_k`` by s_co) and lets the physical score choose among them, so a command cannot pick a
trajectory the world model scores as unsafe over a safe one that also matches.

Compliance is measured against the logged expert (the behaviour without any intent) at the last pose:
speed from the last 0.5 s interval, lateral offset in the current ego frame (left positive).
The report over a split is ``cophy_agent.eval.intent_eval``.
"""

from __future__ import annotations

from typing import Callable, Dict

import numpy as np

from cophy_agent.config import CoPhyConfig

INTENT_COMMANDS = (
    "speed up",
    "slow down",
    "change lanes to the left",
    "change lanes to the right",
    "pull over",
    "stop",
)


def final_speed(traj, cfg: CoPhyConfig):
    """Speed (m/s) over the last interval of trajectories (..., T, 3), numpy or torch -> (...)."""
    step = traj[..., -1, :2] - traj[..., -2, :2]
    return (step**2).sum(-1) ** 0.5 / cfg.interval_length


def _checks(cfg: CoPhyConfig) -> Dict[str, Callable]:
    """command -> check(traj (..., T, 3), expert (..., T, 3)) -> bool (...); numpy or torch, broadcasting."""
    dv, dy = cfg.intent_speed_delta, cfg.intent_lateral_offset

    def speed(t, e):
        return final_speed(t, cfg) - final_speed(e, cfg)

    def lateral(t, e):
        return t[..., -1, 1] - e[..., -1, 1]

    return {
        "speed up": lambda t, e: speed(t, e) >= dv,
        "slow down": lambda t, e: speed(t, e) <= -dv,
        "change lanes to the left": lambda t, e: lateral(t, e) >= dy,
        "change lanes to the right": lambda t, e: lateral(t, e) <= -dy,
        "pull over": lambda t, e: (lateral(t, e) <= -dy) & (speed(t, e) <= -dv),
        "stop": lambda t, e: final_speed(t, cfg) <= cfg.intent_stop_speed,  # whatever the expert does
    }


def compliance(command: str, traj, expert, cfg: CoPhyConfig):
    """Whether trajectories (..., T, 3) do what ``command`` asks, relative to the expert (..., T, 3), which
    broadcasts against them (e.g. candidates (B, N, T, 3), expert (B, 1, T, 3)): bool (...), numpy or torch."""
    checks = _checks(cfg)
    if command not in checks:
        raise ValueError(f"no compliance check for command {command!r}; known commands: {list(checks)}")
    return checks[command](traj, expert)


def complies(command: str, traj: np.ndarray, expert: np.ndarray, cfg: CoPhyConfig) -> bool:
    """Whether one trajectory (T, 3) does what ``command`` asks, relative to the expert (T, 3)."""
    return bool(compliance(command, np.asarray(traj), np.asarray(expert), cfg))
