"""``rewardpipe plot-adapt``: held-out accuracy against the number of queries K, per init and prior (the report's Figures 3-8).

A run is a folder written by ``rewardpipe adapt``, read through its ``result.json`` (task,
init, method, K, prior, seed, held-out metrics). Its *init* is named by what it adapted:
``scratch``, or the ``algorithm`` of the ``rewardpipe pretrain`` run whose
``reward_ensemble.safetensors`` it started from (that run's ``config.yaml``, or its copy in the archive of runs/), or else the
checkpoint's folder name. Runs of one (task, prior, method, init, K) differ by seed: a
point is their mean ± std (numpy's, ``ddof=0``).

Per (task, prior, method), one figure (PNG and PDF) draws each init's curve against K on a
log axis. ``table.csv`` holds every point; ``queries_saved.csv`` answers how many queries a
meta-init saves: for each K of the reference init (``scratch``), the reference's mean
accuracy there, and the smallest K at which the init's mean curve, linearly interpolated in
log K between the Ks it was run at, first reaches it. ``queries_saved`` is the reference's K
minus that K. Where the init is at or above the target already at its smallest K, the K
needed is only known to be at most that K (``at_most: true``, saved queries a lower bound);
where it never reaches the target within its Ks, the K needed is empty.

``table.md`` holds the same points as one markdown table per task (init and prior against K, mean ± std).
``differences.csv`` compares each init with the reference at every K and prior both were run at: the difference of
their means and Welch's p over their seeds (``reference=maml-10steps`` asks whether a variant beats MAML's init).
``targets.csv`` checks issue 15's claims (:data:`QUERY_TARGETS`) per (task, method, init): the init's mean at a few
queries against the reference's at many, the margin, Welch's p over their seeds, and whether it is met.
"""
from __future__ import annotations

import glob
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from pipeline.io import read_config_yaml, write_bytes_atomic, write_csv_atomic
from pipeline.plot import welch_p
from pipeline.runs import RUN_CONFIG

__all__ = ["AdaptPoint", "QueryTarget", "QUERY_TARGETS", "RECIPE_KEYS", "adapt_recipe", "init_config", "init_label", "load_adapt_results", "adapt_points", "queries_needed",
           "queries_saved_rows", "target_rows", "difference_rows", "targets_met", "markdown_tables", "report_adaptation", "preflight"]

RESULT = "result.json"
_KEYS = ("task", "init", "method", "num_queries", "prior", "seed")


@dataclass(frozen=True)
class AdaptPoint:
    """One point of a curve: the mean ± std over seeds of a metric of the runs of one (task, prior, method, init, K)."""

    task: str
    prior: str
    method: str
    init: str
    num_queries: int
    mean: float
    std: float
    seeds: int
    values: tuple[float, ...] = ()  # per seed, for significance tests


@dataclass(frozen=True)
class QueryTarget:
    """A claim on a meta-init: its mean at ``init_k`` queries (prior ``init_prior``) is at or above the reference's at
    ``reference_k`` (prior ``reference_prior``); with ``every_k``, also at or above it at every K both were run at."""

    name: str
    init_prior: str
    init_k: int
    reference_prior: str
    reference_k: int
    every_k: bool = False


QUERY_TARGETS = (  # issue 15's targets; the reference is the strong from-scratch baseline
    QueryTarget("25 queries reach the reference's 100", "none", 25, "none", 100, every_k=True),
    QueryTarget("prior data: 10 queries reach the reference's 200", "reweighted", 10, "none", 200),
    QueryTarget("prior data: 10 queries reach the reference's 200 with the same prior data", "reweighted", 10, "reweighted", 200),
)


REPORT_LR, REPORT_STEPS = 0.01, 75  # the report's adaptation (configs/adapt.yaml): an SGD recipe is named by how it differs
RECIPE_KEYS = {"optimizer": "sgd", "lr": REPORT_LR, "steps": REPORT_STEPS, "weight_decay": 0.0, "adapt_layers": "all",
               "learned_lr": False}  # what an adapt run's result.json holds of its recipe; defaults: runs from before a key


def adapt_recipe(result: dict) -> dict:
    """The recipe (:data:`RECIPE_KEYS`) an adapt run's ``result.json`` was adapted with."""
    return {key: result.get(key, default) for key, default in RECIPE_KEYS.items()}


def init_config(init: str, archived_near: str | Path | None = None) -> Path | None:
    """The ``config.yaml`` of the pretrain run a meta-init came from: beside ``init``, or, once ``runs/`` is gone, where
    ``scripts/archive_runs.sh`` copied it (``runs/<x>`` to ``<archive>/<x>``, the archive a folder above the result
    ``archived_near``, so that the same results keep the same labels after runs/ is lost); None where neither has one."""
    beside = Path(init).parent / RUN_CONFIG
    if beside.exists():
        return beside
    if archived_near is None or Path(init).parts[:1] != ("runs",):
        return None
    under_runs = beside.relative_to("runs")
    return next((folder / under_runs for folder in Path(archived_near).resolve().parents
                 if (folder / under_runs).exists()), None)


