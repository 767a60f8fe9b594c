"""RewardRelabel: what every transform that rewrites the env's reward shares."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from torchrl.data import Composite
from torchrl.envs import EnvBase, Transform

__all__ = ["RewardRelabel", "parent_done_key"]


def _root_and_name(key: NestedKey) -> tuple[tuple[str, ...], str]:
    key = unravel_key(key)
    return (key[:-1], key[-1]) if isinstance(key, tuple) else ((), key)


def parent_done_key(parent: EnvBase | None, name: str, beside: NestedKey = "reward") -> NestedKey:
    """The parent's done entry named ``name`` (``"done"``, ``"terminated"``), as a transform should read it.

    TorchRL puts an env's done entries beside its reward (nested envs: ``("agents", "terminated")``
    beside ``("agents", "reward")``), so the entry beside ``beside`` is taken, else the parent's
    first entry of that name; with no parent (a replay buffer) or none of that name, ``name`` itself.
    """
    if parent is None:
        return name
    named = [key for key in parent.done_keys if _root_and_name(key)[1] == name]
    root = _root_and_name(beside)[0]
    return next((key for key in named if _root_and_name(key)[0] == root), named[0] if named else name)


class RewardRelabel(Transform):
    """A transform that rewrites ``("next", reward_key)`` and keeps the env's reward as ``env_reward_key``.

    What the reward transforms share, so that each says only how it computes its reward:

    - :meth:`keep_env_reward`: the env's reward of a step, read back from ``env_reward_key``
      once a trajectory has it, so relabelling twice (a replay buffer after a reward update)
      starts from the env's reward, not from the last label;
    - ``env_reward_key`` in the observation spec (0 at reset), so ``env.reward_key`` stays unique;
    - :meth:`check_env`, run when the transform is attached (and by whoever relabels an
      env's batches without attaching it), so a mismatch fails when the env is built;
    - ``terminated_key`` and ``done_key``: the parent's done entries (:func:`parent_done_key`);
    - :attr:`context_steps`: how many steps before a step its offline ``forward`` reads, which
      :class:`~transforms.BatchRelabel` carries over from one collected batch to the next.

    Args:
        in_keys, out_keys (sequence of NestedKey): the subclass's own keys; ``reward_key`` is
            added to both and ``env_reward_key`` to ``out_keys``.
        reward_key (NestedKey, optional): the reward rewritten. Defaults to ``"reward"``.
        env_reward_key (NestedKey, optional): where the env's reward is kept. Defaults to ``"env_reward"``.
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey],
        out_keys: Sequence[NestedKey],
        reward_key: NestedKey = "reward",
        env_reward_key: NestedKey = "env_reward",
    ):
        super().__init__(in_keys=[*in_keys, reward_key], out_keys=[reward_key, env_reward_key, *out_keys])
        self.reward_key, self.env_reward_key = reward_key, env_reward_key
        self.terminated_key: NestedKey = "terminated"
        self.done_key: NestedKey = "done"

    @property
    def context_steps(self) -> int:
        """Steps before a step that :meth:`forward` reads (0: each step on its own)."""
        return 0

    def keep_env_reward(self, next_tensordict: TensorDictBase, *, trajectory: bool = False) -> torch.Tensor:
        """The env's reward in a step's output (or a trajectory's ``"next"``), kept under ``env_reward_key``.

        A trajectory's is read back from ``env_reward_key`` if there, so relabelling twice starts
        from the env's reward, not from the last label. A step's is always its reward: TorchRL
        merges the step input's ``"next"`` (in a Collector, the previous step's) into the output.
        """
        env_reward = next_tensordict.get(self.env_reward_key, None) if trajectory else None
        if env_reward is None:
            env_reward = next_tensordict.get(self.reward_key)
            next_tensordict.set(self.env_reward_key, env_reward)
        return env_reward

    def check_env(self, env: EnvBase) -> None:
        """One-line ``ValueError`` unless ``env``'s specs fit this transform; every env fits by default."""

    def set_container(self, container: Transform | EnvBase) -> None:
        super().set_container(container)
        parent = self.parent
        if parent is not None:
            self.check_env(parent)
            self.terminated_key, self.done_key = (
                parent_done_key(parent, name, self.reward_key) for name in ("terminated", "done")
            )

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set(self.env_reward_key, self.parent.full_reward_spec[self.reward_key].zero())
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.env_reward_key] = self.parent.full_reward_spec[self.reward_key].clone()
        return observation_spec
