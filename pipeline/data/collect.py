"""Collect episodes of behaviour policies into a sharded memmap dataset, resumably.

The work is cut into shards of at most ``num_envs`` episodes (one batched rollout each).
Shard ``i`` seeds the envs and the policy with a seed derived from ``(seed, i)``, so a
collection that was killed and resumed writes the same data as one that was not, and
loses at most the episodes in flight.
"""
from __future__ import annotations

import os
import shutil
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyMemmapStorage, ReplayBuffer
from tqdm import tqdm

from pipeline.data.episodes import (
    METADATA,
    SCHEMA_VERSION,
    SHARDS,
    STEP_KEYS,
    DatasetError,
    EpisodeDataset,
    load_episodes,
    read_metadata,
)
from pipeline.io import write_json_atomic
from pipeline.envs import MAX_EPISODE_STEPS, check_task, make_batched_env
from pipeline.experts import POLICY_LABELS, make_behaviour_policy

__all__ = ["collect_episodes", "shard_plan", "shard_seed"]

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
        metadata = read_metadata(root)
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
        num_envs: episodes stepped together (and the shard size).
        num_workers: processes the envs are spread over.
        goal_index: a fixed goal variation, or ``None`` for a random one per episode.
        action_noise_std, epsilon: Gaussian action noise and epsilon-random actions.
        max_episode_steps: episode length (Meta-World: 500).
        progress: show a progress bar of episodes.
    """
    check_task(task)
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
    if todo:
        env = make_batched_env(task, num_envs, seed, goal_index, num_workers, max_episode_steps)
        frames = num_envs * max_episode_steps
        for shard in todo:
            index = int(shard["name"])
            policy = make_behaviour_policy(shard["policy"], task, shard_seed(seed, index), action_noise_std, epsilon)
            env.set_seed(shard_seed(seed, index))
            collector = Collector(env, policy, frames_per_batch=frames, total_frames=frames, reset_at_each_iter=True)
            batch = next(iter(collector)).reshape(num_envs, max_episode_steps)
            collector.shutdown(close_env=False)
            steps = _select_steps(batch, shard["episodes"], shard["first_episode"], POLICY_LABELS.index(shard["policy"]))
            _write_shard(steps, root / SHARDS / shard["name"])
            metadata["shards"].append(shard)
            write_json_atomic(root / METADATA, metadata)
            bar.update(shard["episodes"])
        env.close()
    bar.close()
    metadata["complete"] = True
    write_json_atomic(root / METADATA, metadata)
    return load_episodes(root)
