"""Schemas of the Hydra configs: types from the dataclass, ranges in ``__post_init__``.

The values and their comments live in ``configs/<command>.yaml``; each YAML names its
schema in its defaults list, so Hydra refuses unknown keys and wrong types, and
:func:`to_config` turns the composed config into the dataclass, which checks ranges.
"""
from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from pipeline.devices import check_device
from pipeline.envs import MAX_EPISODE_STEPS, NUM_GOALS, OBS_DIM, check_episode_steps, check_task

__all__ = ["CollectConfig", "TrainPPOConfig", "TrainSACConfig", "DatasetConfig", "TrainRewardConfig", "PretrainConfig", "AdaptConfig", "PlotConfig", "PlotAdaptConfig", "LabelConfig", "SCHEMAS", "schema_of", "to_config", "register_schemas"]


def _at_least(name: str, value, low) -> None:
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")


def _gib(size: int) -> str:
    return f"{size / 2**30:.1f} GiB"


def _sizes(sizes: dict) -> str:
    return ", ".join(f"{key}={value}" for key, value in sizes.items())


def _check_memory(needed: int, sizes: dict) -> None:
    """One line before any work when ``sizes`` need more memory (their owner's estimate) than this machine has."""
    total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    if needed > total:
        raise ValueError(f"{_sizes(sizes)} need about {_gib(needed)} of memory (estimated), this machine has {_gib(total)}")


def _check_disk(needed: int, out: str, sizes: dict) -> None:
    """One line before any work when a dataset of ``needed`` bytes does not fit where ``out`` is (what it holds counts as free)."""
    path = Path(out).absolute()
    held = sum(file.stat().st_size for file in path.rglob("*") if file.is_file()) if path.is_dir() else 0
    while not path.exists():
        path = path.parent
    free = shutil.disk_usage(path).free + held
    if needed > free:
        raise ValueError(f"{_sizes(sizes)} need about {_gib(needed)} of disk (estimated), {out} has {_gib(free)} free")


def _check_numbers(value, key: str = "") -> None:
    """Every integer a count, size, index, step, seed or port (``[0, 2**63)``, what torch takes); every float finite.

    Checked for every key, before the schemas' own ranges, so no value reaches numpy, torch or an
    estimate as NaN, infinity, a negative seed or an integer that overflows.
    """
    if isinstance(value, dict):
        for name, item in value.items():
            _check_numbers(item, f"{key}.{name}" if key else str(name))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            _check_numbers(item, f"{key}[{index}]")
    elif isinstance(value, int) and not isinstance(value, bool) and not 0 <= value < 2**63:
        raise ValueError(f"{key} must be an integer in [0, 2**63), got {value}")
    elif isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{key} must be a finite number, got {value}")


def _check_task_data(root: str, recipe, split: str, tasks) -> None:
    """Every goal shard of ``tasks`` in ``split`` is complete and loads (sizes checked, no pickle; nothing read yet).

    A set still being built, damaged or poisoned fails here, before any work, not mid-run.
    """
    from pipeline.data.episodes import load_episodes
    from pipeline.data.preference_sets import DatasetError, goal_shard_path

    for task in tasks:
        for goal in range(recipe.num_goals):
            path = goal_shard_path(root, split, task, goal)
            if not (path / "metadata.json").exists() or not load_episodes(path).metadata.get("complete"):
                raise DatasetError(f"preference set {root} has no complete {split} data for {task} yet ({path} is missing "
                                   f"or unfinished); run `rewardpipe dataset root={root}` to build it")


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
        from pipeline.data.collect import collection_bytes, shard_plan  # shard_plan checks labels and counts
        from pipeline.data.episodes import dataset_bytes

        check_task(self.task)
        _at_least("num_envs", self.num_envs, 1)
        _at_least("num_workers", self.num_workers, 1)
        if self.num_envs % self.num_workers:
            raise ValueError(f"num_workers={self.num_workers} must divide num_envs={self.num_envs}")
        check_episode_steps(self.max_episode_steps)
        _at_least("action_noise_std", self.action_noise_std, 0.0)
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {self.epsilon}")
        if self.goal_index is not None and not 0 <= self.goal_index < NUM_GOALS:
            raise ValueError(f"goal_index must be null or in [0, {NUM_GOALS}), got {self.goal_index}")
        shard_plan(dict(self.policy_mix), self.num_envs)
        episodes = sum(self.policy_mix.values())
        sizes = {"num_envs": self.num_envs, "num_workers": self.num_workers, "policy_mix episodes": episodes,
                 "max_episode_steps": self.max_episode_steps}
        _check_memory(collection_bytes(dict(self.policy_mix), self.num_envs, self.num_workers, self.goal_index,
                                       self.max_episode_steps), sizes)
        _check_disk(dataset_bytes(episodes, self.max_episode_steps), self.out, sizes)


@dataclass
class PPOEnvConfig:
    """``env`` section of :class:`TrainPPOConfig`."""

    task: str = MISSING
    tasks: Optional[List[str]] = None  # a multi-task run (then ``task`` is unused)
    num_envs: int = MISSING
    num_workers: int = MISSING
    max_episode_steps: int = MISSING
    normalize_observations: bool = MISSING
    normalize_rewards: bool = MISSING
    clip: float = MISSING


