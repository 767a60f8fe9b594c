"""Collect episodes of behaviour policies into a sharded memmap dataset, resumably.

The work is cut into shards of at most ``num_envs`` episodes. Shard ``i`` seeds its envs
(row ``j`` with ``shard_seed(seed, i) + j``) and its policy with a seed derived from
``(seed, i)``, so a collection that was killed and resumed writes the same data as one
that was not, and loses at most the episodes in flight.

Speed. Several shards are stepped as one batched rollout (up to :data:`ROLLOUT_ENVS`
episodes side by side, each shard's rows acting with its own policy through
:class:`~pipeline.experts.BehaviourMix`), and the batched env with its Collector is kept
per process and re-targeted to the next dataset's goal variations instead of being
rebuilt (and the pool's envs are made from one compiled MuJoCo model, shared by all of them
when the goal variation is fixed): TorchRL's cost per batched step and MuJoCo's model loading
(~0.13 s per env) are paid once for many episodes. A row is
reset once per episode, with its seed (:class:`_PooledEnv` skips the resets the Collector
does on its own; a Meta-World reset costs ~60 steps). The data is the same as one rollout
per shard on fresh envs (rows are reset with their shard's seeds, and a Meta-World reset
does not depend on the env's past; checked byte for byte against goal shards built one
rollout per shard).
"""
from __future__ import annotations

import contextlib
import copy
import math
import os
import shutil
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyMemmapStorage, ReplayBuffer
from torchrl.envs import Compose, InitTracker, StepCounter, TransformedEnv
from tqdm import tqdm

from pipeline.data.episodes import (
    METADATA,
    SCHEMA_VERSION,
    SHARDS,
    STEP_KEYS,
    DatasetError,
    EpisodeDataset,
    dataset_bytes,
    load_episodes,
)
from pipeline.io import write_json_atomic
from pipeline.envs import (ENV_BYTES, MAX_EPISODE_STEPS, PROCESS_BYTES, BatchedMetaWorldEnv, check_episode_steps, check_task,
                           goal_variations, make_batched_env, make_gym_env)
from pipeline.experts import POLICY_LABELS, BehaviourMix, make_behaviour_policy
from pipeline.resources import check_disk, check_memory

__all__ = ["ROLLOUT_ENVS", "collect_episodes", "collection_bytes", "release_env_pool", "shard_plan", "shard_seed", "preflight"]

#: The most episodes stepped side by side in one rollout (whole shards, at least one shard), keyed by
#: whether the rows share one MuJoCo model (:func:`_rows_share_a_model`). Each rollout pays TorchRL's
#: cost per batched step (~0.25 ms) 500 times, and each extra row makes every row's MuJoCo step slower
#: (the rows' data, and models if they own them, fall out of cache). Report 003's 52-episode goal shard
#: (shards of 5), timed interleaved in one process: on a shared model one rollout of 52 rows takes ~4%
#: less time than two (25 + 27); with own models 27 was the best of 10/20/27/36/52 (~5% ahead of 20).
ROLLOUT_ENVS = {True: 52, False: 27}
#: memory of a pooled env on the shared model: its MjData only (RSS of 16 more envs, ~1.9 MiB each; own models: ENV_BYTES).
SHARED_MODEL_ENV_BYTES = 2 * 2**20

_PACKAGES = ("rewardpipe", "torch", "torchrl", "tensordict", "gymnasium", "metaworld", "mujoco", "numpy")


def _package_versions() -> dict[str, str]:
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def shard_seed(seed: int, shard_index: int) -> int:
    """The seed of shard ``shard_index``: independent streams, the same on every run."""
    return int(np.random.SeedSequence([seed, shard_index]).generate_state(1)[0])


