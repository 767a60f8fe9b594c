"""``rewardpipe plot`` and ``rewardpipe plot-adapt``: figures and tables from logged runs."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

from omegaconf import MISSING

__all__ = ["PlotConfig", "PlotAdaptConfig"]


@dataclass
class PlotConfig:
    """``rewardpipe plot`` (configs/plot.yaml): curves and a window table comparing variants of logged runs."""

    runs: List[str] = field(default_factory=list)
    runs_glob: Optional[str] = None
    group_by: List[str] = MISSING
    metrics: List[str] = MISSING
    windows: List[List[int]] = MISSING
    out: str = MISSING
    title: Optional[str] = None
    baseline: Optional[str] = None

    def __post_init__(self):
        from pipeline.plot import check_windows

        for name in ("group_by", "metrics"):
            if not getattr(self, name):
                raise ValueError(f"{name} must name at least one entry, got []")
        check_windows(self.windows)

    def preflight(self) -> None:
        """Every run loads and the baseline is one of their variants, before any figure is drawn."""
        from pipeline.plot import check_baseline, group_runs, load_runs

        check_baseline(self.baseline, group_runs(load_runs(self.runs, self.runs_glob, group_by=self.group_by,
                                                           metrics=self.metrics)))


@dataclass
class PlotAdaptConfig:
    """``rewardpipe plot-adapt`` (configs/plot_adapt.yaml): accuracy against K per init and prior of ``rewardpipe adapt`` runs."""

    runs_glob: str = MISSING
    metric: str = MISSING
    reference: str = MISSING
    out: str = MISSING

    def preflight(self) -> None:
        from pipeline.meta.report import load_adapt_results

        inits = sorted({result["init_label"] for result in load_adapt_results(self.runs_glob, self.metric)})
        if self.reference not in inits:
            raise ValueError(f"reference init {self.reference!r} has no run under {self.runs_glob!r}; its inits: {', '.join(inits)}")
