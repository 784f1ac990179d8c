"""Goal-conditioned transitions for BC and IQL by hindsight relabelling of the offline videos.

The offline dataset (App. B.1) has no goals: each video is T frames of random single-object
moves. The pixel baselines (App. C, "BC", "IQL") need (observation, goal) inputs, so every
transition takes its goal from a *later frame of its own video* (the "future" strategy of
hindsight relabelling):

* transition t of a video (frames o_0..o_{T-1}, actions a_0..a_{T-2}) draws a goal index
  j ~ Uniform{t+1, ..., T-1} afresh each time it is sampled;
* the network input is the goal-stacked image ``concat(o_t, o_j)`` along channels:
  uint8 [6, H, W] (current RGB first, goal RGB second, as at test time ``(image, goal)``);
* reward r = 1 and terminal = 1 when the next frame is the goal (j = t + 1), else r = 0;
  the next observation is ``concat(o_{t+1}, o_j)``.

So an action that reaches the goal frame is rewarded and the value of a frame falls with the
number of moves still needed (γ^(j-t-1)), which is what IQL's TD backup (Eq. 2) needs; BC uses
only (observation, action). Videos enter d3rlpy as fixed-length episodes ending in a timeout,
and :class:`HindsightGoalPicker` is d3rlpy's ``TransitionPickerProtocol`` that does the
relabelling on the fly, so a 5000-video dataset costs its images once (~300 MB) instead of once
per goal.

Shapes:
    E videos, T frames per video, H x W image, A = 6 action width
"""
from __future__ import annotations

import numpy as np

from ha_msgs_py.errors import UsageError

__all__ = ["HindsightGoalPicker", "goal_stack", "relabelled_transitions", "to_replay_buffer"]


def goal_stack(image: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Env images [H, W, 3] (or batched [..., H, W, 3]) -> the network input uint8 [..., 6, H,
    W]."""
    image, goal = np.asarray(image, np.uint8), np.asarray(goal, np.uint8)
    if image.shape != goal.shape or image.shape[-1] != 3:
        raise UsageError(f"image and goal must both be [..., H, W, 3], got {image.shape} and "
                         f"{goal.shape}")
    return np.concatenate([np.moveaxis(image, -1, -3), np.moveaxis(goal, -1, -3)], axis=-3)


class HindsightGoalPicker:
    """d3rlpy transition picker: goal = a uniformly drawn later frame of the same video.

    Args:
        seed: seed of the goal draws (the buffer's own index draws use ``np.random``).
    """

    def __init__(self, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)

    @property
    def state(self) -> dict:
        """The goal draws' generator state (JSON-able): a resumed run sets it back
        (:mod:`.resume`), so that it draws the goals the unbroken run draws."""
        return self._rng.bit_generator.state

    @state.setter
    def state(self, value: dict) -> None:
        self._rng.bit_generator.state = value  # numpy refuses another generator's state

    def goal_index(self, index: int, frames: int) -> int:
        """j ~ Uniform{index + 1, ..., frames - 1}."""
        if not 0 <= index < frames - 1:
            raise UsageError(f"transition {index} does not exist in a video of {frames} frames")
        return int(self._rng.integers(index + 1, frames))

    def __call__(self, episode, index: int):
        from d3rlpy.dataset import Transition

        frames = episode.observations  # [T, 3, H, W] uint8
        j = self.goal_index(index, len(frames))
        reached = float(j == index + 1)
        goal = frames[j]
        reward = np.array([reached], np.float32)
        return Transition(
            observation=np.concatenate([frames[index], goal], axis=0),
            action=episode.actions[index],
            reward=reward,
            next_observation=np.concatenate([frames[index + 1], goal], axis=0),
            next_action=episode.actions[index + 1],
            terminal=reached,
            interval=1,
            rewards_to_go=reward[None],
        )


def _episode_rows(images: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Videos [E, T, H, W, 3], actions [E, T-1, 6] -> rows [E*T, 3, H, W] and [E*T, 6].

    d3rlpy stores one action per frame; the last frame of a video gets a zero action, which no
    transition uses as its own action (there are T - 1 transitions per timed-out episode).
    """
    e, t = images.shape[:2]
    if actions.shape[:2] != (e, t - 1):
        raise UsageError(f"actions {actions.shape} do not match videos {images.shape}")
    rows = np.ascontiguousarray(np.moveaxis(images, -1, -3).reshape(e * t, 3, *images.shape[2:4]))
    padded = np.concatenate([actions, np.zeros((e, 1, actions.shape[-1]), actions.dtype)], axis=1)
    return rows, padded.reshape(e * t, -1).astype(np.float32)


def to_replay_buffer(images: np.ndarray, actions: np.ndarray, seed: int = 0):
    """A d3rlpy ReplayBuffer over the videos with :class:`HindsightGoalPicker` goals.

    Args:
        images: [E, T, H, W, 3] uint8 (``OfflineDataset.load(["images"])``).
        actions: [E, T-1, 6] float32.
    """
    from d3rlpy.dataset import MDPDataset

    e, t = images.shape[:2]
    if t < 2:
        raise UsageError(f"videos need at least 2 frames, got {t}")
    rows, acts = _episode_rows(images, actions)
    timeouts = np.zeros(e * t, np.float32)
    timeouts[t - 1 :: t] = 1.0  # every video ends in a timeout, never a terminal
    return MDPDataset(
        observations=rows,
        actions=acts,
        rewards=np.zeros((e * t, 1), np.float32),
        terminals=np.zeros(e * t, np.float32),
        timeouts=timeouts,
        transition_picker=HindsightGoalPicker(seed),
    )


def relabelled_transitions(images: np.ndarray, actions: np.ndarray, seed: int = 0) -> dict:
    """Every transition of every video once, relabelled as :class:`HindsightGoalPicker` would.

    For inspection and tests. Returns arrays over the E*(T-1) transitions:
    ``observations`` [M, 6, H, W] uint8, ``next_observations`` [M, 6, H, W], ``actions`` [M, 6],
    ``rewards`` [M], ``terminals`` [M], ``goal_index`` [M] and ``frame_index`` [M].
    """
    picker = HindsightGoalPicker(seed)
    e, t = images.shape[:2]
    out = {k: [] for k in ("observations", "next_observations", "actions", "rewards", "terminals",
                           "goal_index", "frame_index")}
    for v in range(e):
        for i in range(t - 1):
            j = picker.goal_index(i, t)
            out["observations"].append(goal_stack(images[v, i], images[v, j]))
            out["next_observations"].append(goal_stack(images[v, i + 1], images[v, j]))
            out["actions"].append(actions[v, i])
            out["rewards"].append(float(j == i + 1))
            out["terminals"].append(float(j == i + 1))
            out["goal_index"].append(j)
            out["frame_index"].append(i)
    return {k: np.asarray(v) for k, v in out.items()}