def shard_plan(policy_mix: dict[str, int], num_envs: int) -> list[dict]:
    """Split ``{policy label: episodes}`` into shards of at most ``num_envs`` episodes."""
    for label, count in policy_mix.items():
        if label not in POLICY_LABELS:
            raise ValueError(f"unknown policy label {label!r} in policy_mix; expected one of {', '.join(POLICY_LABELS)}")
        if int(count) < 0:
            raise ValueError(f"policy_mix[{label!r}] must be >= 0 episodes, got {count}")
    if sum(int(c) for c in policy_mix.values()) < 1:
        raise ValueError(f"policy_mix must ask for at least one episode, got {dict(policy_mix)}")
    plan, first_episode = [], 0
    for label, count in policy_mix.items():
        for start in range(0, int(count), num_envs):
            episodes = min(num_envs, int(count) - start)
            plan.append({"name": f"{len(plan):05d}", "policy": label, "episodes": episodes, "first_episode": first_episode})
            first_episode += episodes
    return plan


def collection_bytes(policy_mix: dict[str, int], num_envs: int, num_workers: int, goal_index: int | None,
                     max_episode_steps: int) -> int:
    """Memory a collection holds at its widest (an estimate, checked before it starts): one rollout's envs and episodes.

    A rollout steps whole shards of ``num_envs`` episodes, up to :data:`ROLLOUT_ENVS` rows (a bigger
    shard alone) in one process, or one shard over ``num_workers`` processes; the pool keeps its envs.
    """
    episodes, share = sum(int(count) for count in policy_mix.values()), _rows_share_a_model(goal_index)
    widest = num_envs if num_workers > 1 else max(num_envs, ROLLOUT_ENVS[share])
    env = SHARED_MODEL_ENV_BYTES if share and num_workers == 1 else ENV_BYTES
    workers = num_workers * PROCESS_BYTES if num_workers > 1 else 0
    return min(episodes, widest) * (env + dataset_bytes(1, max_episode_steps)) + workers


def _settings(task, policy_mix, seed, num_envs, goal_index, action_noise_std, epsilon, max_episode_steps) -> dict:
    """What determines the data: a resumed collection must match it exactly."""
    return {
        "task": task,
        "policy_mix": {label: int(count) for label, count in policy_mix.items() if int(count) > 0},
        "seed": int(seed),
        "num_envs": int(num_envs),
        "goal_index": goal_index,
        "action_noise_std": float(action_noise_std),
        "epsilon": float(epsilon),
        "max_episode_steps": int(max_episode_steps),
    }


def _open_for_writing(root: Path, settings: dict) -> dict:
    if (root / METADATA).exists():
        metadata = load_episodes(root).metadata  # the shards done so far are checked before any is added
        differing = [f"{key}: {metadata.get(key)!r} on disk, {value!r} asked" for key, value in settings.items() if metadata.get(key) != value]
        if differing:
            raise DatasetError(f"dataset {root} was collected with other settings ({'; '.join(differing)}); pick another out= or delete it")
        return metadata
    root.mkdir(parents=True, exist_ok=True)
    metadata = {
        "schema_version": SCHEMA_VERSION,
        **settings,
        "policy_labels": list(POLICY_LABELS),
        "versions": _package_versions(),
        "shards": [],
        "complete": False,
    }
    write_json_atomic(root / METADATA, metadata)
    return metadata


