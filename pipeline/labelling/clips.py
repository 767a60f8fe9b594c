"""Clips of dataset segments, rendered off-screen by replaying their episode in MuJoCo.

Datasets store observations, not MuJoCo states, but a preference set records enough to
reproduce every episode exactly: a goal shard's metadata holds its collection seed (which
picks the 50 MT1 goal variations), the fixed goal variation and the plan of its inner shards
(whose reset seed is ``shard_seed(seed, shard) + sub-env``), and the episode stores its
actions. Meta-World v3 resets to the variation's frozen initial state and MuJoCo is
deterministic, so stepping the stored actions from that reset gives back the stored
observations (measured on drawer-open-v3: max deviation 3e-8, float32 rounding). Setting the
hand and object positions from the observation instead would be task-specific and would miss
the joints the observation does not hold (the arm's pose, a drawer's slide).

Every clip is checked: the replayed observations are compared with the stored ones, and a
deviation above ``tolerance`` raises (another MuJoCo build, or an episode this set did not
record), so a person never judges a clip of something else. Limits: a segment starting at
step ``s`` costs ``s`` extra physics steps (~3000 steps/s, small next to rendering at ~7
frames/s at 240x240 on one CPU core); only sets built by ``rewardpipe dataset`` can be
replayed; segments of live rollouts are rendered from their recorded MuJoCo states
(:mod:`pipeline.labelling.live`, with this module's :func:`offscreen_env` and :func:`render_frame`).

The renderer owns MuJoCo GL contexts and makes one current for each frame: call it from one
thread at a time (the labelling server's render worker). A render checks a ``stop`` event
between frames, so a stopping server does not wait for a long clip (:func:`check_stop`).
"""
from __future__ import annotations

import functools
import io
import os
import threading
from dataclasses import dataclass

import metaworld
import numpy as np
from PIL import Image

from pipeline.data.collect import shard_seed
from pipeline.data.episodes import read_metadata
from pipeline.data.preference_sets import goal_shard_path, load_task_episodes
from pipeline.envs import check_task, make_gym_env

__all__ = ["RenderSettings", "ReplayRenderer", "check_camera", "check_stop", "encode_strip", "offscreen_env",
           "render_frame"]


@dataclass(frozen=True)
class RenderSettings:
    """How clips look: frame size, MuJoCo camera, every ``frame_stride``-th step, JPEG quality."""

    width: int = 240
    height: int = 240
    camera: str = "corner"
    frame_stride: int = 1
    quality: int = 85

    def __post_init__(self):
        for name, low, high in (("width", 16, 2048), ("height", 16, 2048), ("frame_stride", 1, 500), ("quality", 1, 95)):
            value = getattr(self, name)
            if not low <= value <= high:
                raise ValueError(f"{name} must be in [{low}, {high}], got {value}")

    def num_frames(self, segment_length: int) -> int:
        """Frames of a clip of ``segment_length`` steps."""
        return len(range(0, segment_length, self.frame_stride))


@functools.lru_cache(maxsize=64)
def _camera_names(task: str) -> tuple[str, ...]:
    env = metaworld.ALL_V3_ENVIRONMENTS[check_task(task)]()
    names = tuple(env.model.camera(i).name for i in range(env.model.ncam))
    env.close()
    return names


def check_camera(task: str, camera: str) -> str:
    """Return ``camera`` if ``task``'s MuJoCo model has it, else raise a one-line ``ValueError`` naming the task's cameras."""
    names = _camera_names(task)
    if camera not in names:
        raise ValueError(f"camera {camera!r} is not a camera of {task}; its cameras: {', '.join(names)}")
    return camera


def offscreen_env(task: str, settings: RenderSettings, seed: int = 0, goal: int | None = None,
                  max_episode_steps: int = 500):
    """:func:`~pipeline.envs.make_gym_env` rendering ``settings``' camera off-screen at ``settings``' size."""
    from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

    check_camera(task, settings.camera)
    env = make_gym_env(task, seed, goal, max_episode_steps, render_mode="rgb_array")
    base = env.unwrapped
    base.mujoco_renderer = MujocoRenderer(base.model, base.data, None, settings.width, settings.height,
                                          camera_name=settings.camera)
    return env


