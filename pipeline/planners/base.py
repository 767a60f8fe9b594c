"""The expert path planner interface: a history of states in, the next ``k`` states out.

A planner only ever sees states (no actions, no rewards), so it can be built from any
state sequences: scripted-expert demonstrations, other tasks, or video-derived states.
All planners are ``nn.Module``\\ s with the same call, ``planner(history, step=None)``:

- ``history``: ``[*B, H, D]``, the ``H`` most recent states, the last one the current state;
- ``step``: optional ``[*B]`` or ``[*B, 1]`` step index of the current state in its episode,
  read only by planners whose :attr:`Planner.uses_step` is ``True``;
- returns ``[*B, k, D]``, the predicted states at the next ``k`` steps.

Every planner carries the per-dimension mean and std of the states it was built from
(``state_mean``, ``state_std`` buffers), which the subgoal reward uses to compare states
on a common scale.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
import torch
from tensordict import TensorDictBase
from torch import nn

__all__ = ["Planner", "DemoPlanner", "episode_states", "demo_statistics"]

# Dimensions whose std across the demonstrations is below this are centred but not scaled:
# dividing by a near-zero std would turn any deviation of the agent there into a huge value.
_MIN_STD = 1e-6


def episode_states(episodes: TensorDictBase) -> torch.Tensor:
    """The ``[E, T + 1, D]`` state sequences of an ``[E, T]`` episode TensorDict.

    Reads ``observation`` and the final ``("next", "observation")`` of each row only (never
    actions or rewards), so the result holds every state an episode visited.
    """
    if episodes.ndim != 2:
        raise ValueError(f"episodes must have batch shape [E, T], got {tuple(episodes.batch_size)}")
    observation = episodes.get("observation")
    last = episodes.get(("next", "observation"))[:, -1:]
    return torch.cat([observation, last], dim=1).float()


def check_demos(demos: torch.Tensor, horizon: int) -> torch.Tensor:
    """``demos`` as a float ``[N, T, D]`` tensor, or a one-line ``ValueError`` saying what is wrong."""
    demos = torch.as_tensor(demos)
    if demos.ndim != 3:
        raise ValueError(f"demos must be a [N, T, D] tensor of states, got shape {tuple(demos.shape)}")
    if demos.numel() == 0:
        raise ValueError(f"demos are empty (shape {tuple(demos.shape)}); give at least one demo of two states")
    if not demos.is_floating_point() or not torch.isfinite(demos).all():
        raise ValueError("demos must hold finite floating-point states")
    check_positive_int("horizon", horizon)
    if horizon >= demos.shape[1]:
        raise ValueError(f"horizon k={horizon} must be smaller than the demos' length T={demos.shape[1]}")
    return demos.float()


def demo_statistics(states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-dimension mean and std of ``[..., D]`` states; std is 1 where a dimension is constant."""
    flat = states.reshape(-1, states.shape[-1])
    mean = flat.mean(0)
    std = flat.std(0, unbiased=False)
    return mean, torch.where(std > _MIN_STD, std, torch.ones_like(std))


def window_indices(length: int, history_length: int) -> torch.Tensor:
    """``[length, H]`` indices of the H-state window ending at each time, padded with index 0.

    Padding with the first state matches how :class:`~transforms.subgoal_reward.SubgoalReward`
    fills its history at reset, so an agent's early windows look like a demo's early windows.
    """
    offsets = torch.arange(history_length) - (history_length - 1)
    return (torch.arange(length)[:, None] + offsets).clamp_min(0)


def successor_indices(time: torch.Tensor, horizon: int, length: int) -> torch.Tensor:
    """``[..., k]`` indices ``time + 1, ..., time + k``, clamped at the last state ``length - 1``."""
    return (time[..., None] + 1 + torch.arange(horizon, device=time.device)).clamp_max(length - 1)


