"""Clips of live rollouts: segments of SAC's replay buffer, rendered from their recorded MuJoCo states.

:mod:`~pipeline.labelling.clips` replays a dataset episode from its recorded reset seed; a
live run has no such record and its buffer overwrites itself. So with human feedback the env
records ``mujoco_state`` at every step (``record_state=True`` in :mod:`pipeline.envs`: joint
positions and velocities, the hand's mocap pose, and the body and site positions Meta-World
moves at reset), the buffer stores it, and a frame is that state set into an off-screen env
of the task, then rendered. Checked against frames rendered while stepping the env
(tests/test_labelling_online.py). Cost: 162 float32 per transition on drawer-open-v3
(~65 MB for a 100k buffer), paid only by runs with ``feedback.teacher=human``.

As with :class:`~pipeline.labelling.clips.ReplayRenderer`, the GL context belongs to the
thread that renders first (the labelling server's render worker): one thread at a time.
"""
from __future__ import annotations

import threading

import numpy as np
from tensordict import TensorDictBase

from pipeline.envs import MUJOCO_STATE_KEY, set_mujoco_state
from pipeline.labelling.clips import RenderSettings, check_stop, offscreen_env, render_frame
from pipeline.preferences import QueryTable

__all__ = ["StateRenderer", "LiveSegments"]


class StateRenderer:
    """Frames of recorded :func:`~pipeline.envs.mujoco_state` rows of one task (the env is built on first use)."""

    def __init__(self, task: str, settings: RenderSettings = RenderSettings()):
        self.task, self.settings = task, settings
        self._env = None

    def render_states(self, states: np.ndarray, stop: threading.Event | None = None) -> np.ndarray:
        """uint8 ``[F, H, W, 3]`` of every ``frame_stride``-th of ``[T, D]`` states (:func:`check_stop` between frames)."""
        if self._env is None:
            self._env = offscreen_env(self.task, self.settings)
        frames = []
        for state in states[:: self.settings.frame_stride]:
            check_stop(stop)
            set_mujoco_state(self._env, np.asarray(state, dtype=np.float64))
            frames.append(render_frame(self._env))
        return np.stack(frames)

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


class LiveSegments:
    """A :class:`~pipeline.labelling.server.SegmentRenderer` of the buffer segments of the current session.

    :meth:`queries` turns ``[P]`` chosen pairs into a :class:`~pipeline.preferences.QueryTable`
    whose ``episode_index`` is the run's episode id (:class:`~pipeline.rl.feedback.EpisodeIndex`)
    and ``start`` the segment's first ``step_count``, and keeps their states until the next call.
    """

    def __init__(self, renderer: StateRenderer):
        self.renderer, self.settings = renderer, renderer.settings
        self._states: dict[tuple[int, int], np.ndarray] = {}

    def queries(self, pairs: TensorDictBase) -> QueryTable:
        """The table of ``pairs`` (batch ``[P]``; ``episode``, ``step_count``, ``mujoco_state`` of shape ``[P, 2, k, ...]``)."""
        if MUJOCO_STATE_KEY not in pairs.keys():
            raise ValueError("segments carry no mujoco_state: build the env with record_state=True and store the key")
        episode = pairs.get("episode")[..., 0, 0].long()  # [P, 2]: the segment's episode id, first step
        start = pairs.get("step_count")[..., 0, 0].long()
        states = pairs.get(MUJOCO_STATE_KEY).numpy()
        self._states = {(int(e), int(s)): states[p, side]
                        for p, (es, ss) in enumerate(zip(episode.tolist(), start.tolist()))
                        for side, (e, s) in enumerate(zip(es, ss))}
        return QueryTable.from_pairs(self.renderer.task, pairs.empty().set("episode_index", episode).set("start", start),
                                     segment_length=states.shape[2])

    def render_segment(self, episode_index: int, start: int, length: int,
                       stop: threading.Event | None = None) -> np.ndarray:
        states = self._states.get((episode_index, start))
        if states is None or len(states) < length:
            raise ValueError(f"segment (episode {episode_index}, start {start}) is not one of this session's")
        return self.renderer.render_states(states[:length], stop)

    def close(self) -> None:
        self.renderer.close()
