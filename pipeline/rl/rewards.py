"""What the learner optimises: the reward transform of a run, and the Collector postproc that runs it.

:func:`make_reward_transform` maps the ``reward:`` section of a training config to a
transform (``None`` for the env's reward); a new kind is one entry in ``_BUILDERS``.
The transforms work on the env, step by step, and on collected trajectories
(``forward``). PPO and SAC use the second: neither policy reads the reward, so
:func:`make_reward_postproc` relabels each collected batch at once
(:class:`~transforms.BatchRelabel`, the Collector's ``postproc``).
Either way the env's ``RewardSum`` records the env's own return (``episode_reward``),
so the logged return is always the environment's.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from torchrl.envs import EnvBase

from transforms import BatchRelabel, RewardRelabel

__all__ = ["REWARD_KINDS", "LEARNER_REWARD_KINDS", "check_reward_kind", "check_reward_config", "make_reward_transform", "make_reward_postproc"]


def _env_reward(cfg: Any, *, tasks: tuple[str, ...], seed: int) -> None:
    """``kind: env``: the environment's own reward, unchanged (vanilla PPO)."""
    return None


def _subgoal_reward(cfg: Any, *, tasks: tuple[str, ...], seed: int) -> RewardRelabel:
    """``kind: subgoal``: the env's reward plus SubgoalReward from an expert path planner (report 000).

    For a multi-task run (several ``tasks``) one planner per task, chosen per row by its one-hot
    id (:class:`~pipeline.planners.multi_task.PerTaskPlanner`); planners that do not depend on the
    task (``demo_tasks`` set, or a saved sequence model) are built once and serve every task.
    ``dims: null`` then compares the task's own dims, not the id.
    """
    from pipeline.envs import OBS_DIM
    from pipeline.planners.build import make_planner
    from pipeline.planners.multi_task import PerTaskPlanner
    from transforms import SubgoalReward

    sub, dims = cfg.subgoal, None if cfg.subgoal.dims is None else list(cfg.subgoal.dims)
    if len(tasks) == 1:
        planner = make_planner(cfg.planner, tasks[0])
    else:
        if cfg.planner.demo_tasks or (cfg.planner.kind == "sequence_model" and cfg.planner.path):
            planner = PerTaskPlanner([make_planner(cfg.planner, tasks[0])] * len(tasks))
        else:
            planner = PerTaskPlanner([make_planner(cfg.planner, task) for task in tasks])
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


def _preference_reward(cfg: Any, *, tasks: tuple[str, ...], seed: int) -> RewardRelabel:
    """``kind: preference``: PreferenceReward over a saved reward ensemble, or a fresh one (report 003; SAC's section)."""
    from pipeline.rewards.model import RewardEnsemble
    from transforms import PreferenceReward

    pref = getattr(cfg, "preference", None)
    if pref is None:
        raise ValueError("reward kind 'preference' needs a reward.preference section (rewardpipe train learner=sac)")
    if pref.path:
        model = RewardEnsemble.from_checkpoint(pref.path)
    else:
        model = RewardEnsemble(hidden_dim=pref.hidden_dim, num_members=pref.ensemble_size, seed=seed, output=pref.output)
    return PreferenceReward(model, scale=pref.scale, loc=pref.loc)


