"""Report 003's preference datasets (after HS22): tasks x goal variations x a mix of behaviour policies.

A set is a folder of independent goal shards, each one :func:`~pipeline.data.collect_episodes`
dataset of one task on one fixed goal variation::

    preference_set.json          the recipe (what determines the data) and a schema tag
    train/<task>/goal_00/ ...    the 10 meta-training tasks      (the report's datasets/mw)
    valid/<task>/goal_00/ ...    the 5 validation tasks (ML10's test tasks), same recipe       (datasets/mw_valid)
    valid_prior/<task>/goal_00/  the validation tasks' prior-policy data   (datasets/mw_valid_policy_v1)

Each goal shard holds, per the report's Data Preparation, 15 episodes of the task's expert,
25 of the same expert acting for another goal variation, 10 of other tasks' experts, plus
2 of uniform random actions, all with Gaussian action noise of std 0.1 (HS22's mix).

The prior policy. The report adapts with "clean data from a distinct policy within the
MetaWorld benchmarks for the same task", next to the noisy data. Read here as: noise-free
episodes of the task's own scripted expert, i.e. another policy than the noisy mix that made
``valid``. A clean scripted expert is deterministic on a fixed goal variation (its episodes
on one goal are bit-for-bit copies, measured), so the default is one episode per goal.

Built by :func:`pipeline.data.set_build.build_preference_set`, read by :func:`load_task_episodes`.

Seeds. Goal shard ``(task, goal)`` is collected with its own seed drawn from ``(seed, task,
goal)``; ``collect_episodes`` uses that seed both for the 50 MT1 goal variations and for the
noise, so ``goal_XX`` is variation ``XX`` of the shard's own MT1 draw: 25 independent random
variations of the task, with independent noise and other-task draws per shard. The seed
does not depend on the split, so ``valid`` and ``valid_prior`` share their goal variations.

Discount. The report lists a discount among each step's fields. Episodes only end by
truncation, so it is stored nowhere and computed at load: :func:`load_task_episodes` adds
``("next", "discount") = discount * (1 - terminated)`` with the recipe's ``discount``
(HS22's 0.99), next to ``("next", "reward")``.
"""
from __future__ import annotations

import dataclasses
import json
import os
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from pipeline.data.collect import shard_plan
from pipeline.data.episodes import DatasetError, load_episodes, read_metadata
from pipeline.envs import MAX_EPISODE_STEPS, NUM_GOALS, check_episode_steps, check_task
from pipeline.io import refuse_pickles
from pipeline.preferences.segments import HS22_DISCOUNT

__all__ = [
    "SET_SCHEMA",
    "TRAIN_TASKS",
    "VALID_TASKS",
    "SPLITS",
    "HS22_POLICY_MIX",
    "HS22_ACTION_NOISE_STD",
    "PRIOR_POLICY_MIX",
    "PreferenceSetRecipe",
    "GoalShard",
    "goal_shard_path",
    "goal_shard_seed",
    "read_recipe",
    "load_task_episodes",
    "check_preference_data",
]

SET_SCHEMA = "rewardpipe.preference_set.v1"
MANIFEST = "preference_set.json"
TRAIN_TASKS: tuple[str, ...] = tuple(
    f"{name}-v3"
    for name in ("basketball", "button-press-topdown", "door-open", "drawer-close", "peg-insert-side",
                 "pick-place", "push", "reach", "sweep", "window-open")
)
VALID_TASKS: tuple[str, ...] = ("door-close-v3", "drawer-open-v3", "lever-pull-v3", "shelf-place-v3", "sweep-into-v3")
SPLITS: tuple[str, ...] = ("train", "valid", "valid_prior")
HS22_POLICY_MIX: dict[str, int] = {"expert": 15, "expert_other_goal": 25, "other_task_expert": 10, "random": 2}
HS22_ACTION_NOISE_STD = 0.1
PRIOR_POLICY_MIX: dict[str, int] = {"expert": 1}