def _write_shard(batch: TensorDict, directory: Path) -> None:
    """Stream one shard to a memmap replay-buffer storage, then move it into place."""
    tmp = directory.with_name(f".tmp-{directory.name}-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    buffer = ReplayBuffer(storage=LazyMemmapStorage(batch.batch_size[0], scratch_dir=tmp))
    buffer.extend(batch)
    os.rename(tmp, directory)


def _select_steps(batch: TensorDict, episodes: int, first_episode: int, label_index: int) -> TensorDict:
    steps = batch[:episodes].select(*(key for key in STEP_KEYS if key not in ("episode", "policy")))
    ids = torch.arange(first_episode, first_episode + episodes).view(episodes, 1, 1)
    steps["episode"] = ids.expand(*steps.batch_size, 1).clone()
    steps["policy"] = torch.full((*steps.batch_size, 1), label_index, dtype=torch.int64)
    return steps


def _pack(shards: list[dict], max_envs: int) -> list[list[dict]]:
    """Consecutive shards in groups of at most ``max_envs`` episodes (a bigger shard goes alone)."""
    groups, episodes = [], max_envs
    for shard in shards:
        if episodes + shard["episodes"] > max_envs:
            groups.append([])
            episodes = 0
        groups[-1].append(shard)
        episodes += shard["episodes"]
    return groups


class _PooledEnv(gym.Wrapper):
    """A pooled env as the builder's rows need it: reset only when the builder asks.

    Every rollout resets its rows with their seeds before stepping them, so the resets the
    Collector does on its own (when it is built, and when a batch's episodes end) would be
    thrown away, and a Meta-World reset costs as much as ~60 steps: an unseeded reset is skipped
    (its observation, zeros, is never acted on) unless :attr:`unseeded_resets` is set.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.unseeded_resets = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None and not self.unseeded_resets:
            return np.zeros(self.observation_space.shape, self.observation_space.dtype), {}
        return self.env.reset(seed=seed, options=options)


class _BatchedRollout:
    """``rows`` pooled envs of one task as a batched env, its Collector and a :class:`BehaviourMix`.

    The transforms are the stored keys' (``step_count``) and ``is_init``,
    which the other-goal expert reads.
    """

    def __init__(self, gym_envs: list[_PooledEnv], max_episode_steps: int):
        self.gym_envs = gym_envs
        self.shape = (len(gym_envs), max_episode_steps)
        self.env = TransformedEnv(BatchedMetaWorldEnv(gym_envs), Compose(InitTracker(), StepCounter()))
        self.policy = BehaviourMix()
        self.collector = Collector(self.env, self.policy, frames_per_batch=math.prod(self.shape), total_frames=-1,
                                   track_traj_ids=False)
        self.batches = iter(self.collector)
        self._fake = self.env.fake_tensordict()

    def run(self, goals: Sequence, goal_index: int | None, policies: list, row_seeds: list[int]) -> TensorDict:
        """One episode per row on the task's goal variations ``goals`` (fixed ``goal_index`` or random), rows reset with ``row_seeds``."""
        for gym_env in self.gym_envs:
            variations = gym_env.env  # the GoalVariation wrapper
            variations.tasks = list(goals)
            variations.fixed_goal = goal_index
            variations.goal_index = 0 if goal_index is None else goal_index
        self.policy.set_groups(policies)
        self.policy(self._fake.clone())  # a new Collector per shard ran its policy once: the streams start one step in
        self.collector.reset(seed=row_seeds)
        if goal_index is None:  # one rollout per shard on fresh envs drew each episode's goal at its third reset
            with self._unseeded_resets():
                self.collector.reset()
                self.collector.reset()
        return next(self.batches).reshape(*self.shape)

    @contextlib.contextmanager
    def _unseeded_resets(self):
        """Unseeded resets that do reset: a random-goal dataset's goal is drawn at every reset."""
        for gym_env in self.gym_envs:
            gym_env.unseeded_resets = True
        try:
            yield
        finally:
            for gym_env in self.gym_envs:
                gym_env.unseeded_resets = False


@contextlib.contextmanager
def _compiled_once(compiled: dict, share: bool):
    """Envs built inside get one MuJoCo compilation per model file (kept in ``compiled``): that model itself if ``share``, else a copy.

    Compiling a Meta-World XML takes ~0.13-0.25 s per env, a copy of the compiled model (~20 MB)
    ~0.01 s; the copy is the same model (envs then change their own copy, as they would a fresh one).
    """
    compile_model = mujoco.MjModel.from_xml_path

    def compiled_model(path, *args, **kwargs):
        key = (str(path), args, tuple(sorted(kwargs.items())))
        if key not in compiled:
            compiled[key] = compile_model(path, *args, **kwargs)
        return compiled[key] if share else copy.copy(compiled[key])

    mujoco.MjModel.from_xml_path = compiled_model
    try:
        yield
    finally:
        mujoco.MjModel.from_xml_path = compile_model


def _rows_share_a_model(goal_index: int | None) -> bool:
    """Whether a pool's envs can step on one MuJoCo model: when every row has the same, fixed goal variation.

    Meta-World writes a reset's object and goal positions into its model (``body_pos``,
    ``site_pos``); with one goal variation they are the same numbers for every row (``set_task``
    freezes the random vector), and a rollout resets all its rows before stepping any. Sharing
    gives the same data (test) in ~4% less time per goal shard of report 003: no ~20 MB model copied
    per env, and rows stepped in turn read one model instead of one each. Random goals differ per row.
    """
    return goal_index is not None


class _EnvPool:
    """This process's gym envs of one task, built once and shared by rollouts of any width."""

    def __init__(self, task: str, max_episode_steps: int, share_model: bool):
        self.key = (task, max_episode_steps, share_model)
        self.gym_envs: list = []
        self.rollouts: dict[int, _BatchedRollout] = {}
        self._compiled: dict = {}  # the task's compiled model, for envs added when a wider rollout comes

    def goal_variations(self, seed: int) -> tuple:
        """:func:`~pipeline.envs.goal_variations`, whose MT1 env (reset 50 times) gets its own copy of the compiled model."""
        with _compiled_once(self._compiled, share=False):
            return goal_variations(self.key[0], seed)

    def run(self, rows: int, seed: int, goal_index: int | None, policies: list, row_seeds: list[int]) -> TensorDict:
        """:meth:`_BatchedRollout.run` on ``rows`` envs of the pool, with the goal variations of ``seed``."""
        goals = self.goal_variations(seed)  # first: building an env below then finds MT1 cached, not built on a shared model
        return self._rollout(rows, seed).run(goals, goal_index, policies, row_seeds)

    def _rollout(self, rows: int, seed: int) -> _BatchedRollout:
        """``rows`` envs; new ones are built with the goal variations of ``seed``, the ones its rollout sets (cached)."""
        with _compiled_once(self._compiled, share=self.key[2]):
            while len(self.gym_envs) < rows:  # not reset here: every rollout resets its rows with their seeds
                self.gym_envs.append(_PooledEnv(make_gym_env(self.key[0], seed, goal_index=0, max_episode_steps=self.key[1],
                                                             reset=False)))
        if rows not in self.rollouts:
            self.rollouts[rows] = _BatchedRollout(self.gym_envs[:rows], self.key[1])
        return self.rollouts[rows]

    def close(self) -> None:
        for rollout in self.rollouts.values():
            rollout.collector.shutdown(close_env=False)
        for env in self.gym_envs:
            env.close()


_pool: _EnvPool | None = None


def _env_pool(task: str, max_episode_steps: int, goal_index: int | None) -> _EnvPool:
    """This process's pool for ``task`` (rebuilt when the task, the length or the model sharing changes)."""
    global _pool
    key = (task, max_episode_steps, _rows_share_a_model(goal_index))
    if _pool is None or _pool.key != key:
        if _pool is not None:
            _pool.close()
        _pool = _EnvPool(*key)
    return _pool


def release_env_pool() -> None:
    """Close this process's pooled envs: a build run in this process calls it when it ends (workers keep theirs)."""
    global _pool
    if _pool is not None:
        _pool.close()
        _pool = None


def _store(root: Path, metadata: dict, shards: list[dict], batch: TensorDict, bar) -> None:
    """Write each shard's rows of ``batch`` (consecutive, ``episodes`` rows each), listing it when it is in place."""
    start = 0
    for shard in shards:
        steps = _select_steps(batch[start:], shard["episodes"], shard["first_episode"], POLICY_LABELS.index(shard["policy"]))
        _write_shard(steps, root / SHARDS / shard["name"])
        metadata["shards"].append(shard)
        write_json_atomic(root / METADATA, metadata)
        bar.update(shard["episodes"])
        start += shard["episodes"]


def collect_episodes(
    out: str | os.PathLike,
    task: str,
    policy_mix: dict[str, int],
    seed: int = 0,
    num_envs: int = 8,
    num_workers: int = 1,
    goal_index: int | None = None,
    action_noise_std: float = 0.0,
    epsilon: float = 0.0,
    max_episode_steps: int = MAX_EPISODE_STEPS,
    progress: bool = True,
) -> EpisodeDataset:
    """Collect ``policy_mix`` episodes of ``task`` into the dataset folder ``out``.

    Args:
        out: the dataset folder; an unfinished one with the same settings is resumed.
        task: a Meta-World v3 task name.
        policy_mix: episodes per behaviour label (:data:`pipeline.experts.POLICY_LABELS`),
            e.g. ``{"expert": 15, "expert_other_goal": 25, "other_task_expert": 10}``.
        seed: the data's seed; the same seed gives the same episodes.
        num_envs: the shard size (as many rows stepped per shard; shards are packed into
            rollouts of up to :data:`ROLLOUT_ENVS` episodes).
        num_workers: processes the envs are spread over.
        goal_index: a fixed goal variation, or ``None`` for a random one per episode.
        action_noise_std, epsilon: Gaussian action noise and epsilon-random actions.
        max_episode_steps: episode length (Meta-World: 500).
        progress: show a progress bar of episodes.
    """
    check_task(task)
    check_episode_steps(max_episode_steps)
    plan = shard_plan(policy_mix, num_envs)
    root = Path(out)
    settings = _settings(task, policy_mix, seed, num_envs, goal_index, action_noise_std, epsilon, max_episode_steps)
    metadata = _open_for_writing(root, settings)
    (root / SHARDS).mkdir(exist_ok=True)
    for stale in (root / SHARDS).glob(".tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)
    done = {shard["name"] for shard in metadata["shards"]}
    todo = [shard for shard in plan if shard["name"] not in done]
    bar = tqdm(total=sum(s["episodes"] for s in plan), initial=sum(s["episodes"] for s in plan if s["name"] in done),
               desc=f"collect {task}", unit="episode", disable=not progress)
    if num_workers > 1 and todo:  # a ParallelEnv: one shard per rollout, seeded as a whole
        env = make_batched_env(task, num_envs, seed, goal_index, num_workers, max_episode_steps)
        for shard in todo:
            index = int(shard["name"])
            policy = make_behaviour_policy(shard["policy"], task, shard_seed(seed, index), action_noise_std, epsilon)
            env.set_seed(shard_seed(seed, index))
            frames = num_envs * max_episode_steps
            collector = Collector(env, policy, frames_per_batch=frames, total_frames=frames, reset_at_each_iter=True)
            batch = next(iter(collector)).reshape(num_envs, max_episode_steps)
            collector.shutdown(close_env=False)
            _store(root, metadata, [shard], batch, bar)
        env.close()
    for group in _pack(todo if num_workers == 1 else [], ROLLOUT_ENVS[_rows_share_a_model(goal_index)]):
        policies = [
            (make_behaviour_policy(shard["policy"], task, shard_seed(seed, int(shard["name"])), action_noise_std, epsilon),
             shard["episodes"], num_envs)
            for shard in group
        ]
        seeds = [shard_seed(seed, int(shard["name"])) + row for shard in group for row in range(shard["episodes"])]
        pool = _env_pool(task, max_episode_steps, goal_index)
        batch = pool.run(sum(shard["episodes"] for shard in group), seed, goal_index, policies, seeds)
        _store(root, metadata, group, batch, bar)
    bar.close()
    metadata["complete"] = True
    write_json_atomic(root / METADATA, metadata)
    return load_episodes(root)


def preflight(cfg) -> None:
    """``rewardpipe collect``'s checks before it starts: the collection's memory and the dataset's disk, estimated."""
    episodes = sum(cfg.policy_mix.values())
    sizes = {"num_envs": cfg.num_envs, "num_workers": cfg.num_workers, "policy_mix episodes": episodes,
             "max_episode_steps": cfg.max_episode_steps}
    check_memory(collection_bytes(dict(cfg.policy_mix), cfg.num_envs, cfg.num_workers, cfg.goal_index,
                                  cfg.max_episode_steps), sizes)
    check_disk(dataset_bytes(episodes, cfg.max_episode_steps), cfg.out, sizes)
