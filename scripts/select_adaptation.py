"""Pick adaptation settings on selection tasks: mean held-out accuracy of every setting over tasks, K and seeds.

The report's adaptation (75 SGD steps at 0.01) and the strong from-scratch baseline's recipe are
hyperparameters; they are chosen here on tasks that are not test tasks (held-out goals of training
tasks, e.g. a set built with `rewardpipe dataset seed=1 'train_tasks=[]' 'valid_tasks=[window-open-v3,...]'`),
then fixed for the test tasks.

    python scripts/select_adaptation.py 'runs/meta/select/**' --out runs/meta/select/selection.csv

A setting is (init, optimizer, lr, steps, weight_decay, method, prior); its score is the mean of
``post_adaptation/accuracy`` over every task, K and seed it was run at (each setting must have
been run on the same grid). Prints every setting, best first, and the best setting as the last line (JSON).
"""
from __future__ import annotations

import argparse
import json
import statistics

from pipeline.io import write_csv_atomic
from pipeline.meta.report import load_adapt_results

SETTING = ("init_label", "optimizer", "lr", "steps", "weight_decay", "method", "prior")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs_glob", help="folders holding rewardpipe adapt's result.json (** recurses)")
    parser.add_argument("--metric", default="post_adaptation/accuracy")
    parser.add_argument("--out", default=None, help="a CSV of every setting's score")
    args = parser.parse_args()
    groups: dict[tuple, list[dict]] = {}
    for result in load_adapt_results(args.runs_glob, args.metric):
        groups.setdefault(tuple(result.get(key) for key in SETTING), []).append(result)
    grids = {frozenset((r["task"], r["num_queries"], r["seed"]) for r in results) for results in groups.values()}
    if len(grids) > 1:
        raise ValueError(f"the settings were run on {len(grids)} different grids of (task, K, seed); run each on the same")
    rows = []
    for setting, results in groups.items():
        per_k = {}
        for r in results:
            per_k.setdefault(r["num_queries"], []).append(r[args.metric])
        rows.append({**dict(zip(SETTING, setting)), "runs": len(results),
                     "mean": round(statistics.fmean(r[args.metric] for r in results), 4),
                     **{f"K={k}": round(statistics.fmean(v), 4) for k, v in sorted(per_k.items())}})
    rows.sort(key=lambda row: -row["mean"])
    if args.out:
        write_csv_atomic(args.out, rows)
    for row in rows:
        print(", ".join(f"{key}={value}" for key, value in row.items()))
    print(json.dumps(rows[0]))


if __name__ == "__main__":
    main()
