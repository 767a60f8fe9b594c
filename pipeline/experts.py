"""Meta-World's scripted experts as TorchRL policies, and the behaviour policies of report 003.

Report 003 (after HS22) collects each task's episodes with a mix of behaviours:
the task's own expert on the episode's goal, the same expert acting for another goal
variation, another task's expert, and uniform random actions, all with Gaussian action
noise (std 0.1). :func:`make_behaviour_policy` builds any of them by label.
"""
from __future__ import annotations

import warnings

import metaworld.policies
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from pipeline.envs import ACTION_DIM, GOAL_SLICE, NUM_GOALS, OBS_DIM, TASKS, check_task, goal_positions

__all__ = ["POLICY_LABELS", "expert_policy_class", "ScriptedExpert", "BehaviourMix", "make_behaviour_policy"]

POLICY_LABELS: tuple[str, ...] = ("expert", "expert_other_goal", "other_task_expert", "random")

# metaworld's experts call `move` with gains that saturate the clipped action on purpose.
warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high", module="metaworld")

_POLICY_NAME_EXCEPTIONS = {"peg-insert-side-v3": "SawyerPegInsertionSideV3Policy"}


def expert_policy_class(task: str) -> type:
    """The ``metaworld.policies`` class of a task's scripted expert."""
    check_task(task)
    name = _POLICY_NAME_EXCEPTIONS.get(task)
    if name is None:
        name = "Sawyer" + "".join(word.capitalize() for word in task[: -len("-v3")].split("-")) + "V3Policy"
    return getattr(metaworld.policies, name)


