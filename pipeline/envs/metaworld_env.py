"""One Meta-World v3 task as a gymnasium env and as a TorchRL env, with the fixes Meta-World needs.

Every task of the benchmark is reachable by name. :func:`make_gym_env` builds the
plain gymnasium env (one task, its 50 goal variations as in MT1); :func:`make_env`
(and :func:`pipeline.envs.batched.make_batched_env`) wrap it for TorchRL:

- observations are float64 and the goal (``obs[36:39]``) is declared bounded to
  ``[0, 0]`` while it is not: the spec is rebuilt from the task's real bounds and the
  observation cast to float32;
- ``success`` lives in the info dict as a Python float: it is read, with the goal
  variation index, into float32 / int64 entries (:class:`MetaWorldInfoReader` for one env
  under ``GymWrapper``; :class:`~pipeline.envs.batched.BatchedMetaWorldEnv` steps a batch of them itself);
- episodes end only by truncation at ``max_episode_steps``: ``truncated`` is set,
  ``terminated`` never is, so value targets must bootstrap at the end of an episode.

With ``record_state=True`` every step also carries ``mujoco_state``, what a frame of that
step is rendered from (:func:`mujoco_state`), so segments of live rollouts can be shown
to a person later (:mod:`pipeline.labelling.live`); off by default, normal runs pay nothing.
"""
from __future__ import annotations

import difflib
import functools
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import metaworld
import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Compose, DoubleToFloat, GymWrapper, InitTracker, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.gym_like import BaseInfoDictReader

__all__ = [
    "TASKS",
    "NUM_GOALS",
    "MAX_EPISODE_STEPS",
    "ENV_BYTES",
    "PROCESS_BYTES",
    "check_episode_steps",
    "OBS_DIM",
    "ACTION_DIM",
    "GRIPPER_ACTION",
    "GOAL_SLICE",
    "MIRROR_PLANE_Y",
    "mirror_y",
    "MUJOCO_STATE_KEY",
    "check_task",
    "check_tasks",
    "GoalVariation",
    "RecordMujocoState",
    "mujoco_state",
    "set_mujoco_state",
    "MetaWorldInfoReader",
    "goal_variations",
    "make_gym_env",
    "make_env",
    "goal_positions",
]

TASKS: tuple[str, ...] = tuple(sorted(metaworld.ALL_V3_ENVIRONMENTS))
NUM_GOALS = 50  # goal variations per task in MT1
MAX_EPISODE_STEPS = 500
OBS_DIM, ACTION_DIM = 39, 4
GRIPPER_ACTION = 3  # the action entry of the gripper's effort: -1 opens the fingers, +1 shuts them
GOAL_SLICE = slice(36, 39)
#: the observation's y coordinates (forward, away from the robot's base): the hand, both objects, their copies from
#: the previous frame, the goal
Y_POSITIONS = (1, 5, 12, 19, 23, 30, 37)
#: the plane ``mirror_y`` reflects about: the middle of Meta-World's default hand range in y (``SawyerXYZEnv``: 0.55-0.75)
MIRROR_PLANE_Y = 0.65
MUJOCO_STATE_KEY = "mujoco_state"
#: memory of one env with its own compiled MuJoCo model and data, for the estimates checked before a run
#: (RSS of 8 more envs, ~21-22 MiB each on reach-v3, drawer-open-v3 and pick-place-v3).
ENV_BYTES = 22 * 2**20
#: memory of a worker process (ParallelEnv, a build's pool) before its envs: Python, torch, MuJoCo, Meta-World (~450 MiB RSS).
PROCESS_BYTES = 450 * 2**20
#: what a frame depends on: joint positions and velocities, the hand's mocap target, and the
#: body and site positions Meta-World moves at every reset (objects, goal markers).
_DATA_FIELDS, _MODEL_FIELDS = ("qpos", "qvel", "mocap_pos", "mocap_quat"), ("body_pos", "site_pos")


