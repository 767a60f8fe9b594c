"""Meta-learning the reward model over tasks (MAML, first-order MAML, Reptile, iterated MAML) and adapting it.

The jobs (``pretrain``, ``adaptation``, ``report``) are imported from their own modules, not from here:
the config checks and SAC's feedback import the algorithms only.
"""
from pipeline.meta.algorithms import ADAPT_LAYERS, ADAPT_OPTIMIZERS, META_ALGORITHMS, MetaLearner, adapt, meta_batch

__all__ = ["META_ALGORITHMS", "ADAPT_LAYERS", "ADAPT_OPTIMIZERS", "MetaLearner", "adapt", "meta_batch"]
