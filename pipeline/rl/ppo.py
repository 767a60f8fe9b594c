"""PPO on a Meta-World task, from TorchRL parts on TorchRL's Trainer.

The algorithm and its defaults are CleanRL's ``ppo_continuous_action``
(configs/train_ppo.yaml); the file follows TorchRL's sota ``ppo_mujoco`` order: env,
models, collector, buffer, loss, optimiser, logger, then the Trainer and its hooks.
Where it departs from CleanRL, and why:

- ``env.num_envs`` copies of the task are stepped as one batch (CleanRL steps one), at
  the same 2048 frames per update. The default, 4, keeps 512 steps of each env in a
  batch, so a batch still holds whole episodes; more envs collect faster but split
  every episode across batches, each batch seeing one phase of the episodes.
- Meta-World ends episodes only by truncation (500 steps). GAE cuts trajectories on
  ``done`` but zeroes the bootstrap only on ``terminated``, which is never set, so the
  target of an episode's last step bootstraps from the value of its final state.
  CleanRL treats truncation as termination.
- The value loss is TorchRL's squared error, so ``critic_coeff`` is half CleanRL's
  ``vf_coef`` (CleanRL's loss is ``0.5 * (v - target)**2``).
- Observations are normalised by the networks' first layer rather than by an env
  wrapper (same statistics as CleanRL's ``NormalizeObservation``): the statistics go
  with the policy, into checkpoints and evaluation envs; see ``RunningNorm``.
- The reward PPO learns from (the subgoal term, CleanRL's return scaling and clip) is
  computed on each collected batch, not on every env step: the policy never reads it,
  and one call per batch costs a fraction of a transform per step. The rewards are the
  same as the per-step transforms' (:func:`make_ppo_reward`).
- Every ``eval.every_frames`` frames the mean action is evaluated on separate envs.
- ``env.tasks`` (a list) trains on several tasks in one run, as the report's multi-task runs:
  ``env.num_envs // len(tasks)`` envs per task, a one-hot task id appended to the observation
  (the networks' input grows with it), the subgoal reward from each row's task's planner, and
  ``train/<task>/episode_*`` and ``eval/<task>/*`` per task (:func:`~pipeline.envs.make_multitask_env`).

The run directory holds ``config.yaml`` (the resolved config), ``logs/`` (CSV or
TensorBoard) and ``checkpoints/``; running the same config again resumes from there.
"""
from __future__ import annotations

import functools
import math
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.checkpoint import Checkpoint, CheckpointRotation
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import ClipTransform, Compose, RenameTransform, TransformedEnv
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from torchrl.record import PixelRenderTransform, VideoRecorder
from torchrl.record.loggers import Logger
from torchrl.trainers import DefaultOptimizationStepper, LRSchedulerHook, Trainer

from pipeline.data.episodes import dataset_bytes
from pipeline.devices import resolve_device
from pipeline.envs import ENV_BYTES, MAX_EPISODE_STEPS, PROCESS_BYTES, make_batched_env, make_env, make_multitask_env
from pipeline.rl.collection import learner_envs, make_collector, register_weight_pushes
from pipeline.rl.hooks import (
    EpisodeStats,
    Evaluation,
    ObservationStatsHook,
    OptimizationStats,
    ReplayBufferHook,
    make_logger,
)
from pipeline.rl.models import RunningNorm, make_actor, make_critic
from pipeline.rl.ppo_loss import make_ppo_loss
from pipeline.rl.rewards import make_reward_postproc
from pipeline.planners.build import check_saved_planner
from pipeline.runs import check_training_run, resume, seed_process, train_in_run_dir
from transforms import ReturnScaling, TaskOneHot

__all__ = ["envs_and_batch_bytes", "memory_bytes", "make_ppo_env", "make_ppo_reward", "estimate_advantages", "loss_inputs", "make_ppo_trainer", "preflight", "train_ppo"]

SHAPED_REWARD_KEY = ("next", "shaped_reward")  # a subgoal run's reward before return scaling
EVAL_SEED_OFFSET = 10_000  # evaluation envs draw other goals than the training envs
#: memory of one collected frame with what training adds to it (GAE's outputs, the minibatch buffer's copy):
#: ~450 B collected on reach-v3 (with or without a subgoal reward), counted twice.
FRAME_BYTES = 1024