def check_task(task: str) -> str:
    """Return ``task`` if it is a Meta-World v3 task, else raise a one-line ``ValueError``.

    Examples:
        >>> check_task("drawer-open-v3")
        'drawer-open-v3'
        >>> check_task("drawer-opn-v3")
        Traceback (most recent call last):
        ...
        ValueError: unknown task 'drawer-opn-v3'; close matches: drawer-open-v3, drawer-close-v3, door-open-v3 (all 50 v3 tasks: pipeline.envs.TASKS)
    """
    if task in TASKS:
        return task
    close = difflib.get_close_matches(str(task), TASKS, n=3, cutoff=0.6)
    hint = f"close matches: {', '.join(close)}" if close else "no close match"
    raise ValueError(f"unknown task {task!r}; {hint} (all {len(TASKS)} v3 tasks: pipeline.envs.TASKS)")


def check_tasks(tasks, num_envs: int, num_workers: int, eval_episodes: int) -> None:
    """A multi-task run's ``env.tasks``: known tasks, each once; envs, workers and evaluation episodes split evenly."""
    tasks = list(tasks)
    if not tasks:
        raise ValueError("env.tasks must list at least one task (or be null: the single task env.task), got []")
    for task in tasks:
        try:
            check_task(task)
        except ValueError as error:
            raise ValueError(f"env.tasks: {error}") from None
    repeated = sorted({task for task in tasks if tasks.count(task) > 1})
    if repeated:
        raise ValueError(f"env.tasks must name each task once, got {', '.join(repeated)} more than once")
    n = len(tasks)
    for name, value in (("env.num_envs", num_envs), ("eval.num_episodes", eval_episodes)):
        if value < 1 or value % n:
            raise ValueError(f"{name}={value} must be a positive multiple of the {n} tasks of env.tasks")
    if num_workers not in (1, n):
        raise ValueError(f"env.num_workers={num_workers} must be 1 or {n} (one process per task of env.tasks)")


def check_episode_steps(steps: int, name: str = "max_episode_steps") -> int:
    """Return ``steps`` if in ``[1, 500]``, else raise a one-line ``ValueError``.

    Meta-World truncates every episode at 500 steps itself (its ``max_path_length``) and refuses
    a step after that, so a longer time limit fails mid-run.
    """
    if not 1 <= steps <= MAX_EPISODE_STEPS:
        raise ValueError(f"{name} must be in [1, {MAX_EPISODE_STEPS}] (Meta-World ends every episode at "
                         f"{MAX_EPISODE_STEPS} steps), got {steps}")
    return steps


def _check_goal_index(goal_index: int | None) -> int | None:
    if goal_index is not None and not 0 <= int(goal_index) < NUM_GOALS:
        raise ValueError(f"goal_index must be in [0, {NUM_GOALS}) or None, got {goal_index}")
    return goal_index


class GoalVariation(gym.Wrapper):
    """Sets one of the task's MT1 goal variations at every reset and reports its index.

    With ``goal_index=None`` a variation is drawn per reset from a generator seeded by
    ``reset(seed=...)`` (MT1's behaviour); with an int the goal is fixed. The index is
    written to ``info["goal_index"]`` at reset and at every step.
    """

    def __init__(self, env: gym.Env, tasks: Sequence[Any], goal_index: int | None = None):
        super().__init__(env)
        self.tasks = list(tasks)
        self.fixed_goal = _check_goal_index(goal_index)
        self.goal_index = 0 if goal_index is None else goal_index
        self._rng = np.random.default_rng(0)
        self.unwrapped.set_task(self.tasks[self.goal_index])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self.unwrapped.seed(seed)
        if self.fixed_goal is None:
            self.goal_index = int(self._rng.integers(len(self.tasks)))
        self.unwrapped.set_task(self.tasks[self.goal_index])
        obs, info = self.env.reset()
        info["goal_index"] = self.goal_index
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["goal_index"] = self.goal_index
        return obs, reward, terminated, truncated, info


def mujoco_state(env: gym.Env) -> np.ndarray:
    """float64 ``[D]``: qpos, qvel, mocap pose, body and site positions of ``env``'s MuJoCo model and data.

    Checked by rendering: :func:`set_mujoco_state` on another env of the task gives the same
    frame (tests/test_labelling_online.py).
    """
    base = env.unwrapped
    return np.concatenate([getattr(base.data, name).ravel() for name in _DATA_FIELDS]
                          + [getattr(base.model, name).ravel() for name in _MODEL_FIELDS])


