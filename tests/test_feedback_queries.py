"""scripts/feedback_queries.py: final success per method and query budget, Welch's p, fewest queries to a target."""
from pathlib import Path

import numpy as np
import pytest

from pipeline.plot import Run
from tests.scripts import load_script


@pytest.fixture(scope="module")
def script():
    return load_script("feedback_queries")


def _run(method: str, budget: int, seed: int, late_success: float) -> Run:
    """A 100-frame run whose success is 0 until frame 89 and ``late_success`` from frame 90 (the last 10%)."""
    frames = np.arange(0, 101, 10, dtype=float)
    success = np.where(frames >= 90, late_success, 0.0)
    return Run(Path(f"/runs/{method}-q{budget}-seed{seed}"), (method, str(budget)), seed,
               {"train/episode_success": (frames, success), "eval/success_rate": (frames, success / 2)})


def test_rows_average_the_last_window_per_method_and_budget(script):
    runs = [_run("sac-pebble", 10, s, v) for s, v in ((1, 0.0), (2, 0.2))]
    runs += [_run("sac-few-shot", 10, s, v) for s, v in ((1, 0.9), (2, 1.0))]
    runs += [_run("sac-few-shot", 25, s, 1.0) for s in (1, 2)]
    rows = {(row["method"], row["queries"]): row for row in script.summarise(runs, last=0.1, baseline="sac-pebble")}
    assert set(rows) == {("sac-pebble", 10), ("sac-few-shot", 10), ("sac-few-shot", 25)}
    few = rows["sac-few-shot", 10]
    assert few["seeds"] == 2 and few["train success mean"] == pytest.approx(0.95) and few["train success std"] == pytest.approx(0.05)
    assert few["eval success mean"] == pytest.approx(0.475)
    assert few["train success p vs sac-pebble"] < 0.05  # 0.95 +- 0.05 against 0.1 +- 0.1
    assert rows["sac-pebble", 10]["train success p vs sac-pebble"] is None
    assert rows["sac-few-shot", 25]["train success p vs sac-pebble"] is None  # no PEBBLE runs at 25


def test_queries_to_target_is_the_smallest_budget_whose_mean_reaches_it(script):
    rows = [{"method": "a", "queries": q, "train success mean": m, "eval success mean": e}
            for q, m, e in ((10, 0.5, 0.1), (25, 0.85, 0.2), (100, 0.9, 0.3))]
    (entry,) = script.queries_to_target(rows, target=0.8)
    assert entry == {"method": "a", "budgets run": "10 25 100", "train success >= 0.8": 25, "eval success >= 0.8": None}
