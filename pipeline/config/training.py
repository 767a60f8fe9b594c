"""``rewardpipe train``: PPO's schema (configs/train_ppo.yaml) and SAC's (configs/train_sac.yaml), on shared sections.

The sections both learners have (the run's own keys, env, collector, model, logger, eval,
checkpoint) are written once with their checks; each learner adds its own keys and sections.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, List, Optional

from omegaconf import MISSING

from pipeline.config.checks import at_least, in_unit_interval, one_of, positive
from pipeline.config.preferences import PageConfig
from pipeline.devices import check_device
from pipeline.envs import check_episode_steps, check_task

__all__ = ["TrainPPOConfig", "TrainSACConfig"]


@dataclass
class EnvConfig:
    """``env``: the task and how many envs step it, in how many processes."""

    task: str = MISSING
    num_envs: int = MISSING
    num_workers: int = MISSING
    max_episode_steps: int = MISSING

    @property
    def run_tasks(self) -> tuple[str, ...]:
        """The tasks the run steps: ``(task,)``, or a multi-task run's ``tasks`` (PPO's section)."""
        tasks = getattr(self, "tasks", None)
        return (self.task,) if tasks is None else tuple(tasks)

    def check(self, eval_episodes: int) -> None:
        check_task(self.task)
        at_least("env.num_envs", self.num_envs, 1)
        at_least("env.num_workers", self.num_workers, 1)
        if self.num_envs % self.num_workers:
            raise ValueError(f"env.num_workers={self.num_workers} must divide env.num_envs={self.num_envs}")
        if eval_episodes < 1 or eval_episodes % self.num_workers:
            raise ValueError(f"eval.num_episodes={eval_episodes} must be a positive multiple of env.num_workers={self.num_workers}")
        check_episode_steps(self.max_episode_steps, "env.max_episode_steps")


@dataclass
class CollectorConfig:
    """``collector``: batches of frames and where they are collected (pipeline/rl/collection.py)."""

    frames_per_batch: int = MISSING
    total_frames: int = MISSING
    backend: str = "local"
    num_collectors: int = 1
    ray_address: Optional[str] = None

    def check(self, env: EnvConfig) -> None:
        from pipeline.rl.collection import check_collection

        check_collection(self, env)
        frames = self.frames_per_batch
        if frames < 1 or frames % env.num_envs:
            raise ValueError(f"collector.frames_per_batch={frames} must be a positive multiple of env.num_envs={env.num_envs}")
        if self.total_frames < frames:
            raise ValueError(f"collector.total_frames={self.total_frames} must be >= collector.frames_per_batch={frames}")


@dataclass
class ModelConfig:
    """``model``: the networks' widths and activation (checked by pipeline.rl.models)."""

    hidden_sizes: List[int] = MISSING
    activation: str = MISSING


@dataclass
class LoggerConfig:
    """``logger``: where scalars and videos go (checked by pipeline.rl.hooks)."""

    backend: str = MISSING
    video_format: str = MISSING


@dataclass
class EvalConfig:
    """``eval``: deterministic evaluation episodes every ``every_frames`` frames (0: never)."""

    every_frames: int = MISSING
    num_episodes: int = MISSING
    video: bool = MISSING
    video_steps: int = MISSING


@dataclass
class CheckpointConfig:
    """``checkpoint``: how often the run is saved, and how many saves are kept."""

    every_frames: int = MISSING
    keep_last: int = MISSING


@dataclass
class TrainingConfig:
    """The keys every training run has; :meth:`check` checks them and the shared sections of a subclass."""

    seed: int = MISSING
    name: str = MISSING
    run_dir: str = MISSING
    num_threads: int = MISSING
    device: str = "auto"  # pipeline.devices; a default, so that code building the schema directly need not name one
    progress: bool = MISSING

    def check(self) -> None:
        from pipeline.rl.hooks import check_logger_config
        from pipeline.rl.models import check_model_config

        at_least("num_threads", self.num_threads, 1)
        check_device(self.device)
        self.env.check(self.eval.num_episodes)
        self.collector.check(self.env)
        check_model_config(self.model)
        check_logger_config(self.logger)
        at_least("eval.every_frames", self.eval.every_frames, 0)
        at_least("eval.video_steps", self.eval.video_steps, 1)
        at_least("checkpoint.every_frames", self.checkpoint.every_frames, 1)
        at_least("checkpoint.keep_last", self.checkpoint.keep_last, 1)


