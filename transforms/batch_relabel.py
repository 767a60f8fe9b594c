"""BatchRelabel: a reward transform run on each batch a Collector hands out (its ``postproc``)."""
from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.envs import Transform

from transforms.reward_relabel import RewardRelabel

__all__ = ["BatchRelabel"]


class BatchRelabel(Transform):
    """The Collector's ``postproc``: relabels each collected ``[*B, T]`` batch with ``transform``.

    Neither learner's policy reads the reward, so relabelling a whole batch at once costs a
    fraction of the same transform on every env step (benchmarks/transform_overhead.py,
    benchmarks/sac_speed.py), with the same rewards. Two things make a collected batch differ
    from a stored trajectory:

    - the Collector hands out the same TensorDict every batch, so whatever the last call
      wrote (``env_reward``, which a transform would read back as the env's reward) is
      still in it: each batch is relabelled from the keys the Collector itself filled;
    - the Collector cuts every env's trajectory into batches of ``T`` steps, and a
      transform whose ``forward`` looks back (its :attr:`~transforms.RewardRelabel.context_steps`;
      SubgoalReward: the planner's history, and for ``potential`` the previous step's
      similarity) would treat each batch's first step as an episode start. So the last
      ``context_steps`` steps of each batch, as collected, go in front of the next batch
      before it is relabelled, and are cut off after. The rewards are those the transform
      computes step by step on the env (tests/test_subgoal_training.py).

    The kept steps are episode state and not saved: a resumed run starts new episodes.

    Args:
        transform (RewardRelabel): relabels a ``[*B, T]`` trajectory TensorDict (time last).
    """

    def __init__(self, transform: RewardRelabel):
        if not isinstance(transform, RewardRelabel):
            raise TypeError(f"BatchRelabel needs a transforms.RewardRelabel (it says how many steps it looks back), "
                            f"got {type(transform).__name__}")
        super().__init__()
        self.transform = transform
        self._collected_keys: list[NestedKey] | None = None
        self._tail: TensorDictBase | None = None

    def forward(self, batch: TensorDictBase) -> TensorDictBase:
        if self._collected_keys is None:
            self._collected_keys = list(batch.keys(True, True))
        batch = batch.select(*self._collected_keys)
        context = self.transform.context_steps
        tail, self._tail = self._tail, (batch[..., -context:].clone() if context else None)
        if tail is None or tail.batch_size[:-1] != batch.batch_size[:-1]:
            return self.transform(batch)
        return self.transform(torch.cat([tail, batch], dim=-1))[..., tail.shape[-1]:]
