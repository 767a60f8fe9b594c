"""Multi-task runs: one planner per task, each state routed by the one-hot task id it carries."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pipeline.planners.base import Planner

__all__ = ["PerTaskPlanner"]


class PerTaskPlanner(Planner):
    """Routes each history to the planner of its task, read from the one-hot id at the end of its states.

    A multi-task observation is a task's ``D`` state dims followed by :class:`~transforms.TaskOneHot`'s
    ``num_tasks`` dims. Planner ``i`` (built on ``D``-dim states, e.g. task ``i``'s demos) sees the
    first ``D`` dims of the rows whose current state carries id ``i``; its predictions get the row's
    id appended back, so they compare with the next observation. :meth:`normalize` standardises each
    state with its own task's planner statistics (the id dims pass unchanged), so a
    :class:`~transforms.SubgoalReward` over this planner scores every row as a single-task run would;
    give it ``dims`` within the first ``D`` so the ids stay out of the similarity. The same planner may
    serve several tasks (one planner across tasks).

    Args:
        planners (sequence of Planner): planner ``i`` serves task id ``i``; all with the same
            ``state_dim``, ``horizon`` and ``history_length``.

    Examples:
        >>> from pipeline.planners import MeanPath
        >>> up, down = MeanPath(torch.arange(4.0).view(1, 4, 1)), MeanPath(-torch.arange(4.0).view(1, 4, 1))
        >>> history = torch.tensor([[[1.0, 1.0, 0.0]], [[-1.0, 0.0, 1.0]]])  # state, then its task's one-hot
        >>> PerTaskPlanner([up, down])(history)  # task 0 moves up, task 1 down
        tensor([[[ 2.,  1.,  0.]],
        <BLANKLINE>
                [[-2.,  0.,  1.]]])
    """

    def __init__(self, planners: Sequence[Planner]):
        planners = list(planners)
        if not planners or not all(isinstance(planner, Planner) for planner in planners):
            raise ValueError(f"planners must be a non-empty sequence of Planners, got {planners!r}")
        first = planners[0]
        shape = lambda planner: (planner.state_dim, planner.horizon, planner.history_length)  # noqa: E731
        if any(shape(planner) != shape(first) for planner in planners):
            raise ValueError(
                "planners must share (state_dim, horizon, history_length), got "
                f"{', '.join(str(shape(planner)) for planner in planners)}"
            )
        num_tasks, ids = len(planners), torch.zeros(len(planners), len(planners))
        means = torch.cat([torch.stack([planner.state_mean for planner in planners]), ids], -1)
        stds = torch.cat([torch.stack([planner.state_std for planner in planners]), ids + 1], -1)
        # Planner's state_mean / state_std: the tasks' averaged; normalize() uses each row's own.
        super().__init__(means.mean(0), stds.mean(0), first.horizon, first.history_length)
        self.planners = nn.ModuleList(planners)
        self.num_tasks, self.task_state_dim = num_tasks, first.state_dim
        self.uses_step = any(planner.uses_step for planner in planners)
        self.register_buffer("task_state_mean", means)
        self.register_buffer("task_state_std", stds)

    def task_ids(self, states: torch.Tensor) -> torch.Tensor:
        """``[*B]`` task id of each ``[*B, D + num_tasks]`` state (the argmax of its one-hot)."""
        return states[..., self.task_state_dim:].argmax(-1)

    def normalize(self, states: torch.Tensor) -> torch.Tensor:
        task = self.task_ids(states)
        return (states - self.task_state_mean[task]) / self.task_state_std[task]

    def _predict(self, history: torch.Tensor, step: torch.Tensor | None) -> torch.Tensor:
        one_hot = history[:, -1, self.task_state_dim:]
        if not ((one_hot.sum(-1) == 1) & (one_hot.amax(-1) == 1)).all():
            raise ValueError(f"the last {self.num_tasks} dims of every state must be a one-hot task id (TaskOneHot)")
        task = one_hot.argmax(-1)
        prediction = one_hot[:, None, :].expand(-1, self.horizon, -1)
        prediction = torch.cat([history.new_zeros(*prediction.shape[:-1], self.task_state_dim), prediction], -1)
        for index, planner in enumerate(self.planners):
            rows = (task == index).nonzero().squeeze(-1)
            if rows.numel():
                rows_step = None if step is None else step[rows]
                prediction[rows, :, : self.task_state_dim] = planner(history[rows, :, : self.task_state_dim], rows_step)
        return prediction

    def extra_repr(self) -> str:
        return f"num_tasks={self.num_tasks}, task_state_dim={self.task_state_dim}"
