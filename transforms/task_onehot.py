"""TaskOneHot: tells a multi-task policy which task it is acting in (report 000, Implementation)."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.data import Bounded, Composite, TensorSpec, Unbounded
from torchrl.envs.transforms import ObservationTransform

__all__ = ["TaskOneHot"]


class TaskOneHot(ObservationTransform):
    """Appends a one-hot task id to the observation.

    The id is constant for an env, so build one env per task, each with its own
    ``TaskOneHot(task_index, num_tasks)``, and batch them (``SerialEnv``/``ParallelEnv``);
    the transform is stateless and cheap, so it may live inside the workers.

    Args:
        task_index (int): the id of this env's task, in ``[0, num_tasks)``.
        num_tasks (int): the number of tasks of the run.
        in_keys (sequence of NestedKey, optional): observations to extend.
            Defaults to ``["observation"]``.
        out_keys (sequence of NestedKey, optional): where to write them. Defaults to ``in_keys``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> t = TaskOneHot(task_index=1, num_tasks=3)
        >>> t(TensorDict(observation=torch.zeros(2, 2), batch_size=[2]))["observation"]
        tensor([[0., 0., 0., 1., 0.],
                [0., 0., 0., 1., 0.]])
    """

    def __init__(
        self,
        task_index: int,
        num_tasks: int,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ):
        if num_tasks < 1:
            raise ValueError(f"num_tasks must be >= 1, got {num_tasks}")
        if not 0 <= task_index < num_tasks:
            raise ValueError(f"task_index must be in [0, {num_tasks}), got {task_index}")
        in_keys = ["observation"] if in_keys is None else list(in_keys)
        super().__init__(in_keys=in_keys, out_keys=list(in_keys) if out_keys is None else list(out_keys))
        self.task_index = task_index
        self.num_tasks = num_tasks
        self.register_buffer("one_hot", torch.nn.functional.one_hot(torch.tensor(task_index), num_tasks))

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        one_hot = self.one_hot.to(observation.dtype).expand(*observation.shape[:-1], self.num_tasks)
        return torch.cat([observation, one_hot], dim=-1)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            observation_spec[out_key] = self._extended(observation_spec[in_key])
        return observation_spec

    def _extended(self, observation_spec: TensorSpec) -> TensorSpec:
        """The spec of one observation with the id appended: bounds 0 and 1 on the id's entries."""
        batch = observation_spec.shape[:-1]
        shape = (*observation_spec.shape[:-1], observation_spec.shape[-1] + self.num_tasks)
        kwargs = dict(device=observation_spec.device, dtype=observation_spec.dtype)
        if isinstance(observation_spec, Bounded):
            zeros = torch.zeros((*batch, self.num_tasks), **kwargs)
            return Bounded(
                low=torch.cat([observation_spec.space.low, zeros], -1),
                high=torch.cat([observation_spec.space.high, zeros + 1], -1),
                shape=shape,
                **kwargs,
            )
        if isinstance(observation_spec, Unbounded):
            return Unbounded(shape=shape, **kwargs)
        raise TypeError(f"TaskOneHot extends Bounded or Unbounded observation specs, got {type(observation_spec).__name__}")

    def __repr__(self) -> str:
        return f"{self.__class__.__name__}(task_index={self.task_index}, num_tasks={self.num_tasks}, in_keys={self.in_keys})"
