"""``rewardpipe plot`` and ``rewardpipe plot-adapt``: figures and tables from logged runs."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, List, Optional

from omegaconf import MISSING

__all__ = ["PlotConfig", "PlotAdaptConfig"]


@dataclass
class PlotConfig:
    """``rewardpipe plot`` (configs/plot.yaml): curves and a window table comparing variants of logged runs."""

    job: ClassVar[str] = "pipeline.plot"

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


@dataclass
class PlotAdaptConfig:
    """``rewardpipe plot-adapt`` (configs/plot_adapt.yaml): accuracy against K per init and prior of ``rewardpipe adapt`` runs."""

    job: ClassVar[str] = "pipeline.meta.report"

    runs_glob: str = MISSING
    metric: str = MISSING
    reference: str = MISSING
    out: str = MISSING