def set_mujoco_state(env: gym.Env, state: np.ndarray) -> None:
    """Put ``env`` (the same task) in the state :func:`mujoco_state` read, with derived quantities recomputed."""
    import mujoco

    base, offset = env.unwrapped, 0
    fields = [getattr(base.data, name) for name in _DATA_FIELDS] + [getattr(base.model, name) for name in _MODEL_FIELDS]
    size = sum(field.size for field in fields)
    if state.shape != (size,):
        raise ValueError(f"a MuJoCo state of {base.__class__.__name__} has {size} values, got shape {tuple(state.shape)}")
    for field in fields:
        field.flat[:] = state[offset: offset + field.size]
        offset += field.size
    mujoco.mj_forward(base.model, base.data)


class RecordMujocoState(gym.Wrapper):
    """Writes :func:`mujoco_state` into ``info["mujoco_state"]`` at reset and after every step."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        info[MUJOCO_STATE_KEY] = mujoco_state(self.env)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info[MUJOCO_STATE_KEY] = mujoco_state(self.env)
        return obs, reward, terminated, truncated, info


@functools.lru_cache(maxsize=64)
def goal_variations(task: str, seed: int) -> tuple:
    """MT1's 50 goal variations of ``task`` for ``seed`` (cached: building them takes ~0.8 s)."""
    return tuple(metaworld.MT1(task, seed=seed).train_tasks)


def make_gym_env(
    task: str,
    seed: int = 0,
    goal_index: int | None = None,
    max_episode_steps: int = MAX_EPISODE_STEPS,
    render_mode: str | None = None,
    record_state: bool = False,
    reset: bool = True,
) -> gym.Env:
    """A plain gymnasium env for one Meta-World task: ``TimeLimit``, :class:`GoalVariation` (and :class:`RecordMujocoState`).

    ``seed`` picks the 50 goal variations (as ``metaworld.MT1(task, seed)`` does) and seeds
    the env; the same seed gives the same goals and the same first observation.
    ``reset=False`` skips that first reset (~60 steps' worth) for a caller that resets with a seed
    before stepping.
    """
    check_task(task)
    check_episode_steps(max_episode_steps)
    env = metaworld.ALL_V3_ENVIRONMENTS[task](render_mode=render_mode)
    env.seed(seed)
    env = gym.wrappers.TimeLimit(env, max_episode_steps)
    env = GoalVariation(env, goal_variations(task, seed), goal_index)
    if record_state:
        env = RecordMujocoState(env)
    if reset:
        env.reset(seed=seed)
    return env


#: What is read from Meta-World's info dict: key -> (dtype, size); missing values (a reset's ``success``) read as 0.
_INFO_KEYS: dict[str, tuple[torch.dtype, int]] = {"success": (torch.float32, 1), "goal_index": (torch.int64, 1)}


def _info_keys(state_size: int) -> dict[str, tuple[torch.dtype, int]]:
    return _INFO_KEYS | ({MUJOCO_STATE_KEY: (torch.float32, state_size)} if state_size else {})


