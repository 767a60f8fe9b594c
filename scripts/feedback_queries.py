"""Few-shot preference RL against PEBBLE in success: final success against the query budget, per method.

Reads SAC runs with online feedback (``rewardpipe train +experiment=sac_pebble|sac_few_shot feedback.budget=B``),
groups them by ``name`` and ``feedback.budget``, and gives per method and budget the mean ± std over seeds of
the training episodes' success over the last ``--last`` fraction of frames and of the deterministic evaluations
in that window (and the env return there), Welch's p of each method against ``--baseline`` at the same budget, the fewest queries
with which each method's mean reaches ``--target``, and how many times fewer than the baseline's that is (issue 16: >= 4x). Writes ``table.csv``, ``queries_to_target.csv`` and the
figure (PNG, PDF) into ``--out``; prints both tables as markdown.

    python scripts/feedback_queries.py 'runs/sac-feedback/door-close-v3/*' --out docs/figures/sac-feedback-door-close-v3
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from pipeline.io import write_csv_atomic
from pipeline.plot import load_runs, save_figure, welch_p, window_mean

METRICS = {"train success": "train/episode_success", "eval success": "eval/success_rate", "env return": "train/episode_return"}
SUCCESS = ("train success", "eval success")  # what the target is about; the env return tells runs apart when none succeeds


def logged_frames(run) -> float:
    """The last frame any metric of ``run`` was logged at: a resumed run's episodes may end a batch before its last
    frame (a stop at 19.6k frames shifts them by 400), its evaluation and optimiser steps do not."""
    return max(frames.max() for frames, _ in run.curves.values())


def summarise(runs, last: float, baseline: str, at_frames: int | None = None) -> list[dict]:
    """One row per (method, budget): seeds, mean and std of each metric's window mean, Welch's p against ``baseline``.

    The window is the last ``last`` of each run's frames, or of its first ``at_frames`` (a run extended past them is
    read as it stood there: the same budget for runs of different lengths).
    """
    groups: dict[tuple[str, int], list] = {}
    for run in runs:
        groups.setdefault((run.variant[0], int(run.variant[1])), []).append(run)
    values = {}
    for key, members in groups.items():
        for label, metric in METRICS.items():
            means = []
            for run in members:
                frames, curve = run.curves[metric]
                end = frames.max() if at_frames is None else min(frames.max(), at_frames)
                mean = window_mean(frames, curve, (end * (1 - last), end))
                if mean is not None:
                    means.append(mean)
            values[key, label] = means
    rows = []
    for (method, budget) in sorted(groups, key=lambda key: (key[0], key[1])):
        row = {"method": method, "queries": budget, "seeds": len(groups[method, budget])}
        for label in METRICS:
            own = values[(method, budget), label]
            row[f"{label} mean"] = float(np.mean(own)) if own else None
            row[f"{label} std"] = float(np.std(own)) if own else None
            other = values.get(((baseline, budget), label))
            row[f"{label} p vs {baseline}"] = None if method == baseline or not other else welch_p(own, other)
        rows.append(row)
    return rows


def queries_to_target(rows: list[dict], target: float, baseline: str | None = None) -> list[dict]:
    """Per method and metric, the fewest queries whose mean reaches ``target`` (None: no budget run does), and with a
    ``baseline`` how many times fewer than the baseline's those are: ``"> x"`` where the baseline reaches the target
    at no budget it was run at (a lower bound from its largest), None where the method does not reach it."""
    budgets: dict[str, list[int]] = {}
    reached: dict[tuple[str, str], int | None] = {}
    for method in sorted({row["method"] for row in rows}):
        own = sorted((row for row in rows if row["method"] == method), key=lambda row: row["queries"])
        budgets[method] = [row["queries"] for row in own]
        for label in SUCCESS:
            enough = [row["queries"] for row in own if (row[f"{label} mean"] or 0.0) >= target]
            reached[method, label] = enough[0] if enough else None
    out = []
    for method, run in budgets.items():
        entry = {"method": method, "budgets run": " ".join(map(str, run))}
        for label in SUCCESS:
            entry[f"{label} >= {target}"] = reached[method, label]
        if baseline in budgets:
            for label in SUCCESS:
                own, base = reached[method, label], reached[baseline, label]
                entry[f"{label}: {baseline}'s queries / these"] = (
                    None if own is None or method == baseline else
                    round(base / own, 2) if base is not None else f"> {max(budgets[baseline]) / own:g}")
        out.append(entry)
    return out


def _markdown(rows: list[dict]) -> str:
    header = list(rows[0])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        cells = [f"{value:.2f}" if isinstance(value, float) else ("-" if value is None else str(value)) for value in row.values()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(rows: list[dict], title: str | None) -> Figure:
    fig = Figure(figsize=(13.0, 3.8), layout="constrained")
    for axes, label in zip(fig.subplots(1, len(METRICS)), METRICS):
        for method in sorted({row["method"] for row in rows}):
            own = sorted((row for row in rows if row["method"] == method), key=lambda row: row["queries"])
            queries = [row["queries"] for row in own]
            mean = np.array([row[f"{label} mean"] for row in own], dtype=float)
            std = np.array([row[f"{label} std"] for row in own], dtype=float)
            axes.errorbar(queries, mean, yerr=std, marker="o", capsize=3, label=method)  # seeds per point: table.csv
        axes.set(xscale="log", xlabel="queries", ylabel=f"final {label}", title=label)
        if label in SUCCESS:
            axes.set_ylim(-0.05, 1.05)
        axes.grid(alpha=0.3)
        axes.legend(fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs_glob", help="run dirs of SAC with feedback, e.g. 'runs/sac-feedback/door-close-v3/*'")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--last", type=float, default=0.1, help="the window: this fraction of each run's frames, at its end")
    parser.add_argument("--baseline", default="sac-pebble")
    parser.add_argument("--target", type=float, default=0.8)
    parser.add_argument("--title", default=None)
    parser.add_argument("--min-frames", type=int, default=0, help="leave out runs that have not logged this many frames yet")
    parser.add_argument("--at-frames", type=int, default=None,
                        help="score every run over the last --last of its first this many frames (runs extended past them "
                             "as they stood there); default: each run's own end")
    args = parser.parse_args()
    if not 0 < args.last <= 1:
        parser.error(f"--last must be in (0, 1], got {args.last}")
    if args.at_frames is not None and args.at_frames < 1:
        parser.error(f"--at-frames must be >= 1, got {args.at_frames}")

    runs = load_runs(runs_glob=args.runs_glob, group_by=["name", "feedback.budget"], metrics=list(METRICS.values()))
    unfinished = [run for run in runs if logged_frames(run) < args.min_frames]
    for run in unfinished:
        print(f"left out (fewer than {args.min_frames} frames logged): {run.path}")
    runs = [run for run in runs if run not in unfinished]
    if not runs:
        parser.error(f"no run under {args.runs_glob!r} has logged {args.min_frames} frames")
    rows = summarise(runs, args.last, args.baseline, args.at_frames)
    reached = queries_to_target(rows, args.target, args.baseline)
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv_atomic(args.out / "table.csv", rows)
    write_csv_atomic(args.out / "queries_to_target.csv", reached)
    print(_markdown(rows), end="\n\n")
    print(_markdown(reached))
    for path in save_figure(figure(rows, args.title), args.out / "success_against_queries"):
        print(path)


if __name__ == "__main__":
    main()
