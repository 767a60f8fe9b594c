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
from pipeline.envs import MAX_EPISODE_STEPS, OBS_DIM, check_task
from pipeline.planners.base import Planner, episode_states
from pipeline.planners.mean_path import MeanPath
from pipeline.planners.retrieval import Retrieval
from pipeline.planners.sequence_model import SequenceModel

__all__ = ["PLANNERS", "check_planner_config", "check_saved_planner", "demonstrations", "make_planner"]

PLANNERS = ("mean_path", "retrieval", "sequence_model")


def demonstrations(demos_root: str | Path, task: str, num_demos: int, seed: int, progress: bool = False) -> torch.Tensor:
    """``[num_demos, 501, 39]`` expert state sequences of ``task``, collected once and kept on disk."""
    out = Path(demos_root) / check_task(task) / f"expert-{num_demos}-seed{seed}"
    dataset = collect_episodes(out, task, {"expert": num_demos}, seed=seed, num_envs=min(num_demos, 10), progress=progress)
    return episode_states(dataset.episodes())


def check_planner_config(cfg: Any) -> None:
    """One-line errors for a ``reward.planner`` section :func:`make_planner` cannot build (no file is read)."""
    if cfg.kind not in PLANNERS:
        raise ValueError(f"reward.planner.kind must be one of {', '.join(PLANNERS)}, got {cfg.kind!r}")
    for task in cfg.demo_tasks:
        check_task(task)
    for name in ("num_demos", "horizon", "history_length", "num_neighbours", "epochs"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"reward.planner.{name} must be >= 1, got {getattr(cfg, name)}")
    if cfg.kind == "retrieval" and cfg.num_neighbours > cfg.num_demos * (MAX_EPISODE_STEPS + 1):
        raise ValueError(f"reward.planner.num_neighbours={cfg.num_neighbours} exceeds the demos' states")
    if cfg.time_window is not None and cfg.time_window < 0:
        raise ValueError(f"reward.planner.time_window must be >= 0, got {cfg.time_window}")


def check_saved_planner(cfg: Any) -> None:
    """A saved planner (``reward.planner.path``) must be what the config describes: a config that disagrees is refused."""
    if cfg.kind != "sequence_model" or not cfg.path:
        return
    saved = SequenceModel.load(cfg.path)
    for name in ("horizon", "history_length"):
        if getattr(saved, name) != getattr(cfg, name):
            raise ValueError(f"reward.planner.path={cfg.path} was trained with {name}={getattr(saved, name)}, "
                             f"reward.planner.{name}={getattr(cfg, name)}: set it to {getattr(saved, name)}, or train another planner")
    if saved.state_dim != OBS_DIM:
        raise ValueError(f"reward.planner.path={cfg.path} predicts {saved.state_dim}-d states, a task's are {OBS_DIM}-d "
                         f"(each task of a multi-task run is given its states without the one-hot task id)")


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