def init_label(init: str, optimizer: str = "sgd", adapt_layers: str = "all", lr: float = REPORT_LR,
               steps: int = REPORT_STEPS, learned_lr: bool = False, weight_decay: float = 0.0,
               archived_near: str | Path | None = None) -> str:
    """``scratch``, the pretrain run's ``algorithm`` (its ``config.yaml``, :func:`init_config`) with the training
    tasks it left out (``maml-without-drawer-close-door-open``), or the checkpoint's folder; then the recipe where it
    is not the report's 75 SGD steps at 0.01: ``-adam`` (Adam's own lr and steps: ``scratch-adam``, the strong
    from-scratch baseline), for SGD ``-lr<lr>``, ``-<steps>steps`` (``maml-10steps``) or ``-learned-lr`` (a Meta-SGD
    init's step sizes), ``-wd<weight decay>`` where it has one, and ``-last`` when it adapted the output layer alone
    (``maml-lr0.1-last``)."""
    if optimizer != "sgd":
        suffix = f"-{optimizer}"
    else:
        suffix = ("-learned-lr" if learned_lr else "" if lr == REPORT_LR else f"-lr{lr:g}") + \
                 ("" if steps == REPORT_STEPS else f"-{steps}steps")
    suffix += ("" if weight_decay == 0 else f"-wd{weight_decay:g}") + ("" if adapt_layers == "all" else f"-{adapt_layers}")
    if init == "scratch":
        return init + suffix
    config = init_config(init, archived_near)
    if config is not None:
        settings = read_config_yaml(config)
        algorithm, excluded = settings.get("algorithm"), settings.get("exclude_tasks")
        if algorithm:
            without = f"-without-{'-'.join(task.removesuffix('-v3') for task in excluded)}" if excluded else ""
            return algorithm + ("-mirrored" if settings.get("mirror_tasks") else "") + without + suffix
    return Path(init).parent.name + suffix


def load_adapt_results(runs_glob: str, metric: str) -> list[dict]:
    """Every ``result.json`` under the folders ``runs_glob`` matches (``**`` recurses), with its ``init_label``.

    Raises:
        ValueError: one line, when none is found or one lacks a key or the metric.
    """
    paths = sorted({Path(path) for pattern in (runs_glob, f"{runs_glob.rstrip('/')}/**/{RESULT}")
                    for path in glob.glob(pattern, recursive=True) if Path(path).name == RESULT})
    if not paths:
        raise ValueError(f"no {RESULT} under {runs_glob!r}: run rewardpipe adapt first, or point runs_glob at its runs")
    results = []
    for path in paths:
        try:
            result = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"{path} is not a readable {RESULT} ({error})") from None
        missing = [key for key in (*_KEYS, metric) if key not in result]
        if missing:
            raise ValueError(f"{path} has no {', '.join(missing)}; known metrics: "
                             f"{', '.join(key for key in result if key.startswith(('pre_', 'post_')))}")
        results.append({**result, "init_label": init_label(result["init"], **adapt_recipe(result), archived_near=path),
                        "path": str(path.parent)})
    return results


def adapt_points(results: Sequence[dict], metric: str) -> list[AdaptPoint]:
    """The mean ± std over seeds of ``metric`` per (task, prior, method, init, K), sorted by those keys."""
    groups: dict[tuple, list[float]] = {}
    recipes: dict[tuple, tuple] = {}
    for result in results:
        key = (result["task"], result["prior"], result["method"], result["init_label"], int(result["num_queries"]))
        groups.setdefault(key, []).append(float(result[metric]))
        recipe = tuple(adapt_recipe(result).items())
        if recipes.setdefault(key, recipe) != recipe:  # a label must name one recipe, or its seeds would mix two
            raise ValueError(f"{result['init_label']} on {key[0]} at K={key[4]} covers two recipes, {dict(recipes[key])} "
                             f"and {dict(recipe)} ({result['path']}); keep one recipe per init under runs_glob")
    return [AdaptPoint(*key, float(np.mean(values)), float(np.std(values)), len(values), tuple(values))
            for key, values in sorted(groups.items())]


