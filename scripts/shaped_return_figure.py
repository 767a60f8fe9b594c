"""How report 000 read its figure: the shaped return its agent was trained on, beside the env's return.

Draws, mean ± std over seeds, vanilla PPO's env return, and for each subgoal variant both its
env return (``train/episode_return``) and its shaped return (``train/shaped_return``: env reward
plus the subgoal term, what the agent maximised). PNG and PDF.

    python scripts/shaped_return_figure.py runs/train-51k/window-open-v3 docs/figures/window-open-v3-51k/shaped_return \\
        --variants vanilla report_cosine progress_potential
"""
from __future__ import annotations

import argparse
from pathlib import Path

from matplotlib.figure import Figure

from pipeline.plot import load_runs, mean_curve, save_figure


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="a folder of run dirs named <variant>-seed<n>")
    parser.add_argument("out", type=Path, help="the figure's path without suffix")
    parser.add_argument("--variants", nargs="+", default=["vanilla", "report_cosine"])
    parser.add_argument("--title", default=None)
    args = parser.parse_args()

    figure = Figure(figsize=(6.4, 4.0), layout="constrained")
    axes = figure.add_subplot()
    for variant in args.variants:
        metrics = ["train/episode_return"] + ([] if variant == "vanilla" else ["train/shaped_return"])
        runs = load_runs(runs_glob=str(args.root / f"{variant}-seed*"), group_by=["name"], metrics=metrics)
        for metric in metrics:
            frames, mean, std = mean_curve([run.curves[metric] for run in runs])
            label = f"{runs[0].variant[0]}: {'shaped' if metric.endswith('shaped_return') else 'env'} return ({len(runs)} seeds)"
            (line,) = axes.plot(frames, mean, label=label, linestyle="--" if metric.endswith("shaped_return") else "-")
            axes.fill_between(frames, mean - std, mean + std, color=line.get_color(), alpha=0.15, linewidth=0)
    axes.set(xlabel="frames", ylabel="episode return", title=args.title)
    axes.grid(alpha=0.3)
    axes.legend(fontsize="small")
    for path in save_figure(figure, args.out):
        print(path)


if __name__ == "__main__":
    main()
