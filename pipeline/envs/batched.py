"""Several Meta-World envs as one TorchRL env: a batch of one task's envs, in one process or several, and
several tasks side by side with their one-hot ids (report 000's multi-task runs)."""
from __future__ import annotations

import functools
from collections.abc import Sequence

import gymnasium as gym
import metaworld
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv, TransformedEnv

from pipeline.envs.metaworld_env import (
    ACTION_DIM,
    MAX_EPISODE_STEPS,
    OBS_DIM,
    _check_goal_index,
    _info_keys,
    _observation_bounds,
    _standard_transforms,
    check_task,
    make_gym_env,
    mujoco_state,
)

__all__ = ["BatchedMetaWorldEnv", "make_batched_env", "make_multitask_env"]


def _task_batch(task: str, num_envs: int, seed: int, goal_index: int | None, max_episode_steps: int,
                record_state: bool = False, bounds: tuple[np.ndarray, np.ndarray] | None = None) -> BatchedMetaWorldEnv:
    # All rows share the goal variations of ``seed``; a reset with ``seed`` seeds row i
    # with seed + i, so each draws its own sequence of goals.
    gym_envs = [make_gym_env(task, seed, goal_index, max_episode_steps, record_state=record_state) for _ in range(num_envs)]
    return BatchedMetaWorldEnv(gym_envs, record_state, bounds)