@dataclass
class CollectionConfig:
    """Where the training configs' ``collector`` steps its envs (pipeline/rl/collection.py); PPO's and SAC's sections extend it."""

    backend: str = "local"
    num_collectors: int = 1
    ray_address: Optional[str] = None

    def check(self, env) -> None:
        """Backend, collector count and ray, checked from the top-level schema (as :meth:`RewardConfig.check`)."""
        import importlib.util

        from pipeline.rl.collection import BACKENDS

        if self.backend not in BACKENDS:
            raise ValueError(f"collector.backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.num_collectors < 1 or env.num_envs % self.num_collectors:
            raise ValueError(f"collector.num_collectors={self.num_collectors} must be >= 1 and divide env.num_envs={env.num_envs}")
        if self.backend == "local":
            if self.num_collectors != 1:
                raise ValueError(f"collector.num_collectors={self.num_collectors} needs collector.backend=ray "
                                 "(local collects in the learner's process)")
            return
        if importlib.util.find_spec("ray") is None:
            raise ImportError("collector.backend=ray needs ray, which is not installed: pip install 'rewardpipe[ray]'")
        if env.num_workers != 1:
            raise ValueError(f"env.num_workers={env.num_workers} must be 1 with collector.backend=ray: "
                             "each collector is one process; spread the envs with collector.num_collectors")
        if getattr(env, "tasks", None) is not None:
            raise ValueError("env.tasks (a multi-task run) collects with collector.backend=local only, got collector.backend=ray")


@dataclass
class PPOCollectorConfig(CollectionConfig):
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
class PlannerConfig:
    """``reward.planner``: the expert path planner of a subgoal reward (pipeline.planners.build)."""

    kind: str = MISSING
    demos_root: str = MISSING
    num_demos: int = MISSING
    demo_seed: int = MISSING
    demo_tasks: List[str] = field(default_factory=list)
    horizon: int = MISSING
    history_length: int = MISSING
    time_window: Optional[int] = None
    num_neighbours: int = MISSING
    epochs: int = MISSING
    path: Optional[str] = None

    def check(self) -> None:
        from pipeline.planners.build import PLANNERS

        if self.kind not in PLANNERS:
            raise ValueError(f"reward.planner.kind must be one of {', '.join(PLANNERS)}, got {self.kind!r}")
        for task in self.demo_tasks:
            check_task(task)
        for name in ("num_demos", "horizon", "history_length", "num_neighbours", "epochs"):
            _at_least(f"reward.planner.{name}", getattr(self, name), 1)
        if self.kind == "retrieval" and self.num_neighbours > self.num_demos * (MAX_EPISODE_STEPS + 1):
            raise ValueError(f"reward.planner.num_neighbours={self.num_neighbours} exceeds the demos' states")
        if self.time_window is not None:
            _at_least("reward.planner.time_window", self.time_window, 0)
        if self.kind == "sequence_model" and self.path:
            self._check_saved_model()

    def _check_saved_model(self) -> None:
        """A saved planner must be what the config describes: a config that disagrees with it is refused, not overridden."""
        from pipeline.planners import SequenceModel

        saved = SequenceModel.load(self.path)
        for name in ("horizon", "history_length"):
            if getattr(saved, name) != getattr(self, name):
                raise ValueError(f"reward.planner.path={self.path} was trained with {name}={getattr(saved, name)}, "
                                 f"reward.planner.{name}={getattr(self, name)}: set it to {getattr(saved, name)}, or train another planner")
        if saved.state_dim != OBS_DIM:
            raise ValueError(f"reward.planner.path={self.path} predicts {saved.state_dim}-d states, a task's are {OBS_DIM}-d "
                             f"(each task of a multi-task run is given its states without the one-hot task id)")


@dataclass
class SubgoalConfig:
    """``reward.subgoal``: how SubgoalReward turns subgoals into a reward (transforms/subgoal_reward.py)."""

    distance: str = MISSING
    mse_sign: str = MISSING
    mode: str = MISSING
    coef: float = MISSING
    num_subgoals: Optional[int] = None
    weights: str = MISSING
    subgoal_discount: float = MISSING
    gamma: float = MISSING
    normalize: bool = MISSING
    dims: Optional[List[int]] = None

    def check(self) -> None:
        from transforms.subgoal_reward import DISTANCES, MODES, MSE_SIGNS, WEIGHTINGS

        for name, choices in (("distance", DISTANCES), ("mse_sign", MSE_SIGNS), ("mode", MODES), ("weights", WEIGHTINGS)):
            if getattr(self, name) not in choices:
                raise ValueError(f"reward.subgoal.{name} must be one of {', '.join(choices)}, got {getattr(self, name)!r}")
        if self.dims is not None and not all(0 <= d < OBS_DIM for d in self.dims):
            raise ValueError(f"reward.subgoal.dims must index the {OBS_DIM} observation dims, got {list(self.dims)}")


@dataclass
class RewardConfig:
    """``reward`` section of the training configs: what the learner optimises (pipeline.rl.rewards)."""

    kind: str = MISSING
    subgoal: SubgoalConfig = field(default_factory=SubgoalConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def check(self) -> None:
        """Ranges (called by the top-level schema: nested defaults are built before their values)."""
        self.subgoal.check()
        self.planner.check()
        if self.kind == "subgoal" and self.subgoal.num_subgoals is not None:
            if not 1 <= self.subgoal.num_subgoals <= self.planner.horizon:
                raise ValueError(
                    f"reward.subgoal.num_subgoals={self.subgoal.num_subgoals} must be in [1, reward.planner.horizon={self.planner.horizon}]"
                )
        if self.planner.horizon > MAX_EPISODE_STEPS:
            raise ValueError(f"reward.planner.horizon={self.planner.horizon} must be < the demos' {MAX_EPISODE_STEPS + 1} states")
        if self.kind == "subgoal" and self.subgoal.distance == "progress" and (
                self.planner.kind != "retrieval" or self.planner.history_length != 1):
            raise ValueError("reward.subgoal.distance=progress needs reward.planner.kind=retrieval and history_length=1, "
                             f"got {self.planner.kind} with history_length={self.planner.history_length}")


@dataclass
class TrainLoggerConfig:
    """``logger`` section of the training configs."""

    backend: str = MISSING
    video_format: str = MISSING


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


def _check_multitask(env: PPOEnvConfig, eval_episodes: int) -> None:
    """``env.tasks``: known tasks, each once; envs, workers and evaluation episodes split evenly over them."""
    tasks = list(env.tasks)
    if not tasks:
        raise ValueError("env.tasks must list at least one task (or be null: the single task env.task), got []")
    for task in tasks:
        try:
            check_task(task)
        except ValueError as error:
            raise ValueError(f"env.tasks: {error}") from None
    repeated = sorted({task for task in tasks if tasks.count(task) > 1})
    if repeated:
        raise ValueError(f"env.tasks must name each task once, got {', '.join(repeated)} more than once")
    n = len(tasks)
    for name, value in (("env.num_envs", env.num_envs), ("eval.num_episodes", eval_episodes)):
        if value < 1 or value % n:
            raise ValueError(f"{name}={value} must be a positive multiple of the {n} tasks of env.tasks")
    if env.num_workers not in (1, n):
        raise ValueError(f"env.num_workers={env.num_workers} must be 1 or {n} (one process per task of env.tasks)")


@dataclass
class TrainPPOConfig:
    """``rewardpipe train`` (configs/train.yaml -> configs/train_ppo.yaml)."""

    seed: int = MISSING
    name: str = MISSING
    run_dir: str = MISSING
    num_threads: int = MISSING
    device: str = "auto"  # pipeline.devices; a default, so that code building the schema directly need not name one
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

        from pipeline.rl.hooks import VIDEO_FORMATS
        from pipeline.rl.models import ACTIVATIONS, DISTRIBUTIONS
        from pipeline.rl.ppo import memory_bytes
        from pipeline.runs import check_run_dir
        from pipeline.rl.rewards import check_reward_kind

        env, collector, optim = self.env, self.collector, self.optim
        check_task(env.task)
        if env.tasks is not None:
            _check_multitask(env, self.eval.num_episodes)
        check_reward_kind(self.reward.kind)
        if self.reward.kind == "preference":
            raise ValueError("reward.kind=preference is SAC's: rewardpipe train learner=sac reward.kind=preference ...")
        self.reward.check()
        _at_least("num_threads", self.num_threads, 1)
        check_device(self.device)
        _at_least("env.num_envs", env.num_envs, 1)
        _at_least("env.num_workers", env.num_workers, 1)
        if env.num_envs % env.num_workers:
            raise ValueError(f"env.num_workers={env.num_workers} must divide env.num_envs={env.num_envs}")
        collector.check(env)
        check_episode_steps(env.max_episode_steps, "env.max_episode_steps")
        if env.clip <= 0:
            raise ValueError(f"env.clip must be > 0, got {env.clip}")
        frames = collector.frames_per_batch
        if frames < 1 or frames % env.num_envs:
            raise ValueError(
                f"collector.frames_per_batch={frames} must be a positive multiple of env.num_envs={env.num_envs}"
            )
        if collector.total_frames < frames:
            raise ValueError(f"collector.total_frames={collector.total_frames} must be >= collector.frames_per_batch={frames}")
        if not self.model.hidden_sizes or min(self.model.hidden_sizes) < 1:
            raise ValueError(f"model.hidden_sizes must be non-empty positive widths, got {list(self.model.hidden_sizes)}")
        for name, value, choices in (
            ("model.activation", self.model.activation, tuple(ACTIVATIONS)),
            ("model.distribution", self.model.distribution, DISTRIBUTIONS),
            ("logger.backend", self.logger.backend, ("csv", "tensorboard")),
            ("logger.video_format", self.logger.video_format, VIDEO_FORMATS),
        ):
            if value not in choices:
                raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
        for needed, module, install in (
            (self.logger.backend == "tensorboard", "tensorboard", "pip install 'rewardpipe[tensorboard]'"),
            (self.logger.video_format == "mp4", "torchcodec", "pip install 'torchcodec>=0.10'"),
        ):
            if needed and importlib.util.find_spec(module) is None:
                raise ImportError(f"{module} is not installed; {install}")
        for name in ("gamma", "lmbda"):
            if not 0.0 <= getattr(self.loss, name) <= 1.0:
                raise ValueError(f"loss.{name} must be in [0, 1], got {getattr(self.loss, name)}")
        for name in ("clip_epsilon", "entropy_coef", "value_coef"):
            _at_least(f"loss.{name}", getattr(self.loss, name), 0.0)
        for name in ("lr", "adam_eps", "max_grad_norm"):
            if getattr(optim, name) <= 0:
                raise ValueError(f"optim.{name} must be > 0, got {getattr(optim, name)}")
        _at_least("optim.num_epochs", optim.num_epochs, 1)
        if optim.num_minibatches < 1 or frames % optim.num_minibatches:
            raise ValueError(f"optim.num_minibatches={optim.num_minibatches} must divide collector.frames_per_batch={frames}")
        _at_least("eval.every_frames", self.eval.every_frames, 0)
        if self.eval.num_episodes < 1 or self.eval.num_episodes % env.num_workers:
            raise ValueError(
                f"eval.num_episodes={self.eval.num_episodes} must be a positive multiple of env.num_workers={env.num_workers}"
            )
        _at_least("eval.video_steps", self.eval.video_steps, 1)
        _at_least("checkpoint.every_frames", self.checkpoint.every_frames, 1)
        _at_least("checkpoint.keep_last", self.checkpoint.keep_last, 1)
        _check_memory(memory_bytes(self), {
            "env.num_envs": env.num_envs, "eval.num_episodes": self.eval.num_episodes, "collector.frames_per_batch": frames,
            **({"reward.planner.num_demos": self.reward.planner.num_demos} if self.reward.kind == "subgoal" else {}),
        })
        check_run_dir(self)


@dataclass
class SACEnvConfig:
    """``env`` section of :class:`TrainSACConfig`."""

    task: str = MISSING
    num_envs: int = MISSING
    num_workers: int = MISSING
    max_episode_steps: int = MISSING


@dataclass
class SACCollectorConfig(CollectionConfig):
    """``collector`` section of :class:`TrainSACConfig`."""

    frames_per_batch: int = MISSING
    total_frames: int = MISSING
    init_random_frames: int = MISSING


@dataclass
class SACBufferConfig:
    """``buffer`` section of :class:`TrainSACConfig`."""

    capacity: int = MISSING
    batch_size: int = MISSING


@dataclass
class SACModelConfig:
    """``model`` section of :class:`TrainSACConfig`."""

    hidden_sizes: List[int] = MISSING
    activation: str = MISSING


@dataclass
class SACLossConfig:
    """``loss`` section of :class:`TrainSACConfig`."""

    gamma: float = MISSING
    alpha_init: float = MISSING
    target_entropy: Optional[float] = None


@dataclass
class SACOptimConfig:
    """``optim`` section of :class:`TrainSACConfig`."""

    lr: float = MISSING
    tau: float = MISSING
    utd_ratio: float = MISSING
    max_grad_norm: Optional[float] = None


@dataclass
class PreferenceModelConfig:
    """``reward.preference`` section of :class:`TrainSACConfig`: the learned reward model."""

    path: Optional[str] = None
    hidden_dim: int = MISSING
    ensemble_size: int = MISSING
    scale: float = MISSING
    loc: float = MISSING


@dataclass
class SACRewardConfig:
    """``reward`` section of :class:`TrainSACConfig`."""

    kind: str = MISSING
    preference: PreferenceModelConfig = field(default_factory=PreferenceModelConfig)


@dataclass
class HumanFeedbackConfig:
    """``feedback.human`` of :class:`TrainSACConfig`: the labelling page of ``feedback.teacher=human``."""

    host: str = MISSING
    port: int = MISSING
    answers: Optional[str] = None
    timeout_s: float = MISSING
    on_timeout: str = MISSING
    fallback_teacher: Optional[str] = None
    width: int = MISSING
    height: int = MISSING
    camera: str = MISSING
    frame_stride: int = MISSING
    fps: float = MISSING
    render_ahead: int = MISSING


@dataclass
class FeedbackConfig:
    """``feedback`` section of :class:`TrainSACConfig` (pipeline/rl/feedback.py)."""

    budget: int = MISSING
    queries_per_session: int = MISSING
    every_frames: int = MISSING
    start_frame: int = MISSING
    method: str = MISSING
    teacher: Optional[str] = None
    update: str = MISSING
    segment_length: int = MISSING
    num_candidates: int = MISSING
    recent_frames: int = MISSING
    adapt_steps: int = MISSING
    adapt_lr: float = MISSING
    epochs: int = MISSING
    batch_size: int = MISSING
    lr: float = MISSING
    unsupervised_frames: int = MISSING
    entropy_k: int = MISSING
    human: HumanFeedbackConfig = field(default_factory=HumanFeedbackConfig)


@dataclass
class TrainSACConfig:
    """``rewardpipe train learner=sac`` (configs/learner/sac.yaml -> configs/train_sac.yaml)."""

    algorithm: str = MISSING
    seed: int = MISSING
    name: str = MISSING
    run_dir: str = MISSING
    num_threads: int = MISSING
    device: str = "auto"  # pipeline.devices; a default, so that code building the schema directly need not name one
    progress: bool = MISSING
    env: SACEnvConfig = field(default_factory=SACEnvConfig)
    collector: SACCollectorConfig = field(default_factory=SACCollectorConfig)
    buffer: SACBufferConfig = field(default_factory=SACBufferConfig)
    model: SACModelConfig = field(default_factory=SACModelConfig)
    loss: SACLossConfig = field(default_factory=SACLossConfig)
    optim: SACOptimConfig = field(default_factory=SACOptimConfig)
    reward: SACRewardConfig = field(default_factory=SACRewardConfig)
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)
    logger: TrainLoggerConfig = field(default_factory=TrainLoggerConfig)
    eval: TrainEvalConfig = field(default_factory=TrainEvalConfig)
    checkpoint: TrainCheckpointConfig = field(default_factory=TrainCheckpointConfig)

    @property
    def optim_steps_per_batch(self) -> int:
        """Updates after each collected batch: ``utd_ratio`` per frame."""
        return round(self.optim.utd_ratio * self.collector.frames_per_batch)

    def __post_init__(self):
        from pipeline.envs import ACTION_DIM
        from pipeline.preferences.query_selection import QUERY_METHODS
        from pipeline.rl.feedback import UPDATE_RULES
        from pipeline.rl.hooks import VIDEO_FORMATS
        from pipeline.rl.models import ACTIVATIONS
        from pipeline.rl.sac import memory_bytes
        from pipeline.runs import check_run_dir

        env, collector, fb, pref = self.env, self.collector, self.feedback, self.reward.preference
        if self.algorithm != "sac":
            raise ValueError(f"algorithm must be sac in this schema, got {self.algorithm!r}")
        check_task(env.task)
        check_episode_steps(env.max_episode_steps, "env.max_episode_steps")
        check_device(self.device)
        for name, value in (("num_threads", self.num_threads), ("env.num_envs", env.num_envs),
                            ("env.num_workers", env.num_workers),
                            ("buffer.batch_size", self.buffer.batch_size), ("eval.num_episodes", self.eval.num_episodes),
                            ("checkpoint.every_frames", self.checkpoint.every_frames),
                            ("checkpoint.keep_last", self.checkpoint.keep_last)):
            _at_least(name, value, 1)
        if env.num_envs % env.num_workers or self.eval.num_episodes % env.num_workers:
            raise ValueError(f"env.num_workers={env.num_workers} must divide env.num_envs={env.num_envs} "
                             f"and eval.num_episodes={self.eval.num_episodes}")
        collector.check(env)
        frames = collector.frames_per_batch
        if frames < 1 or frames % env.num_envs:
            raise ValueError(f"collector.frames_per_batch={frames} must be a positive multiple of env.num_envs={env.num_envs}")
        if collector.total_frames < frames:
            raise ValueError(f"collector.total_frames={collector.total_frames} must be >= collector.frames_per_batch={frames}")
        _at_least("collector.init_random_frames", collector.init_random_frames, 0)
        if self.buffer.capacity < frames:
            raise ValueError(f"buffer.capacity={self.buffer.capacity} must hold one batch of collector.frames_per_batch={frames}")
        _check_memory(memory_bytes(self), {"env.num_envs": env.num_envs, "eval.num_episodes": self.eval.num_episodes,
                                           "collector.frames_per_batch": frames, "buffer.capacity": self.buffer.capacity})
        if not self.model.hidden_sizes or min(self.model.hidden_sizes) < 1:
            raise ValueError(f"model.hidden_sizes must be non-empty positive widths, got {list(self.model.hidden_sizes)}")
        for name, value, choices in (
            ("model.activation", self.model.activation, tuple(ACTIVATIONS)),
            ("reward.kind", self.reward.kind, ("env", "preference")),
            ("feedback.method", fb.method, QUERY_METHODS),
            ("feedback.update", fb.update, UPDATE_RULES),
            ("logger.backend", self.logger.backend, ("csv", "tensorboard")),
            ("logger.video_format", self.logger.video_format, VIDEO_FORMATS),
        ):
            if value not in choices:
                raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
        if not 0.0 <= self.loss.gamma <= 1.0:
            raise ValueError(f"loss.gamma must be in [0, 1], got {self.loss.gamma}")
        if not 0.0 < self.optim.tau <= 1.0:
            raise ValueError(f"optim.tau must be in (0, 1], got {self.optim.tau}")
        for name, value in (("loss.alpha_init", self.loss.alpha_init), ("optim.lr", self.optim.lr),
                            ("optim.utd_ratio", self.optim.utd_ratio)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if self.optim_steps_per_batch < 1:
            raise ValueError(f"optim.utd_ratio={self.optim.utd_ratio} gives no update per batch of {frames} frames")
        if self.optim.max_grad_norm is not None and not self.optim.max_grad_norm > 0:
            raise ValueError(f"optim.max_grad_norm must be null or > 0, got {self.optim.max_grad_norm}")
        _at_least("eval.every_frames", self.eval.every_frames, 0)
        if self.eval.video:
            raise ValueError("eval.video is not supported by SAC runs yet; set eval.video=false")
        # ---- the learned reward and its feedback: checked here, before any env or network is built
        if self.reward.kind == "preference":
            if pref.path:
                from pipeline.rewards.model import RewardEnsemble

                arch = RewardEnsemble.from_checkpoint(pref.path).architecture
                if (arch.obs_dim, arch.action_dim) != (OBS_DIM, ACTION_DIM):
                    raise ValueError(
                        f"reward model {pref.path} takes observation {arch.obs_dim} + action {arch.action_dim} = "
                        f"{arch.input_dim} inputs, {env.task} gives observation {OBS_DIM} + action {ACTION_DIM} = "
                        f"{OBS_DIM + ACTION_DIM}"
                    )
            else:
                _at_least("reward.preference.hidden_dim", pref.hidden_dim, 1)
                _at_least("reward.preference.ensemble_size", pref.ensemble_size, 1)
                if not fb.budget:
                    raise ValueError("reward.kind=preference needs reward.preference.path (a saved reward ensemble) "
                                     "or feedback.budget > 0 to learn one")
        _at_least("feedback.budget", fb.budget, 0)
        _at_least("feedback.unsupervised_frames", fb.unsupervised_frames, 0)
        _at_least("feedback.entropy_k", fb.entropy_k, 1)
        if fb.budget and fb.unsupervised_frames and fb.start_frame < collector.init_random_frames + fb.unsupervised_frames:
            raise ValueError(f"feedback.start_frame={fb.start_frame} falls in the unsupervised phase; the first session "
                             f"comes after collector.init_random_frames + feedback.unsupervised_frames = "
                             f"{collector.init_random_frames + fb.unsupervised_frames}")
        if fb.budget:
            from pipeline.preferences import TEACHER_PRESETS

            if self.reward.kind != "preference":
                raise ValueError(f"feedback.budget={fb.budget} needs reward.kind=preference (a reward model to update), "
                                 f"got {self.reward.kind!r}")
            _at_least("feedback.queries_per_session", fb.queries_per_session, 1)
            if fb.budget < fb.queries_per_session:
                raise ValueError(f"feedback.budget={fb.budget} is below one session of "
                                 f"feedback.queries_per_session={fb.queries_per_session}")
            if fb.teacher != "human" and fb.teacher not in TEACHER_PRESETS:
                raise ValueError(f"feedback.teacher must name a simulated teacher ({', '.join(TEACHER_PRESETS)}) "
                                 f"or be human (a person in the browser), got {fb.teacher!r}")
            if fb.teacher == "human":
                from pipeline.labelling.clips import RenderSettings, check_camera
                from pipeline.labelling.session import ON_TIMEOUT

                human = fb.human
                if human.port is None or not 0 <= human.port <= 65535:
                    raise ValueError(f"feedback.human.port must be in [0, 65535] (0: any free port), got {human.port}")
                if not human.timeout_s > 0:
                    raise ValueError(f"feedback.human.timeout_s must be > 0, got {human.timeout_s}")
                if human.on_timeout not in ON_TIMEOUT:
                    raise ValueError(f"feedback.human.on_timeout must be one of {', '.join(ON_TIMEOUT)}, got {human.on_timeout!r}")
                if human.on_timeout == "teacher" and human.fallback_teacher not in TEACHER_PRESETS:
                    raise ValueError(f"feedback.human.on_timeout=teacher needs feedback.human.fallback_teacher, a simulated "
                                     f"teacher ({', '.join(TEACHER_PRESETS)}), got {human.fallback_teacher!r}")
                try:
                    RenderSettings(human.width, human.height, human.camera, human.frame_stride)
                    check_camera(self.env.task, human.camera)
                except ValueError as error:
                    raise ValueError(f"feedback.human.{error}") from None
                _at_least("feedback.human.render_ahead", human.render_ahead, 1)
                if not human.fps > 0:
                    raise ValueError(f"feedback.human.fps must be > 0, got {human.fps}")
            if fb.update == "adapt" and not pref.path:
                raise ValueError("feedback.update=adapt adapts a meta-init: set reward.preference.path to a "
                                 "reward_ensemble.safetensors from rewardpipe pretrain (or use feedback.update=train)")
            for name in ("every_frames", "segment_length", "num_candidates", "adapt_steps", "epochs", "batch_size"):
                _at_least(f"feedback.{name}", getattr(fb, name), 1)
            _at_least("feedback.start_frame", fb.start_frame, 0)
            if fb.segment_length > env.max_episode_steps:
                raise ValueError(f"feedback.segment_length={fb.segment_length} exceeds env.max_episode_steps={env.max_episode_steps}")
            if fb.num_candidates < fb.queries_per_session:
                raise ValueError(f"feedback.num_candidates={fb.num_candidates} must be >= "
                                 f"feedback.queries_per_session={fb.queries_per_session}")
            if fb.recent_frames < fb.segment_length:
                raise ValueError(f"feedback.recent_frames={fb.recent_frames} must be >= feedback.segment_length={fb.segment_length}")
            for name in ("adapt_lr", "lr"):
                if not getattr(fb, name) > 0:
                    raise ValueError(f"feedback.{name} must be > 0, got {getattr(fb, name)}")
        check_run_dir(self)


@dataclass
class DatasetConfig:
    """``rewardpipe dataset`` (configs/dataset.yaml): report 003's preference set, sharded per task and goal."""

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
        from pipeline.data.episodes import dataset_bytes
        from pipeline.data.preference_sets import build_bytes, check_backend

        shards = self.recipe().goal_shards(self.root)  # the recipe checks tasks, goals, mixes, noise, discount, length
        check_backend(self.backend, self.num_workers)
        episodes = sum(shard.num_episodes for shard in shards)
        sizes = {"num_envs": self.num_envs, "num_workers": self.num_workers, "episodes": episodes,
                 "max_episode_steps": self.max_episode_steps}
        _check_memory(build_bytes(shards, self.num_workers), sizes)
        _check_disk(dataset_bytes(episodes, self.max_episode_steps), self.root, sizes)

    def recipe(self):
        """The :class:`~pipeline.data.preference_sets.PreferenceSetRecipe` these values describe."""
        from pipeline.data.preference_sets import PreferenceSetRecipe

        return PreferenceSetRecipe(
            tuple(self.train_tasks), tuple(self.valid_tasks), self.num_goals, dict(self.policy_mix),
            self.action_noise_std, dict(self.prior_policy_mix), self.prior_action_noise_std, self.discount,
            self.seed, self.num_envs, self.max_episode_steps,
        )


@dataclass
class TrainRewardConfig:
    """``rewardpipe train-reward`` (configs/train_reward.yaml): a reward ensemble from scratch on one task."""

    dataset_root: str = MISSING
    split: str = MISSING
    task: str = MISSING
    segment_length: int = MISSING
    discounted_labels: bool = MISSING
    teacher: str = MISSING
    num_train_pairs: int = MISSING
    num_heldout_pairs: int = MISSING
    heldout_episode_fraction: float = MISSING
    ensemble_size: int = MISSING
    hidden_dim: int = MISSING
    epochs: int = MISSING
    batch_size: int = MISSING
    lr: float = MISSING
    seed: int = MISSING
    out: str = MISSING
    progress: bool = MISSING
    device: str = "auto"  # pipeline.devices; a default, so that code building the schema directly need not name one

    def __post_init__(self):
        from pipeline.data.preference_sets import SPLITS, DatasetError, read_recipe
        from pipeline.preferences import make_teacher
        from pipeline.runs import TRAINING_STATE, load_training_state

        check_task(self.task)
        check_device(self.device)
        make_teacher(self.teacher)  # a preset name
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        for name in ("segment_length", "num_train_pairs", "num_heldout_pairs", "ensemble_size", "hidden_dim", "epochs", "batch_size"):
            _at_least(name, getattr(self, name), 1)
        if not 0.0 < self.heldout_episode_fraction < 1.0:
            raise ValueError(f"heldout_episode_fraction must be in (0, 1), got {self.heldout_episode_fraction}")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        recipe = read_recipe(self.dataset_root)
        if self.task not in recipe.tasks(self.split):
            tasks = ", ".join(recipe.tasks(self.split)) or "none"
            raise DatasetError(f"preference set {self.dataset_root} has no {self.split} task {self.task!r}; its {self.split} tasks: {tasks}")
        if self.segment_length > recipe.max_episode_steps:
            raise ValueError(
                f"segment_length={self.segment_length} is longer than the episodes of {self.dataset_root} "
                f"({recipe.max_episode_steps} steps)"
            )
        _check_task_data(self.dataset_root, recipe, self.split, [self.task])
        if (Path(self.out) / TRAINING_STATE).exists():
            load_training_state(Path(self.out) / TRAINING_STATE)  # a damaged state is reported now, not once Hydra has started


@dataclass
class PretrainConfig:
    """``rewardpipe pretrain`` (configs/pretrain.yaml): a reward ensemble meta-learned across a set's training tasks."""

    dataset_root: str = MISSING
    segment_length: int = MISSING
    discounted_labels: bool = MISSING
    teacher: str = MISSING
    pairs_per_task: int = MISSING
    support_pairs: int = MISSING
    query_pairs: int = MISSING
    ensemble_size: int = MISSING
    hidden_dim: int = MISSING
    algorithm: str = MISSING
    inner_lr: float = MISSING
    inner_steps: int = MISSING
    outer_lr: float = MISSING
    inner_optimizer: str = MISSING
    learn_inner_lr: bool = MISSING
    tasks_per_step: int = MISSING
    outer_steps: int = MISSING
    valid_every: int = MISSING
    valid_adapt_pairs: int = MISSING
    valid_heldout_pairs: int = MISSING
    valid_adapt_steps: int = MISSING
    heldout_episode_fraction: float = MISSING
    checkpoint_every: int = MISSING
    seed: int = MISSING
    out: str = MISSING
    progress: bool = MISSING
    num_threads: int = MISSING
    device: str = "auto"  # pipeline.devices; a default, so that code building the schema directly need not name one

    def __post_init__(self):
        from pipeline.data.preference_sets import DatasetError, read_recipe
        from pipeline.meta import META_ALGORITHMS, MetaLearner
        from pipeline.runs import CHECKPOINTS, refuse_unsafe_checkpoint
        from pipeline.preferences import make_teacher
        from pipeline.rewards.model import RewardModel

        if self.algorithm not in META_ALGORITHMS:
            raise ValueError(f"algorithm must be one of {', '.join(META_ALGORITHMS)}, got {self.algorithm!r}")
        # The learner's own checks of its hyperparameters, on a 1-unit model: nothing to duplicate here.
        MetaLearner(RewardModel(hidden_dim=1), self.algorithm, self.inner_lr, self.inner_steps, self.outer_lr,
                    self.inner_optimizer, self.learn_inner_lr)
        make_teacher(self.teacher)  # a preset name
        check_device(self.device)
        for name in ("segment_length", "pairs_per_task", "support_pairs", "query_pairs", "ensemble_size", "hidden_dim",
                     "tasks_per_step", "outer_steps", "valid_adapt_pairs", "valid_heldout_pairs", "valid_adapt_steps",
                     "checkpoint_every", "num_threads"):
            _at_least(name, getattr(self, name), 1)
        _at_least("valid_every", self.valid_every, 0)
        if self.support_pairs + self.query_pairs > self.pairs_per_task:
            raise ValueError(f"support_pairs + query_pairs = {self.support_pairs + self.query_pairs} must be <= "
                             f"pairs_per_task={self.pairs_per_task} (both are drawn from a task's pairs, disjoint)")
        if not 0.0 < self.heldout_episode_fraction < 1.0:
            raise ValueError(f"heldout_episode_fraction must be in (0, 1), got {self.heldout_episode_fraction}")
        recipe = read_recipe(self.dataset_root)
        if not recipe.train_tasks:
            raise DatasetError(f"preference set {self.dataset_root} has no train tasks to meta-train on")
        if self.tasks_per_step > len(recipe.train_tasks):
            raise ValueError(f"tasks_per_step={self.tasks_per_step} exceeds the {len(recipe.train_tasks)} train tasks "
                             f"of {self.dataset_root}")
        if self.valid_every and not recipe.valid_tasks:
            raise DatasetError(f"preference set {self.dataset_root} has no valid tasks; set valid_every=0 to skip validation")
        _check_task_data(self.dataset_root, recipe, "train", recipe.train_tasks)
        if self.valid_every:
            _check_task_data(self.dataset_root, recipe, "valid", recipe.valid_tasks)
        refuse_unsafe_checkpoint(Path(self.out) / CHECKPOINTS)
        if self.segment_length > recipe.max_episode_steps:
            raise ValueError(
                f"segment_length={self.segment_length} is longer than the episodes of {self.dataset_root} "
                f"({recipe.max_episode_steps} steps)"
            )


@dataclass
class AdaptConfig:
    """``rewardpipe adapt`` (configs/adapt.yaml): a reward ensemble adapted to one valid task from K chosen queries."""

    dataset_root: str = MISSING
    task: str = MISSING
    init: str = MISSING
    ensemble_size: int = MISSING
    hidden_dim: int = MISSING
    segment_length: int = MISSING
    discounted_labels: bool = MISSING
    teacher: str = MISSING
    heldout_episode_fraction: float = MISSING
    num_candidates: int = MISSING
    num_queries: int = MISSING
    method: str = MISSING
    prior: str = MISSING
    num_prior_pairs: int = MISSING
    prior_reward_scale: float = MISSING
    prior_sampling_weight: int = MISSING
    num_heldout_pairs: int = MISSING
    steps: int = MISSING
    lr: float = MISSING
    seed: int = MISSING
    out: str = MISSING
    device: str = "auto"  # pipeline.devices; a default, so that code building the schema directly need not name one
    labels: Optional[str] = None

    def __post_init__(self):
        from pipeline.data.preference_sets import DatasetError, read_recipe
        from pipeline.preferences import make_teacher
        from pipeline.preferences.query_selection import QUERY_METHODS
        from pipeline.rewards.model import RewardArchitecture, RewardEnsemble

        check_task(self.task)
        check_device(self.device)
        make_teacher(self.teacher)  # a preset name
        if self.labels is not None:
            from pipeline.labelling.answers import read_answers

            if not Path(self.labels).is_file():
                raise ValueError(f"labels={self.labels} is not a file; give the answers.jsonl of `rewardpipe label`")
            read_answers(self.labels)  # a damaged line is reported now, not after the pool is drawn
        if self.method not in QUERY_METHODS:
            raise ValueError(f"method must be one of {', '.join(QUERY_METHODS)}, got {self.method!r}")
        if self.prior not in ("none", "mixed", "reweighted"):
            raise ValueError(f"prior must be one of none, mixed, reweighted, got {self.prior!r}")
        for name in ("ensemble_size", "hidden_dim", "segment_length", "num_candidates", "num_queries", "num_prior_pairs",
                     "prior_sampling_weight", "num_heldout_pairs", "steps"):
            _at_least(name, getattr(self, name), 1)
        if self.num_queries > self.num_candidates:
            raise ValueError(f"num_queries={self.num_queries} exceeds the num_candidates={self.num_candidates} candidate "
                             f"pairs it is chosen from; ask for more num_candidates")
        for name in ("lr", "prior_reward_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 < self.heldout_episode_fraction < 1.0:
            raise ValueError(f"heldout_episode_fraction must be in (0, 1), got {self.heldout_episode_fraction}")
        recipe = read_recipe(self.dataset_root)
        for split in ("valid", "valid_prior") if self.prior != "none" else ("valid",):
            if self.task not in recipe.tasks(split):
                tasks = ", ".join(recipe.tasks(split)) or "none"
                raise DatasetError(f"preference set {self.dataset_root} has no {split} task {self.task!r}; its {split} tasks: {tasks}")
        if self.segment_length > recipe.max_episode_steps:
            raise ValueError(
                f"segment_length={self.segment_length} is longer than the episodes of {self.dataset_root} "
                f"({recipe.max_episode_steps} steps)"
            )
        for split in ("valid", "valid_prior") if self.prior != "none" else ("valid",):
            _check_task_data(self.dataset_root, recipe, split, [self.task])
        if self.init != "scratch":
            saved = RewardEnsemble.from_checkpoint(self.init).architecture
            asked = RewardArchitecture(hidden_dim=self.hidden_dim, num_members=self.ensemble_size)
            if saved != asked:
                raise ValueError(f"{self.init} holds a checkpoint of {saved}, this run asks for {asked}; "
                                 f"set hidden_dim and ensemble_size to match it")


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
        from pipeline.plot import check_baseline, check_windows, group_runs, load_runs

        for name in ("group_by", "metrics"):
            if not getattr(self, name):
                raise ValueError(f"{name} must name at least one entry, got []")
        check_windows(self.windows)
        runs = load_runs(self.runs, self.runs_glob, group_by=self.group_by, metrics=self.metrics)  # every run error before work
        check_baseline(self.baseline, group_runs(runs))


@dataclass
class PlotAdaptConfig:
    """``rewardpipe plot-adapt`` (configs/plot_adapt.yaml): accuracy against K per init and prior of ``rewardpipe adapt`` runs."""

    runs_glob: str = MISSING
    metric: str = MISSING
    reference: str = MISSING
    out: str = MISSING

    def __post_init__(self):
        from pipeline.meta.report import load_adapt_results

        inits = sorted({result["init_label"] for result in load_adapt_results(self.runs_glob, self.metric)})  # errors before work
        if self.reference not in inits:
            raise ValueError(f"reference init {self.reference!r} has no run under {self.runs_glob!r}; its inits: {', '.join(inits)}")


@dataclass
class LabelConfig:
    """``rewardpipe label`` (configs/label.yaml): a person labels a query table's pairs in the browser."""

    queries: Optional[str] = None
    dataset_root: str = MISSING
    split: str = MISSING
    answers: Optional[str] = None
    session: Optional[str] = None
    side_seed: Optional[int] = MISSING
    host: str = MISSING
    port: int = MISSING
    width: int = MISSING
    height: int = MISSING
    camera: str = MISSING
    frame_stride: int = MISSING
    fps: float = MISSING
    render_ahead: int = MISSING
    tolerance: float = MISSING
    exit_when_done: bool = MISSING

    def __post_init__(self):
        from pipeline.data.preference_sets import SPLITS, DatasetError, read_recipe
        from pipeline.labelling.answers import read_answers
        from pipeline.labelling.clips import RenderSettings, check_camera
        from pipeline.labelling.serve import answers_path
        from pipeline.preferences import QueryTable

        if self.queries is None:
            raise ValueError("queries must name a query table to label, e.g. queries=<adapt run>/queries_adapt.safetensors")
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in [0, 65535] (0: any free port), got {self.port}")
        RenderSettings(self.width, self.height, self.camera, self.frame_stride)
        _at_least("render_ahead", self.render_ahead, 1)
        for name in ("fps", "tolerance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        table = QueryTable.load(self.queries)
        if len(table.tasks) != 1:
            raise ValueError(f"{self.queries} holds queries of {', '.join(table.tasks)}; label one task's table at a time")
        check_camera(table.tasks[0], self.camera)
        recipe = read_recipe(self.dataset_root)
        tasks = recipe.tasks(self.split)
        if table.tasks[0] not in tasks:
            raise DatasetError(f"preference set {self.dataset_root} has no {self.split} task {table.tasks[0]!r} "
                               f"(the task of {self.queries}); its {self.split} tasks: {', '.join(tasks) or 'none'}")
        _check_task_data(self.dataset_root, recipe, self.split, [table.tasks[0]])
        read_answers(answers_path(self))  # a damaged or foreign answers file is reported now, not once Hydra has started


SCHEMAS = {
    "collect": CollectConfig, "train": TrainPPOConfig, "train_sac": TrainSACConfig, "dataset": DatasetConfig, "train_reward": TrainRewardConfig,
    "plot": PlotConfig, "pretrain": PretrainConfig, "adapt": AdaptConfig, "label": LabelConfig,
    "plot_adapt": PlotAdaptConfig,
}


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
    merged = OmegaConf.merge(OmegaConf.structured(schema_of(command, cfg)), cfg)
    _check_numbers(OmegaConf.to_container(merged, resolve=True, throw_on_missing=False))
    return OmegaConf.to_object(merged)


def schema_of(command: str, cfg: DictConfig) -> type:
    """The schema of a composed config: ``train`` holds PPO's, or SAC's when it says ``algorithm: sac``."""
    if command == "train" and cfg.get("algorithm") == "sac":
        return TrainSACConfig
    return SCHEMAS[command]
