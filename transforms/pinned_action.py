"""PinnedAction: one action entry held at a constant, so the policy acts on the others.

Meta-World's fourth action is the gripper's effort (-1 open, +1 shut). On drawer-open-v3 SAC's policies park the
hand on the handle's front, most with the fingers shut, and never pull; the scripted expert holds them open all
episode. Pinning the effort tells whether that is the obstacle (README,
"Where the hand parks": it is not). The policy, the critics and the replay buffer see the free entries only; the
base env gets the full action.
"""
from __future__ import annotations

import torch
from tensordict import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.envs.transforms import Transform

__all__ = ["PinnedAction"]


class PinnedAction(Transform):
    """Inserts ``value`` at entry ``index`` of the last dim of the action, on its way into the env.

    Args:
        index (int): the entry pinned, in ``[0, action_dim)`` of the parent env's action.
        value (float): its value, inside the parent's action bounds.
        action_key (NestedKey, optional): Defaults to ``"action"``.

    Examples:
        >>> from pipeline.envs import make_env
        >>> from torchrl.envs import TransformedEnv
        >>> env = TransformedEnv(make_env("drawer-open-v3"), PinnedAction(3, -1.0))
        >>> env.action_spec.shape, env.rollout(2)["action"].shape
        (torch.Size([3]), torch.Size([2, 3]))
    """

    invertible = True

    def __init__(self, index: int, value: float, action_key: NestedKey = "action"):
        if index < 0:
            raise ValueError(f"index must be >= 0, got {index}")
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.index, self.value = index, float(value)

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        pinned = torch.full((*action.shape[:-1], 1), self.value, dtype=action.dtype, device=action.device)
        return torch.cat([action[..., : self.index], pinned, action[..., self.index:]], dim=-1)

    def transform_action_spec(self, action_spec: TensorSpec) -> TensorSpec:
        key = self.in_keys_inv[0]
        if isinstance(action_spec, Composite):
            action_spec = action_spec.clone()
            action_spec[key] = self._free(action_spec[key])
            return action_spec
        return self._free(action_spec)

    def _free(self, spec: TensorSpec) -> Bounded:
        """The spec without the pinned entry; a value outside its bounds, or an index past its end, is a ValueError."""
        if not isinstance(spec, Bounded):
            raise ValueError(f"PinnedAction needs a bounded action spec, got {type(spec).__name__}")
        size = spec.shape[-1]
        if self.index >= size:
            raise ValueError(f"index must be in [0, {size}) of the action, got {self.index}")
        low, high = spec.space.low[..., self.index], spec.space.high[..., self.index]
        if not bool(((low <= self.value) & (self.value <= high)).all()):
            raise ValueError(f"value {self.value} is outside the action's bounds at entry {self.index} "
                             f"[{low.min().item()}, {high.max().item()}]")
        keep = [entry for entry in range(size) if entry != self.index]
        return Bounded(low=spec.space.low[..., keep], high=spec.space.high[..., keep], shape=(*spec.shape[:-1], size - 1),
                       device=spec.device, dtype=spec.dtype)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(index={self.index}, value={self.value})"