class BatchedMetaWorldEnv(EnvBase):
    """Gym envs of one Meta-World task stepped in turn, as one TorchRL env of batch ``[len(gym_envs)]``.

    What ``GymWrapper`` over a gymnasium ``SyncVectorEnv`` (autoreset off) gives, with the same
    seeds, resets and values, in ~0.2 ms less per batched step of 4 envs (a fifth of the
    TorchRL stack PPO collects through; ``benchmarks/ppo_speed.py``): each row's step is written
    into float32 arrays, one numpy call per key (the observation, with the task's true bounds;
    the reward), and only ``success`` and ``goal_index`` (and ``mujoco_state``) are read from
    the info, instead of gathering every info key of every row and casting float64 afterwards.
    ``terminated`` is Meta-World's (never set); ``truncated`` is the ``TimeLimit``'s.

    Seeds follow ``SyncVectorEnv.reset``: an int seeds row ``i`` with ``seed + i``, a list
    gives each row its own, and a partial reset (``_reset``) resets only the rows it marks.
    No transforms: :func:`make_batched_env` adds the standard ones, and a caller that keeps
    envs across rollouts (the dataset builder) picks its own.

    Args:
        gym_envs (sequence of gym.Env): envs of one task (:func:`make_gym_env`).
        record_state (bool, optional): read ``mujoco_state`` from the info
            (:class:`RecordMujocoState`). Defaults to ``False``.
        bounds (tuple of arrays, optional): the observation bounds. Defaults to the task's.
    """

    def __init__(self, gym_envs: Sequence[gym.Env], record_state: bool = False,
                 bounds: tuple[np.ndarray, np.ndarray] | None = None):
        super().__init__(batch_size=torch.Size([len(gym_envs)]))
        self.gym_envs = list(gym_envs)
        n = len(self.gym_envs)
        low, high = _observation_bounds(self.gym_envs[0]) if bounds is None else bounds
        self._info = _info_keys(mujoco_state(self.gym_envs[0]).size if record_state else 0)
        self._arrays = {"observation": np.zeros((n, OBS_DIM), np.float32), "reward": np.zeros((n, 1), np.float32),
                        "truncated": np.zeros((n, 1), bool)}
        self._arrays |= {key: torch.zeros((n, size), dtype=dtype).numpy() for key, (dtype, size) in self._info.items()}
        self.observation_spec = Composite(
            observation=Bounded(low=torch.as_tensor(low, dtype=torch.float32).expand(n, OBS_DIM).clone(),
                                high=torch.as_tensor(high, dtype=torch.float32).expand(n, OBS_DIM).clone(),
                                shape=(n, OBS_DIM), dtype=torch.float32),
            **{key: Unbounded((n, size), dtype=dtype) for key, (dtype, size) in self._info.items()},
            shape=(n,),
        )
        space = self.gym_envs[0].action_space
        self.action_spec = Bounded(low=torch.as_tensor(space.low).expand(n, ACTION_DIM).clone(),
                                   high=torch.as_tensor(space.high).expand(n, ACTION_DIM).clone(),
                                   shape=(n, ACTION_DIM), dtype=torch.float32)
        self.reward_spec = Unbounded((n, 1), dtype=torch.float32)
        self.done_spec = Composite({key: Categorical(2, (n, 1), dtype=torch.bool) for key in ("done", "terminated", "truncated")},
                                   shape=(n,))

    def _write(self, rows: list[int] | slice, outputs: list[tuple[np.ndarray, dict]]) -> None:
        """The rows' observations and info values into the arrays, one numpy call per key (not per row)."""
        arrays = self._arrays
        arrays["observation"][rows] = np.stack([obs for obs, _ in outputs])
        for key in self._info:
            arrays[key][rows] = np.array([info.get(key, 0) for _, info in outputs]).reshape(len(outputs), -1)

    def _output(self, keys: Sequence[str]) -> TensorDict:
        out = TensorDict({key: torch.from_numpy(self._arrays[key].copy()) for key in keys}, batch_size=self.batch_size)
        truncated = out.get("truncated")
        out.set("terminated", torch.zeros_like(truncated))
        out.set("done", truncated.clone())
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        steps = [env.step(action) for env, action in zip(self.gym_envs, tensordict.get("action").numpy())]
        self._write(slice(None), [(obs, info) for obs, _, _, _, info in steps])
        self._arrays["reward"][:, 0] = [reward for _, reward, _, _, _ in steps]
        self._arrays["truncated"][:, 0] = [truncated for _, _, _, truncated, _ in steps]
        return self._output(("observation", "reward", "truncated", *self._info))

    def _reset(self, tensordict: TensorDictBase | None = None, seed: int | Sequence[int | None] | None = None,
               **kwargs) -> TensorDict:
        n = len(self.gym_envs)
        seeds = [seed + row for row in range(n)] if isinstance(seed, int) else list(seed or [None] * n)
        if len(seeds) != n:
            raise ValueError(f"a reset of {n} envs takes {n} seeds, got {len(seeds)}")
        mask = None if tensordict is None else tensordict.get("_reset", None)
        rows = list(range(n)) if mask is None else mask.reshape(n).nonzero().flatten().tolist()
        if rows:
            self._arrays["truncated"][rows] = False
            self._write(rows, [self.gym_envs[row].reset(seed=seeds[row]) for row in rows])
        return self._output(("observation", "truncated", *self._info))

    def _set_seed(self, seed: int | None) -> None:
        self._reset(seed=seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in self.gym_envs:
            env.close()
        super().close(raise_if_closed=raise_if_closed)


def make_batched_env(
    task: str,
    num_envs: int = 8,
    seed: int = 0,
    goal_index: int | None = None,
    num_workers: int = 1,
    max_episode_steps: int = MAX_EPISODE_STEPS,
    record_state: bool = False,
) -> TransformedEnv:
    """``num_envs`` copies of a task stepped as one batch; ``num_workers > 1`` spreads them over processes.

    In one process the envs are one :class:`BatchedMetaWorldEnv` (TorchRL resets finished
    envs itself); with workers it is a ``ParallelEnv`` of them, batch shape
    ``[num_workers, num_envs // num_workers]``.
    Learned-reward transforms belong on top of the result, not inside the workers.
    """
    check_task(task)
    _check_goal_index(goal_index)
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if num_workers < 1 or num_envs % num_workers:
        raise ValueError(f"num_workers must be >= 1 and divide num_envs={num_envs}, got {num_workers}")
    per_worker = num_envs // num_workers
    if num_workers == 1:
        base = _task_batch(task, num_envs, seed, goal_index, max_episode_steps, record_state)
    else:
        base = ParallelEnv(
            num_workers,
            functools.partial(_task_batch, task, per_worker, seed, goal_index, max_episode_steps, record_state),
            mp_start_method="spawn",
        )
    env = TransformedEnv(base, _standard_transforms())
    env.set_seed(seed)
    return env


@functools.lru_cache(maxsize=64)
def _task_bounds(task: str) -> tuple[np.ndarray, np.ndarray]:
    """The task's true observation bounds, read from a bare env of the task (~0.8 s, cached)."""
    env = metaworld.ALL_V3_ENVIRONMENTS[task]()
    bounds = _observation_bounds(env)
    env.close()
    return bounds


def _task_env(task: str, task_index: int, num_tasks: int, num_envs: int, seed: int, max_episode_steps: int,
              bounds: tuple[np.ndarray, np.ndarray]) -> TransformedEnv:
    """One task's vector env with its one-hot id appended (a module-level function: ParallelEnv pickles it)."""
    from transforms.task_onehot import TaskOneHot  # transforms import the planners, which import this module

    env = _task_batch(task, num_envs, seed, None, max_episode_steps, bounds=bounds)
    return TransformedEnv(env, TaskOneHot(task_index, num_tasks))


def make_multitask_env(
    tasks: Sequence[str],
    num_envs: int = 8,
    seed: int = 0,
    num_workers: int = 1,
    max_episode_steps: int = MAX_EPISODE_STEPS,
) -> TransformedEnv:
    """Several tasks in one batch, ``num_envs // len(tasks)`` envs each, the task's one-hot id appended (report 000).

    Batch shape ``[len(tasks), num_envs // len(tasks)]``: row ``i`` runs ``tasks[i]``, its
    observation is ``OBS_DIM + len(tasks)`` floats, the last ones :class:`~transforms.TaskOneHot`'s
    id (constant per env, so each task's batch carries its own). The observation bounds are
    the union of the tasks' (their goal spaces differ): with per-task bounds TorchRL would stack
    the specs lazily. The tasks are batched by a ``SerialEnv`` (``num_workers=1``) or a ``ParallelEnv`` of one
    process per task (``num_workers=len(tasks)``). One batch of mixed tasks would
    build too, but its goal bounds and one-hot ids would have to differ per row.
    """
    tasks = [check_task(task) for task in tasks]
    if not tasks or len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks must name at least one task, each once, got {tasks}")
    if num_envs < 1 or num_envs % len(tasks):
        raise ValueError(f"num_envs must be a positive multiple of the {len(tasks)} tasks, got {num_envs}")
    if num_workers not in (1, len(tasks)):
        raise ValueError(f"num_workers must be 1 or one per task ({len(tasks)}), got {num_workers}")
    lows, highs = zip(*(_task_bounds(task) for task in tasks))
    bounds = (np.min(lows, axis=0), np.max(highs, axis=0))
    fns = [functools.partial(_task_env, task, index, len(tasks), num_envs // len(tasks), seed, max_episode_steps, bounds)
           for index, task in enumerate(tasks)]
    batched = SerialEnv if num_workers == 1 else functools.partial(ParallelEnv, mp_start_method="spawn")
    env = TransformedEnv(batched(len(tasks), fns), _standard_transforms())
    env.set_seed(seed)
    return env
