"""Rank adaptation recipes (optimizer, lr, steps, weight decay, query selection) by held-out accuracy over their runs.

Issue 15 asks for the recipe that is best for each init to be chosen on held-out goals of the
meta-training tasks, never on the test tasks: ``scripts/select_adaptation.sh`` runs a grid of
recipes there, the query-selection ``method`` among them (which queries to ask is as much a
choice as how to fit the ensemble to them); this script reads the runs' ``result.json`` files,
averages each recipe's post-adaptation accuracy over every (task, K, seed) it was run on, and
writes one row per (init, recipe), best first. A recipe's score is only compared with recipes run on the same
(task, K, seed) cells: a recipe that misses a cell another recipe of its init has is refused.

    python scripts/adapt_recipes.py --runs 'runs/select/adapt/**' --out runs/select/recipes.csv

The last line is one JSON object: the best recipe per init.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pipeline.io import write_csv_atomic  # noqa: E402
from pipeline.meta.report import RECIPE_KEYS, adapt_recipe, init_label, load_adapt_results  # noqa: E402

RECIPE = (*RECIPE_KEYS, "method")
CELL = ("task", "num_queries", "seed")


def recipe_rows(results: list[dict], metric: str) -> list[dict]:
    """One row per (init, recipe) of ``load_adapt_results``'s results: mean and std over its cells, the mean per K,
    best first within each init."""
    runs = defaultdict(dict)  # (init, recipe) -> {cell: accuracy}
    for result in results:
        init = init_label(result["init"], archived_near=result["path"])  # the recipe, optimiser included, is the row's other half
        runs[init, (*adapt_recipe(result).values(), result["method"])][tuple(result[key] for key in CELL)] = result[metric]
    rows = []
    for init in sorted({init for init, _ in runs}):
        recipes = {recipe: cells for (name, recipe), cells in runs.items() if name == init}
        every_cell = set().union(*recipes.values())
        for recipe, cells in recipes.items():
            if set(cells) != every_cell:
                missing = sorted(every_cell - set(cells))[:3]
                raise ValueError(f"init {init} recipe {dict(zip(RECIPE, recipe))} lacks {len(every_cell - set(cells))} "
                                 f"(task, K, seed) cells the others have, e.g. {missing}; run the whole grid")
            values = np.array(list(cells.values()))
            per_k = defaultdict(list)
            for (_, k, _), value in cells.items():
                per_k[k].append(value)
            rows.append({"init": init, **dict(zip(RECIPE, recipe)), "mean": float(values.mean()),
                         "std": float(values.std()), "cells": len(values),
                         **{f"K{k}": float(np.mean(v)) for k, v in sorted(per_k.items())}})
    return sorted(rows, key=lambda row: (row["init"], -row["mean"]))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", required=True, help="glob of adapt run folders (each with a result.json)")
    parser.add_argument("--out", required=True, help="the CSV to write, one row per (init, recipe)")
    parser.add_argument("--metric", default="post_adaptation/accuracy", help="a result.json key")
    args = parser.parse_args(argv)
    try:  # plot-adapt's reader: every result.json under the glob, each checked for the keys and the metric
        results = load_adapt_results(args.runs, args.metric)
    except ValueError as error:
        raise SystemExit(f"--runs {args.runs!r} matches no folder with a result.json" if "no result.json" in str(error)
                         else str(error)) from None
    rows = recipe_rows(results, args.metric)
    columns = list(dict.fromkeys(key for row in rows for key in row))  # inits run at other Ks add columns
    write_csv_atomic(args.out, rows, columns)
    best = {}
    for row in rows:
        recipe = ", ".join(f"{key} {row[key]}" for key in RECIPE)
        ks = "  ".join(f"{key} {value:.3f}" for key, value in row.items() if key.startswith("K"))
        print(f"{row['init']:<24} {recipe:<58} {row['mean']:.3f} +- {row['std']:.3f} ({row['cells']} runs)  {ks}")
        best.setdefault(row["init"], {key: row[key] for key in (*RECIPE, "mean")})
    print(json.dumps(best))


if __name__ == "__main__":
    main()
