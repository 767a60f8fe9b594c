"""Meta-learning the reward model over tasks (MAML, first-order MAML, Reptile, iterated MAML) and adapting it.

The jobs (``pretrain``, ``adaptation``, ``report``) are imported from their own modules, not from here:
the config checks and SAC's feedback import the algorithms, and the jobs import the config schemas.
"""
from pipeline.meta.algorithms import META_ALGORITHMS, MetaLearner, adapt, meta_batch

__all__ = ["META_ALGORITHMS", "MetaLearner", "adapt", "meta_batch"]
