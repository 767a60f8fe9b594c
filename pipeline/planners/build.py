"""A planner from a config section: demonstrations collected (or reused) on disk, then built.

Demonstrations are ``num_demos`` scripted-expert episodes per task, collected by
:func:`pipeline.data.collect_episodes` into ``demos_root/<task>/expert-<num_demos>-seed<seed>``;
a complete dataset there is read back instead of collected again. Planners read the
states only (:func:`~pipeline.planners.episode_states`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from pipeline.data import collect_episodes
from pipeline.envs import OBS_DIM, check_task
from pipeline.planners.base import Planner, episode_states
from pipeline.planners.mean_path import MeanPath
from pipeline.planners.retrieval import Retrieval
from pipeline.planners.sequence_model import SequenceModel

__all__ = ["PLANNERS", "demonstrations", "make_planner"]

PLANNERS = ("mean_path", "retrieval", "sequence_model")


def demonstrations(demos_root: str | Path, task: str, num_demos: int, seed: int, progress: bool = False) -> torch.Tensor:
    """``[num_demos, 501, 39]`` expert state sequences of ``task``, collected once and kept on disk."""
    out = Path(demos_root) / check_task(task) / f"expert-{num_demos}-seed{seed}"
    dataset = collect_episodes(out, task, {"expert": num_demos}, seed=seed, num_envs=min(num_demos, 10), progress=progress)
    return episode_states(dataset.episodes())


def make_planner(cfg: Any, task: str) -> Planner:
    """The planner of a ``reward.planner`` config section for runs on ``task``.

    Keys: ``kind`` (one of :data:`PLANNERS`), ``demos_root``, ``num_demos``, ``demo_seed``,
    ``demo_tasks`` (tasks whose demos build the planner; empty means ``[task]``; other tasks
    give the report's transfer setting), ``horizon``, ``history_length``, and per kind
    ``time_window`` (mean_path), ``num_neighbours`` (retrieval), ``epochs`` and ``path``
    (sequence_model: a saved model to load instead of training one).
    """
    if cfg.kind not in PLANNERS:
        raise ValueError(f"unknown planner kind {cfg.kind!r}; expected one of {', '.join(PLANNERS)}")
    if cfg.kind == "sequence_model" and cfg.path:
        return SequenceModel.load(cfg.path)
    demo_tasks = list(cfg.demo_tasks) or [task]
    demos = [demonstrations(cfg.demos_root, t, cfg.num_demos, cfg.demo_seed) for t in demo_tasks]
    if cfg.kind == "sequence_model":
        model = SequenceModel(OBS_DIM, horizon=cfg.horizon, history_length=cfg.history_length, seed=cfg.demo_seed)
        model.fit(demos, epochs=cfg.epochs, seed=cfg.demo_seed)
        return model
    demos = torch.cat(demos)
    if cfg.kind == "mean_path":
        return MeanPath(demos, cfg.horizon, cfg.history_length, cfg.time_window)
    return Retrieval(demos, cfg.horizon, cfg.history_length, cfg.num_neighbours)