def queries_needed(ks: Sequence[int], means: Sequence[float], target: float) -> tuple[float | None, bool]:
    """The smallest K at which the curve ``(ks, means)`` reaches ``target``, interpolated linearly in log K.

    Returns ``(K, at_most)``: ``at_most`` when the curve is at or above ``target`` already at its
    first K (the K needed is at most that); ``(None, False)`` when it never reaches it.

    Examples:
        >>> needed, at_most = queries_needed([10, 100], [0.6, 0.8], 0.7)  # halfway in log K: sqrt(10 * 100)
        >>> round(needed, 2), at_most
        (31.62, False)
        >>> queries_needed([10, 100], [0.9, 0.95], 0.7), queries_needed([10, 100], [0.5, 0.6], 0.7)
        ((10.0, True), (None, False))
    """
    if means[0] >= target:
        return float(ks[0]), True
    for (k0, m0), (k1, m1) in zip(zip(ks, means), zip(ks[1:], means[1:])):
        if m1 >= target:
            fraction = (target - m0) / (m1 - m0)
            return float(math.exp(math.log(k0) + fraction * (math.log(k1) - math.log(k0)))), False
    return None, False


def queries_saved_rows(points: Sequence[AdaptPoint], reference: str = "scratch") -> list[dict]:
    """Per (task, prior, method, init other than ``reference``) and per K of the reference: the queries the init saves."""
    curves: dict[tuple, dict[str, list[AdaptPoint]]] = {}
    for point in points:
        curves.setdefault((point.task, point.prior, point.method), {}).setdefault(point.init, []).append(point)
    rows = []
    for (task, prior, method), inits in curves.items():
        if reference not in inits:
            continue
        for init, curve in inits.items():
            if init == reference:
                continue
            ks, means = [p.num_queries for p in curve], [p.mean for p in curve]
            for target in inits[reference]:
                needed, at_most = queries_needed(ks, means, target.mean)
                rows.append({"task": task, "prior": prior, "method": method, "init": init,
                             f"{reference}_K": target.num_queries, f"{reference}_accuracy": round(target.mean, 4),
                             "init_K_needed": None if needed is None else round(needed, 1), "at_most": at_most,
                             "queries_saved": None if needed is None else round(target.num_queries - needed, 1)})
    return rows


def target_rows(points: Sequence[AdaptPoint], reference: str, targets: Sequence[QueryTarget] = QUERY_TARGETS) -> list[dict]:
    """Per target, (task, method) and init (not ``reference`` nor another from-scratch one), where both points exist:
    the two means, the init's margin over the reference, Welch's p over their seeds, and whether it is met."""
    curves = _curves(points)
    rows = []
    for target in targets:
        for (task, prior, method, init), curve in sorted(curves.items()):
            base_curve = curves.get((task, target.reference_prior, method, reference), {})
            if prior != target.init_prior or init.startswith("scratch") or target.init_k not in curve \
                    or target.reference_k not in base_curve:
                continue
            point, base = curve[target.init_k], base_curve[target.reference_k]
            lowest = None
            if target.every_k:  # the init against the reference at every K both were run at, with the init's prior
                same_prior = curves.get((task, prior, method, reference), {})
                lowest = round(min(curve[k].mean - same_prior[k].mean for k in curve.keys() & same_prior.keys()), 4)
            rows.append({"target": target.name, "task": task, "method": method, "init": init,
                         "init_mean": round(point.mean, 4), "reference_mean": round(base.mean, 4),
                         "margin": round(point.mean - base.mean, 4), "p_welch": _rounded(welch_p(point.values, base.values)),
                         "lowest_margin_over_k": lowest, "seeds": min(point.seeds, base.seeds),
                         "met": point.mean >= base.mean and (lowest is None or lowest >= 0)})
    return rows


def _curves(points: Sequence[AdaptPoint]) -> dict[tuple, dict[int, AdaptPoint]]:
    """The points per (task, prior, method, init), by K."""
    curves: dict[tuple, dict[int, AdaptPoint]] = {}
    for point in points:
        curves.setdefault((point.task, point.prior, point.method, point.init), {})[point.num_queries] = point
    return curves


def difference_rows(points: Sequence[AdaptPoint], reference: str) -> list[dict]:
    """Per (task, prior, method) and init other than ``reference``, at each K both were run at with that prior: the two
    means, the init's difference, and Welch's p over their seeds."""
    curves, rows = _curves(points), []
    for (task, prior, method, init), curve in sorted(curves.items()):
        base = curves.get((task, prior, method, reference))
        if init == reference or base is None:
            continue
        for k in sorted(curve.keys() & base.keys()):
            rows.append({"task": task, "prior": prior, "method": method, "init": init, "K": k,
                         "init_mean": round(curve[k].mean, 4), "reference_mean": round(base[k].mean, 4),
                         "difference": round(curve[k].mean - base[k].mean, 4),
                         "p_welch": _rounded(welch_p(curve[k].values, base[k].values)),
                         "seeds": min(curve[k].seeds, base[k].seeds)})
    return rows


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(value, 4)