def envs_and_batch_bytes(cfg) -> int:
    """Memory of a run's envs (training, and evaluation's when it evaluates; their worker processes) and of one batch."""
    evaluates = bool(cfg.eval.every_frames)
    envs = cfg.env.num_envs + (cfg.eval.num_episodes if evaluates else 0)
    workers = cfg.env.num_workers * (1 + evaluates) if cfg.env.num_workers > 1 else 0
    if cfg.collector.backend == "ray" and not cfg.collector.ray_address:
        workers += cfg.collector.num_collectors  # the collectors' Ray workers, on this machine
    return envs * ENV_BYTES + workers * PROCESS_BYTES + cfg.collector.frames_per_batch * FRAME_BYTES


def memory_bytes(cfg) -> int:
    """What a PPO run holds at once (an estimate, checked before it starts): envs, a batch, and the demos a
    subgoal reward's planner reads whole (``num_demos`` per demo task, or per task of the run)."""
    planner = cfg.reward.planner
    demos = 0
    if cfg.reward.kind == "subgoal" and not (planner.kind == "sequence_model" and planner.path):
        demos = planner.num_demos * len(planner.demo_tasks or cfg.env.run_tasks)
    return envs_and_batch_bytes(cfg) + dataset_bytes(demos, MAX_EPISODE_STEPS)


def make_ppo_env(cfg, num_envs: int, seed: int, *, logger: Logger | None = None) -> TransformedEnv:
    """The env PPO steps: the batched task (or tasks) with its own reward, actions clipped to ``[-1, 1]``.

    With a ``logger`` it is one env rendered off-screen and recorded to that logger (a
    multi-task run records its first task). Observations stay raw: their normalisation is
    the networks' first layer (:class:`~pipeline.rl.models.RunningNorm`); what PPO learns
    from is :func:`make_ppo_reward` of each collected batch.
    """
    tasks, steps, workers = cfg.env.run_tasks, cfg.env.max_episode_steps, cfg.env.num_workers
    if logger is not None:
        env = make_env(tasks[0], seed, max_episode_steps=steps, render_mode="rgb_array")
        if len(tasks) > 1:
            env.append_transform(TaskOneHot(0, len(tasks)))
    elif len(tasks) == 1:
        env = make_batched_env(tasks[0], num_envs, seed, num_workers=workers, max_episode_steps=steps)
    else:
        env = make_multitask_env(tasks, num_envs, seed, num_workers=workers, max_episode_steps=steps)
    env.append_transform(ClipTransform(in_keys_inv=["action"], low=-1.0, high=1.0))  # CleanRL's ClipAction
    if logger is not None:
        env.append_transform(PixelRenderTransform())
        env.append_transform(VideoRecorder(logger, tag="eval/video", in_keys=["pixels"], skip=1))
    return env


def make_ppo_reward(cfg, env: TransformedEnv) -> tuple[Compose | None, ReturnScaling | None]:
    """What PPO learns from, computed on each collected ``[env, time]`` batch (the Collector's ``postproc``).

    The run's reward on each batch (:func:`~pipeline.rl.rewards.make_reward_postproc`: SubgoalReward for
    ``reward.kind: subgoal``, checked against ``env`` there, so a mismatch fails before training), then CleanRL's
    return scaling and reward clip. Returns the composed postproc (``None``: the env's
    reward as it is) and the :class:`ReturnScaling` in it, whose statistics the
    checkpoint must hold.
    """
    parts, scaling = [], None
    relabel = make_reward_postproc(cfg.reward, env, tasks=cfg.env.run_tasks, seed=cfg.seed)
    if relabel is not None:
        parts.append(relabel)
        # what the agent is trained on, before scaling: EpisodeStats logs its episode sums (train/shaped_return)
        parts.append(RenameTransform(in_keys=[("next", "reward")], out_keys=[SHAPED_REWARD_KEY], create_copy=True))
    if cfg.env.normalize_rewards:
        scaling = ReturnScaling(gamma=cfg.loss.gamma)
        parts += [scaling, ClipTransform(in_keys=[("next", "reward")], low=-cfg.env.clip, high=cfg.env.clip)]
    return (Compose(*parts) if parts else None), scaling


