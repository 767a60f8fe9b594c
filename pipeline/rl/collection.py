"""Where PPO's and SAC's frames are collected: ``collector.backend`` (configs/train_ppo.yaml, train_sac.yaml).

- ``local``: TorchRL's ``Collector`` in the learner's process, stepping the learner's own policy.
- ``ray``: TorchRL's :class:`~torchrl.collectors.distributed.RayCollector`, ``collector.num_collectors``
  remote Collectors on a local Ray instance or the cluster at ``collector.ray_address``, in sync
  mode: every batch is one slice of ``frames_per_batch / num_collectors`` frames from each, gathered
  at one policy version, so a PPO batch stays on-policy. What RayCollector leaves to its user,
  and how it is done here:

  - rows and seeds: collector ``k`` steps rows ``k * m .. (k + 1) * m - 1`` of the local batch
    (``m = num_envs / num_collectors``) with the local backend's seeds (:func:`collector_env`);
    its batches are stacked ``[num_collectors, m, T]`` and joined to the local ``[num_envs, T]``
    before the learner's postproc (the reward) runs on them (:func:`joined`);
  - weights: RayCollector pickles its ``policy`` into each worker, so the workers get a CPU copy
    and the learner's policy (parameters and buffers: :class:`~pipeline.rl.models.RunningNorm`'s
    statistics, which change after every batch) is sent to them before the first batch and after
    every batch's updates (:func:`register_weight_pushes`), over TorchRL's ``RayWeightSyncScheme``.
"""
from __future__ import annotations

import copy
import datetime
import functools
import os
from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.collectors import BaseCollector, Collector
from torchrl.envs import EnvBase
from torchrl.trainers import Trainer

__all__ = ["BACKENDS", "check_collection", "learner_envs", "collector_env", "joined", "make_collector", "register_weight_pushes"]

BACKENDS = ("local", "ray")
#: how long the learner waits for its Ray collectors to join the weight sync (TorchRL's default: 60 s)
RAY_RENDEZVOUS_TIMEOUT = datetime.timedelta(minutes=10)


def check_collection(collector, env) -> None:
    """One-line errors for a ``collector`` section (backend, collector count, ray) that cannot step ``env``'s envs."""
    import importlib.util

    if collector.backend not in BACKENDS:
        raise ValueError(f"collector.backend must be one of {', '.join(BACKENDS)}, got {collector.backend!r}")
    count = collector.num_collectors
    if count < 1 or env.num_envs % count:
        raise ValueError(f"collector.num_collectors={count} must be >= 1 and divide env.num_envs={env.num_envs}")
    if collector.backend == "local":
        if count != 1:
            raise ValueError(f"collector.num_collectors={count} needs collector.backend=ray "
                             "(local collects in the learner's process)")
        return
    if importlib.util.find_spec("ray") is None:
        raise ImportError("collector.backend=ray needs ray, which is not installed: pip install 'rewardpipe[ray]'")
    if env.num_workers != 1:
        raise ValueError(f"env.num_workers={env.num_workers} must be 1 with collector.backend=ray: "
                         "each collector is one process; spread the envs with collector.num_collectors")
    if getattr(env, "tasks", None) is not None:
        raise ValueError("env.tasks (a multi-task run) collects with collector.backend=local only, got collector.backend=ray")


def learner_envs(cfg) -> int:
    """Envs the learner's process builds: all of them (``local``), or one for the specs (``ray``: the workers step theirs)."""
    return cfg.env.num_envs if cfg.collector.backend == "local" else 1


def collector_env(make_env: Callable[[int, int], EnvBase], seed: int, index: int, num_envs: int) -> EnvBase:
    """Collector ``index``'s ``num_envs`` envs, built in its worker: the local batch's rows from ``index * num_envs`` on.

    ``make_env(num_envs, seed)`` gives every row the goal variations of ``seed`` and seeds row ``i``
    with ``seed + i``; reseeding shifts the rows to the local backend's ``seed + index * num_envs + i``
    (the same resets and steps, tests/test_ray_collection.py). The worker's torch generator (action
    noise, random frames), which a new process seeds at random, is seeded from ``(seed, index)``: the
    same seed gives the same actions, and every collector its own.
    """
    torch.manual_seed(int(np.random.SeedSequence([seed, index]).generate_state(1)[0]))
    env = make_env(num_envs, seed)
    env.set_seed(seed + index * num_envs)
    return env