def check_stop(stop: threading.Event | None) -> None:
    """Raise ``InterruptedError`` once ``stop`` is set (the labelling server is stopping: the clip is not wanted)."""
    if stop is not None and stop.is_set():
        raise InterruptedError("rendering stopped: the labelling server is stopping")


def render_frame(env) -> np.ndarray:
    """uint8 ``[H, W, 3]``: the env's current frame, top row first (MuJoCo's offscreen buffer is bottom-up)."""
    return np.flipud(env.render())


class ReplayRenderer:
    """Frames of a segment of one task's episodes of a preference set, replayed from reset.

    ``episode_index`` counts episodes as :func:`~pipeline.data.preference_sets.load_task_episodes`
    orders them (the index a :class:`~pipeline.preferences.QueryTable` stores).
    """

    def __init__(self, root: str | os.PathLike, split: str, task: str, settings: RenderSettings = RenderSettings(),
                 tolerance: float = 1e-4):
        self.root, self.split, self.task, self.settings, self.tolerance = root, split, task, settings, tolerance
        episodes = load_task_episodes(root, split, task)
        self.observations, self.actions = episodes["observation"], episodes["action"]
        self.goal = episodes["goal_index"][:, 0, 0].tolist()
        self.episode = episodes["episode"][:, 0, 0].tolist()
        self._metadata: dict[int, dict] = {}
        self._envs: dict[int, object] = {}

    @property
    def num_episodes(self) -> int:
        return len(self.goal)

    def _env(self, goal: int):
        if goal not in self._envs:
            metadata = self._metadata[goal] = read_metadata(goal_shard_path(self.root, self.split, self.task, goal))
            self._envs[goal] = offscreen_env(self.task, self.settings, metadata["seed"], goal, metadata["max_episode_steps"])
        return self._envs[goal]

    def _reset_seed(self, goal: int, episode: int) -> int:
        for shard in self._metadata[goal]["shards"]:
            if shard["first_episode"] <= episode < shard["first_episode"] + shard["episodes"]:
                return shard_seed(self._metadata[goal]["seed"], int(shard["name"])) + episode - shard["first_episode"]
        raise ValueError(f"episode {episode} is in no shard of {self.task} goal {goal} in {self.root}")

    def render_segment(self, episode_index: int, start: int, length: int,
                       stop: threading.Event | None = None) -> np.ndarray:
        """uint8 ``[F, H, W, 3]``: every ``frame_stride``-th step of ``length`` steps from ``start``.

        Raises ``ValueError`` (one line) for an index outside the data or a replay that
        departs from the stored observations by more than ``tolerance``, and
        ``InterruptedError`` once ``stop`` is set (checked every step).
        """
        num_steps = self.observations.shape[1]
        if not (0 <= episode_index < self.num_episodes and 0 <= start and start + length <= num_steps and length >= 1):
            raise ValueError(f"segment (episode {episode_index}, start {start}, length {length}) is outside "
                             f"{self.num_episodes} episodes of {num_steps} steps")
        goal = self.goal[episode_index]
        env = self._env(goal)
        observation, _ = env.reset(seed=self._reset_seed(goal, self.episode[episode_index]))
        stored = self.observations[episode_index, : start + length].double().numpy()
        actions = self.actions[episode_index].numpy()
        frames = []
        for step in range(start + length):
            check_stop(stop)
            deviation = np.abs(observation - stored[step]).max()
            if deviation > self.tolerance:
                raise ValueError(f"replay of {self.task} episode {episode_index} departs from the stored observations by "
                                 f"{deviation:.2g} > tolerance {self.tolerance:g} at step {step}")
            if step >= start and (step - start) % self.settings.frame_stride == 0:
                frames.append(render_frame(env))
            if step + 1 < start + length:
                observation, *_ = env.step(actions[step])
        return np.stack(frames)

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()


def encode_strip(frames: np.ndarray, quality: int = 85) -> bytes:
    """The frames side by side as one JPEG, which the page plays frame by frame (browsers need nothing else)."""
    strip = np.concatenate(list(frames), axis=1)
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(strip)).save(buffer, format="JPEG", quality=quality)
    return buffer.getvalue()