#: reward kind -> builder ``(reward_cfg, *, tasks, seed) -> RewardRelabel | None``.
_BUILDERS: dict[str, Callable[..., RewardRelabel | None]] = {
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


#: the reward kinds each learner's config section can describe (PPO's has subgoal and planner keys, SAC's preference keys).
LEARNER_REWARD_KINDS = {"ppo": ("env", "subgoal"), "sac": ("env", "preference")}


def _check_subgoal_sections(cfg: Any) -> None:
    """PPO's ``reward.subgoal`` and ``reward.planner``: what SubgoalReward and the planner builder take, and their joint rules."""
    from pipeline.envs import MAX_EPISODE_STEPS, OBS_DIM
    from pipeline.planners.build import check_planner_config
    from transforms.subgoal_reward import SubgoalReward

    subgoal, planner = cfg.subgoal, cfg.planner
    try:
        SubgoalReward.check_args(subgoal.distance, subgoal.mode, subgoal.weights, subgoal.mse_sign)
    except ValueError as error:
        raise ValueError(f"reward.subgoal.{error}") from None
    if subgoal.dims is not None and not all(0 <= d < OBS_DIM for d in subgoal.dims):
        raise ValueError(f"reward.subgoal.dims must index the {OBS_DIM} observation dims, got {list(subgoal.dims)}")
    check_planner_config(planner)
    if planner.horizon > MAX_EPISODE_STEPS:
        raise ValueError(f"reward.planner.horizon={planner.horizon} must be < the demos' {MAX_EPISODE_STEPS + 1} states")
    if cfg.kind != "subgoal":
        return
    if subgoal.num_subgoals is not None and not 1 <= subgoal.num_subgoals <= planner.horizon:
        raise ValueError(f"reward.subgoal.num_subgoals={subgoal.num_subgoals} must be in [1, reward.planner.horizon={planner.horizon}]")
    if subgoal.distance == "progress" and (planner.kind != "retrieval" or planner.history_length != 1):
        raise ValueError("reward.subgoal.distance=progress needs reward.planner.kind=retrieval and history_length=1, "
                         f"got {planner.kind} with history_length={planner.history_length}")


def _check_preference_section(cfg: Any, feedback_budget: int) -> None:
    """SAC's ``reward.preference``: a saved ensemble, or the sizes of a fresh one that feedback will train."""
    from pipeline.rewards.model import REWARD_OUTPUTS

    pref = cfg.preference
    if cfg.kind != "preference" or pref.path:
        return
    for name in ("hidden_dim", "ensemble_size"):
        if getattr(pref, name) < 1:
            raise ValueError(f"reward.preference.{name} must be >= 1, got {getattr(pref, name)}")
    if pref.output not in REWARD_OUTPUTS:
        raise ValueError(f"reward.preference.output must be one of {', '.join(REWARD_OUTPUTS)}, got {pref.output!r}")
    if not feedback_budget:
        raise ValueError("reward.kind=preference needs reward.preference.path (a saved reward ensemble) "
                         "or feedback.budget > 0 to learn one")


def check_reward_config(cfg: Any, *, learner: str, feedback_budget: int = 0) -> None:
    """One-line errors for a ``reward`` section of ``learner`` ("ppo" | "sac") that its builder cannot build."""
    kinds = LEARNER_REWARD_KINDS[learner]
    if cfg.kind not in kinds:
        hint = "; rewardpipe train learner=sac reward.kind=preference ..." if cfg.kind == "preference" else ""
        raise ValueError(f"reward.kind must be one of {', '.join(kinds)}, got {cfg.kind!r}{hint}")
    if learner == "ppo":
        _check_subgoal_sections(cfg)
    else:
        _check_preference_section(cfg, feedback_budget)


def make_reward_transform(cfg: Any, *, tasks: Sequence[str], seed: int) -> RewardRelabel | None:
    """The transform that replaces ``("next", "reward")`` for training, or ``None`` to keep the env's.

    Args:
        cfg: the ``reward`` section of the config; ``cfg.kind`` picks the builder.
        tasks (sequence of str): the Meta-World tasks the env runs: one, or those of a multi-task
            env (:func:`~pipeline.envs.make_multitask_env`, rows told apart by their one-hot id).
        seed (int): the run's seed.
    """
    return _BUILDERS[check_reward_kind(cfg.kind)](cfg, tasks=tuple(tasks), seed=seed)


def make_reward_postproc(cfg: Any, env: EnvBase, *, tasks: Sequence[str], seed: int) -> BatchRelabel | None:
    """The Collector's ``postproc`` for a ``reward`` section: its transform on each batch (``None``: the env's reward).

    The transform relabels ``env``'s batches without being attached to it, so the check that
    attaching runs (:meth:`~transforms.RewardRelabel.check_env`) runs here, before training.
    Arguments as :func:`make_reward_transform`'s.
    """
    reward = make_reward_transform(cfg, tasks=tasks, seed=seed)
    if reward is None:
        return None
    reward.check_env(env)
    return BatchRelabel(reward)
