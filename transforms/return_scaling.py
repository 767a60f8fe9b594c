"""ReturnScaling: CleanRL's reward normalisation, per env step or over a collected batch in time order."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.envs import EnvBase, Transform

from transforms.reward_relabel import parent_done_key

__all__ = ["ReturnScaling"]


class ReturnScaling(Transform):
    """Divides the reward by the running standard deviation of its discounted return.

    This is gymnasium's ``NormalizeReward``, which CleanRL's PPO wraps every env in: it
    keeps value targets near unit scale whatever the reward's scale (Meta-World pays up
    to 10 per step), so one set of PPO hyperparameters fits every reward kind. The
    return of each env accumulates as ``G = gamma * G * (1 - terminated) + r`` (so
    truncation does not restart it, as in gymnasium); the running variance of ``G``
    over all envs and steps (a :class:`~pipeline.rl.models.RunningNorm`) is carried by
    ``state_dict``; ``terminated`` is the parent's entry beside the reward
    (:func:`~transforms.reward_relabel.parent_done_key`). The reward is not centred
    (see openai/baselines#538).

    Args:
        gamma (float): the discount of the return, the learner's ``gamma``.
        epsilon (float, optional): added to the variance. Defaults to ``1e-8``.
        in_keys (sequence of NestedKey, optional): the reward entry. Defaults to ``["reward"]``.
        out_keys (sequence of NestedKey, optional): where to write it. Defaults to ``in_keys``.

    Examples:
        >>> from pipeline.envs import make_batched_env
        >>> env = make_batched_env("reach-v3", num_envs=2, seed=0).append_transform(ReturnScaling(gamma=0.99))
        >>> td = env.rollout(3)
        >>> scaling = env.transform[-1]
        >>> round(scaling.return_stats.count.item()), scaling.discounted_return.shape  # 3 steps of 2 envs
        (6, torch.Size([2, 1]))
    """

    def __init__(
        self,
        gamma: float,
        epsilon: float = 1e-8,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ):
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        in_keys = ["reward"] if in_keys is None else list(in_keys)
        super().__init__(in_keys=in_keys, out_keys=list(in_keys) if out_keys is None else list(out_keys))
        from pipeline.rl.models import RunningNorm  # here, not at the top: pipeline.rl imports transforms

        self.gamma = gamma
        self.terminated_key: NestedKey = "terminated"
        self.return_stats = RunningNorm((), epsilon=epsilon)
        # Episode state, like the env's own: not saved (a resumed run starts new episodes).
        self.register_buffer("discounted_return", None, persistent=False)

    def set_container(self, container: Transform | EnvBase) -> None:
        super().set_container(container)
        self.terminated_key = parent_done_key(self.parent, "terminated", self.in_keys[0])

    def _next_return(self, reward: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
        """One step of every env's running return (``[*B, 1]``), restarted for a new batch shape."""
        if self.discounted_return is None or self.discounted_return.shape != reward.shape:
            self.discounted_return = torch.zeros_like(reward, dtype=torch.float64)
        self.discounted_return = self.discounted_return * self.gamma * (~terminated) + reward
        return self.discounted_return

    def _scale(self, reward: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
        """One step of every env: ``[*B, 1]`` rewards in, scaled rewards out, the running return updated."""
        self.return_stats.update(self._next_return(reward, terminated))
        return (reward / self.return_stats.scale).to(reward.dtype)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        scaled = self._scale(next_tensordict.get(self.in_keys[0]), next_tensordict.get(self.terminated_key))
        next_tensordict.set(self.out_keys[0], scaled)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Scale a collected ``[*B, T]`` batch (time last) as :meth:`_step` would, step by step, on the env.

        The reward is read from ``("next", in_key)``; successive batches continue the running
        return, so a run gives the same rewards (to float64 round-off) whether its env or its
        collector scales them. Step ``t``'s scale holds the returns of all steps up to ``t``
        (:meth:`~pipeline.rl.models.RunningNorm.update_in_steps`: one pass, not one update per step).
        """
        next_tensordict = tensordict.get("next")
        reward, terminated = next_tensordict.get(self.in_keys[0]), next_tensordict.get(self.terminated_key)
        steps = reward.shape[-2]
        returns = torch.stack([self._next_return(reward[..., t, :], terminated[..., t, :]) for t in range(steps)])
        scale = self.return_stats.update_in_steps(returns.reshape(steps, -1))  # [T]: every env's return up to t
        scale = scale.reshape(steps, *[1] * (reward.dim() - 2), 1).movedim(0, -2)
        next_tensordict.set(self.out_keys[0], (reward / scale).to(reward.dtype))
        return tensordict
