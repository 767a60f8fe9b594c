"""Per-frame collection time with and without SubgoalReward, for each planner, side by side.

    python benchmarks/transform_overhead.py --task drawer-open-v3 --num-envs 16 --demos 10

One batched env and TorchRL's Collector with a 64-64 tanh MLP policy, ``--frames-per-batch``
frames per batch (PPO's 2048). Each planner's SubgoalReward runs in two places: as the
Collector's ``postproc``, relabelling each collected batch at once (``BatchRelabel``,
what ``rewardpipe train`` runs), and on top of the batched env, once per step.
The progress potentials (``distance="progress"``: on all dims, experiment/progress_potential.yaml,
and on the object's position, experiment/object_progress.yaml) are two more rows. Configurations are interleaved over ``--repeats`` rounds and each keeps its best.
Target: at most 5% overhead for the mean-path, retrieval and both progress rewards. The last line is one JSON object.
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
from transforms import BatchRelabel, SubgoalReward

PLACEMENTS = ("per batch", "per step")  # the Collector's postproc (what PPO runs), or on the env


def seconds_per_frame(task: str, num_envs: int, frames: int, frames_per_batch: int, transform: SubgoalReward | None,
                      placement: str, clock) -> tuple[float, float]:
    """Collection seconds per frame, and the postproc's own seconds per frame (0 unless ``placement`` is per batch)."""
    env = make_batched_env(task, num_envs, seed=0)
    postproc = None
    if placement == "per step":
        env = env.append_transform(transform)
    elif placement == "per batch":
        transform.check_env(env)
        postproc = Clocked(BatchRelabel(transform), clock)
    seconds = 1.0 / collector_frames_per_second(env, frames, frames_per_batch, clock, postproc)
    return seconds, (postproc.seconds / postproc.frames if postproc is not None else 0.0)


class Clocked:
    """A postproc that adds its own time (on ``clock``) to ``seconds`` and the frames it saw to ``frames``.

    Timed after the warm-up batch only, like the Collector's frames/s.
    """

    def __init__(self, postproc, clock):
        self.postproc, self.clock, self.seconds, self.frames, self.calls = postproc, clock, 0.0, 0, 0

    def __call__(self, batch):
        start = self.clock()
        out = self.postproc(batch)
        self.calls += 1
        if self.calls > 1:
            self.seconds += self.clock() - start
            self.frames += batch.numel()
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="drawer-open-v3")
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--frames", type=int, default=8192)
    parser.add_argument("--frames-per-batch", type=int, default=2048, help="PPO's default: 2048")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--clock", choices=CLOCKS, default="wall", help="cpu: this process's CPU time (shared cores)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as root:
        dataset = collect_episodes(root, args.task, {"expert": args.demos}, seed=0, num_envs=min(args.demos, 10), progress=False)
        demos = episode_states(dataset.episodes())
    sequence_model = SequenceModel(OBS_DIM, horizon=1, history_length=4)
    sequence_model.fit(demos, epochs=2)
    rewards = {  # name -> (planner, SubgoalReward's other arguments)
        "mean path": (MeanPath(demos), {}),
        "retrieval (5 neighbours)": (Retrieval(demos, num_neighbours=5), {}),
        "sequence model (H=4)": (sequence_model, {}),
        "progress (10 neighbours)": (Retrieval(demos, num_neighbours=10),
                                     {"distance": "progress", "mode": "potential", "coef": 300.0, "gamma": 1.0}),
        "object progress (dims 4-6)": (Retrieval(demos, num_neighbours=10),
                                       {"distance": "progress", "mode": "potential", "coef": 300.0, "gamma": 1.0,
                                        "dims": [4, 5, 6]}),
    }
    rows = [("no transform", None, "none")]
    rows += [(name, reward, placement) for name, reward in rewards.items() for placement in PLACEMENTS]
    best = dict.fromkeys([(name, placement) for name, _, placement in rows], (float("inf"), 0.0))
    for _ in range(args.repeats):
        for name, reward, placement in rows:
            transform = None if reward is None else SubgoalReward(reward[0], **reward[1])
            seconds = seconds_per_frame(args.task, args.num_envs, args.frames, args.frames_per_batch, transform, placement,
                                        CLOCKS[args.clock])
            best[name, placement] = min(best[name, placement], seconds)

    base = best["no transform", "none"][0]
    print(f"task {args.task}, {args.num_envs} envs, {args.demos} demos, {args.frames} frames in batches of "
          f"{args.frames_per_batch}, best of {args.repeats}, {args.clock} clock")
    print(f"{'SubgoalReward planner':28s} {'placement':>10s} {'us/frame':>9s} {'overhead':>9s} {'its own':>9s}")
    for (name, placement), (value, own) in best.items():
        own_share = f"{own / base:8.1%}" if placement == "per batch" else ""
        print(f"{name:28s} {placement:>10s} {value * 1e6:9.1f} {value / base - 1:8.1%} {own_share:>9s}")
    print("overhead: the row's time per frame over the no-transform row's; its own: the postproc's own clocked time per frame over it")
    summary = {"task": args.task, "num_envs": args.num_envs, "demos": args.demos, "frames_per_batch": args.frames_per_batch,
               "base_us_per_frame": round(base * 1e6, 1), "clock": args.clock}
    for name in rewards:
        short = name.split(" (")[0].replace(" ", "_")
        summary[f"overhead_{short}"] = round(best[name, "per batch"][0] / base - 1, 4)
        summary[f"own_share_{short}"] = round(best[name, "per batch"][1] / base, 4)
        summary[f"overhead_{short}_per_step"] = round(best[name, "per step"][0] / base - 1, 4)
    summary["target_le_5pct_mean_path_retrieval_progress"] = max(
        summary["overhead_mean_path"], summary["overhead_retrieval"], summary["overhead_progress"],
        summary["overhead_object_progress"]) <= 0.05
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
