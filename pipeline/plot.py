"""``rewardpipe plot``: learning curves and a window table that compare variants of logged runs.

A run is a folder written by ``rewardpipe train``: ``config.yaml`` (the resolved config)
and ``logs/scalars/<metric>.csv`` (TorchRL's CSVLogger: ``frames,value`` rows, no
header). Runs whose ``group_by`` config keys hold the same values are one variant; what
varies within a variant is the seed. Per metric, a figure shows each variant's mean ±
std over its seeds; a table gives the same over frame windows, for the README.

Seeds log at different frames when their batches differ, so each seed is interpolated
onto the frames any seed of the variant logged, within its own first and last logged
frame, and only the frames that every seed covers are kept: a mean never mixes a
different number of seeds along the curve. The std is numpy's (``ddof=0``).
"""
from __future__ import annotations

import difflib
import glob
import io
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pipeline.io import read_config_yaml, write_bytes_atomic, write_csv_atomic

__all__ = ["Run", "Comparison", "read_scalars", "load_runs", "group_runs", "mean_curve", "window_mean", "check_windows", "check_baseline", "welch_p", "save_figure", "compare_runs", "preflight"]

_ABSENT = object()  # OmegaConf.select's answer for a key the config does not have


@dataclass(frozen=True, eq=False)  # runs compare by identity: arrays have no single truth value
class Run:
    """One logged run: its folder, the values of the ``group_by`` keys (its variant), its seed and its curves."""

    path: Path
    variant: tuple[str, ...]
    seed: int
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = field(repr=False)  # metric -> (frames, values)


@dataclass(frozen=True)
class Comparison:
    """What :func:`compare_runs` wrote: the figure files, the rows of ``table.csv`` and its Markdown."""

    files: list[Path]
    rows: list[dict]
    markdown: str


