"""Dataset throughput: the preference-set builder versus a naive gymnasium loop of the same experts.

Both produce the same work: goal shards of one task, each the recipe's policy mix (by default
report 003's 52 episodes: 15 expert, 25 expert for another goal, 10 other-task experts, 2
random), Gaussian action noise 0.1, ``--steps`` steps per episode. The naive loop steps one
gymnasium env per goal shard with metaworld's scripted policies in plain Python and saves
each shard's arrays with ``np.savez``; the builder is ``build_preference_set`` (TorchRL
collection into memmap shards). With W workers, W x ``--goals-per-worker`` goal shards are
done, W at a time (spawn process pools for both; both timings include starting the pool).
Rows are interleaved over ``--repeats`` rounds and each keeps its best, one torch thread each.
On shared cores ``--clock cpu`` times the CPU seconds of this process and its pool workers
(divided by W) instead of wall time, so other jobs' load does not pick the winner.

    python benchmarks/dataset_throughput.py --task drawer-open-v3 --workers 1 2

Target: the builder >= 0.9x the naive loop's episodes/s, per worker. The last line is one JSON
object, with an estimate of the full set's wall time and size from the measured rates and
bytes per episode (of ``--task``; other tasks step slower: README gives the measured build).
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch
from common import CLOCKS

from pipeline.data.preference_sets import SPLITS, HS22_POLICY_MIX, PreferenceSetRecipe, goal_shard_seed
from pipeline.data.set_build import build_preference_set
from pipeline.envs import ACTION_DIM, GOAL_SLICE, NUM_GOALS, TASKS, goal_positions, make_gym_env
from pipeline.experts import expert_policy_class


def naive_goal_shard(task: str, goal: int, seed: int, policy_mix: dict, noise: float, steps: int, out: str) -> int:
    """One goal shard in plain Python: reset, act, step, append; one ``.npz`` per shard. Returns its bytes."""
    torch.set_num_threads(1)
    env = make_gym_env(task, seed=seed, goal_index=goal, max_episode_steps=steps)
    rng = np.random.default_rng(seed)
    own_expert, other_goals = expert_policy_class(task)(), goal_positions(task)
    columns = {name: [] for name in ("observation", "action", "reward", "terminated", "truncated", "success", "policy")}
    for label_index, (label, count) in enumerate(policy_mix.items()):
        for _ in range(count):
            expert, acting_goal = own_expert, None
            if label == "expert_other_goal":
                acting_goal = other_goals[(goal + rng.integers(1, NUM_GOALS)) % NUM_GOALS]
            elif label == "other_task_expert":
                others = [other for other in TASKS if other != task]
                expert = expert_policy_class(others[rng.integers(len(others))])()
            obs, _ = env.reset()
            for _ in range(steps):
                if label == "random":
                    action = rng.uniform(-1.0, 1.0, ACTION_DIM)
                else:
                    seen = obs.copy()
                    if acting_goal is not None:
                        seen[GOAL_SLICE] = acting_goal
                    action = np.clip(expert.get_action(seen) + rng.normal(0.0, noise, ACTION_DIM), -1.0, 1.0)
                next_obs, reward, terminated, truncated, info = env.step(action)
                for name, value in zip(columns, (obs, action, reward, terminated, truncated, info["success"], label_index)):
                    columns[name].append(value)
                obs = next_obs
    path = Path(out) / f"{task}-goal_{goal:02d}.npz"
    np.savez(path, **{name: np.asarray(values, dtype=np.float32) for name, values in columns.items()})
    return path.stat().st_size


def naive_loop(task: str, num_goals: int, workers: int, policy_mix: dict, noise: float, steps: int, seed: int,
               clock=time.perf_counter) -> float:
    """Episodes/s of the naive loop over ``num_goals`` goal shards, ``workers`` at a time."""
    with tempfile.TemporaryDirectory() as out:
        start = clock()
        jobs = [(task, goal, goal_shard_seed(seed, task, goal), policy_mix, noise, steps, out) for goal in range(num_goals)]
        if workers == 1:
            for job in jobs:
                naive_goal_shard(*job)
        else:
            with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                list(pool.map(naive_goal_shard, *zip(*jobs)))
        return num_goals * sum(policy_mix.values()) / _elapsed(start, clock, workers)


def _elapsed(start: float, clock, workers: int) -> float:
    """Seconds since ``start``; CPU seconds are shared out over the workers, as wall time is."""
    return (clock() - start) / (workers if clock is CLOCKS["cpu"] else 1)


def builder(task: str, num_goals: int, workers: int, policy_mix: dict, noise: float, steps: int, seed: int,
            num_envs: int, clock=time.perf_counter) -> tuple[float, float]:
    """Episodes/s of ``build_preference_set`` on the same goal shards, and its bytes per episode."""
    recipe = PreferenceSetRecipe(train_tasks=(task,), valid_tasks=(), num_goals=num_goals, policy_mix=policy_mix,
                                 action_noise_std=noise, seed=seed, num_envs=num_envs, max_episode_steps=steps)
    with tempfile.TemporaryDirectory() as root:
        start = clock()
        summary = build_preference_set(root, recipe, num_workers=workers, progress=False)
        seconds = _elapsed(start, clock, workers)
    return summary.episodes_built / seconds, summary.bytes_built / summary.episodes_built


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="drawer-open-v3")
    parser.add_argument("--policy-mix", type=json.loads, default=HS22_POLICY_MIX, help="JSON {label: episodes per goal}")
    parser.add_argument("--noise", type=float, default=0.1)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--num-envs", type=int, default=5, help="the builder's batch per goal shard")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--goals-per-worker", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clock", choices=CLOCKS, default="wall",
                        help="cpu: CPU time of this process and its pool workers, split over the workers (shared cores)")
    args = parser.parse_args()
    clock = CLOCKS[args.clock]
    torch.set_num_threads(1)
    goal_positions(args.task)  # both loops read it; build the cache outside the timings

    rows = {}
    for workers in args.workers:
        goals = workers * args.goals_per_worker
        common = (args.task, goals, workers, args.policy_mix, args.noise, args.steps, args.seed)
        rows[f"naive gymnasium loop, {workers} worker(s)"] = (workers, lambda common=common: (naive_loop(*common, clock), None))
        rows[f"rewardpipe dataset builder, {workers} worker(s)"] = (workers, lambda common=common: builder(*common, args.num_envs, clock))
    best = {name: (0.0, None) for name in rows}
    for _ in range(args.repeats):
        for name, (_, measure) in rows.items():
            rate, bytes_per_episode = measure()
            if rate > best[name][0]:
                best[name] = (rate, bytes_per_episode)

    episodes_per_goal = sum(args.policy_mix.values())
    print(f"task {args.task}, {episodes_per_goal} episodes per goal shard x {args.goals_per_worker} shard(s) per worker, "
          f"{args.steps} steps, noise {args.noise}, builder num_envs {args.num_envs}, best of {args.repeats}, 1 torch thread, "
          f"{args.clock} clock")
    print(f"{'configuration':44s} {'episodes/s':>10s} {'per worker':>10s} {'vs naive':>9s}")
    summary = {"task": args.task, "episodes_per_goal": episodes_per_goal, "steps": args.steps, "num_envs": args.num_envs,
               "clock": args.clock}
    ratios = []  # unrounded: 0.8996 is not >= 0.9
    for workers in args.workers:
        naive_rate = best[f"naive gymnasium loop, {workers} worker(s)"][0]
        builder_rate, bytes_per_episode = best[f"rewardpipe dataset builder, {workers} worker(s)"]
        for name, rate in ((f"naive gymnasium loop, {workers} worker(s)", naive_rate),
                           (f"rewardpipe dataset builder, {workers} worker(s)", builder_rate)):
            print(f"{name:44s} {rate:10.2f} {rate / workers:10.2f} {rate / naive_rate:8.3f}x")
        summary[f"naive_eps_{workers}w"] = round(naive_rate, 3)
        summary[f"builder_eps_{workers}w"] = round(builder_rate, 3)
        ratios.append(builder_rate / naive_rate)
        summary[f"builder_vs_naive_{workers}w"] = round(ratios[-1], 4)
        summary["builder_bytes_per_episode"] = round(bytes_per_episode)

    full = PreferenceSetRecipe(max_episode_steps=args.steps)
    full_episodes = sum(len(full.tasks(split)) * full.num_goals * full.episodes_per_goal(split) for split in SPLITS)
    most = max(args.workers)
    summary["full_set_episodes"] = full_episodes
    summary[f"full_set_hours_{most}w"] = round(full_episodes / summary[f"builder_eps_{most}w"] / 3600, 2)
    summary["full_set_gib"] = round(full_episodes * summary["builder_bytes_per_episode"] / 2**30, 2)
    summary["target_builder_ge_0.9x_naive"] = all(ratio >= 0.9 for ratio in ratios)
    print(f"full set: {full_episodes} episodes, ~{summary[f'full_set_hours_{most}w']} h with {most} worker(s) at {args.task}'s rate, "
          f"~{summary['full_set_gib']} GiB on disk")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