# ---------------------------------------------------------------- PPO
@dataclass
class PPOEnvConfig(EnvConfig):
    tasks: Optional[List[str]] = None  # a multi-task run (then ``task`` is unused)
    normalize_observations: bool = MISSING
    normalize_rewards: bool = MISSING
    clip: float = MISSING


@dataclass
class PPOModelConfig(ModelConfig):
    distribution: str = MISSING
    init_log_std: float = MISSING


@dataclass
class PPOLossConfig:
    gamma: float = MISSING
    lmbda: float = MISSING
    clip_epsilon: float = MISSING
    clip_value: bool = MISSING
    entropy_coef: float = MISSING
    value_coef: float = MISSING
    normalize_advantage: bool = MISSING


@dataclass
class PPOOptimConfig:
    lr: float = MISSING
    anneal_lr: bool = MISSING
    adam_eps: float = MISSING
    num_epochs: int = MISSING
    num_minibatches: int = MISSING
    max_grad_norm: float = MISSING


@dataclass
class PlannerConfig:
    """``reward.planner``: the expert path planner of a subgoal reward (checked by pipeline.planners.build)."""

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


@dataclass
class SubgoalConfig:
    """``reward.subgoal``: how SubgoalReward turns subgoals into a reward (its own checks: transforms/subgoal_reward.py)."""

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


@dataclass
class RewardConfig:
    """``reward``: what PPO optimises (checked by its builder, pipeline.rl.rewards)."""

    kind: str = MISSING
    subgoal: SubgoalConfig = field(default_factory=SubgoalConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)



