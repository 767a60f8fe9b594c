"""Meta-learning the reward model over tasks (MAML, first-order MAML, Reptile, iterated MAML) and adapting it."""
# The job module pipeline.meta.adapt is imported first: importing a submodule binds its name on
# the package, so the function adapt, imported after it, is what `pipeline.meta.adapt` stays.
from pipeline.meta.adapt import AdaptRun, adapt_reward_model
from pipeline.meta.algorithms import META_ALGORITHMS, MetaLearner, adapt
from pipeline.meta.pretrain import PretrainRun, pretrain_reward_model
from pipeline.meta.queries import QUERY_METHODS, query_scores, select_queries

__all__ = ["META_ALGORITHMS", "MetaLearner", "adapt", "PretrainRun", "pretrain_reward_model", "QUERY_METHODS",
           "query_scores", "select_queries", "AdaptRun", "adapt_reward_model"]
