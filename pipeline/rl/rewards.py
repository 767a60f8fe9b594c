"""What the learner optimises: the reward transform of a run, and CleanRL's reward scaling.

:func:`make_reward_transform` maps the ``reward:`` section of a training config to a
transform (``None`` for the env's reward); a new kind is one entry in ``_BUILDERS``.
The transforms work on the env, step by step, and on collected trajectories
(``forward``). PPO and SAC use the second: neither policy reads the reward, so the
trainers relabel each collected batch at once (the Collector's ``postproc``), which
costs a fraction of a per-step transform (benchmarks/transform_overhead.py,
benchmarks/sac_speed.py). :class:`CollectedBatches` does that, and lets a transform that
looks back in time (a planner's state history, a potential's previous value) see the
batches as one trajectory; :class:`ReturnScaling` carries its running return from batch to batch.
Either way the env's ``RewardSum`` records the env's own return (``episode_reward``),
so the logged return is always the environment's.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.envs.transforms import Transform

from pipeline.rl.models import RunningNorm

__all__ = ["REWARD_KINDS", "check_reward_kind", "make_reward_transform", "CollectedBatches", "ReturnScaling"]


def _env_reward(cfg: Any, *, task: str, seed: int) -> None:
    """``kind: env``: the environment's own reward, unchanged (vanilla PPO)."""
    return None


def _subgoal_reward(cfg: Any, *, task: str | Sequence[str], seed: int) -> Transform:
    """``kind: subgoal``: the env's reward plus SubgoalReward from an expert path planner (report 000).

    For a multi-task run (``task`` a list) one planner per task, chosen per row by its one-hot
    id (:class:`~pipeline.planners.multi_task.PerTaskPlanner`); planners that do not depend on the
    task (``demo_tasks`` set, or a saved sequence model) are built once and serve every task.
    ``dims: null`` then compares the task's own dims, not the id.
    """
    from pipeline.envs import OBS_DIM
    from pipeline.planners.build import make_planner
    from pipeline.planners.multi_task import PerTaskPlanner
    from transforms import SubgoalReward

    sub, dims = cfg.subgoal, None if cfg.subgoal.dims is None else list(cfg.subgoal.dims)
    if isinstance(task, str):
        planner = make_planner(cfg.planner, task)
    else:
        if cfg.planner.demo_tasks or (cfg.planner.kind == "sequence_model" and cfg.planner.path):
            planner = PerTaskPlanner([make_planner(cfg.planner, task[0])] * len(task))
        else:
            planner = PerTaskPlanner([make_planner(cfg.planner, one) for one in task])
        dims = list(range(OBS_DIM)) if dims is None else dims
    return SubgoalReward(
        planner,
        distance=sub.distance,
        mode=sub.mode,
        coef=sub.coef,
        num_subgoals=sub.num_subgoals,
        weights=sub.weights,
        subgoal_discount=sub.subgoal_discount,
        gamma=sub.gamma,
        normalize=sub.normalize,
        dims=dims,
        mse_sign=sub.mse_sign,
    )


def _preference_reward(cfg: Any, *, task: str, seed: int) -> Transform:
    """``kind: preference``: PreferenceReward over a saved reward ensemble, or a fresh one (report 003; SAC's section)."""
    from pipeline.rewards.model import RewardEnsemble
    from transforms import PreferenceReward

    pref = getattr(cfg, "preference", None)
    if pref is None:
        raise ValueError("reward kind 'preference' needs a reward.preference section (rewardpipe train learner=sac)")
    if pref.path:
        model = RewardEnsemble.from_checkpoint(pref.path)
    else:
        model = RewardEnsemble(hidden_dim=pref.hidden_dim, num_members=pref.ensemble_size, seed=seed)
    return PreferenceReward(model, scale=pref.scale, loc=pref.loc)


#: reward kind -> builder ``(reward_cfg, *, task, seed) -> Transform | None``.
_BUILDERS: dict[str, Callable[..., Transform | None]] = {
    "env": _env_reward, "subgoal": _subgoal_reward, "preference": _preference_reward,
}
REWARD_KINDS = tuple(_BUILDERS)


def check_reward_kind(kind: str) -> str:
    """Return ``kind`` if a builder exists for it, else raise a one-line ``ValueError``.

    Examples:
        >>> check_reward_kind("env")
        'env'
        >>> check_reward_kind("learned")
        Traceback (most recent call last):
        ...
        ValueError: unknown reward kind 'learned'; known kinds: env, subgoal, preference
    """
    if kind not in _BUILDERS:
        raise ValueError(f"unknown reward kind {kind!r}; known kinds: {', '.join(REWARD_KINDS)}")
    return kind


def make_reward_transform(cfg: Any, *, task: str | Sequence[str], seed: int) -> Transform | None:
    """The transform that replaces ``("next", "reward")`` for training, or ``None`` to keep the env's.

    Args:
        cfg: the ``reward`` section of the config; ``cfg.kind`` picks the builder.
        task (str or sequence of str): the Meta-World task the env runs, or the tasks of a
            multi-task env (:func:`~pipeline.envs.make_multitask_env`, rows told apart by their one-hot id).
        seed (int): the run's seed.
    """
    return _BUILDERS[check_reward_kind(cfg.kind)](cfg, task=task, seed=seed)


