"""Collection throughput: rewardpipe's TorchRL collection versus a raw gymnasium loop.

Same task, same 64-64 tanh MLP policy, same cores (``torch.set_num_threads(1)``), the
same Meta-World envs underneath. Configurations are interleaved over ``--repeats`` rounds
and each keeps its best round, so a burst of load elsewhere does not pick the winner.

    python benchmarks/collect_throughput.py --task drawer-open-v3 --num-envs 16

The target: batched collection >= 0.9x the raw loop's frames/s. The last line is one
JSON object with the headline figures.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from common import collector_frames_per_second, mlp

from pipeline.envs import make_batched_env, make_env, make_gym_env


def raw_loop(task: str, num_envs: int, frames: int) -> float:
    """The naive loop: step gymnasium envs in Python, the policy batched over them."""
    policy = mlp()
    envs = [make_gym_env(task, seed=i) for i in range(num_envs)]
    obs = np.stack([env.reset(seed=i)[0] for i, env in enumerate(envs)])
    steps = frames // num_envs
    start = time.perf_counter()
    for _ in range(steps):
        with torch.no_grad():
            actions = policy(torch.as_tensor(obs, dtype=torch.float32)).numpy()
        for i, env in enumerate(envs):
            o, _, terminated, truncated, _ = env.step(actions[i])
            obs[i] = env.reset()[0] if terminated or truncated else o
    return steps * num_envs / (time.perf_counter() - start)


def pipeline_collection(task: str, num_envs: int, frames: int, num_workers: int = 1) -> float:
    """rewardpipe: make_env (``num_envs=0``) or make_batched_env, and TorchRL's Collector."""
    env = make_env(task, seed=0) if num_envs == 0 else make_batched_env(task, num_envs, seed=0, num_workers=num_workers)
    return collector_frames_per_second(env, frames, max(num_envs, 1) * 100)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="drawer-open-v3")
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--frames", type=int, default=8000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2, help="processes for the multi-process row (0: skip)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    n = args.num_envs
    rows = {
        "raw gymnasium loop, 1 env": lambda: raw_loop(args.task, 1, args.frames),
        f"raw gymnasium loop, {n} envs": lambda: raw_loop(args.task, n, args.frames),
        "rewardpipe make_env + Collector": lambda: pipeline_collection(args.task, 0, args.frames),
        f"rewardpipe make_batched_env({n}) + Collector": lambda: pipeline_collection(args.task, n, args.frames),
    }
    if args.workers > 1:
        rows[f"rewardpipe make_batched_env({n}, num_workers={args.workers}) + Collector"] = (
            lambda: pipeline_collection(args.task, n, args.frames, args.workers)
        )
    best = {name: 0.0 for name in rows}
    for _ in range(args.repeats):
        for name, measure in rows.items():
            best[name] = max(best[name], measure())

    names = list(rows)
    raw_single, raw_batched, pipe_single, pipe_batched = (best[k] for k in names[:4])
    print(f"task {args.task}, {args.frames} frames per measurement, best of {args.repeats}, 1 torch thread")
    print(f"{'configuration':60s} {'frames/s':>9s} {'vs raw 1 env':>13s} {'vs raw batched':>15s}")
    for name in names:
        print(f"{name:60s} {best[name]:9.0f} {best[name] / raw_single:12.2f}x {best[name] / raw_batched:14.2f}x")
    summary = {
        "task": args.task,
        "num_envs": n,
        "raw_single_fps": round(raw_single),
        "raw_batched_fps": round(raw_batched),
        "pipeline_single_fps": round(pipe_single),
        "pipeline_batched_fps": round(pipe_batched),
        "batched_vs_raw_batched": round(pipe_batched / raw_batched, 3),
        "batched_vs_raw_single": round(pipe_batched / raw_single, 3),
        "single_vs_raw_single": round(pipe_single / raw_single, 3),
    }
    if args.workers > 1:
        summary["multiprocess_fps"] = round(best[names[4]])
        summary["multiprocess_vs_raw_batched"] = round(best[names[4]] / raw_batched, 3)
    summary["target_batched_ge_0.9x_raw"] = pipe_batched / raw_batched >= 0.9  # unrounded
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
