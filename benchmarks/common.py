"""What the collection benchmarks share: the small MLP policy, a timed Collector run, the clocks."""
from __future__ import annotations

import resource
import time

import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from pipeline.envs import ACTION_DIM, OBS_DIM


def mlp() -> torch.nn.Module:
    """The 64-64 tanh policy network every configuration runs (seeded, so all get the same one)."""
    torch.manual_seed(0)
    return torch.nn.Sequential(
        torch.nn.Linear(OBS_DIM, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh(),
        torch.nn.Linear(64, ACTION_DIM), torch.nn.Tanh(),
    )


def cpu_seconds() -> float:
    """CPU time of this process and its finished children: on shared cores, unlike wall time,
    it does not count the time other jobs had the core (``--clock cpu`` of the benchmarks)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


CLOCKS = {"wall": time.perf_counter, "cpu": cpu_seconds}


def collector_frames_per_second(
    env: EnvBase, frames: int, frames_per_batch: int, clock=time.perf_counter, postproc=None
) -> float:
    """Frames/s of TorchRL's Collector running :func:`mlp` on ``env`` (and ``postproc`` on each batch), after one warm-up batch."""
    policy = TensorDictModule(mlp(), in_keys=["observation"], out_keys=["action"])
    collector = Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=-1, postproc=postproc)
    batches = iter(collector)
    next(batches)  # warm-up: first reset, lazy allocations
    collected, start = 0, clock()
    while collected < frames:
        collected += next(batches).numel()
    rate = collected / (clock() - start)
    collector.shutdown()
    return rate
