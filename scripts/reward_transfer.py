"""Which training tasks' preferences rank a test task's segments the wrong way?

A reward ensemble is trained from scratch on the oracle-labelled pairs of one *source* (a
training task, or several pooled) and scored, without adaptation, on held-out pairs of each
*target* task. 0.5 is chance; well below it means the source's labels reward what the
target's labels punish (drawer-close-v3 moving the drawer in, drawer-open-v3 out). The
meta-inits score below chance on some ML10 test tasks before adaptation (README), and this
matrix says which of the training tasks can teach them that.

    python scripts/reward_transfer.py --root data/preference_sets/seed0-goals5 --out runs/meta/transfer

Writes ``transfer.csv`` (source, target, seed, accuracy), ``transfer_mean.csv`` and a heatmap
(``transfer.png``/``.pdf``). A source ``all`` pools every training task; ``all-but`` pools all
except ``--exclude``. Pairs and held-out splits are drawn as train-reward draws them
(``pipeline.preferences.label_pairs``), one generator stream per (seed, task).
"""
from __future__ import annotations

import argparse
import json
import zlib
from pathlib import Path

import torch
from tqdm.auto import tqdm

from pipeline.data.preference_sets import load_task_episodes, read_recipe
from pipeline.io import write_csv_atomic
from pipeline.preferences import gather_segments, label_pairs, make_teacher, split_episodes
from pipeline.rewards.bradley_terry import evaluate_reward_model, train_reward_model
from pipeline.rewards.model import RewardEnsemble
from pipeline.runs import seeded_generator


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", required=True, help="a set built by `rewardpipe dataset`")
    parser.add_argument("--targets", nargs="*", default=None, help="tasks of the valid split (default: all of them)")
    parser.add_argument("--exclude", nargs="*", default=["drawer-close-v3", "door-open-v3"],
                        help="training tasks left out of the 'all-but' source")
    parser.add_argument("--pairs", type=int, default=500, help="training pairs per source task")
    parser.add_argument("--heldout-pairs", type=int, default=1000, help="held-out pairs per target task")
    parser.add_argument("--epochs", type=int, default=50)
    parser.add_argument("--segment-length", type=int, default=25)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--pooled", action=argparse.BooleanOptionalAction, default=True,
                        help="also the 'all' and 'all-but' sources (each trains on 10x the pairs: most of the run's time)")
    parser.add_argument("--num-threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--out", required=True)
    return parser.parse_args()


def task_stream(task: str) -> int:
    """A generator stream per task, stable across runs (Python's ``hash`` of a str is not)."""
    return 2 + zlib.crc32(task.encode())


def labelled_segments(root: str, split: str, task: str, num_pairs: int, k: int, seed: int, heldout: bool):
    """Oracle-labelled pairs of one task: from its held-out episodes (targets) or all of them (sources)."""
    episodes = load_task_episodes(root, split, task)
    generator = seeded_generator(seed, task_stream(task))
    _, heldout_index = split_episodes(len(episodes), 0.2, generator)
    index = heldout_index if heldout else torch.arange(len(episodes))
    table = label_pairs(episodes, index, num_pairs, k, make_teacher("oracle"), task, generator)
    return gather_segments(episodes, table.rows, k)


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.num_threads)
    recipe = read_recipe(args.root)
    targets = args.targets or list(recipe.valid_tasks)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sources = {task: [task] for task in recipe.train_tasks}
    if args.pooled:
        sources["all"] = list(recipe.train_tasks)
        sources["all-but"] = [task for task in recipe.train_tasks if task not in args.exclude]
    rows = []
    for seed in args.seeds:
        heldout = {task: labelled_segments(args.root, "valid", task, args.heldout_pairs, args.segment_length, seed, True)
                   for task in targets}
        train = {task: labelled_segments(args.root, "train", task, args.pairs, args.segment_length, seed, False)
                 for task in recipe.train_tasks}
        for name, tasks in tqdm(sources.items(), desc=f"seed {seed}"):
            pairs = torch.cat([train[task] for task in tasks])
            model = RewardEnsemble(seed=seed)
            train_reward_model(model, pairs, None, args.epochs, seed=seed, progress=False)
            for target in targets:
                accuracy = evaluate_reward_model(model, heldout[target], batch_size=1024)["accuracy"].item()
                rows.append({"source": name, "target": target, "seed": seed, "accuracy": round(accuracy, 4)})
    write_csv_atomic(out / "transfer.csv", rows)
    means = mean_rows(rows)
    write_csv_atomic(out / "transfer_mean.csv", means)
    plot(means, list(sources), targets, out / "transfer", args)
    print(json.dumps({"sources": list(sources), "targets": targets, "seeds": args.seeds,
                      "below_chance": [f"{r['source']}->{r['target']}" for r in means if r["mean"] < 0.45]}))


def mean_rows(rows: list[dict]) -> list[dict]:
    grouped: dict[tuple[str, str], list[float]] = {}
    for row in rows:
        grouped.setdefault((row["source"], row["target"]), []).append(row["accuracy"])
    return [{"source": source, "target": target, "mean": round(float(torch.tensor(acc).mean()), 3),
             "std": round(float(torch.tensor(acc).std(correction=0)), 3), "seeds": len(acc)}
            for (source, target), acc in grouped.items()]


def plot(means: list[dict], sources: list[str], targets: list[str], stem: Path, args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = torch.full((len(sources), len(targets)), float("nan"))
    for row in means:
        grid[sources.index(row["source"]), targets.index(row["target"])] = row["mean"]
    fig, ax = plt.subplots(figsize=(1.4 * len(targets) + 3, 0.45 * len(sources) + 1.5))
    image = ax.imshow(grid.numpy(), cmap="RdBu", vmin=0.0, vmax=1.0, aspect="auto")
    for i in range(len(sources)):
        for j in range(len(targets)):
            ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(targets)), targets, rotation=30, ha="right")
    ax.set_yticks(range(len(sources)), [s if s != "all-but" else f"all but {', '.join(args.exclude)}" for s in sources])
    ax.set_xlabel("target (held-out pairs, no adaptation)")
    ax.set_ylabel("source (training pairs)")
    ax.set_title(f"accuracy of a reward ensemble trained on the source, {len(args.seeds)} seeds")
    fig.colorbar(image, ax=ax, label="held-out accuracy (0.5: chance)")
    fig.tight_layout()
    for suffix in (".png", ".pdf"):
        fig.savefig(stem.with_suffix(suffix), dpi=130)
    plt.close(fig)


if __name__ == "__main__":
    main()