@dataclass
class TrainPPOConfig(TrainingConfig):
    """``rewardpipe train`` (configs/train.yaml -> configs/train_ppo.yaml)."""

    job: ClassVar[str] = "pipeline.rl.ppo"

    env: PPOEnvConfig = field(default_factory=PPOEnvConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    model: PPOModelConfig = field(default_factory=PPOModelConfig)
    loss: PPOLossConfig = field(default_factory=PPOLossConfig)
    optim: PPOOptimConfig = field(default_factory=PPOOptimConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)

    def __post_init__(self):
        from pipeline.envs import check_tasks
        from pipeline.rl.models import DISTRIBUTIONS
        from pipeline.rl.rewards import check_reward_config

        env, optim = self.env, self.optim
        if env.tasks is not None:
            check_tasks(env.tasks, env.num_envs, env.num_workers, self.eval.num_episodes)
        check_reward_config(self.reward, learner="ppo")
        self.check()
        positive("env.clip", env.clip)
        one_of("model.distribution", self.model.distribution, DISTRIBUTIONS)
        for name in ("gamma", "lmbda"):
            in_unit_interval(f"loss.{name}", getattr(self.loss, name))
        for name in ("clip_epsilon", "entropy_coef", "value_coef"):
            at_least(f"loss.{name}", getattr(self.loss, name), 0.0)
        for name in ("lr", "adam_eps", "max_grad_norm"):
            positive(f"optim.{name}", getattr(optim, name))
        at_least("optim.num_epochs", optim.num_epochs, 1)
        if optim.num_minibatches < 1 or self.collector.frames_per_batch % optim.num_minibatches:
            raise ValueError(f"optim.num_minibatches={optim.num_minibatches} must divide "
                             f"collector.frames_per_batch={self.collector.frames_per_batch}")


# ---------------------------------------------------------------- SAC
@dataclass
class SACEnvConfig(EnvConfig):
    gripper_effort: Optional[float] = None  # a default: run dirs written before the key read back as what they ran (free)


@dataclass
class SACCollectorConfig(CollectorConfig):
    init_random_frames: int = MISSING
    noise_beta: float = 0.0  # a default: run dirs written before the key read back as what they ran (white noise)


@dataclass
class SACBufferConfig:
    capacity: int = MISSING
    batch_size: int = MISSING
    expert_episodes: int = 0
    expert_fraction: float | None = None
    priority_alpha: float | None = None  # defaults: run dirs written before the keys read back as what they ran (uniform)
    priority_beta: float = 0.4


@dataclass
class SACModelConfig(ModelConfig):
    critic_layer_norm: bool = MISSING


@dataclass
class SACLossConfig:
    gamma: float = MISSING
    alpha_init: float = MISSING
    target_entropy: Optional[float] = None
    max_reward: Optional[float] = None
    n_steps: int = 1


@dataclass
class SACOptimConfig:
    lr: float = MISSING
    alpha_lr: Optional[float] = None
    tau: float = MISSING
    utd_ratio: float = MISSING
    max_grad_norm: Optional[float] = None


@dataclass
class PreferenceModelConfig:
    """``reward.preference``: the learned reward model (a saved ensemble, or a fresh one of these sizes)."""

    path: Optional[str] = None
    hidden_dim: int = MISSING
    ensemble_size: int = MISSING
    output: str = "tanh"  # a default, not MISSING: run dirs written before the key read back as what they ran
    scale: float = MISSING
    loc: float = MISSING


@dataclass
class SACRewardConfig:
    kind: str = MISSING
    preference: PreferenceModelConfig = field(default_factory=PreferenceModelConfig)


@dataclass
class HumanFeedbackConfig(PageConfig):
    """``feedback.human``: the labelling page of ``feedback.teacher=human`` (checked by pipeline.labelling.session)."""

    answers: Optional[str] = None
    timeout_s: float = MISSING
    on_timeout: str = MISSING
    fallback_teacher: Optional[str] = None


@dataclass
class FeedbackConfig:
    """``feedback``: online preference queries (checked by pipeline.rl.feedback.FeedbackHook)."""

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
    reward_std: Optional[float] = None  # defaults: settings of runs from before these keys match on resume
    prior_set: Optional[str] = None
    prior_fraction: float = 0.5
    num_prior_pairs: int = 0
    human: HumanFeedbackConfig = field(default_factory=HumanFeedbackConfig)


@dataclass
class TrainSACConfig(TrainingConfig):
    """``rewardpipe train learner=sac`` (configs/learner/sac.yaml -> configs/train_sac.yaml)."""

    job: ClassVar[str] = "pipeline.rl.sac"

    algorithm: str = MISSING
    env: SACEnvConfig = field(default_factory=SACEnvConfig)
    collector: SACCollectorConfig = field(default_factory=SACCollectorConfig)
    buffer: SACBufferConfig = field(default_factory=SACBufferConfig)
    model: SACModelConfig = field(default_factory=SACModelConfig)
    loss: SACLossConfig = field(default_factory=SACLossConfig)
    optim: SACOptimConfig = field(default_factory=SACOptimConfig)
    reward: SACRewardConfig = field(default_factory=SACRewardConfig)
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)

    @property
    def optim_steps_per_batch(self) -> int:
        """Updates after each collected batch: ``utd_ratio`` per frame."""
        return round(self.optim.utd_ratio * self.collector.frames_per_batch)

    def __post_init__(self):
        from pipeline.rl.feedback import FeedbackHook
        from pipeline.rl.rewards import check_reward_config

        frames = self.collector.frames_per_batch
        if self.algorithm != "sac":
            raise ValueError(f"algorithm must be sac in this schema, got {self.algorithm!r}")
        self.check()
        at_least("buffer.batch_size", self.buffer.batch_size, 1)
        at_least("collector.init_random_frames", self.collector.init_random_frames, 0)
        if not 0.0 <= self.collector.noise_beta <= 2.0:
            raise ValueError(f"collector.noise_beta must be in [0, 2] (0 white, 1 pink, 2 red), got {self.collector.noise_beta}")
        if self.collector.noise_beta and self.collector.backend != "local":
            raise ValueError(f"collector.noise_beta={self.collector.noise_beta} needs collector.backend=local "
                             f"(the noise's state lives in the learner's process), got {self.collector.backend}")
        if self.buffer.capacity < frames:
            raise ValueError(f"buffer.capacity={self.buffer.capacity} must hold one batch of collector.frames_per_batch={frames}")
        expert_frames, fraction = self.buffer.expert_episodes * self.env.max_episode_steps, self.buffer.expert_fraction
        if fraction is not None and not (self.buffer.expert_episodes and 0 < round(fraction * self.buffer.batch_size)
                                         < self.buffer.batch_size):
            raise ValueError(f"buffer.expert_fraction={fraction} needs buffer.expert_episodes > 0 and a share of "
                             f"buffer.batch_size={self.buffer.batch_size} of at least one row and not all of it")
        if fraction is None and self.buffer.capacity < expert_frames + frames:
            raise ValueError(f"buffer.capacity={self.buffer.capacity} must hold buffer.expert_episodes="
                             f"{self.buffer.expert_episodes} ({expert_frames} frames) and one batch of {frames}")
        alpha = self.buffer.priority_alpha
        if alpha is not None and not (0.0 < alpha <= 1.0 and 0.0 <= self.buffer.priority_beta <= 1.0):
            raise ValueError(f"buffer.priority_alpha must be null or in (0, 1] and buffer.priority_beta in [0, 1], got "
                             f"{alpha} and {self.buffer.priority_beta}")
        if alpha is not None and fraction is not None:
            raise ValueError(f"buffer.priority_alpha={alpha} samples the ring alone: it needs buffer.expert_fraction=null, "
                             f"got {fraction}")
        check_reward_config(self.reward, learner="sac", feedback_budget=self.feedback.budget)
        effort = self.env.gripper_effort
        if effort is not None and not -1.0 <= effort <= 1.0:
            raise ValueError(f"env.gripper_effort must be null or in [-1, 1] (-1 open, +1 shut), got {effort}")
        if effort is not None and (self.reward.kind != "env" or self.buffer.expert_episodes):
            raise ValueError(f"env.gripper_effort={effort} leaves the policy 3 action entries: it needs reward.kind=env and "
                             f"buffer.expert_episodes=0 (a reward model and the expert's episodes take all 4), got "
                             f"{self.reward.kind} and {self.buffer.expert_episodes}")
        in_unit_interval("loss.gamma", self.loss.gamma)
        if not 0.0 < self.optim.tau <= 1.0:
            raise ValueError(f"optim.tau must be in (0, 1], got {self.optim.tau}")
        for name, value in (("loss.alpha_init", self.loss.alpha_init), ("optim.lr", self.optim.lr),
                            ("optim.utd_ratio", self.optim.utd_ratio)):
            positive(name, value)
        if self.optim_steps_per_batch < 1:
            raise ValueError(f"optim.utd_ratio={self.optim.utd_ratio} gives no update per batch of {frames} frames")
        if self.optim.alpha_lr is not None:
            positive("optim.alpha_lr", self.optim.alpha_lr)
        at_least("loss.n_steps", self.loss.n_steps, 1)
        if self.loss.n_steps > 1 and self.feedback.unsupervised_frames:
            raise ValueError(f"loss.n_steps={self.loss.n_steps} sums stored rewards, and the state-entropy bonus is drawn "
                             f"per minibatch: it needs feedback.unsupervised_frames=0, got {self.feedback.unsupervised_frames}")
        if self.optim.max_grad_norm is not None and not self.optim.max_grad_norm > 0:
            raise ValueError(f"optim.max_grad_norm must be null or > 0, got {self.optim.max_grad_norm}")
        if self.eval.video:
            raise ValueError("eval.video is not supported by SAC runs yet; set eval.video=false")
        FeedbackHook.check_config(self)
