"""Meta-learning the reward model over tasks (MAML, first-order MAML, Reptile, iterated MAML) and adapting it."""
from pipeline.meta.algorithms import META_ALGORITHMS, MetaLearner, adapt
from pipeline.meta.pretrain import PretrainRun, pretrain_reward_model

__all__ = ["META_ALGORITHMS", "MetaLearner", "adapt", "PretrainRun", "pretrain_reward_model"]
