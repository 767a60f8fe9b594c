"""Collection scaling: PPO's frames/s with collector.backend=local and on Ray with 1, 2, ... collectors.

Every configuration is a PPO run of configs/train_ppo.yaml (``env.num_envs`` envs in all, split evenly
over the collectors; no evaluation) and is measured twice, on the wall clock (the Ray workers are
other processes): its collector alone, the learner's weights pushed before every batch as in
training, and whole PPO batches (collection, GAE and the 10 x 32 updates, which stay on the
learner). Configurations are interleaved over ``--repeats`` rounds and each keeps its best round.
The Ray rows run on one local instance with a CPU per collector, or on the cluster at ``--ray-address``.

    python benchmarks/collect_scaling.py --task window-open-v3 --num-envs 8 --collectors 1,2

The collectors step their envs at once while the learner waits (sync collection), so collection
can scale with free cores; the updates cannot, and the last column's bound (Amdahl's, from the
local row's split) is what more collectors on a cluster can give a whole PPO batch at most.
The last line is one JSON object with the figures and the ratios.
"""
from __future__ import annotations

import argparse
import functools
import json
import tempfile
import time

import torch

from pipeline.cli import check_command_line
from pipeline.rl import make_ppo_trainer


def ppo_config(args, run_dir: str, total_frames: int, collectors: int):
    """configs/train.yaml with the run's sizes; ``collectors=0`` is the local backend."""
    backend = ["collector.backend=local"] if collectors == 0 else [
        "collector.backend=ray", f"collector.num_collectors={collectors}",
        *([f"collector.ray_address={args.ray_address}"] if args.ray_address else [])]
    (cfg,) = check_command_line("train", [
        f"env.task={args.task}", f"env.num_envs={args.num_envs}", f"collector.frames_per_batch={args.frames_per_batch}",
        f"collector.total_frames={total_frames}", *backend, f"run_dir={run_dir}", "eval.every_frames=0",
        f"checkpoint.every_frames={total_frames}", "progress=false", f"num_threads={args.threads}",
    ])
    return cfg


def collection_fps(cfg, frames: int) -> float:
    """Frames/s of the run's collector after one warm-up batch, the learner's policy pushed before each batch (ray)."""
    trainer = make_ppo_trainer(cfg)
    collector = trainer.collector
    push = (lambda: None) if cfg.collector.backend == "local" else functools.partial(
        collector.update_policy_weights_, trainer.loss_module.actor_network)
    push()
    batches = iter(collector)
    next(batches)
    collected, start = 0, time.perf_counter()
    while collected < frames:
        push()
        collected += next(batches).numel()
    rate = collected / (time.perf_counter() - start)
    collector.shutdown()
    return rate


def training_fps(cfg) -> float:
    """Frames/s of whole PPO batches (collection, GAE, updates), the first batch not timed."""
    trainer = make_ppo_trainer(cfg)
    stamps = []
    trainer.register_op("post_steps", lambda: stamps.append(time.perf_counter()))
    trainer.train()
    return (len(stamps) - 1) * cfg.collector.frames_per_batch / (stamps[-1] - stamps[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="window-open-v3")
    parser.add_argument("--num-envs", type=int, default=8, help="envs in all, split over the collectors")
    parser.add_argument("--frames-per-batch", type=int, default=2048)
    parser.add_argument("--frames", type=int, default=8192, help="timed frames per measurement, after one warm-up batch")
    parser.add_argument("--collectors", default="1,2", help="Ray collector counts (each must divide --num-envs)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="the learner's torch threads (num_threads)")
    parser.add_argument("--ray-address", default=None, help="a Ray cluster to run the Ray rows on (default: a local instance)")
    args = parser.parse_args()
    import ray

    counts = [int(count) for count in args.collectors.split(",")]
    if args.frames < args.frames_per_batch or args.frames % args.frames_per_batch:
        parser.error(f"--frames={args.frames} must be a positive multiple of --frames-per-batch={args.frames_per_batch}")
    torch.set_num_threads(args.threads)
    ray.init(**({"address": args.ray_address} if args.ray_address else {"num_cpus": max(counts)}),
             include_dashboard=False, log_to_driver=False)
    rows = {"local": 0, **{f"ray x{count}": count for count in counts}}
    collect, train = dict.fromkeys(rows, 0.0), dict.fromkeys(rows, 0.0)
    total = args.frames + args.frames_per_batch  # the warm-up batch, then the timed ones
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for repeat in range(args.repeats):
                for name, count in rows.items():
                    run = f"{tmp}/{repeat}-{count}"
                    collect[name] = max(collect[name], collection_fps(ppo_config(args, f"{run}-c", total, count), args.frames))
                    train[name] = max(train[name], training_fps(ppo_config(args, f"{run}-t", total, count)))
    finally:
        ray.shutdown()

    local, first = collect["local"], f"ray x{counts[0]}"
    batch_s, collect_s = args.frames_per_batch / train["local"], args.frames_per_batch / local
    update_s = max(batch_s - collect_s, 0.0)  # the learner's share of a local batch: no collector count shortens it

    def bound(count: int) -> float:
        return batch_s / (collect_s / count + update_s)

    print(f"task {args.task}, {args.num_envs} envs in all, {args.frames} timed frames in batches of {args.frames_per_batch}, "
          f"best of {args.repeats}, {args.threads} learner thread(s), wall clock, Ray at {args.ray_address or 'a local instance'}")
    print(f"{'configuration':16s} {'collect f/s':>11s} {'vs local':>9s} {f'vs {first}':>9s} {'PPO f/s':>8s} {'vs local':>9s} "
          f"{'Amdahl bound':>13s}")
    for name, count in rows.items():
        amdahl = f"{bound(count):12.2f}x" if count else ""
        print(f"{name:16s} {collect[name]:11.0f} {collect[name] / local:8.2f}x {collect[name] / collect[first]:8.2f}x "
              f"{train[name]:8.0f} {train[name] / train['local']:8.2f}x {amdahl:>13s}")
    summary = {"task": args.task, "num_envs": args.num_envs, "frames_per_batch": args.frames_per_batch, "frames": args.frames,
               "repeats": args.repeats, "ray_address": args.ray_address,
               "local_collect_fps": round(local), "local_ppo_fps": round(train["local"]),
               "local_update_share": round(update_s / batch_s, 3)}
    for name, count in rows.items():
        if count:
            summary |= {f"ray{count}_collect_fps": round(collect[name]), f"ray{count}_ppo_fps": round(train[name]),
                        f"ray{count}_collect_vs_local": round(collect[name] / local, 3),
                        f"ray{count}_collect_vs_ray{counts[0]}": round(collect[name] / collect[first], 3),
                        f"ray{count}_ppo_vs_local": round(train[name] / train["local"], 3),
                        f"ray{count}_ppo_amdahl_bound": round(bound(count), 3)}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
