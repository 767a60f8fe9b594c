"""A working-memory reading of the planner: recall the nearest demonstrated moments."""
from __future__ import annotations

import numpy as np
import torch

from pipeline.planners.base import DemoPlanner, check_positive_int

__all__ = ["Retrieval"]


class Retrieval(DemoPlanner):
    """Average of what followed the ``num_neighbours`` nearest demonstrated moments.

    Unlike :class:`~pipeline.planners.MeanPath`, which takes one moment from every demo,
    this searches all ``N * T`` demo windows at once (normalised space, see
    :class:`~pipeline.planners.base.DemoPlanner`) and keeps the nearest ones wherever they
    are, so demos that never came near the agent's state do not pull the average. The
    successors of each neighbour are clamped at its demo's last state. Of equally near
    moments the earlier (lower demo, then time, index) is taken first.

    Args:
        demos (torch.Tensor): ``[N, T, D]`` demonstration states.
        horizon (int, optional): ``k``, in ``[1, T)``. Defaults to 1.
        history_length (int, optional): ``H`` states matched. Defaults to 1.
        num_neighbours (int, optional): moments averaged, in ``[1, N * T]``. Defaults to 5.

    Examples:
        >>> demos = torch.tensor([[[0.0], [1.0], [2.0]], [[10.0], [11.0], [12.0]]])
        >>> Retrieval(demos, num_neighbours=2)(torch.tensor([[[0.9]]]))  # nearest: 1 then 0
        tensor([[[1.5000]]])
    """

    def __init__(
        self,
        demos: torch.Tensor,
        horizon: int = 1,
        history_length: int = 1,
        num_neighbours: int = 5,
    ):
        super().__init__(demos, horizon, history_length)
        check_positive_int("num_neighbours", num_neighbours)
        if num_neighbours > self.num_demos * self.demo_length:
            raise ValueError(
                f"num_neighbours={num_neighbours} exceeds the {self.num_demos * self.demo_length} demo states"
            )
        self.num_neighbours = num_neighbours

    def _refresh_search_cache(self) -> None:
        super()._refresh_search_cache()
        normalized = self.normalize(self.demos)[..., self._search_dims]
        length = torch.cat([normalized.new_zeros(self.num_demos, 1),
                            normalized.diff(dim=1).norm(dim=-1).cumsum(1)], dim=1)  # [N, T]
        self.register_buffer("_path_fraction", length / length[:, -1:].clamp_min(1e-12), persistent=False)

    def _nearest(self, history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``[B, num_neighbours]`` demo and time indices of the moments nearest each ``[B, H, D]`` history."""
        distances = self._window_distances(history).flatten(1).detach().cpu().numpy()
        # k passes of numpy's argmin (nearest first, ties to the earlier demo state): ~7 us each
        # on [16, 5010], against ~150 us for torch.topk at k = 5 (CPU), on every env step.
        rows, nearest = np.arange(distances.shape[0]), np.empty((distances.shape[0], self.num_neighbours), np.int64)
        for rank in range(self.num_neighbours):
            nearest[:, rank] = distances.argmin(-1)
            distances[rows, nearest[:, rank]] = np.inf
        nearest = torch.from_numpy(nearest).to(history.device)
        return nearest // self.demo_length, nearest % self.demo_length

    def _predict(self, history: torch.Tensor, step: torch.Tensor | None) -> torch.Tensor:
        return self._successor_states(*self._nearest(history)).mean(1)

    @torch.no_grad()
    def progress(self, history: torch.Tensor) -> torch.Tensor:
        """``[*B, 1]`` in ``[0, 1]``: how far along the demos the moments nearest each ``[*B, H, D]`` history are.

        The mean, over the ``num_neighbours`` nearest moments, of the fraction of its demo's
        path travelled by then (searched :attr:`search_rows` histories at a time).

        Examples:
            >>> demos = torch.tensor([[[0.0], [1.0], [3.0], [3.0]]])  # moves 1, then 2, then holds
            >>> Retrieval(demos, num_neighbours=1).progress(torch.tensor([[[0.9]], [[2.9]]]))
            tensor([[0.3333],
                    [1.0000]])
        """
        flat = history.reshape(-1, self.history_length, self.state_dim)
        pieces = [self._path_fraction[self._nearest(part)].mean(1) for part in flat.split(self.search_rows)]
        return torch.cat(pieces).reshape(*history.shape[:-2], 1)

    def on_dims(self, dims: torch.Tensor) -> Retrieval:
        """The same recall over the chosen state dimensions only (searched and measured there).

        Progress on an object's coordinates counts how far the object has been moved along the
        demos, which a hand that mimics the demos' late poses without moving it does not earn.

        Examples:
            >>> demos = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 2.0]]])  # hand, then object moves
            >>> Retrieval(demos, num_neighbours=1).on_dims(torch.tensor([1])).progress(torch.tensor([[[0.0]], [[1.0]]]))
            tensor([[0.0000],
                    [0.5000]])
        """
        return Retrieval(self.demos[..., dims], self.horizon, self.history_length, self.num_neighbours)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, num_neighbours={self.num_neighbours}"