def check_positive_int(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return value


class Planner(nn.Module, ABC):
    """Base of the expert path planners: maps ``[*B, H, D]`` state histories to ``[*B, k, D]``.

    Subclasses implement :meth:`_predict` on a flat batch ``[B, H, D]``; this class checks
    the input once and restores the caller's batch shape.

    Args:
        state_mean (torch.Tensor): ``[D]`` mean of the states the planner was built from.
        state_std (torch.Tensor): ``[D]`` std of those states (1 where constant).
        horizon (int): ``k``, the number of future states predicted.
        history_length (int): ``H``, the number of recent states read.
    """

    #: whether :meth:`forward` reads ``step`` (the current state's index in its episode).
    uses_step: bool = False

    def __init__(self, state_mean: torch.Tensor, state_std: torch.Tensor, horizon: int, history_length: int):
        super().__init__()
        self._horizon = check_positive_int("horizon", horizon)
        self._history_length = check_positive_int("history_length", history_length)
        self.register_buffer("state_mean", torch.as_tensor(state_mean, dtype=torch.float32).clone())
        self.register_buffer("state_std", torch.as_tensor(state_std, dtype=torch.float32).clone())

    @property
    def state_dim(self) -> int:
        """``D``, the dimension of one state."""
        return self.state_mean.numel()

    @property
    def horizon(self) -> int:
        """``k``, the number of future states predicted per call."""
        return self._horizon

    @property
    def history_length(self) -> int:
        """``H``, the number of most recent states each prediction reads."""
        return self._history_length

    def normalize(self, states: torch.Tensor) -> torch.Tensor:
        """``states`` standardised with the planner's demo statistics."""
        return (states - self.state_mean) / self.state_std

    def forward(self, history: torch.Tensor, step: torch.Tensor | None = None) -> torch.Tensor:
        """Predict the next ``k`` states after each history.

        Args:
            history (torch.Tensor): ``[*B, H, D]`` recent states, the last the current one.
            step (torch.Tensor, optional): ``[*B]`` or ``[*B, 1]`` index of the current state in
                its episode; required when :attr:`uses_step` is ``True``. Defaults to ``None``.

        Returns:
            ``[*B, k, D]`` predicted states.
        """
        if history.ndim < 2 or history.shape[-2:] != (self.history_length, self.state_dim):
            raise ValueError(
                f"history must have shape [*B, H={self.history_length}, D={self.state_dim}], "
                f"got {tuple(history.shape)}"
            )
        batch_shape = history.shape[:-2]
        flat_step = None
        if self.uses_step:
            if step is None:
                raise ValueError(f"{type(self).__name__} with a time window needs step=, got None")
            flat_step = step.reshape(-1).long()
            if flat_step.numel() != batch_shape.numel():
                raise ValueError(
                    f"step must have shape [*B] or [*B, 1] with B={tuple(batch_shape)}, got {tuple(step.shape)}"
                )
        prediction = self._predict(history.reshape(-1, self.history_length, self.state_dim), flat_step)
        return prediction.reshape(*batch_shape, self.horizon, self.state_dim)

    @abstractmethod
    def _predict(self, history: torch.Tensor, step: torch.Tensor | None) -> torch.Tensor:
        """``[B, H, D]`` histories (and ``[B]`` steps or ``None``) to ``[B, k, D]`` states."""


class DemoPlanner(Planner):
    """A planner that answers by looking states up in stored demonstrations.

    Histories are matched to demonstration windows in normalised space: the distance of a
    history to the window of demo ``n`` ending at time ``t`` is the sum over the ``H``
    positions of squared Euclidean distances, demo windows being padded at the start with
    the demo's first state (:func:`window_indices`). Histories are searched
    :attr:`search_rows` at a time, so that their ``[rows, H * N * T]`` distances stay in the
    CPU's cache (a whole PPO batch at once, 2,048 histories against 10 demos: 41 MB, took
    1.3-1.5x as long); with hundreds of demos, search a time window
    (:class:`~pipeline.planners.MeanPath`).

    Args:
        demos (torch.Tensor): ``[N, T, D]`` demonstration states.
        horizon (int, optional): ``k``, in ``[1, T)``. Defaults to 1.
        history_length (int, optional): ``H``. Defaults to 1 (match on the current state).
    """

    def __init__(self, demos: torch.Tensor, horizon: int = 1, history_length: int = 1):
        demos = check_demos(demos, horizon)
        super().__init__(*demo_statistics(demos), horizon, history_length)
        self.register_buffer("demos", demos.clone())
        self.register_buffer("_windows", window_indices(demos.shape[1], history_length), persistent=False)
        self._refresh_search_cache()
        self.register_load_state_dict_post_hook(lambda module, _: module._refresh_search_cache())

    @property
    def search_rows(self) -> int:
        """Histories searched at once: ~256K distances (1 MB), and at least a batch of 16 envs."""
        return max(16, (1 << 18) // (self.history_length * self.num_demos * self.demo_length))

    def forward(self, history: torch.Tensor, step: torch.Tensor | None = None) -> torch.Tensor:
        rows = self.search_rows
        if history.shape[:-2].numel() <= rows:
            return super().forward(history, step)
        flat, flat_step = history.reshape(-1, *history.shape[-2:]), None if step is None else step.reshape(-1)
        pieces = [
            super(DemoPlanner, self).forward(part, None if flat_step is None else flat_step[start:start + rows])
            for start, part in zip(range(0, len(flat), rows), flat.split(rows))
        ]
        return torch.cat(pieces).reshape(*history.shape[:-2], self.horizon, self.state_dim)

    def _refresh_search_cache(self) -> None:
        """Normalised demo states ``[D', N * T]`` and their squared norms, computed once, not per step.

        A dimension on which all demo states agree (Meta-World's absent second object, a
        fixed goal coordinate: 25-28 of the 39 on window-open and drawer-open) adds the same
        amount to a query's distance to every demo state, so it cannot change which is
        nearest: the search reads only the ``D'`` dimensions that vary.
        """
        normalized = self.normalize(self.demos)
        flat = normalized.reshape(-1, self.state_dim)
        varying = (flat.amax(0) > flat.amin(0)).nonzero().flatten()
        varying = varying if len(varying) else torch.zeros(1, dtype=torch.long)  # all equal: any one dim
        self.register_buffer("_search_dims", varying, persistent=False)
        flat = flat[:, varying]
        self.register_buffer("_flat_demos_t", flat.T.contiguous(), persistent=False)
        self.register_buffer("_flat_demo_sq_norms", flat.square().sum(-1), persistent=False)
        # Searches over a time range (MeanPath's time_window) read a time-major [T, N, D'] copy.
        time_major = normalized[..., varying].transpose(0, 1).contiguous() if self._searches_time_ranges else None
        self.register_buffer("_time_major", time_major, persistent=False)
        self.register_buffer("_time_major_sq_norms", None if time_major is None else time_major.square().sum(-1),
                             persistent=False)

    #: whether searches are restricted to time ranges (then a time-major copy is kept).
    _searches_time_ranges = False

    @classmethod
    def from_episodes(cls, episodes: TensorDictBase, **kwargs) -> DemoPlanner:
        """Build from an ``[E, T]`` episode TensorDict (states only, see :func:`episode_states`)."""
        return cls(episode_states(episodes), **kwargs)

    @property
    def num_demos(self) -> int:
        """``N``, the number of stored demonstrations."""
        return self.demos.shape[0]

    @property
    def demo_length(self) -> int:
        """``T``, the number of states per demonstration."""
        return self.demos.shape[1]

    def _window_distances(self, history: torch.Tensor, start: int = 0, stop: int | None = None) -> torch.Tensor:
        """``[B, N, stop - start]`` squared distance of each ``[B, H, D]`` history to the demo
        windows ending at times ``start, ..., stop - 1`` (all times by default), less a
        per-history constant: its squared norm, and the dimensions all demo states share
        (:meth:`_refresh_search_cache`). The order of the demo windows is the distances'."""
        batch, stop = history.shape[0], self.demo_length if stop is None else stop
        first = max(0, start - self.history_length + 1)  # the windows reach back H - 1 states
        dims = len(self._search_dims)
        queries = self.normalize(history)[..., self._search_dims].reshape(-1, dims)
        time_major = (first, stop) != (0, self.demo_length) and self._time_major is not None
        if time_major:  # a range of times is one contiguous block of the time-major copy
            demos_t = self._time_major[first:stop].reshape(-1, dims).T
            sq_norms = self._time_major_sq_norms[first:stop].reshape(-1)
        else:
            demos_t, sq_norms = self._flat_demos_t, self._flat_demo_sq_norms
            if (first, stop) != (0, self.demo_length):
                demos_t = demos_t.view(dims, self.num_demos, -1)[:, :, first:stop].reshape(dims, -1)
                sq_norms = sq_norms.view(self.num_demos, -1)[:, first:stop].reshape(-1)
        # |q - d|^2 - |q|^2 = |d|^2 - 2 q.d as one matrix product (the cost of a search); |q|^2 is the
        # same for every demo state, so the nearest ones do not depend on it.
        per_state = torch.addmm(sq_norms, queries, demos_t, alpha=-2.0)
        if time_major:
            per_state = per_state.reshape(batch, self.history_length, stop - first, self.num_demos).transpose(-1, -2)
        else:
            per_state = per_state.reshape(batch, self.history_length, self.num_demos, stop - first)
        if self.history_length == 1:
            return per_state[:, 0]
        index = (self._windows[start:stop] - first).T.reshape(1, self.history_length, 1, stop - start)
        return per_state.gather(-1, index.expand(batch, -1, self.num_demos, -1)).sum(1)

    def _successor_states(self, demo: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        """``[..., k, D]`` states that follow ``demos[demo, time]`` (same-shape index tensors)."""
        following = successor_indices(time, self.horizon, self.demo_length)
        return self.demos[demo[..., None], following]

    def extra_repr(self) -> str:
        return (
            f"num_demos={self.num_demos}, demo_length={self.demo_length}, "
            f"horizon={self.horizon}, history_length={self.history_length}"
        )

