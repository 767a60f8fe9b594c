"""Per-frame collection time with and without SubgoalReward, for each planner, side by side.

    python benchmarks/transform_overhead.py --task drawer-open-v3 --num-envs 16 --demos 10

One batched env and TorchRL's Collector with a 64-64 tanh MLP policy; the transform sits
on top of the batched env, as in training. Configurations are interleaved over
``--repeats`` rounds and each keeps its best. Target: at most 5% overhead for the
mean-path and retrieval planners. The last line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import tempfile

import torch
from common import CLOCKS, collector_frames_per_second

from pipeline.data import collect_episodes
from pipeline.envs import OBS_DIM, make_batched_env
from pipeline.planners import MeanPath, Retrieval, SequenceModel, episode_states
from transforms import SubgoalReward


def seconds_per_frame(task: str, num_envs: int, frames: int, transform: SubgoalReward | None, clock) -> float:
    env = make_batched_env(task, num_envs, seed=0)
    if transform is not None:
        env = env.append_transform(transform)
    return 1.0 / collector_frames_per_second(env, frames, num_envs * 50, clock)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="drawer-open-v3")
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--frames", type=int, default=6400)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--clock", choices=CLOCKS, default="wall", help="cpu: this process's CPU time (shared cores)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as root:
        dataset = collect_episodes(root, args.task, {"expert": args.demos}, seed=0, num_envs=min(args.demos, 10), progress=False)
        demos = episode_states(dataset.episodes())
    sequence_model = SequenceModel(OBS_DIM, horizon=1, history_length=4)
    sequence_model.fit(demos, epochs=2)
    planners = {
        "mean path": MeanPath(demos),
        "retrieval (5 neighbours)": Retrieval(demos, num_neighbours=5),
        "sequence model (H=4)": sequence_model,
    }
    rows = {"no transform": None} | {name: planner for name, planner in planners.items()}
    best = {name: float("inf") for name in rows}
    for _ in range(args.repeats):
        for name, planner in rows.items():
            transform = None if planner is None else SubgoalReward(planner)
            best[name] = min(best[name], seconds_per_frame(args.task, args.num_envs, args.frames, transform, CLOCKS[args.clock]))

    base = best["no transform"]
    print(f"task {args.task}, {args.num_envs} envs, {args.demos} demos, {args.frames} frames, best of {args.repeats}, {args.clock} clock")
    print(f"{'SubgoalReward planner':28s} {'us/frame':>9s} {'overhead':>9s}")
    for name, value in best.items():
        print(f"{name:28s} {value * 1e6:9.1f} {value / base - 1:8.1%}")
    summary = {"task": args.task, "num_envs": args.num_envs, "demos": args.demos, "base_us_per_frame": round(base * 1e6, 1), "clock": args.clock}
    summary |= {f"overhead_{name.split(' (')[0].replace(' ', '_')}": round(best[name] / base - 1, 4) for name in planners}
    summary["target_le_5pct_mean_path_and_retrieval"] = max(summary["overhead_mean_path"], summary["overhead_retrieval"]) <= 0.05
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
