"""The schemas' shared checks: ranges, choices, the whole-config number check, and the preflight estimates."""
from __future__ import annotations

import math
import os
import shutil
from contextlib import contextmanager
from pathlib import Path


def at_least(name: str, value, low) -> None:
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")


def positive(name: str, value) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value}")


def one_of(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")


def in_unit_interval(name: str, value, open_: bool = False) -> None:
    """``value`` in ``[0, 1]``, or ``(0, 1)`` when ``open_``."""
    if not (0.0 < value < 1.0 if open_ else 0.0 <= value <= 1.0):
        raise ValueError(f"{name} must be in {'(0, 1)' if open_ else '[0, 1]'}, got {value}")


@contextmanager
def section(prefix: str):
    """An owner's ``ValueError`` ("distance must be ...") as the config key's ("reward.subgoal.distance must be ...")."""
    try:
        yield
    except ValueError as error:
        raise type(error)(f"{prefix}{error}") from None


def check_numbers(value, key: str = "") -> None:
    """Every integer a count, size, index, step, seed or port (``[0, 2**63)``, what torch takes); every float finite.

    Checked for every key, before the schemas' own ranges, so no value reaches numpy, torch or an
    estimate as NaN, infinity, a negative seed or an integer that overflows.
    """
    if isinstance(value, dict):
        for name, item in value.items():
            check_numbers(item, f"{key}.{name}" if key else str(name))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            check_numbers(item, f"{key}[{index}]")
    elif isinstance(value, int) and not isinstance(value, bool) and not 0 <= value < 2**63:
        raise ValueError(f"{key} must be an integer in [0, 2**63), got {value}")
    elif isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{key} must be a finite number, got {value}")


def _gib(size: int) -> str:
    return f"{size / 2**30:.1f} GiB"


def _sizes(sizes: dict) -> str:
    return ", ".join(f"{key}={value}" for key, value in sizes.items())


def check_memory(needed: int, sizes: dict) -> None:
    """One line before any work when ``sizes`` need more memory (their owner's estimate) than this machine has."""
    total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    if needed > total:
        raise ValueError(f"{_sizes(sizes)} need about {_gib(needed)} of memory (estimated), this machine has {_gib(total)}")


def check_disk(needed: int, out: str, sizes: dict) -> None:
    """One line before any work when a dataset of ``needed`` bytes does not fit where ``out`` is (what it holds counts as free)."""
    path = Path(out).absolute()
    held = sum(file.stat().st_size for file in path.rglob("*") if file.is_file()) if path.is_dir() else 0
    while not path.exists():
        path = path.parent
    free = shutil.disk_usage(path).free + held
    if needed > free:
        raise ValueError(f"{_sizes(sizes)} need about {_gib(needed)} of disk (estimated), {out} has {_gib(free)} free")


def check_preference_data(root: str, splits, tasks, segment_length: int | None = None, recipe=None):
    """The recipe of the preference set at ``root``, after checking that each split holds ``tasks``, complete.

    Reads the set's metadata and walks its folders (no shard is mapped): a set still being built,
    one holding a pickle, or one whose episodes are shorter than ``segment_length`` fails here,
    before any work. Returns the recipe (``recipe``: one the caller has read already).
    """
    from pipeline.data.episodes import read_metadata
    from pipeline.data.preference_sets import DatasetError, goal_shard_path, read_recipe
    from pipeline.io import refuse_pickles

    recipe = read_recipe(root) if recipe is None else recipe
    for split in splits:
        for task in tasks:
            if task not in recipe.tasks(split):
                known = ", ".join(recipe.tasks(split)) or "none"
                raise DatasetError(f"preference set {root} has no {split} task {task!r}; its {split} tasks: {known}")
    if segment_length is not None and segment_length > recipe.max_episode_steps:
        raise ValueError(f"segment_length={segment_length} is longer than the episodes of {root} "
                         f"({recipe.max_episode_steps} steps)")
    for split in splits:
        for task in tasks:
            for goal in range(recipe.num_goals):
                path = goal_shard_path(root, split, task, goal)
                if not (path / "metadata.json").exists() or not read_metadata(path).get("complete"):
                    raise DatasetError(f"preference set {root} has no complete {split} data for {task} yet ({path} is "
                                       f"missing or unfinished); run `rewardpipe dataset root={root}` to build it")
                refuse_pickles(path)
    return recipe
