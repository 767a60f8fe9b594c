"""PreferenceReward: the learned reward r̂(s, a) of a preference-trained model (report 003)."""
from __future__ import annotations

import os
import sys

import torch
from tensordict import NestedKey, TensorDictBase
from torch import nn
from torchrl.envs import EnvBase

from transforms.reward_relabel import RewardRelabel

__all__ = ["PreferenceReward"]

#: torchrl.envs.batched_envs' worker loops: a ParallelEnv worker builds its env inside one of them
_WORKER_LOOPS = frozenset({"_run_worker_pipe_shared_mem", "_run_worker_pipe_direct"})
_IN_WORKER = ("PreferenceReward is stepped inside a ParallelEnv or collector worker, on a copy of the reward model "
              "that feedback updates never reach; put it on top of the batched env: "
              "TransformedEnv(ParallelEnv(...), PreferenceReward(model))")


def _built_in_parallel_env_worker() -> bool:
    """Whether a ParallelEnv worker's loop is on the call stack (it is while the worker builds its env)."""
    frame = sys._getframe()
    while frame is not None:
        if frame.f_code.co_name in _WORKER_LOOPS and frame.f_globals.get("__name__") == "torchrl.envs.batched_envs":
            return True
        frame = frame.f_back
    return False


class PreferenceReward(RewardRelabel):
    """Replaces the env's reward by ``scale * mean_m r̂_m(s_t, a_t) + loc``.

    ``r̂`` is a reward model's ensemble mean (a
    :class:`~pipeline.rewards.model.RewardEnsemble`, ``[M, *B, 1]``, or one member,
    ``[*B, 1]``). The model is held by reference, not copied: an update of its weights
    (an online feedback session) takes effect at the next step of the running env, and the
    same transform's :meth:`forward` relabels replay-buffer samples with the new weights.
    So it belongs on top of a batched env: inside ``ParallelEnv`` workers (or any process but
    the one that built it) it would step a pickled copy of the model that updates never reach,
    and it refuses to, in one line, when attached there or first stepped there.

    The affine ``scale``/``loc`` is fixed rather than a running normaliser, so that a
    relabelled buffer and the live env always agree on the reward of a transition.

    Args:
        reward_model (nn.Module): ``forward(observation, action)`` returning
            ``[M, *B, 1]`` or ``[*B, 1]``; if it has an ``architecture`` (with ``obs_dim``
            and ``action_dim``), the env's dimensions are checked against it when the
            transform is attached.
        scale (float, optional): multiplies the mean reward. Defaults to ``1.0``.
        loc (float, optional): added after scaling. Defaults to ``0.0``.
        observation_key, action_key, reward_key (NestedKey, optional): the keys read and
            written. Default to ``"observation"``, ``"action"``, ``"reward"``.
        env_reward_key (NestedKey, optional): where the env's reward is kept (observation
            spec, so ``env.reward_key`` stays unique). Defaults to ``"env_reward"``.

    Examples:
        >>> from pipeline.envs import make_env
        >>> from pipeline.rewards import RewardEnsemble
        >>> model = RewardEnsemble(hidden_dim=8, num_members=2)
        >>> env = make_env("reach-v3").append_transform(PreferenceReward(model))
        >>> td = env.rollout(2)
        >>> torch.allclose(td["next", "reward"], model.mean(td["observation"], td["action"]))
        True
    """

    def __init__(
        self,
        reward_model: nn.Module,
        scale: float = 1.0,
        loc: float = 0.0,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        reward_key: NestedKey = "reward",
        env_reward_key: NestedKey = "env_reward",
    ):
        if not isinstance(reward_model, nn.Module):
            raise ValueError(f"reward_model must be an nn.Module, got {type(reward_model).__name__}")
        for name, value in (("scale", scale), ("loc", loc)):
            if not torch.isfinite(torch.tensor(float(value))):
                raise ValueError(f"{name} must be a finite number, got {value}")
        super().__init__([observation_key, action_key], [], reward_key=reward_key, env_reward_key=env_reward_key)
        self.reward_model = reward_model
        self.scale, self.loc = float(scale), float(loc)
        self.observation_key, self.action_key = observation_key, action_key
        self._owner_pid = os.getpid()  # the process whose model training updates

    def set_container(self, container) -> None:
        if _built_in_parallel_env_worker():
            raise RuntimeError(_IN_WORKER)
        super().set_container(container)

    @torch.no_grad()
    def learned_reward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[*B, 1]`` reward of ``[*B, obs_dim]`` observations and ``[*B, action_dim]`` actions."""
        reward = self.reward_model(observation, action)
        if reward.shape != (*observation.shape[:-1], 1):
            reward = reward.mean(0)  # an ensemble: [M, *B, 1]
        if self.scale == 1.0 and self.loc == 0.0:  # the default: two fewer ops per env step, same values
            return reward
        return self.scale * reward + self.loc

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if os.getpid() != self._owner_pid:  # a copy sent to another process (an env instance pickled to a worker)
            raise RuntimeError(_IN_WORKER)
        # r̂(s_t, a_t): the state and action are in the step's input, the reward in its output.
        env_reward = self.keep_env_reward(next_tensordict)
        reward = self.learned_reward(tensordict.get(self.observation_key), tensordict.get(self.action_key))
        next_tensordict.set(self.reward_key, reward.to(env_reward.dtype))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabel transitions (any batch shape, e.g. replay-buffer samples) with the current model.

        Writes ``("next", reward_key)`` and keeps the env's reward in ``("next", env_reward_key)``
        (taken from there if present, so relabelling twice changes nothing but the model's part).
        """
        env_reward = self.keep_env_reward(tensordict.get("next"), trajectory=True)
        reward = self.learned_reward(tensordict.get(self.observation_key), tensordict.get(self.action_key))
        tensordict.set(("next", self.reward_key), reward.to(env_reward.dtype))
        return tensordict

    def check_env(self, env: EnvBase) -> None:
        """One-line ``ValueError`` if the model's input sizes differ from ``env``'s (models without ``architecture`` pass)."""
        architecture = getattr(self.reward_model, "architecture", None)
        if architecture is None:
            return
        obs_dim = env.observation_spec[self.observation_key].shape[-1]
        action_dim = env.full_action_spec[self.action_key].shape[-1]
        if (obs_dim, action_dim) != (architecture.obs_dim, architecture.action_dim):
            raise ValueError(
                f"reward model takes observation {architecture.obs_dim} + action {architecture.action_dim}, "
                f"the env has observation {obs_dim} + action {action_dim}"
            )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(reward_model={type(self.reward_model).__name__}, scale={self.scale}, loc={self.loc})"
