"""The report's planner: the expected next states, averaged over the demonstrations."""
from __future__ import annotations

import torch

from pipeline.planners.base import DemoPlanner

__all__ = ["MeanPath"]


class MeanPath(DemoPlanner):
    """Expected next ``k`` states as the average of where each demonstration goes next.

    The report averages the demos' next states at the agent's timestep; that breaks as soon
    as the agent is slower or faster than the demos. Here each demo is aligned to the agent
    by state instead of by time:

    1. for each demo ``n``, find the time ``t_n`` whose window (the demo's last ``H`` states
       up to ``t_n``) is nearest to the agent's history, in the space normalised by the demos'
       mean and std; with ``time_window=w`` only ``|t_n - step| <= w`` are searched, ``step``
       being the agent's step clamped to ``[0, T - 1]``;
    2. take that demo's states ``t_n + 1, ..., t_n + k``, clamped at its last state (a finished
       demo stays where it ended);
    3. average over the ``N`` demos.

    Cost per step: a search over all ``N * T`` demo states (16 envs x 400 demos of 501 states:
    ~11 ms of CPU). With ``time_window=w`` only the times within ``w`` of the batch's steps are
    compared (one contiguous block of a time-major copy of the demos, twice the memory), which
    for a batch of envs in step is ``2w + 1`` of the ``T`` times: ~2 ms at ``w=10``. Many demos
    call for a time window.

    Args:
        demos (torch.Tensor): ``[N, T, D]`` demonstration states.
        horizon (int, optional): ``k``, in ``[1, T)``. Defaults to 1.
        history_length (int, optional): ``H`` states matched. Defaults to 1.
        time_window (int, optional): search only demo times within this many steps of the
            agent's step (then ``step=`` is required). Defaults to ``None`` (all times).

    Examples:
        >>> demos = torch.arange(5.0).reshape(1, 5, 1).repeat(2, 1, 1)  # two demos 0, 1, ..., 4
        >>> demos[1] *= 2  # the second: 0, 2, 4, 6, 8
        >>> planner = MeanPath(demos, horizon=2)
        >>> planner(torch.tensor([[[3.9]]]))  # demo 0 is at 4 (stays), demo 1 at 4 (then 6, 8)
        tensor([[[5.],
                 [6.]]])
    """

    def __init__(
        self,
        demos: torch.Tensor,
        horizon: int = 1,
        history_length: int = 1,
        time_window: int | None = None,
    ):
        super().__init__(demos, horizon, history_length)
        if time_window is not None and not (isinstance(time_window, int) and time_window >= 0):
            raise ValueError(f"time_window must be a non-negative int or None, got {time_window!r}")
        self.time_window = time_window
        self.uses_step = time_window is not None
        if time_window is not None:
            self._searches_time_ranges = True
            self._refresh_search_cache()

    def _predict(self, history: torch.Tensor, step: torch.Tensor | None) -> torch.Tensor:
        start, stop = 0, self.demo_length
        if self.time_window is not None:
            centre = step.clamp(0, self.demo_length - 1)
            # Only the times some history may align to are compared: with a batch of envs in
            # step (Meta-World's fixed-length episodes), 2w + 1 of the T times.
            start = max(0, int(centre.min()) - self.time_window)
            stop = min(self.demo_length, int(centre.max()) + self.time_window + 1)
        distances = self._window_distances(history, start, stop)
        if self.time_window is not None:
            times = torch.arange(start, stop, device=history.device)
            outside = (times - centre[:, None]).abs() > self.time_window
            distances = distances.masked_fill(outside[:, None, :], float("inf"))
        # numpy's argmin: the same first-minimum rule, ~50x faster than torch's here (CPU, [B, N, T]).
        nearest_time = torch.from_numpy(distances.detach().cpu().numpy().argmin(-1)).to(history.device) + start
        demo = torch.arange(self.num_demos, device=history.device).expand_as(nearest_time)
        return self._successor_states(demo, nearest_time).mean(1)

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, time_window={self.time_window}"
