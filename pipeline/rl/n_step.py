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
The n-step rewards are summed once, at collection: a reward that changes later (a learned reward
relabelled after feedback, the state-entropy bonus) would leave them stale, so those are refused
with ``n_steps > 1`` (:meth:`pipeline.config.TrainSACConfig.__post_init__`).
"""
from __future__ import annotations

from tensordict import TensorDict, TensorDictBase
from torchrl.data.postprocs import MultiStep

__all__ = ["NStepTargets", "N_STEP_KEYS"]

#: what the n-step target reads: the discounted reward sum, the observation it bootstraps from, its
#: ``gamma^k``, and whether that observation is terminal
N_STEP_KEYS = (("n_step", "reward"), ("n_step", "observation"), ("n_step", "gamma"), ("n_step", "terminated"))


class NStepTargets:
    """The Collector's ``postproc``: adds ``("n_step", ...)`` (:data:`N_STEP_KEYS`) to each ``[env, time]`` batch.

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

    def __init__(self, gamma: float, n_steps: int):
        self.multi_step = MultiStep(gamma=gamma, n_steps=n_steps)

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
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
