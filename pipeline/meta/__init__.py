"""Meta-learning the reward model over tasks (MAML, first-order MAML, Reptile, iterated MAML) and adapting it."""
from pipeline.meta.adaptation import AdaptRun, adapt_reward_model
from pipeline.meta.algorithms import META_ALGORITHMS, MetaLearner, adapt, meta_batch
from pipeline.meta.pretrain import PretrainRun, pretrain_reward_model
from pipeline.meta.queries import QUERY_METHODS, query_scores, select_queries

__all__ = ["META_ALGORITHMS", "MetaLearner", "adapt", "meta_batch", "PretrainRun", "pretrain_reward_model", "QUERY_METHODS",
           "query_scores", "select_queries", "AdaptRun", "adapt_reward_model"]
