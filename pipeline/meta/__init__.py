"""Meta-learning the reward model over tasks (MAML, first-order MAML, Reptile, iterated MAML) and adapting it."""
from pipeline.meta.algorithms import META_ALGORITHMS, MetaLearner, adapt

__all__ = ["META_ALGORITHMS", "MetaLearner", "adapt"]