@dataclass(frozen=True)
class PreferenceSetRecipe:
    """Everything that determines a preference set's data; a resumed build must match it.

    Args:
        train_tasks (tuple of str, optional): the meta-training tasks. Defaults to :data:`TRAIN_TASKS`.
        valid_tasks (tuple of str, optional): the validation tasks, disjoint from the training
            ones. Defaults to :data:`VALID_TASKS`.
        num_goals (int, optional): goal variations per task, in ``[1, 50]``. Defaults to 25.
        policy_mix (dict, optional): episodes per behaviour label per goal variation.
            Defaults to :data:`HS22_POLICY_MIX`.
        action_noise_std (float, optional): Gaussian action noise of ``train`` and ``valid``.
            Defaults to 0.1.
        prior_policy_mix (dict, optional): episodes per goal variation of ``valid_prior``.
            Defaults to :data:`PRIOR_POLICY_MIX` (one clean expert episode).
        prior_action_noise_std (float, optional): action noise of ``valid_prior``. Defaults to 0.
        discount (float, optional): ``gamma`` of the ``discount`` field. Defaults to 0.99 (HS22).
        seed (int, optional): the set's seed. Defaults to 0.
        num_envs (int, optional): episodes stepped as one batch inside a goal shard (also the
            size of its inner shards). Defaults to 5, which divides HS22's counts but the 2
            random episodes.
        max_episode_steps (int, optional): episode length. Defaults to 500.

    Examples:
        >>> recipe = PreferenceSetRecipe()
        >>> recipe.episodes_per_goal("train"), recipe.episodes_per_goal("valid_prior")
        (52, 1)
        >>> [len(recipe.tasks(split)) * recipe.num_goals for split in SPLITS]
        [250, 125, 125]
        >>> PreferenceSetRecipe(valid_tasks=("reach-v3",))
        Traceback (most recent call last):
        ...
        ValueError: valid_tasks must not repeat training tasks, got reach-v3 in both
    """

    train_tasks: tuple[str, ...] = TRAIN_TASKS
    valid_tasks: tuple[str, ...] = VALID_TASKS
    num_goals: int = 25
    policy_mix: Mapping[str, int] = field(default_factory=lambda: dict(HS22_POLICY_MIX))
    action_noise_std: float = HS22_ACTION_NOISE_STD
    prior_policy_mix: Mapping[str, int] = field(default_factory=lambda: dict(PRIOR_POLICY_MIX))
    prior_action_noise_std: float = 0.0
    discount: float = HS22_DISCOUNT
    seed: int = 0
    num_envs: int = 5
    max_episode_steps: int = MAX_EPISODE_STEPS

    def __post_init__(self):
        for name in ("train_tasks", "valid_tasks"):
            tasks = tuple(check_task(task) for task in getattr(self, name))
            if len(set(tasks)) != len(tasks):
                raise ValueError(f"{name} must not repeat a task, got {', '.join(tasks)}")
            object.__setattr__(self, name, tasks)
        both = sorted(set(self.train_tasks) & set(self.valid_tasks))
        if both:
            raise ValueError(f"valid_tasks must not repeat training tasks, got {', '.join(both)} in both")
        if not self.train_tasks and not self.valid_tasks:
            raise ValueError("a preference set needs at least one task in train_tasks or valid_tasks")
        if not 1 <= self.num_goals <= NUM_GOALS:
            raise ValueError(f"num_goals must be in [1, {NUM_GOALS}], got {self.num_goals}")
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")
        check_episode_steps(self.max_episode_steps)
        for name in ("policy_mix", "prior_policy_mix"):
            mix = {str(label): int(count) for label, count in getattr(self, name).items()}
            shard_plan(mix, self.num_envs)  # checks labels and counts
            object.__setattr__(self, name, mix)
        for name in ("action_noise_std", "prior_action_noise_std"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {self.discount}")

    def tasks(self, split: str) -> tuple[str, ...]:
        """The tasks of ``split`` (one of :data:`SPLITS`)."""
        _check_split(split)
        return self.train_tasks if split == "train" else self.valid_tasks

    def _split_mix(self, split: str) -> tuple[dict[str, int], float]:
        _check_split(split)
        if split == "valid_prior":
            return dict(self.prior_policy_mix), float(self.prior_action_noise_std)
        return dict(self.policy_mix), float(self.action_noise_std)

    def episodes_per_goal(self, split: str) -> int:
        return sum(self._split_mix(split)[0].values())

    def goal_shards(self, root: str | os.PathLike) -> list[GoalShard]:
        """Every goal shard of the set, split by split, task by task, goal by goal."""
        shards = []
        for split in SPLITS:
            policy_mix, noise = self._split_mix(split)
            for task in self.tasks(split):
                for goal in range(self.num_goals):
                    shards.append(GoalShard(
                        split, task, goal, str(goal_shard_path(root, split, task, goal)),
                        goal_shard_seed(self.seed, task, goal), policy_mix, noise,
                        self.num_envs, self.max_episode_steps,
                    ))
        return shards

    def to_dict(self) -> dict:
        fields = dataclasses.asdict(self)
        return {name: list(value) if isinstance(value, tuple) else value for name, value in fields.items()}

    @classmethod
    def from_dict(cls, values: Mapping) -> PreferenceSetRecipe:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown recipe fields {unknown}")
        return cls(**{name: tuple(value) if isinstance(value, list) else value for name, value in values.items()})


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")


def goal_shard_path(root: str | os.PathLike, split: str, task: str, goal: int) -> Path:
    """``root/<split>/<task>/goal_XX``."""
    return Path(root) / split / task / f"goal_{goal:02d}"


def goal_shard_seed(seed: int, task: str, goal: int) -> int:
    """The collection seed of goal shard ``(task, goal)``: independent streams, stable across runs.

    The task enters by a CRC of its name, not its position in a task list, so adding a task
    to a recipe leaves the other shards' data as it was.
    """
    return int(np.random.SeedSequence([seed, zlib.crc32(task.encode()), goal]).generate_state(1)[0])


@dataclass(frozen=True)
class GoalShard:
    """One job of a build: a ``collect_episodes`` dataset of one task on one goal variation."""

    split: str
    task: str
    goal: int
    path: str
    seed: int
    policy_mix: Mapping[str, int]
    action_noise_std: float
    num_envs: int
    max_episode_steps: int

    @property
    def num_episodes(self) -> int:
        return sum(self.policy_mix.values())


def read_recipe(root: str | os.PathLike) -> PreferenceSetRecipe:
    """The recipe of the set at ``root``; a missing or damaged manifest is a one-line :class:`DatasetError`."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise DatasetError(f"no preference set at {root}: {MANIFEST} is missing (build it with `rewardpipe dataset root={root}`)")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DatasetError(f"corrupt preference set manifest {path}: {error}") from None
    if not isinstance(manifest, dict) or manifest.get("schema") != SET_SCHEMA:
        found = manifest.get("schema") if isinstance(manifest, dict) else None
        raise DatasetError(f"{path} has schema {found!r}; this rewardpipe reads {SET_SCHEMA!r}")
    try:
        return PreferenceSetRecipe.from_dict(manifest.get("recipe", {}))
    except (TypeError, ValueError) as error:
        raise DatasetError(f"bad recipe in {path}: {error}") from None


def load_task_episodes(root: str | os.PathLike, split: str, task: str) -> TensorDict:
    """One task's episodes of one split, all its goal shards in one ``[E, T]`` TensorDict.

    Episodes are ordered by goal variation, then as stored in each shard; ``goal_index``
    and ``policy`` (an index into ``pipeline.experts.POLICY_LABELS``) say which is which.
    ``("next", "discount")`` is added (see the module docstring).

    Raises:
        DatasetError: one line naming the set, the task or the goal shard that is missing,
            unfinished, truncated or corrupt. Other tasks' shards are not read.
    """
    recipe = read_recipe(root)
    check_task(task)
    tasks = recipe.tasks(split)
    if task not in tasks:
        raise DatasetError(f"preference set {root} has no {split} task {task!r}; its {split} tasks: {', '.join(tasks) or 'none'}")
    shards = []
    for goal in range(recipe.num_goals):
        path = goal_shard_path(root, split, task, goal)
        dataset = load_episodes(path)
        if not dataset.metadata.get("complete"):
            raise DatasetError(f"unfinished goal shard {path} ({dataset.num_episodes} of {recipe.episodes_per_goal(split)} "
                               f"episodes); run `rewardpipe dataset root={root}` again to finish it")
        shards.extend(dataset.shards)
    episodes = torch.cat(shards, dim=0)
    terminated = episodes["next", "terminated"].float()
    episodes["next", "discount"] = recipe.discount * (1.0 - terminated)
    return episodes


def check_preference_data(root: str, splits, tasks, segment_length: int | None = None, recipe=None):
    """The recipe of the preference set at ``root``, after checking that each split holds ``tasks``, complete.

    Reads the set's metadata and walks its folders (no shard is mapped): a set still being built,
    one holding a pickle, or one whose episodes are shorter than ``segment_length`` fails here,
    before any work. Returns the recipe (``recipe``: one the caller has read already).
    """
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
