"""Schemas of the Hydra configs: types from the dataclass, ranges in ``__post_init__``.

The values and their comments live in ``configs/<command>.yaml``; each YAML names its
schema in its defaults list, so Hydra refuses unknown keys and wrong types, and
:func:`to_config` turns the composed config into the dataclass, which checks ranges.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from pipeline.envs import NUM_GOALS, check_task

__all__ = ["CollectConfig", "TrainPPOConfig", "SCHEMAS", "to_config", "register_schemas"]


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


@dataclass
class PPOEnvConfig:
    """``env`` section of :class:`TrainPPOConfig`."""

    task: str = MISSING
    num_envs: int = MISSING
    num_workers: int = MISSING
    max_episode_steps: int = MISSING
    normalize_observations: bool = MISSING
    normalize_rewards: bool = MISSING
    clip: float = MISSING


@dataclass
class PPOCollectorConfig:
    """``collector`` section of :class:`TrainPPOConfig`."""

    frames_per_batch: int = MISSING
    total_frames: int = MISSING


@dataclass
class PPOModelConfig:
    """``model`` section of :class:`TrainPPOConfig`."""

    hidden_sizes: List[int] = MISSING
    activation: str = MISSING
    distribution: str = MISSING
    init_log_std: float = MISSING


@dataclass
class PPOLossConfig:
    """``loss`` section of :class:`TrainPPOConfig`."""

    gamma: float = MISSING
    lmbda: float = MISSING
    clip_epsilon: float = MISSING
    clip_value: bool = MISSING
    entropy_coef: float = MISSING
    value_coef: float = MISSING
    normalize_advantage: bool = MISSING


@dataclass
class PPOOptimConfig:
    """``optim`` section of :class:`TrainPPOConfig`."""

    lr: float = MISSING
    anneal_lr: bool = MISSING
    adam_eps: float = MISSING
    num_epochs: int = MISSING
    num_minibatches: int = MISSING
    max_grad_norm: float = MISSING


@dataclass
class RewardConfig:
    """``reward`` section of the training configs: what the learner optimises (pipeline.rl.rewards)."""

    kind: str = MISSING


@dataclass
class TrainLoggerConfig:
    """``logger`` section of the training configs."""

    backend: str = MISSING


@dataclass
class TrainEvalConfig:
    """``eval`` section of the training configs."""

    every_frames: int = MISSING
    num_episodes: int = MISSING
    video: bool = MISSING
    video_steps: int = MISSING


@dataclass
class TrainCheckpointConfig:
    """``checkpoint`` section of the training configs."""

    every_frames: int = MISSING
    keep_last: int = MISSING


@dataclass
class TrainPPOConfig:
    """``rewardpipe train`` (configs/train.yaml -> configs/train_ppo.yaml)."""

    seed: int = MISSING
    run_dir: str = MISSING
    num_threads: int = MISSING
    progress: bool = MISSING
    env: PPOEnvConfig = field(default_factory=PPOEnvConfig)
    collector: PPOCollectorConfig = field(default_factory=PPOCollectorConfig)
    model: PPOModelConfig = field(default_factory=PPOModelConfig)
    loss: PPOLossConfig = field(default_factory=PPOLossConfig)
    optim: PPOOptimConfig = field(default_factory=PPOOptimConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    logger: TrainLoggerConfig = field(default_factory=TrainLoggerConfig)
    eval: TrainEvalConfig = field(default_factory=TrainEvalConfig)
    checkpoint: TrainCheckpointConfig = field(default_factory=TrainCheckpointConfig)

    def __post_init__(self):
        import importlib.util

        from pipeline.rl.models import ACTIVATIONS, DISTRIBUTIONS
        from pipeline.rl.rewards import check_reward_kind

        env, collector, optim = self.env, self.collector, self.optim
        check_task(env.task)
        check_reward_kind(self.reward.kind)
        _at_least("num_threads", self.num_threads, 1)
        _at_least("env.num_envs", env.num_envs, 1)
        _at_least("env.num_workers", env.num_workers, 1)
        if env.num_envs % env.num_workers:
            raise ValueError(f"env.num_workers={env.num_workers} must divide env.num_envs={env.num_envs}")
        _at_least("env.max_episode_steps", env.max_episode_steps, 1)
        if env.clip <= 0:
            raise ValueError(f"env.clip must be > 0, got {env.clip}")
        if collector.frames_per_batch < 1 or collector.frames_per_batch % env.num_envs:
            raise ValueError(
                f"collector.frames_per_batch={collector.frames_per_batch} must be a positive multiple of env.num_envs={env.num_envs}"
            )
        if collector.total_frames < collector.frames_per_batch:
            raise ValueError(
                f"collector.total_frames={collector.total_frames} must be >= collector.frames_per_batch={collector.frames_per_batch}"
            )
        if not self.model.hidden_sizes or min(self.model.hidden_sizes) < 1:
            raise ValueError(f"model.hidden_sizes must be a non-empty list of positive widths, got {list(self.model.hidden_sizes)}")
        for name, value, choices in (
            ("model.activation", self.model.activation, tuple(ACTIVATIONS)),
            ("model.distribution", self.model.distribution, DISTRIBUTIONS),
            ("logger.backend", self.logger.backend, ("csv", "tensorboard")),
        ):
            if value not in choices:
                raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
        if self.logger.backend == "tensorboard" and importlib.util.find_spec("tensorboard") is None:
            raise ImportError("logger.backend=tensorboard needs tensorboard: pip install 'rewardpipe[tensorboard]'")
        for name in ("gamma", "lmbda"):
            if not 0.0 <= getattr(self.loss, name) <= 1.0:
                raise ValueError(f"loss.{name} must be in [0, 1], got {getattr(self.loss, name)}")
        for name in ("clip_epsilon", "entropy_coef", "value_coef"):
            _at_least(f"loss.{name}", getattr(self.loss, name), 0.0)
        for name in ("lr", "adam_eps", "max_grad_norm"):
            if getattr(optim, name) <= 0:
                raise ValueError(f"optim.{name} must be > 0, got {getattr(optim, name)}")
        _at_least("optim.num_epochs", optim.num_epochs, 1)
        if optim.num_minibatches < 1 or collector.frames_per_batch % optim.num_minibatches:
            raise ValueError(
                f"optim.num_minibatches={optim.num_minibatches} must divide collector.frames_per_batch={collector.frames_per_batch}"
            )
        _at_least("eval.every_frames", self.eval.every_frames, 0)
        _at_least("eval.num_episodes", self.eval.num_episodes, 1)
        _at_least("eval.video_steps", self.eval.video_steps, 1)
        _at_least("checkpoint.every_frames", self.checkpoint.every_frames, 1)
        _at_least("checkpoint.keep_last", self.checkpoint.keep_last, 1)


SCHEMAS = {"collect": CollectConfig, "train": TrainPPOConfig}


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