class ScriptedExpert(TensorDictModuleBase):
    """A task's scripted expert acting on a batch of observations.

    Reads ``observation`` (any batch shape) and writes ``action``. The expert is a
    Python function of one float64 observation, so rows are evaluated in a loop;
    its cost is small next to a MuJoCo step.

    Args:
        task (str): whose expert acts (it may be another task than the env's).
        action_noise_std (float, optional): std of Gaussian noise added to the action,
            then clipped to [-1, 1]. Defaults to ``0.0``.
        epsilon (float, optional): probability of replacing a row's action by a uniform
            random one; ``1.0`` gives a uniform random policy. Defaults to ``0.0``.
        other_goals (np.ndarray, optional): ``[NUM_GOALS, 3]`` goal positions of the
            env's task. When given, the expert acts for another goal variation than the
            episode's: at every reset (``is_init``) each row draws a goal index different
            from its ``goal_index`` and the expert sees that goal in place of the true one.
        seed (int, optional): seeds the noise, epsilon and goal draws. Defaults to ``0``.
    """

    def __init__(
        self,
        task: str,
        action_noise_std: float = 0.0,
        epsilon: float = 0.0,
        other_goals: np.ndarray | None = None,
        seed: int = 0,
    ):
        super().__init__()
        if action_noise_std < 0:
            raise ValueError(f"action_noise_std must be >= 0, got {action_noise_std}")
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        self.task = task
        self.expert = expert_policy_class(task)()
        self.action_noise_std = float(action_noise_std)
        self.epsilon = float(epsilon)
        self.other_goals = None if other_goals is None else np.asarray(other_goals, dtype=np.float64)
        self.in_keys = ["observation"] + ([] if other_goals is None else ["goal_index", "is_init"])
        self.out_keys = ["action"]
        self._acting_goal: np.ndarray | None = None
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        """Restart the random streams, e.g. at the start of each dataset shard."""
        self._rng = np.random.default_rng(seed)
        self._acting_goal = None

    def _goals_to_act_for(self, true_goal: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        num_rows = true_goal.shape[0]
        if self._acting_goal is None or self._acting_goal.shape[0] != num_rows:
            self._acting_goal = np.full(num_rows, -1)
            fresh = np.ones(num_rows, dtype=bool)
        offsets = self._rng.integers(1, NUM_GOALS, size=num_rows)
        self._acting_goal = np.where(fresh, (true_goal + offsets) % NUM_GOALS, self._acting_goal)
        return self.other_goals[self._acting_goal]

    def act(self, rows: np.ndarray, goal_index: np.ndarray | None = None, is_init: np.ndarray | None = None,
            draw_rows: int | None = None) -> np.ndarray:
        """Actions ``[R, 4]`` for float64 observations ``[R, 39]`` (``goal_index``, ``is_init``: ``[R]``).

        ``draw_rows >= R`` draws the random streams as for that many rows and keeps the first
        ``R``: a dataset shard of fewer episodes than ``num_envs`` used to step ``num_envs``
        rows, and its data stays the same without stepping the unused ones.
        """
        num_rows = rows.shape[0]
        draws = num_rows if draw_rows is None else draw_rows
        if self.epsilon >= 1.0:
            return self._rng.uniform(-1.0, 1.0, size=(draws, ACTION_DIM))[:num_rows]
        if self.other_goals is not None:
            pad = draws - num_rows
            rows = rows.copy()
            rows[:, GOAL_SLICE] = self._goals_to_act_for(
                np.concatenate([goal_index, np.zeros(pad, dtype=goal_index.dtype)]),
                np.concatenate([is_init, np.ones(pad, dtype=bool)]),
            )[:num_rows]
        actions = np.stack([self.expert.get_action(row) for row in rows]).astype(np.float64)
        if self.action_noise_std > 0:
            actions += self._rng.normal(0.0, self.action_noise_std, size=(draws, ACTION_DIM))[:num_rows]
        if self.epsilon > 0:
            explore = self._rng.random(draws) < self.epsilon
            random_actions = self._rng.uniform(-1.0, 1.0, size=(int(explore.sum()), ACTION_DIM))
            actions[explore[:num_rows]] = random_actions[: int(explore[:num_rows].sum())]
        return np.clip(actions, -1.0, 1.0)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return _act_on_rows(tensordict, [(self, 0, None, None)], self.other_goals is not None)


def _act_on_rows(tensordict: TensorDictBase, groups: list, reads_goals: bool) -> TensorDictBase:
    """Write ``action``: each ``(policy, start, stop, draw_rows)`` acts on its rows of the flattened batch."""
    observation = tensordict["observation"]
    batch_shape = observation.shape[:-1]
    rows = observation.reshape(-1, OBS_DIM).detach().cpu().double().numpy()
    goal_index = is_init = None
    if reads_goals:
        goal_index = tensordict["goal_index"].reshape(-1).numpy()
        is_init = tensordict["is_init"].reshape(-1).numpy()
    actions = np.empty((rows.shape[0], ACTION_DIM))
    for policy, start, stop, draw_rows in groups:
        part = slice(start, stop)
        actions[part] = policy.act(rows[part], None if goal_index is None else goal_index[part],
                                   None if is_init is None else is_init[part], draw_rows)
    tensordict.set("action", torch.as_tensor(actions, dtype=observation.dtype).reshape(*batch_shape, ACTION_DIM))
    return tensordict


class BehaviourMix(TensorDictModuleBase):
    """Consecutive row groups of one batch, each acting with its own behaviour policy.

    Lets one batched rollout hold several dataset shards (e.g. expert, other-goal and
    random episodes side by side) while every shard keeps its own policy and random
    streams, so the data is the same as one rollout per shard. ``groups`` is a list of
    ``(policy, rows, draw_rows)``; :meth:`set_groups` swaps them between rollouts.
    """

    def __init__(self, groups: list[tuple[ScriptedExpert, int, int]] = ()):
        super().__init__()
        self.in_keys = ["observation", "goal_index", "is_init"]
        self.out_keys = ["action"]
        self.set_groups(groups)

    def set_groups(self, groups: list[tuple[ScriptedExpert, int, int]]) -> None:
        self._groups, start = [], 0
        for policy, rows, draw_rows in groups:
            self._groups.append((policy, start, start + rows, draw_rows))
            start += rows
        self._reads_goals = any(policy.other_goals is not None for policy, *_ in self._groups)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return _act_on_rows(tensordict, self._groups, self._reads_goals)


def make_behaviour_policy(
    label: str,
    task: str,
    seed: int = 0,
    action_noise_std: float = 0.0,
    epsilon: float = 0.0,
    other_task: str | None = None,
) -> ScriptedExpert:
    """The behaviour policy ``label`` (one of :data:`POLICY_LABELS`) for episodes of ``task``.

    ``other_task_expert`` uses ``other_task``, or one drawn from the other tasks with ``seed``.
    """
    check_task(task)
    if label == "expert":
        return ScriptedExpert(task, action_noise_std, epsilon, seed=seed)
    if label == "expert_other_goal":
        return ScriptedExpert(task, action_noise_std, epsilon, other_goals=goal_positions(task), seed=seed)
    if label == "other_task_expert":
        if other_task is None:
            others = [t for t in TASKS if t != task]
            other_task = others[np.random.default_rng(seed).integers(len(others))]
        if check_task(other_task) == task:
            raise ValueError(f"other_task must differ from the env's task {task!r}")
        return ScriptedExpert(other_task, action_noise_std, epsilon, seed=seed)
    if label == "random":
        return ScriptedExpert(task, epsilon=1.0, seed=seed)
    raise ValueError(f"unknown policy label {label!r}; expected one of {', '.join(POLICY_LABELS)}")