def joined(batch: TensorDictBase, postproc: Callable | None = None) -> TensorDictBase:
    """The collectors' stacked ``[num_collectors, m, T]`` slices as the local ``[num_envs, T]`` batch, then ``postproc``."""
    batch = batch.flatten(0, 1)
    return batch if postproc is None else postproc(batch)


def _ray_init_config(num_collectors: int, address: str | None) -> dict:
    """``ray.init`` arguments when no Ray is initialised yet: the cluster at ``address`` (or ``RAY_ADDRESS``), else a
    local instance with a CPU for each collector (more collectors than cores would otherwise wait forever for one)."""
    config = {"address": address, "include_dashboard": False, "log_to_driver": False}
    if address or os.environ.get("RAY_ADDRESS"):
        return config
    return config | {"num_cpus": max(num_collectors, os.cpu_count() or 1)}


def make_collector(cfg, env: EnvBase, policy: nn.Module, make_env: Callable[[int, int], EnvBase], *,
                   postproc: Callable | None, device: torch.device, init_random_frames: int | None = None) -> BaseCollector:
    """The run's collector: ``frames_per_batch`` frames a batch, ``postproc`` run on each in the learner's process.

    ``local``: a ``Collector`` stepping ``env`` with ``policy`` itself (on ``device``; envs and batches on the CPU).
    ``ray``: a sync ``RayCollector`` of ``collector.num_collectors`` workers, each with
    :func:`collector_env` of ``make_env`` and a CPU copy of ``policy`` (envs and policy on the CPU);
    ``env`` only gave the learner its specs and is closed. Its weights follow the learner's
    through :func:`register_weight_pushes`, which the trainer must call once its hooks are registered.
    """
    frames, total = cfg.collector.frames_per_batch, cfg.collector.total_frames
    if cfg.collector.backend == "local":
        return Collector(
            env, policy, frames_per_batch=frames, total_frames=total, init_random_frames=init_random_frames,
            postproc=postproc, env_device="cpu", policy_device=device, storing_device="cpu",
        )
    from torchrl.collectors.distributed import RayCollector
    from torchrl.weight_update import _ray as ray_weight_sync

    # TorchRL's weight-sync rendezvous waits 60 s for every worker to start, import torch, TorchRL and Meta-World and
    # connect; on 2 busy cores that took longer and the run died (DistStoreError). The wait is TorchRL's module constant.
    ray_weight_sync._DIST_TIMEOUT = max(ray_weight_sync._DIST_TIMEOUT, RAY_RENDEZVOUS_TIMEOUT)
    env.close()
    count = cfg.collector.num_collectors
    per_collector = cfg.env.num_envs // count
    return RayCollector(
        [functools.partial(collector_env, make_env, cfg.seed, index, per_collector) for index in range(count)],
        copy.deepcopy(policy).cpu(),
        frames_per_batch=frames,
        total_frames=total,
        init_random_frames=-1 if init_random_frames is None else init_random_frames,  # each worker: its share
        device="cpu",
        postproc=functools.partial(joined, postproc=postproc),
        sync=True,
        num_collectors=count,
        ray_init_config=_ray_init_config(count, cfg.collector.ray_address),
        remote_configs={"num_cpus": 1, "num_gpus": 0},
    )


def register_weight_pushes(trainer: Trainer, policy: nn.Module) -> None:
    """With ``ray``, send ``policy``'s weights and buffers to every collector before training and after each batch.

    At ``post_steps``, after the hooks registered before (PPO's observation statistics), so each batch is
    collected with the policy that the learner holds when it asks for it, as a local Collector's is.
    A local Collector steps ``policy`` itself: nothing to send.
    """
    if isinstance(trainer.collector, Collector):
        return
    push = functools.partial(trainer.collector.update_policy_weights_, policy)
    trainer.register_op("setup", push)
    trainer.register_op("post_steps", push)