def targets_met(rows: Sequence[dict]) -> dict[str, dict[str, dict]]:
    """Per target and task, the best meta-init's row there: one that meets the target, then the largest margin."""
    best: dict[str, dict[str, dict]] = {}
    for row in rows:
        held = best.setdefault(row["target"], {}).get(row["task"])
        if held is None or (row["met"], row["margin"]) > (held["met"], held["margin"]):
            best[row["target"]][row["task"]] = row
    return best


def markdown_tables(points: Sequence[AdaptPoint], digits: int = 3) -> str:
    """One markdown table per (task, method): a row per (prior, init), a column per K, cells ``mean ± std``."""
    rows: dict[tuple, dict[tuple, dict[int, AdaptPoint]]] = {}
    for point in points:
        rows.setdefault((point.task, point.method), {}).setdefault((point.prior, point.init), {})[point.num_queries] = point
    tables = []
    for (task, method), curves in sorted(rows.items()):
        ks = sorted({k for curve in curves.values() for k in curve})
        lines = [f"{task}, {method} queries:", "", "| prior | init | seeds | " + " | ".join(f"K={k}" for k in ks) + " |",
                 "|---|---|---|" + "---|" * len(ks)]
        for (prior, init), curve in sorted(curves.items()):
            cells = [f"{curve[k].mean:.{digits}f} ± {curve[k].std:.{digits}f}" if k in curve else "-" for k in ks]
            seeds = min(point.seeds for point in curve.values())
            lines.append(f"| {prior} | {init} | {seeds} | " + " | ".join(cells) + " |")
        tables.append("\n".join(lines))
    return "\n\n".join(tables) + "\n"


def _figure(points: Sequence[AdaptPoint], metric: str, title: str) -> Figure:
    figure = Figure(figsize=(5, 3.6), layout="constrained")
    ax = figure.subplots()
    for init in sorted({p.init for p in points}, key=lambda name: (name == "scratch", name)):
        curve = [p for p in points if p.init == init]
        ks = np.array([p.num_queries for p in curve])
        mean, std = np.array([p.mean for p in curve]), np.array([p.std for p in curve])
        line, = ax.plot(ks, mean, marker="o", label=f"{init} ({min(p.seeds for p in curve)} seeds)",
                        linestyle="--" if init == "scratch" else "-")
        ax.fill_between(ks, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    ax.set_xscale("log")
    ks = sorted({p.num_queries for p in points})
    ax.set_xticks(ks, [str(k) for k in ks])
    ax.set_xlabel("queries K")
    ax.set_ylabel(f"held-out {metric.split('/')[-1]}")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    return figure


def report_adaptation(results: Sequence[dict], out: str | Path, metric: str = "post_adaptation/accuracy",
                      reference: str = "scratch") -> tuple[list[Path], list[dict], list[dict], list[dict]]:
    """Figures per (task, prior, method), ``table.csv``, ``queries_saved.csv``, ``targets.csv``, ``differences.csv`` and
    ``table.md`` in ``out``; returns the files, the table, the queries saved and the target rows."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    points = adapt_points(results, metric)
    files = []
    for task, prior, method in sorted({(p.task, p.prior, p.method) for p in points}):
        figure = _figure([p for p in points if (p.task, p.prior, p.method) == (task, prior, method)], metric,
                         f"{task}, prior {prior}, {method} queries")
        for suffix in ("png", "pdf"):
            buffer = io.BytesIO()
            figure.savefig(buffer, format=suffix, dpi=150)
            path = out / f"{task}_{prior}_{method}.{suffix}"
            write_bytes_atomic(path, buffer.getvalue())
            files.append(path)
    table = [{"task": p.task, "prior": p.prior, "method": p.method, "init": p.init, "K": p.num_queries,
              f"{metric}_mean": round(p.mean, 4), f"{metric}_std": round(p.std, 4), "seeds": p.seeds} for p in points]
    saved = queries_saved_rows(points, reference)
    targets = target_rows(points, reference)
    tables = {"table.csv": table, "queries_saved.csv": saved, "targets.csv": targets,
              "differences.csv": difference_rows(points, reference)}
    for name, rows in tables.items():
        write_csv_atomic(out / name, rows)
    write_bytes_atomic(out / "table.md", markdown_tables(points).encode())
    return files + [out / name for name in tables] + [out / "table.md"], table, saved, targets


def preflight(cfg) -> None:
    """``rewardpipe plot-adapt``'s check before any figure is drawn: the reference init has runs."""
    inits = sorted({result["init_label"] for result in load_adapt_results(cfg.runs_glob, cfg.metric)})
    if cfg.reference not in inits:
        raise ValueError(f"reference init {cfg.reference!r} has no run under {cfg.runs_glob!r}; its inits: {', '.join(inits)}")