@torch.no_grad()
def estimate_advantages(batch: TensorDictBase, critic: TensorDictModuleBase, gae: GAE) -> TensorDictBase:
    """Add ``state_value``, ``advantage`` and ``value_target`` to a collected ``[env, time]`` batch.

    Once per batch, before the epochs, as CleanRL does; ``state_value`` stays in the
    batch as the old value that the clipped value loss needs (CleanRL's ``b_values``).
    The critic also values every next state, from which GAE bootstraps wherever
    ``terminated`` is not set, truncated last steps included.
    """
    critic(batch)
    critic(batch.get("next"))
    return gae(batch)


def loss_inputs(loss: ClipPPOLoss) -> list:
    """The entries of a batch that ``loss`` reads: all that the buffer keeps of a batch."""
    keys = loss.tensor_keys
    return ["observation", keys.action, keys.sample_log_prob, keys.advantage, keys.value_target, keys.value]


def make_ppo_trainer(cfg) -> Trainer:
    """Assemble PPO for ``cfg`` (a :class:`~pipeline.config.TrainPPOConfig`).

    Resumes the run in ``cfg.run_dir`` if it has a checkpoint (:func:`~pipeline.runs.resume`).
    """
    # ---- seeding: the same seed gives the same networks, goals, actions and minibatches
    seed_process(cfg.seed, cfg.num_threads)
    run_dir, device = Path(cfg.run_dir), resolve_device(cfg.device)

    # ---- env, and the reward PPO learns from, computed once per collected batch
    env = make_ppo_env(cfg, learner_envs(cfg), cfg.seed)
    reward, return_scaling = make_ppo_reward(cfg, env)
    observation_dim = env.observation_spec["observation"].shape[-1]

    # ---- models: separate 64-64 tanh actor and critic behind one observation normaliser
    obs_norm = RunningNorm(observation_dim, clip=cfg.env.clip) if cfg.env.normalize_observations else None
    actor = make_actor(
        observation_dim, env.action_spec_unbatched, cfg.model.hidden_sizes, cfg.model.activation,
        cfg.model.distribution, cfg.model.init_log_std, obs_norm,
    )
    critic = make_critic(observation_dim, cfg.model.hidden_sizes, cfg.model.activation, obs_norm)
    actor, critic = actor.to(device), critic.to(device)

    # ---- collector: 2048 frames per batch, sampled actions. Local: it steps ``actor`` itself (one
    # process), so the collector needs no weight update; envs, the batch and the reward transform
    # stay on the CPU, only the policy's inputs and actions cross to the device. Ray: workers step
    # CPU copies of ``actor``, sent its weights after every batch (pipeline/rl/collection.py);
    # the reward still runs here, on each gathered batch.
    collector = make_collector(cfg, env, actor, functools.partial(make_ppo_env, cfg), postproc=reward, device=device)

    # ---- buffer: one batch, minibatches drawn without replacement (a fresh order every epoch);
    # a plain ReplayBuffer of TensorDicts: no priorities, so no "index" entry written per sample (~40 us less)
    minibatch_size = cfg.collector.frames_per_batch // cfg.optim.num_minibatches
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(cfg.collector.frames_per_batch, device=device),
        sampler=SamplerWithoutReplacement(),
        batch_size=minibatch_size,
    )

    # ---- loss: clipped surrogate + clipped value loss; GAE bootstraps on truncation
    loss = make_ppo_loss(  # LeanClipPPOLoss: ClipPPOLoss's losses, computed on tensors (pipeline/rl/ppo_loss.py)
        actor,
        critic,
        cfg.model.distribution,
        clip_epsilon=cfg.loss.clip_epsilon,
        clip_value=cfg.loss.clip_value,
        entropy_bonus=cfg.loss.entropy_coef > 0,  # CleanRL's 0 needs no entropy per minibatch (~2% of a run)
        entropy_coeff=cfg.loss.entropy_coef,
        critic_coeff=cfg.loss.value_coef / 2,  # CleanRL's value loss is 0.5 * squared error
        normalize_advantage=cfg.loss.normalize_advantage,
    )
    gae = GAE(gamma=cfg.loss.gamma, lmbda=cfg.loss.lmbda, value_network=None)  # reads estimate_advantages' values

    # ---- optimiser: one Adam over actor and critic (fused: one kernel for all the small
    # tensors, ~0.3 ms less per step on CPU), learning rate annealed linearly to 0
    optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr, eps=cfg.optim.adam_eps, fused=True)
    num_batches = math.ceil(cfg.collector.total_frames / cfg.collector.frames_per_batch)

    # ---- logger: train/*, eval/*, time/* against frames, in run_dir/logs
    logger = make_logger(cfg.logger.backend, run_dir, cfg.logger.video_format)

    # ---- trainer: per batch, GAE once -> num_epochs x num_minibatches clipped-gradient steps
    trainer = Trainer(
        collector=collector,
        total_frames=cfg.collector.total_frames,
        frame_skip=1,
        optim_steps_per_batch=cfg.optim.num_minibatches,
        num_epochs=cfg.optim.num_epochs,
        loss_module=loss,
        optimizer=optimizer,
        optimization_stepper=DefaultOptimizationStepper(),
        clip_grad_norm=True,
        clip_norm=cfg.optim.max_grad_norm,
        logger=logger,
        log_interval=0,  # every metric at every batch
        progress_bar=cfg.progress,
        checkpoint=Checkpoint(),
        checkpoint_rotation=CheckpointRotation(run_dir / "checkpoints", keep_last=cfg.checkpoint.keep_last),
        save_trainer_interval=cfg.checkpoint.every_frames,
        auto_log_optim_steps=False,  # OptimizationStats logs them under train/
    )
    # batch_process: to the device, advantages, then the buffer copies the entries the loss reads
    if device.type != "cpu":
        trainer.register_op("batch_process", lambda batch: batch.to(device, non_blocking=True))
    trainer.register_op("batch_process", functools.partial(estimate_advantages, critic=critic, gae=gae))
    ReplayBufferHook(buffer, keys=loss_inputs(loss)).register(trainer)
    if obs_norm is not None:
        ObservationStatsHook(obs_norm).register(trainer)
    if return_scaling is not None:
        trainer.register_module("return_scaling", return_scaling)  # its running return statistics
    task_names = cfg.env.run_tasks if len(cfg.env.run_tasks) > 1 else None
    shaped_key = SHAPED_REWARD_KEY if cfg.reward.kind != "env" else None
    EpisodeStats(task_names=task_names, shaped_key=shaped_key).register(trainer)
    OptimizationStats().register(trainer)
    if cfg.optim.anneal_lr:
        schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda batch: 1 - batch / num_batches)
        LRSchedulerHook(schedule).register(trainer)  # stepped once per batch, as CleanRL
    if cfg.eval.every_frames:
        eval_env = make_ppo_env(cfg, cfg.eval.num_episodes, cfg.seed + EVAL_SEED_OFFSET)
        video_env = None
        if cfg.eval.video:
            video_env = make_ppo_env(cfg, 1, cfg.seed + EVAL_SEED_OFFSET, logger=logger)
        Evaluation(
            eval_env, actor, every_frames=cfg.eval.every_frames, max_episode_steps=cfg.env.max_episode_steps,
            video_env=video_env, video_steps=cfg.eval.video_steps, task_names=task_names,
        ).register(trainer)
    register_weight_pushes(trainer, actor)  # ray: after ObservationStatsHook, so each batch sees the updated statistics
    resume(trainer)
    return trainer


def train_ppo(cfg) -> Trainer:
    """Train PPO from ``cfg`` in ``cfg.run_dir``, resuming the run there (:func:`~pipeline.runs.train_in_run_dir`)."""
    return train_in_run_dir(cfg, make_ppo_trainer)


def preflight(cfg) -> None:
    """What reads disk, once per job before it starts: the saved planner, the memory estimate, the run dir."""
    check_saved_planner(cfg.reward.planner)
    demos = {"reward.planner.num_demos": cfg.reward.planner.num_demos} if cfg.reward.kind == "subgoal" else {}
    check_training_run(cfg, memory_bytes(cfg), **demos)
