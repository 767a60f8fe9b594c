"""Schemas of the Hydra configs: types from the dataclass, ranges in ``__post_init__``.

The values and their comments live in ``configs/<command>.yaml``; each YAML names its
schema in its defaults list, so Hydra refuses unknown keys and wrong types, and
:func:`to_config` turns the composed config into the dataclass, which checks ranges.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from pipeline.envs import NUM_GOALS, check_task

__all__ = ["CollectConfig", "SCHEMAS", "to_config", "register_schemas"]


def _at_least(name: str, value, low) -> None:
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")


@dataclass
class CollectConfig:
    """``rewardpipe collect`` (configs/collect.yaml)."""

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
        from pipeline.data.collect import shard_plan  # checks labels and counts

        check_task(self.task)
        _at_least("num_envs", self.num_envs, 1)
        _at_least("num_workers", self.num_workers, 1)
        if self.num_envs % self.num_workers:
            raise ValueError(f"num_workers={self.num_workers} must divide num_envs={self.num_envs}")
        _at_least("max_episode_steps", self.max_episode_steps, 1)
        _at_least("action_noise_std", self.action_noise_std, 0.0)
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {self.epsilon}")
        if self.goal_index is not None and not 0 <= self.goal_index < NUM_GOALS:
            raise ValueError(f"goal_index must be null or in [0, {NUM_GOALS}), got {self.goal_index}")
        shard_plan(dict(self.policy_mix), self.num_envs)


SCHEMAS = {"collect": CollectConfig}


def register_schemas() -> None:
    """Store each schema as ``<command>_schema`` for the YAMLs' defaults lists."""
    store = ConfigStore.instance()
    for command, schema in SCHEMAS.items():
        store.store(name=f"{command}_schema", node=schema)


def to_config(command: str, cfg: DictConfig):
    """The composed config of ``command`` as its checked dataclass (``hydra`` key dropped)."""
    cfg = cfg.copy()
    OmegaConf.set_struct(cfg, False)
    cfg.pop("hydra", None)
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(SCHEMAS[command]), cfg))
