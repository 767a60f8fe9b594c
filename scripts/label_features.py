"""How often does one observation feature alone agree with each task's preference labels?

For every task of a preference set, oracle-labelled pairs of 25-step segments are drawn (as
train-reward draws them) and each feature's rule "prefer the segment where the feature's mean
is larger" is scored against the labels. 0.5 is chance; a feature far above 0.5 on the training
tasks and far below it on a test task is a prior that a reward model learned across the
training tasks carries the wrong way onto that test task (README: hand_y on drawer-open-v3).

    python scripts/label_features.py --root data/preference_sets/seed0-goals5 --out runs/meta/label_features.csv

The observation layout is Meta-World v3's: hand x, y, z (0-2), gripper opening (3), the first
object's position (4-6); the same 18 entries of the previous step follow (18-20: previous hand).
"""
from __future__ import annotations

import argparse
import json

import torch

from pipeline.data.preference_sets import load_task_episodes, read_recipe
from pipeline.io import write_csv_atomic
from pipeline.preferences import gather_segments, label_pairs, make_teacher
from pipeline.runs import seeded_generator

FEATURES = {
    "hand_x": lambda obs: obs[..., 0],
    "hand_y": lambda obs: obs[..., 1],  # forward, away from the robot's base
    "hand_z": lambda obs: obs[..., 2],
    "gripper_opening": lambda obs: obs[..., 3],
    "object_x": lambda obs: obs[..., 4],
    "object_y": lambda obs: obs[..., 5],
    "object_z": lambda obs: obs[..., 6],
    "hand_near_object": lambda obs: -(obs[..., 0:3] - obs[..., 4:7]).norm(dim=-1),
    "hand_speed": lambda obs: (obs[..., 0:3] - obs[..., 18:21]).norm(dim=-1),
}


def feature_agreement(observation: torch.Tensor, label: torch.Tensor) -> dict[str, float]:
    """``[P, 2, k, obs_dim]`` segment pairs and ``[P]`` labels (1: the first preferred) -> each feature's agreement."""
    out = {}
    for name, feature in FEATURES.items():
        means = feature(observation).mean(-1)  # [P, 2]
        out[name] = round(((means[:, 0] > means[:, 1]).float() == label.float()).float().mean().item(), 3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", required=True, help="a set built by `rewardpipe dataset`")
    parser.add_argument("--pairs", type=int, default=2000, help="oracle-labelled pairs per task")
    parser.add_argument("--segment-length", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True, help="a CSV: split, task, then one column per feature")
    args = parser.parse_args()
    torch.set_num_threads(1)
    recipe, rows = read_recipe(args.root), []
    for split in ("train", "valid"):
        for task in recipe.tasks(split):
            episodes = load_task_episodes(args.root, split, task)
            table = label_pairs(episodes, torch.arange(len(episodes)), args.pairs, args.segment_length,
                                make_teacher("oracle"), task, seeded_generator(args.seed, 0))
            pairs = gather_segments(episodes, table.rows, args.segment_length)
            rows.append({"split": split, "task": task, **feature_agreement(pairs["observation"], pairs["label"])})
            print(json.dumps(rows[-1]), flush=True)
    write_csv_atomic(args.out, rows)


if __name__ == "__main__":
    main()