def mirror_y(observation: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The same steps with forward and backward swapped: every y coordinate reflected about ``y = MIRROR_PLANE_Y``,
    the action's y negated; zero entries (an absent second object) stay zero, quaternions are kept (tasks write them
    in two conventions).

    A task mirrored so rewards moving towards the base where the original rewards moving away: meta-training on both
    keeps a meta-init from carrying one direction onto a test task that rewards the other (README, "Why the
    meta-inits start below chance").

    Examples:
        >>> obs, act = torch.zeros(39), torch.tensor([0.1, 0.2, 0.3, 1.0])
        >>> obs[1], obs[5] = 0.70, 0.80
        >>> mirrored_obs, mirrored_act = mirror_y(obs, act)
        >>> [round(v, 2) for v in mirrored_obs[[1, 5, 12]].tolist()], [round(v, 2) for v in mirrored_act.tolist()]
        ([0.6, 0.5, 0.0], [0.1, -0.2, 0.3, 1.0])
    """
    if observation.shape[-1] != OBS_DIM or action.shape[-1] != ACTION_DIM:
        raise ValueError(f"mirror_y takes Meta-World observations ({OBS_DIM}) and actions ({ACTION_DIM}), got "
                         f"{observation.shape[-1]} and {action.shape[-1]}")
    observation, action = observation.clone(), action.clone()
    y = observation[..., Y_POSITIONS]
    observation[..., Y_POSITIONS] = torch.where(y == 0, y, 2 * MIRROR_PLANE_Y - y)
    action[..., 1] = -action[..., 1]
    return observation, action


class MetaWorldInfoReader(BaseInfoDictReader):
    """Reads ``success`` (float32) and ``goal_index`` (int64) from a single Meta-World env's info dict.

    Its values are Python floats (TorchRL's default reader fails on them); missing values
    (Meta-World's reset info has no ``success``) read as zeros. ``state_size > 0`` also reads
    :class:`RecordMujocoState`'s ``mujoco_state`` (float32 ``[state_size]``).
    """

    def __init__(self, state_size: int = 0):
        self.keys = _info_keys(state_size)
        self._info_spec = Composite({key: Unbounded((size,), dtype=dtype) for key, (dtype, size) in self.keys.items()})

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        for key, (dtype, size) in self.keys.items():
            value = info_dict.get(key)
            tensor = torch.zeros(size, dtype=dtype) if value is None else torch.as_tensor(np.asarray(value), dtype=dtype).reshape(size)
            tensordict.set(key, tensor)
        return tensordict

    @property
    def info_spec(self) -> Composite:
        return self._info_spec


def _observation_bounds(gym_env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
    """The task's true observation bounds, goal included (the declared space has [0, 0])."""
    space = gym_env.unwrapped.sawyer_observation_space
    low, high = space.low.copy(), space.high.copy()
    goal = gym_env.unwrapped.goal_space
    low[GOAL_SLICE], high[GOAL_SLICE] = goal.low, goal.high
    return low, high


def _wrap(gym_env: gym.Env, record_state: bool = False) -> GymWrapper:
    """A single gym env as TorchRL's ``GymWrapper``, with the info reader and the true observation bounds."""
    env = GymWrapper(gym_env)
    env.set_info_dict_reader(MetaWorldInfoReader(mujoco_state(gym_env).size if record_state else 0))
    low, high = _observation_bounds(gym_env)
    spec = env.observation_spec.clone()
    spec["observation"] = Bounded(low=torch.as_tensor(low), high=torch.as_tensor(high), shape=(OBS_DIM,), dtype=torch.float64)
    env.observation_spec = spec
    return env


def _standard_transforms(*first) -> Compose:
    """``is_init``, ``step_count``, and the episode's env return (after ``first``)."""
    return Compose(*first, InitTracker(), StepCounter(), RewardSum(in_keys=["reward"], out_keys=["episode_reward"]))


def make_env(
    task: str,
    seed: int = 0,
    goal_index: int | None = None,
    max_episode_steps: int = MAX_EPISODE_STEPS,
    render_mode: str | None = None,
    record_state: bool = False,
) -> TransformedEnv:
    """One Meta-World task as a TorchRL env that passes ``check_env_specs`` (``record_state``: with ``mujoco_state``).

    Examples:
        >>> env = make_env("drawer-open-v3", seed=0)
        >>> td = env.rollout(3)
        >>> td["observation"].dtype, td["next", "success"].shape, td["next", "step_count"][-1].item()
        (torch.float32, torch.Size([3, 1]), 3)
    """
    gym_env = make_gym_env(task, seed, goal_index, max_episode_steps, render_mode, record_state)
    env = TransformedEnv(_wrap(gym_env, record_state), _standard_transforms(DoubleToFloat()))  # float64 -> float32
    env.set_seed(seed)
    return env


@functools.lru_cache(maxsize=64)
def _goal_positions(task: str, seed: int) -> np.ndarray:
    env = make_gym_env(task, seed)
    positions = []
    for index in range(NUM_GOALS):
        env.fixed_goal = env.goal_index = index
        obs, _ = env.reset()
        positions.append(obs[GOAL_SLICE].copy())
    positions = np.stack(positions)
    positions.flags.writeable = False
    return positions


def goal_positions(task: str, seed: int = 0) -> np.ndarray:
    """The ``[NUM_GOALS, 3]`` goal positions of a task's variations for ``seed`` (read-only, cached)."""
    return _goal_positions(check_task(task), seed)
