"""The reward-model commands: ``train-reward``, ``pretrain``, ``adapt`` (report 003) and ``label`` (a person's answers).

Each reads a preference set built by ``rewardpipe dataset``; its job's ``preflight`` checks, from
the set's metadata, that the tasks and splits it needs are there and complete.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, List, Optional

from omegaconf import MISSING

from pipeline.config.checks import at_least, in_unit_interval, one_of, positive, section
from pipeline.devices import check_device
from pipeline.envs import check_task

__all__ = ["RewardModelJob", "PageConfig", "TrainRewardConfig", "PretrainConfig", "AdaptConfig", "LabelConfig"]


@dataclass
class RewardModelJob:
    """The keys every reward-model command shares: the set and its segments, the teacher, the ensemble, the run."""

    dataset_root: str = MISSING
    segment_length: int = MISSING
    discounted_labels: bool = MISSING
    teacher: str = MISSING
    heldout_episode_fraction: float = MISSING
    ensemble_size: int = MISSING
    hidden_dim: int = MISSING
    seed: int = MISSING
    out: str = MISSING
    num_threads: int = 1  # a default, as device's; the command configs set it
    device: str = "auto"  # pipeline.devices; a default, so that code building the schema directly need not name one

    def check(self, *counts: str) -> None:
        """The shared keys, and ``counts`` (names of keys) each >= 1."""
        from pipeline.preferences import make_teacher

        make_teacher(self.teacher)  # a preset name
        check_device(self.device)
        in_unit_interval("heldout_episode_fraction", self.heldout_episode_fraction, open_=True)
        for name in ("segment_length", "ensemble_size", "hidden_dim", "num_threads", *counts):
            at_least(name, getattr(self, name), 1)


@dataclass
class PageConfig:
    """The labelling page's keys (``rewardpipe label``, and ``feedback.human`` of SAC): where it serves, how clips look."""

    host: str = MISSING
    port: int = MISSING
    width: int = MISSING
    height: int = MISSING
    camera: str = MISSING
    frame_stride: int = MISSING
    fps: float = MISSING
    render_ahead: int = MISSING

    def check(self, prefix: str = "") -> None:
        from pipeline.labelling.clips import RenderSettings

        if self.port is None or not 0 <= self.port <= 65535:
            raise ValueError(f"{prefix}port must be in [0, 65535] (0: any free port), got {self.port}")
        with section(prefix):
            RenderSettings(self.width, self.height, self.camera, self.frame_stride)
            at_least("render_ahead", self.render_ahead, 1)
            positive("fps", self.fps)


@dataclass
class TrainRewardConfig(RewardModelJob):
    """``rewardpipe train-reward`` (configs/train_reward.yaml): a reward ensemble from scratch on one task."""

    job: ClassVar[str] = "pipeline.rewards.train"

    split: str = MISSING
    task: str = MISSING
    num_train_pairs: int = MISSING
    num_heldout_pairs: int = MISSING
    epochs: int = MISSING
    batch_size: int = MISSING
    lr: float = MISSING
    progress: bool = MISSING

    def __post_init__(self):
        from pipeline.data.preference_sets import SPLITS

        check_task(self.task)
        one_of("split", self.split, SPLITS)
        self.check("num_train_pairs", "num_heldout_pairs", "epochs", "batch_size")
        positive("lr", self.lr)


@dataclass
class PretrainConfig(RewardModelJob):
    """``rewardpipe pretrain`` (configs/pretrain.yaml): a reward ensemble meta-learned across a set's training tasks."""

    job: ClassVar[str] = "pipeline.meta.pretrain"

    pairs_per_task: int = MISSING
    support_pairs: int = MISSING
    query_pairs: int = MISSING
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
    checkpoint_every: int = MISSING
    progress: bool = MISSING
    exclude_tasks: Optional[List[str]] = None  # a default: settings of runs from before this key match on resume
    mirror_tasks: bool = False  # the same: runs from before it did not mirror

    def __post_init__(self):
        from pipeline.meta import META_ALGORITHMS, MetaLearner
        from pipeline.rewards.model import RewardModel

        one_of("algorithm", self.algorithm, META_ALGORITHMS)
        # The learner's own checks of its hyperparameters, on a 1-unit model: nothing to duplicate here.
        MetaLearner(RewardModel(hidden_dim=1), self.algorithm, self.inner_lr, self.inner_steps, self.outer_lr,
                    self.inner_optimizer, self.learn_inner_lr)
        self.check("pairs_per_task", "support_pairs", "query_pairs", "tasks_per_step", "outer_steps", "valid_adapt_pairs",
                   "valid_heldout_pairs", "valid_adapt_steps", "checkpoint_every")
        at_least("valid_every", self.valid_every, 0)
        if self.support_pairs + self.query_pairs > self.pairs_per_task:
            raise ValueError(f"support_pairs + query_pairs = {self.support_pairs + self.query_pairs} must be <= "
                             f"pairs_per_task={self.pairs_per_task} (both are drawn from a task's pairs, disjoint)")


@dataclass
class AdaptConfig(RewardModelJob):
    """``rewardpipe adapt`` (configs/adapt.yaml): a reward ensemble adapted to one valid task from K chosen queries."""

    job: ClassVar[str] = "pipeline.meta.adaptation"

    task: str = MISSING
    init: str = MISSING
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
    optimizer: str = "sgd"  # defaults: configs of runs from before these keys compose
    weight_decay: float = 0.0
    learned_lr: bool = False
    adapt_layers: str = "all"
    labels: Optional[str] = None

    def __post_init__(self):
        from pipeline.meta.algorithms import ADAPT_LAYERS, ADAPT_OPTIMIZERS
        from pipeline.preferences.query_selection import QUERY_METHODS

        check_task(self.task)
        one_of("method", self.method, QUERY_METHODS)
        one_of("prior", self.prior, ("none", "mixed", "reweighted"))
        self.check("num_candidates", "num_queries", "num_prior_pairs", "prior_sampling_weight", "num_heldout_pairs", "steps")
        if self.num_queries > self.num_candidates:
            raise ValueError(f"num_queries={self.num_queries} exceeds the num_candidates={self.num_candidates} candidate "
                             f"pairs it is chosen from; ask for more num_candidates")
        positive("lr", self.lr)
        positive("prior_reward_scale", self.prior_reward_scale)
        one_of("optimizer", self.optimizer, ADAPT_OPTIMIZERS)
        one_of("adapt_layers", self.adapt_layers, ADAPT_LAYERS)
        at_least("weight_decay", self.weight_decay, 0)
        if self.learned_lr and (self.init == "scratch" or self.optimizer != "sgd"):
            raise ValueError(f"learned_lr=true takes SGD steps at a Meta-SGD init's step sizes; got init={self.init} "
                             f"optimizer={self.optimizer} (give a pretrain checkpoint and optimizer=sgd)")


@dataclass
class LabelConfig(PageConfig):
    """``rewardpipe label`` (configs/label.yaml): a person labels a query table's pairs in the browser."""

    job: ClassVar[str] = "pipeline.labelling.serve"

    queries: Optional[str] = None
    dataset_root: str = MISSING
    split: str = MISSING
    answers: Optional[str] = None
    session: Optional[str] = None
    side_seed: Optional[int] = MISSING
    tolerance: float = MISSING
    exit_when_done: bool = MISSING

    def __post_init__(self):
        from pipeline.data.preference_sets import SPLITS

        if self.queries is None:
            raise ValueError("queries must name a query table to label, e.g. queries=<adapt run>/queries_adapt.safetensors")
        one_of("split", self.split, SPLITS)
        self.check()
        positive("tolerance", self.tolerance)
