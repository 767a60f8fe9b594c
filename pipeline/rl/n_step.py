"""n-step TD targets for SAC, beside a batch's one-step transitions (``loss.n_steps``).

A TD(0) target moves the value of a reward one step back per target-network lag, so a reward
found ~100 steps into an episode (door-close-v3's closed door, README) takes thousands of
updates to reach the states where the policy chooses its path. An n-step target
``r_t + gamma r_{t+1} + ... + gamma^(k-1) r_{t+k-1} + gamma^k V(s_{t+k})`` moves it n steps per backup.

:class:`NStepTargets` runs TorchRL's :class:`~torchrl.data.postprocs.MultiStep` on a copy of each
collected ``[env, time]`` batch and stores its result under ``"n_step"``, leaving ``"next"``
untouched: logged returns, success, feedback segments and the replay buffer's one-step rewards
stay the env's steps. The window stops at an episode's end (``done``) and at the batch's end, where
``k`` is smaller; :class:`~pipeline.rl.sac_loss.LeanSACLoss` discounts by ``gamma^k``.
A learned reward labels each batch first (``relabel``), so the sums are of the reward SAC learns
from; after a feedback session relabels the buffer, :meth:`NStepTargets.resum` sums them again
from the stored one-step rewards. The state-entropy bonus, drawn per sampled minibatch, is not
stored and so cannot be summed: ``n_steps > 1`` refuses it (:meth:`pipeline.config.TrainSACConfig.__post_init__`).
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import ReplayBuffer
from torchrl.data.postprocs import MultiStep

__all__ = ["NStepTargets", "N_STEP_KEYS"]

#: what the n-step target reads: the discounted reward sum, the observation it bootstraps from, its
#: ``gamma^k``, and whether that observation is terminal
N_STEP_KEYS = (("n_step", "reward"), ("n_step", "observation"), ("n_step", "gamma"), ("n_step", "terminated"))


class NStepTargets:
    """The Collector's ``postproc``: adds ``("n_step", ...)`` (:data:`N_STEP_KEYS`) to each ``[env, time]`` batch.

    Args:
        gamma (float): the discount.
        n_steps (int): the most rewards a window sums.
        relabel (callable, optional): the learned reward's postproc, run on each batch first so the sums are
            of the reward SAC learns from. Defaults to ``None`` (the env's reward).

    Examples:
        >>> import torch
        >>> batch = TensorDict(next=TensorDict(
        ...     reward=torch.ones(1, 4, 1), observation=torch.arange(4.0).view(1, 4, 1),
        ...     done=torch.tensor([False, True, False, False]).view(1, 4, 1), terminated=torch.zeros(1, 4, 1, dtype=torch.bool),
        ...     batch_size=[1, 4]), batch_size=[1, 4])
        >>> out = NStepTargets(gamma=0.5, n_steps=2)(batch)
        >>> out["n_step", "reward"].flatten().tolist(), out["n_step", "observation"].flatten().tolist()
        ([1.5, 1.0, 1.5, 1.0], [1.0, 1.0, 3.0, 3.0])
        >>> out["n_step", "gamma"].flatten().tolist()
        [0.25, 0.5, 0.25, 0.5]
    """

    def __init__(self, gamma: float, n_steps: int, relabel=None):
        self.gamma, self.n_steps, self.relabel = gamma, n_steps, relabel
        self.multi_step = MultiStep(gamma=gamma, n_steps=n_steps)

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        return self.add_targets(batch if self.relabel is None else self.relabel(batch))

    def add_targets(self, batch: TensorDictBase) -> TensorDictBase:
        """The ``"n_step"`` entries of a batch whose rewards are already final (no relabel: e.g. whole expert episodes)."""
        step = batch.get("next")
        # "bootstrap_terminated" is no done key of MultiStep's, so it is gathered at t + k with the observation
        window = TensorDict(
            next=TensorDict(reward=step.get("reward"), done=step.get("done"), observation=step.get("observation"),
                            bootstrap_terminated=step.get("terminated"), batch_size=batch.shape),
            batch_size=batch.shape,
        )
        out = self.multi_step(window)
        batch.set(("n_step", "reward"), out.get(("next", "reward")))
        batch.set(("n_step", "observation"), out.get(("next", "observation")))
        batch.set(("n_step", "gamma"), out.get("gamma").unsqueeze(-1).to(step.get("reward").dtype))
        batch.set(("n_step", "terminated"), out.get(("next", "bootstrap_terminated")))
        return batch

    @torch.no_grad()
    def resum(self, buffer: ReplayBuffer, chunk_size: int = 65536) -> None:
        """Sum every stored ``("n_step", "reward")`` again from the stored ``("next", "reward")`` (after a relabel).

        A window is the ``k`` storage rows from its own on (``k`` read back from its ``gamma^k``): a batch
        is stored ``[env, time]``-flattened, its windows stop at each env's end of the batch, and the ring
        overwrites a batch from its first row on, so the rows a surviving window reads have survived too.
        """
        storage, size = buffer.storage, len(buffer)
        chunks = torch.arange(size).split(chunk_size)
        stored = [storage.get(index).select(("next", "reward"), ("n_step", "gamma")) for index in chunks]
        reward = torch.cat([chunk.get(("next", "reward")) for chunk in stored]).squeeze(-1)
        gamma_k = torch.cat([chunk.get(("n_step", "gamma")) for chunk in stored]).squeeze(-1)
        steps = (gamma_k.double().log() / math.log(self.gamma)).round().long()  # each window's k
        offsets = torch.arange(self.n_steps)
        rows = (torch.arange(size).unsqueeze(-1) + offsets) % size  # [N, n]; wraps only when the ring is full
        discounts = (self.gamma ** offsets.to(reward.dtype)) * (offsets < steps.unsqueeze(-1))
        sums = (reward[rows] * discounts).sum(-1, keepdim=True)
        for index in chunks:
            chunk = storage.get(index)
            chunk.set(("n_step", "reward"), sums[index].to(chunk.get(("n_step", "reward")).dtype))
            storage.set(index, chunk, set_cursor=False)