def read_scalars(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Frames and values of a CSVLogger scalar file, sorted by frames.

    A frame logged twice keeps its last value (the later write, e.g. of a resumed run), so
    the frames are strictly increasing, as interpolation needs.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "return.csv"
        >>> _ = path.write_text("4096,2.0\\n2048,1.0\\n4096,3.0\\n")
        >>> read_scalars(path)
        (array([2048., 4096.]), array([1., 3.]))
    """
    text = Path(path).read_text()
    try:
        rows = np.loadtxt(io.StringIO(text), delimiter=",", ndmin=2, dtype=np.float64) if text.strip() else np.empty((0, 2))
    except ValueError as error:
        raise ValueError(f"{path} is not a CSV of frames,value rows: {str(error).splitlines()[0]}") from None
    if rows.shape[1] != 2:
        raise ValueError(f"{path} is not a CSV of frames,value rows: it has {rows.shape[1]} columns")
    order = np.argsort(rows[:, 0], kind="stable")
    frames, values = rows[order, 0], rows[order, 1]
    last = np.ones(len(frames), dtype=bool)
    last[:-1] = frames[1:] != frames[:-1]
    return frames[last], values[last]


def _is_run(path: Path) -> bool:
    return (path / "config.yaml").is_file() and (path / "logs").is_dir()


def _find_runs(paths: Sequence[str], runs_glob: str | None) -> list[Path]:
    """The run folders: each of ``paths`` (which must be one) and the runs that ``runs_glob`` matches."""
    runs = [Path(path) for path in paths]
    for path in runs:
        if not _is_run(path):
            raise ValueError(f"{path} is not a run directory: it needs config.yaml and logs/ (written by rewardpipe train)")
    if runs_glob is not None:
        matched = [Path(match) for match in glob.glob(runs_glob, recursive=True)]
        found = [path for path in matched if _is_run(path)]
        if not found:
            raise ValueError(f"no run directory (a folder holding config.yaml and logs/) matches runs_glob={runs_glob!r}")
        runs += found
    if not runs:
        raise ValueError("no run given: set runs='[runs/train/a,...]' or runs_glob='runs/train/**'")
    return sorted(set(runs))


def _select(cfg: DictConfig, key: str, path: Path):
    try:
        value = OmegaConf.select(cfg, key, default=_ABSENT)
    except OmegaConfBaseException as error:  # e.g. an interpolation to a key that is not there
        raise ValueError(f"{path} is corrupt at {key}: {str(error).strip().splitlines()[0]}") from None
    return OmegaConf.to_container(value) if OmegaConf.is_config(value) else value


def _read_metric(run: Path, metric: str) -> tuple[np.ndarray, np.ndarray]:
    scalars = run / "logs" / "scalars"
    path = scalars / f"{metric}.csv"
    if not path.is_file():
        known = sorted(p.relative_to(scalars).with_suffix("").as_posix() for p in scalars.rglob("*.csv"))
        close = difflib.get_close_matches(metric, known, n=3)
        hint = f"did you mean {', '.join(close)}?" if close else f"it logged {', '.join(known) or 'no CSV scalars'}"
        raise ValueError(f"run {run} has no metric {metric!r} ({path} is missing); {hint}")
    frames, values = read_scalars(path)
    if not len(frames):
        raise ValueError(f"run {run} has logged no row of {metric!r} yet ({path} is empty)")
    return frames, values


def load_runs(paths: Sequence[str] = (), runs_glob: str | None = None, *, group_by: Sequence[str], metrics: Sequence[str]) -> list[Run]:
    """Read the runs in ``paths`` and those matching ``runs_glob``: variant, seed and ``metrics`` of each.

    Raises a one-line ``ValueError`` for no run, a corrupt ``config.yaml``, a ``group_by``
    key or a metric that a run lacks, and two runs of one variant with the same seed (they
    differ in a key that ``group_by`` should name, e.g. ``env.task``).
    """
    runs = []
    for path in _find_runs(paths, runs_glob):
        cfg = read_config_yaml(path / "config.yaml")
        variant = []
        for key in group_by:
            value = _select(cfg, key, path)
            if value is _ABSENT:
                raise ValueError(f"run {path} has no config key {key!r} to group by (in {path / 'config.yaml'})")
            variant.append(str(value))
        seed = _select(cfg, "seed", path)
        if not isinstance(seed, int):
            raise ValueError(f"{path / 'config.yaml'} is corrupt: seed must be an integer, got {seed if seed is not _ABSENT else 'none'}")
        runs.append(Run(path, tuple(variant), seed, {metric: _read_metric(path, metric) for metric in metrics}))
    seen = {}
    for run in runs:
        other = seen.setdefault((run.variant, run.seed), run)
        if other is not run:
            raise ValueError(
                f"runs {other.path} and {run.path} are both seed {run.seed} of variant {' / '.join(run.variant)}; "
                "add the config key that tells them apart to group_by"
            )
    return runs


def group_runs(runs: Sequence[Run]) -> dict[tuple[str, ...], list[Run]]:
    """Runs by variant, variants sorted (so each keeps its colour across figures), seeds sorted within each."""
    groups: dict[tuple[str, ...], list[Run]] = {}
    for run in sorted(runs, key=lambda run: (run.variant, run.seed)):
        groups.setdefault(run.variant, []).append(run)
    return groups


def mean_curve(curves: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames, mean and std over seeds of ``curves`` (one ``(frames, values)`` per seed).

    The grid is every frame any seed logged between the latest first frame and the
    earliest last frame, so that every seed covers every point; each seed is
    interpolated linearly onto it.

    Examples:
        >>> a = (np.array([0.0, 10.0, 20.0]), np.array([0.0, 1.0, 2.0]))
        >>> b = (np.array([5.0, 15.0, 30.0]), np.array([1.0, 1.0, 1.0]))
        >>> mean_curve([a, b])
        (array([ 5., 10., 15., 20.]), array([0.75, 1.  , 1.25, 1.5 ]), array([0.25, 0.  , 0.25, 0.5 ]))
    """
    grid = np.unique(np.concatenate([frames for frames, _ in curves]))
    start, end = max(frames[0] for frames, _ in curves), min(frames[-1] for frames, _ in curves)
    grid = grid[(grid >= start) & (grid <= end)]
    values = np.stack([np.interp(grid, frames, seed_values) for frames, seed_values in curves])
    return grid, values.mean(axis=0), values.std(axis=0)


def window_mean(frames: np.ndarray, values: np.ndarray, window: Sequence[int]) -> float | None:
    """Mean of the values logged at ``window[0] <= frames <= window[1]``; ``None`` if the run logged none there.

    Examples:
        >>> window_mean(np.array([0.0, 10.0, 20.0]), np.array([1.0, 2.0, 4.0]), (5, 20))
        3.0
        >>> window_mean(np.array([0.0, 10.0]), np.array([1.0, 2.0]), (50, 60)) is None
        True
    """
    inside = (frames >= window[0]) & (frames <= window[1])
    return float(values[inside].mean()) if inside.any() else None


def check_windows(windows: Sequence[Sequence[int]]) -> list[tuple[int, int]]:
    """``windows`` as ``(start, end)`` tuples; a one-line ``ValueError`` for a pair that is not ``0 <= start < end``."""
    for window in windows:
        if len(window) != 2 or not 0 <= window[0] < window[1]:
            raise ValueError(f"windows must be [start, end] frame pairs with 0 <= start < end, got {list(window)}")
    return [(int(start), int(end)) for start, end in windows]


def _seeds(count: int) -> str:
    return f"{count} seed" if count == 1 else f"{count} seeds"


def welch_p(values: Sequence[float], baseline: Sequence[float]) -> float | None:
    """Two-sided p-value of Welch's t-test (unequal variances) that ``values`` and ``baseline`` share a mean.

    ``None`` with fewer than two values on a side; 1.0 when both sides are constant and equal.

    Examples:
        >>> round(welch_p([0.9, 1.0, 0.8, 0.95, 0.85], [0.1, 0.0, 0.2, 0.05, 0.15]), 6)
        0.0
        >>> welch_p([0.5, 0.5], [0.5, 0.5])
        1.0
    """
    if len(values) < 2 or len(baseline) < 2:
        return None
    if np.ptp(values) == 0 and np.ptp(baseline) == 0:
        return 1.0 if values[0] == baseline[0] else 0.0
    from scipy.stats import ttest_ind  # scipy comes with metaworld

    return float(ttest_ind(values, baseline, equal_var=False).pvalue)


def _label(variant: Sequence[str]) -> str:
    return " / ".join(variant)


def check_baseline(baseline: str | None, groups) -> None:
    """One-line ``ValueError`` unless ``baseline`` is ``None`` or names one of the variants of :func:`group_runs`'s ``groups``."""
    labels = [_label(variant) for variant in groups]
    if baseline is not None and baseline not in labels:
        raise ValueError(f"baseline={baseline!r} is none of the variants: {', '.join(labels)}")


def _window_rows(groups, group_by, metrics, windows, baseline: str | None = None) -> list[dict]:
    """Rows of ``table.csv``: per variant, metric and window, mean and std over the seeds that logged in it,
    and with a ``baseline`` variant Welch's p-value against its seeds' window means (``p_welch``)."""
    def window_means(runs, metric, window):
        return [mean for mean in (window_mean(*run.curves[metric], window) for run in runs) if mean is not None]

    check_baseline(baseline, groups)
    base_runs = next((runs for variant, runs in groups.items() if _label(variant) == baseline), None)
    rows = []
    for variant, runs in groups.items():
        for metric in metrics:
            for window in windows:
                means = window_means(runs, metric, window)
                row = {
                    **dict(zip(group_by, variant)), "seeds": len(runs), "metric": metric,
                    "window_start": window[0], "window_end": window[1], "window_seeds": len(means),
                    "mean": float(np.mean(means)) if means else None, "std": float(np.std(means)) if means else None,
                }
                if base_runs is not None:
                    is_base = _label(variant) == baseline
                    row["p_welch"] = None if is_base else welch_p(means, window_means(base_runs, metric, window))
                rows.append(row)
    return rows


def _markdown(rows: list[dict], group_by, metrics, windows) -> str:
    """One line per variant, one column per metric and window: ``mean ± std``, ``n/a`` where no seed logged."""
    columns = [(metric, window) for metric in metrics for window in windows]
    header = [" / ".join(group_by), "seeds", *(f"{metric} [{start}, {end}]" for metric, (start, end) in columns)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for first in range(0, len(rows), len(columns)):
        cells = []
        for row in rows[first:first + len(columns)]:
            if row["mean"] is None:
                cells.append("n/a")
            else:
                partial = f" ({row['window_seeds']}/{row['seeds']} seeds)" if row["window_seeds"] < row["seeds"] else ""
                test = f" (p={row['p_welch']:.3f})" if row.get("p_welch") is not None else ""
                cells.append(f"{row['mean']:.2f} ± {row['std']:.2f}{partial}{test}")
        label = " / ".join(str(row[key]) for key in group_by)
        lines.append("| " + " | ".join([label, str(row["seeds"]), *cells]) + " |")
    return "\n".join(lines)


def _figure(groups, metric: str, group_by, title: str | None) -> Figure:
    figure = Figure(figsize=(6.4, 4.0), layout="constrained")  # no pyplot: no GUI backend, no global figure state
    axes = figure.add_subplot()
    for variant, runs in groups.items():
        frames, mean, std = mean_curve([run.curves[metric] for run in runs])
        (line,) = axes.plot(frames, mean, label=f"{_label(variant)} ({_seeds(len(runs))})")
        axes.fill_between(frames, mean - std, mean + std, color=line.get_color(), alpha=0.2, linewidth=0)
    axes.set(xlabel="frames", ylabel=metric, title=title)
    axes.grid(alpha=0.3)
    axes.legend(title=" / ".join(group_by))
    return figure


def save_figure(figure: Figure, path: Path) -> list[Path]:
    """Write ``figure`` as ``path.png`` and ``path.pdf``, atomically; the files written."""
    files = []
    for fmt in ("png", "pdf"):
        buffer = io.BytesIO()
        # no CreationDate: the same runs give the same PDF bytes, so a committed figure changes only with its data
        figure.savefig(buffer, format=fmt, dpi=150, metadata={"CreationDate": None} if fmt == "pdf" else None)
        files.append(write_bytes_atomic(path.with_name(f"{path.name}.{fmt}"), buffer.getvalue()))
    return files


def compare_runs(
    runs: Sequence[Run], group_by: Sequence[str], metrics: Sequence[str], windows: Sequence[Sequence[int]],
    out: str | Path, title: str | None = None, baseline: str | None = None,
) -> Comparison:
    """Write ``<out>/<metric>.png`` and ``.pdf`` (``/`` -> ``_``) per metric and ``<out>/table.csv``.

    Args:
        runs (sequence of Run): from :func:`load_runs` with the same ``group_by`` and ``metrics``.
        group_by (sequence of str): the config keys that name the variants (legend and table headers).
        metrics (sequence of str): a figure each, and the table's columns.
        windows (sequence of [start, end]): frame ranges averaged in the table, ends included.
        out (str or Path): the folder written; existing files are replaced atomically.
        title (str, optional): the figures' title. Defaults to none.
        baseline (str, optional): a variant (its ``group_by`` values joined by `` / ``) that every other
            is tested against: Welch's t-test over the seeds' window means, ``p_welch`` in the table
            and ``(p=...)`` in its Markdown. Defaults to none.
    """
    windows = check_windows(windows)
    if not runs:
        raise ValueError("no run to compare")
    for run in runs:
        if len(run.variant) != len(group_by) or not set(metrics) <= set(run.curves):
            raise ValueError(f"run {run.path} was loaded with other group_by keys or metrics; load it with these")
    out, groups = Path(out), group_runs(runs)
    files = []
    for metric in metrics:
        files += save_figure(_figure(groups, metric, group_by, title), out / metric.replace("/", "_"))
    rows = _window_rows(groups, group_by, metrics, windows, baseline)
    files.append(write_csv_atomic(out / "table.csv", rows))
    return Comparison(files, rows, _markdown(rows, group_by, metrics, windows))


def preflight(cfg) -> None:
    """``rewardpipe plot``'s check before any figure is drawn: every run loads and the baseline is one of their variants."""
    check_baseline(cfg.baseline, group_runs(load_runs(cfg.runs, cfg.runs_glob, group_by=cfg.group_by, metrics=cfg.metrics)))
