"""``rewardpipe collect`` and ``rewardpipe dataset``: episodes on disk, and report 003's preference set."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Dict, List, Optional

from omegaconf import MISSING

from pipeline.config.checks import at_least, in_unit_interval
from pipeline.envs import NUM_GOALS, check_episode_steps, check_task

__all__ = ["CollectConfig", "DatasetConfig"]


@dataclass
class CollectConfig:
    """``rewardpipe collect`` (configs/collect.yaml)."""

    job: ClassVar[str] = "pipeline.data.collect"

    task: str = MISSING
    seed: int = MISSING
    out: str = MISSING
    policy_mix: Dict[str, int] = field(default_factory=dict)
    action_noise_std: float = MISSING
    epsilon: float = MISSING
    goal_index: Optional[int] = None
    num_envs: int = MISSING
    num_workers: int = MISSING
    max_episode_steps: int = MISSING
    progress: bool = MISSING

    def __post_init__(self):
        from pipeline.data.collect import shard_plan  # it checks the mix's labels and counts

        check_task(self.task)
        at_least("num_envs", self.num_envs, 1)
        at_least("num_workers", self.num_workers, 1)
        if self.num_envs % self.num_workers:
            raise ValueError(f"num_workers={self.num_workers} must divide num_envs={self.num_envs}")
        check_episode_steps(self.max_episode_steps)
        at_least("action_noise_std", self.action_noise_std, 0.0)
        in_unit_interval("epsilon", self.epsilon)
        if self.goal_index is not None and not 0 <= self.goal_index < NUM_GOALS:
            raise ValueError(f"goal_index must be null or in [0, {NUM_GOALS}), got {self.goal_index}")
        shard_plan(dict(self.policy_mix), self.num_envs)


@dataclass
class DatasetConfig:
    """``rewardpipe dataset`` (configs/dataset.yaml): report 003's preference set, sharded per task and goal."""

    job: ClassVar[str] = "pipeline.data.set_build"

    root: str = MISSING
    seed: int = MISSING
    train_tasks: List[str] = MISSING
    valid_tasks: List[str] = MISSING
    num_goals: int = MISSING
    policy_mix: Dict[str, int] = field(default_factory=dict)
    action_noise_std: float = MISSING
    prior_policy_mix: Dict[str, int] = field(default_factory=dict)
    prior_action_noise_std: float = MISSING
    discount: float = MISSING
    num_envs: int = MISSING
    max_episode_steps: int = MISSING
    num_workers: int = MISSING
    backend: str = MISSING
    ray_address: Optional[str] = None
    progress: bool = MISSING

    def __post_init__(self):
        from pipeline.data.set_build import check_backend

        self.recipe().goal_shards(self.root)  # the recipe checks tasks, goals, mixes, noise, discount, length
        check_backend(self.backend, self.num_workers)

    def recipe(self):
        """The :class:`~pipeline.data.preference_sets.PreferenceSetRecipe` these values describe."""
        from pipeline.data.preference_sets import PreferenceSetRecipe

        return PreferenceSetRecipe(
            tuple(self.train_tasks), tuple(self.valid_tasks), self.num_goals, dict(self.policy_mix),
            self.action_noise_std, dict(self.prior_policy_mix), self.prior_action_noise_std, self.discount,
            self.seed, self.num_envs, self.max_episode_steps,
        )
