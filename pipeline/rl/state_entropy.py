"""PEBBLE's unsupervised phase: a state-entropy bonus in place of the reward before the first feedback session."""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer
from torchrl.trainers import Trainer, TrainerHookBase

__all__ = ["StateEntropyReward"]


class StateEntropyReward(TrainerHookBase):
    """PEBBLE's unsupervised pre-training: until ``until_frame``, learn from a state-entropy bonus instead.

    Each sampled minibatch's ``("next", "reward")`` becomes the distance from its
    ``observation`` to the ``k``-th nearest observation in the whole buffer (a particle
    estimate of state entropy, Liu & Abbeel 2021), divided by the running standard
    deviation of those distances, as PEBBLE does. The stored rewards are not touched: the
    first feedback session relabels the buffer with the learned reward anyway.

    Args:
        buffer (ReplayBuffer): SAC's buffer.
        until_frame (int): frames after which minibatches keep their reward.
        k (int, optional): the neighbour. Defaults to 5 (PEBBLE's).
        chunk_size (int, optional): buffer rows compared at once. Defaults to 16384.
    """

    def __init__(self, buffer: ReplayBuffer, until_frame: int, k: int = 5, chunk_size: int = 16384):
        from pipeline.rl.models import RunningNorm

        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.buffer, self.until_frame, self.k, self.chunk_size = buffer, until_frame, k, chunk_size
        self.stats = RunningNorm(())
        self._trainer: Trainer | None = None

    @torch.no_grad()
    def bonus(self, observation: torch.Tensor) -> torch.Tensor:
        """``[B, 1]``: the distance of each observation to its ``k``-th nearest stored one (itself included, as PEBBLE)."""
        nearest = None
        for index in torch.arange(len(self.buffer)).split(self.chunk_size):
            distances = torch.cdist(observation, self.buffer.storage.get(index)["observation"])
            nearest = distances if nearest is None else torch.cat([nearest, distances], 1)
            nearest = nearest.topk(min(self.k + 1, nearest.shape[1]), dim=1, largest=False).values
        return nearest[:, -1:]

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self._trainer.collected_frames >= self.until_frame:
            return batch
        bonus = self.bonus(batch.get("observation"))
        self.stats.update(bonus)
        batch.set(("next", "reward"), (bonus / self.stats.scale).to(batch.get(("next", "reward")).dtype))
        return batch

    def state_dict(self) -> dict[str, Any]:
        return self.stats.state_dict()

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.stats.load_state_dict(state_dict)

    def register(self, trainer: Trainer, name: str = "state_entropy") -> None:
        self._trainer = trainer
        trainer.register_op("process_optim_batch", self)  # after the buffer's sample
        trainer.register_module(name, self)
