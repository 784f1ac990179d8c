"""Run scripted episodes on an env and write them as a GIF (observation next to goal)."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["EpisodeResult", "run_episode", "side_by_side", "write_gif"]


@dataclass
class EpisodeResult:
    fractional_success: float
    steps: int
    solved: bool
    # the share of the constraints unsatisfied at reset that hold at the end
    newly_satisfied: float
    frames: list[np.ndarray] = field(default_factory=list)  # [H, 2W, 3] uint8 each
    statuses: list[str] = field(default_factory=list)  # info["action_status"] after each step


def side_by_side(obs: dict, gap: int = 2) -> np.ndarray:
    """The observation and the goal image next to each other, with a white gap: [H, 2W+gap, 3]."""
    img, goal = obs["image"], obs["goal"]
    sep = np.full((img.shape[0], gap, 3), 255, np.uint8)
    return np.concatenate([img, sep, goal], axis=1)


def run_episode(env, policy: Callable[[dict, dict], np.ndarray], seed: int, record: bool = False,
                action_noise: float = 0.0,
                on_reset: Callable[[dict, dict], None] | None = None) -> EpisodeResult:
    """Reset with ``seed`` and step ``policy(obs, info)`` until the episode ends: the one episode
    loop.

    ``on_reset(obs, info)`` runs after the reset (an agent's per-episode set-up). With
    ``action_noise`` > 0, Gaussian noise of that std (m) is added to every action (paper Fig. 8
    left), drawn from a generator seeded by ``seed`` alone.
    """
    noise = np.random.default_rng(seed ^ 0x5EED) if action_noise > 0 else None
    obs, info = env.reset(seed=seed)
    if on_reset is not None:
        on_reset(obs, info)
    frames = [side_by_side(obs)] if record else []
    statuses: list[str] = []
    done = bool(info["is_success"])
    while not done:
        action = policy(obs, info)
        if noise is not None:
            action = action + noise.normal(0.0, action_noise, size=action.shape).astype(np.float32)
        obs, _, terminated, truncated, info = env.step(action)
        statuses.append(str(info["action_status"]))
        if record:
            frames.append(side_by_side(obs))
        done = terminated or truncated
    return EpisodeResult(info["fractional_success"], info["steps"], bool(info["is_success"]),
                         float(info["newly_satisfied"]), frames, statuses)


def write_gif(path, frames: list[np.ndarray], fps: float = 2.0, scale: int = 4) -> None:
    """Write frames (upscaled ``scale`` times, nearest) as a looping GIF (its directory made;
    encoded in memory, then written atomically: a full disk is one OSError naming ``path``)."""
    import imageio.v3 as iio

    from ha_msgs_py.files import atomic_write_bytes, make_dir

    big = np.stack([np.repeat(np.repeat(f, scale, axis=0), scale, axis=1) for f in frames])
    make_dir(Path(path).parent)
    atomic_write_bytes(path, iio.imwrite("<bytes>", big, extension=".gif",
                                         duration=1000.0 / fps, loop=0))