class CollectedBatches(Transform):
    """The Collector's ``postproc``: relabels each collected ``[*B, T]`` batch with ``transform``.

    Two things make a collected batch differ from a stored trajectory:

    - the Collector hands out the same TensorDict every batch, so whatever the last call
      wrote (``env_reward``, which a transform would read back as the env's reward) is
      still in it: each batch is relabelled from the keys the Collector itself filled;
    - the Collector cuts every env's trajectory into batches of ``T`` steps, and a
      transform whose ``forward`` looks back ``context`` steps (SubgoalReward: the
      planner's ``history_length`` states, and for ``potential`` the previous step's
      similarity) would treat each batch's first step as an episode start. So the last
      ``context`` steps of each batch, as collected, go in front of the next batch before
      it is relabelled, and are cut off after. The rewards are those the transform
      computes step by step on the env (tests/test_subgoal_training.py).

    The kept steps are episode state and not saved: a resumed run starts new episodes.

    Args:
        transform (Transform): relabels a ``[*B, T]`` trajectory TensorDict (time last).
        context (int, optional): the steps ``transform`` reads before a step. Defaults to 0.
    """

    def __init__(self, transform: Transform, context: int = 0):
        if context < 0:
            raise ValueError(f"context must be >= 0, got {context}")
        super().__init__()
        self.transform, self.context = transform, context
        self._collected_keys: list[NestedKey] | None = None
        self._tail: TensorDictBase | None = None

    def forward(self, batch: TensorDictBase) -> TensorDictBase:
        if self._collected_keys is None:
            self._collected_keys = list(batch.keys(True, True))
        batch = batch.select(*self._collected_keys)
        tail, self._tail = self._tail, (batch[..., -self.context:].clone() if self.context else None)
        if tail is None or tail.batch_size[:-1] != batch.batch_size[:-1]:
            return self.transform(batch)
        return self.transform(torch.cat([tail, batch], dim=-1))[..., tail.shape[-1]:]


class ReturnScaling(Transform):
    """Divides the reward by the running standard deviation of its discounted return.

    This is gymnasium's ``NormalizeReward``, which CleanRL's PPO wraps every env in: it
    keeps value targets near unit scale whatever the reward's scale (Meta-World pays up
    to 10 per step), so one set of PPO hyperparameters fits every reward kind. The
    return of each env accumulates as ``G = gamma * G * (1 - terminated) + r`` (so
    truncation does not restart it, as in gymnasium); the running variance of ``G``
    over all envs and steps (a :class:`~pipeline.rl.models.RunningNorm`) is carried by
    ``state_dict``. The reward is not centred (see openai/baselines#538).

    Args:
        gamma (float): the discount of the return, the learner's ``gamma``.
        epsilon (float, optional): added to the variance. Defaults to ``1e-8``.
        in_keys (sequence of NestedKey, optional): the reward entry. Defaults to ``["reward"]``.
        out_keys (sequence of NestedKey, optional): where to write it. Defaults to ``in_keys``.

    Examples:
        >>> from pipeline.envs import make_batched_env
        >>> env = make_batched_env("reach-v3", num_envs=2, seed=0).append_transform(ReturnScaling(gamma=0.99))
        >>> td = env.rollout(3)
        >>> scaling = env.transform[-1]
        >>> round(scaling.return_stats.count.item()), scaling.discounted_return.shape  # 3 steps of 2 envs
        (6, torch.Size([2, 1]))
    """

    def __init__(
        self,
        gamma: float,
        epsilon: float = 1e-8,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ):
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        in_keys = ["reward"] if in_keys is None else list(in_keys)
        super().__init__(in_keys=in_keys, out_keys=list(in_keys) if out_keys is None else list(out_keys))
        self.gamma = gamma
        self.return_stats = RunningNorm((), epsilon=epsilon)
        # Episode state, like the env's own: not saved (a resumed run starts new episodes).
        self.register_buffer("discounted_return", None, persistent=False)

    def _next_return(self, reward: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
        """One step of every env's running return (``[*B, 1]``), restarted for a new batch shape."""
        if self.discounted_return is None or self.discounted_return.shape != reward.shape:
            self.discounted_return = torch.zeros_like(reward, dtype=torch.float64)
        self.discounted_return = self.discounted_return * self.gamma * (~terminated) + reward
        return self.discounted_return

    def _scale(self, reward: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
        """One step of every env: ``[*B, 1]`` rewards in, scaled rewards out, the running return updated."""
        self.return_stats.update(self._next_return(reward, terminated))
        return (reward / self.return_stats.scale).to(reward.dtype)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        scaled = self._scale(next_tensordict.get(self.in_keys[0]), next_tensordict.get("terminated"))
        next_tensordict.set(self.out_keys[0], scaled)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Scale a collected ``[*B, T]`` batch (time last) as :meth:`_step` would, step by step, on the env.

        The reward is read from ``("next", in_key)``; successive batches continue the running
        return, so a run gives the same rewards (to float64 round-off) whether its env or its
        collector scales them. Step ``t``'s scale holds the returns of all steps up to ``t``
        (:meth:`~pipeline.rl.models.RunningNorm.update_in_steps`: one pass, not one update per step).
        """
        reward, terminated = tensordict.get(("next", self.in_keys[0])), tensordict.get(("next", "terminated"))
        steps = reward.shape[-2]
        returns = torch.stack([self._next_return(reward[..., t, :], terminated[..., t, :]) for t in range(steps)])
        scale = self.return_stats.update_in_steps(returns.reshape(steps, -1))  # [T]: every env's return up to t
        scale = scale.reshape(steps, *[1] * (reward.dim() - 2), 1).movedim(0, -2)
        tensordict.set(("next", self.out_keys[0]), (reward / scale).to(reward.dtype))
        return tensordict
