"""SAC on a Meta-World task, from TorchRL parts on TorchRL's Trainer (report 003's learner).

The algorithm and its defaults are PEBBLE's / HS22's SAC (configs/train_sac.yaml): Adam
at 3e-4 for actor, critics and temperature, minibatches of 512 from a replay buffer,
Polyak target critics (tau 0.005), discount 0.99, uniformly random actions for the first
``collector.init_random_frames`` frames. The file follows TorchRL's sota ``sac`` order:
env, models, collector, buffer, loss, optimiser, logger, then the Trainer and its hooks.
Where it departs from PEBBLE, and why:

- The networks are 256-256 ReLU MLPs by default (PEBBLE: 3x256, HS22: 2x1024), sized
  for CPU budgets; ``model.hidden_sizes`` sets them.
- ``env.num_envs`` copies of the task are stepped as one batch and each batch of
  ``collector.frames_per_batch`` frames is followed by ``utd_ratio * frames_per_batch``
  updates (PEBBLE: one env, one update per step, the same ratio).
- Meta-World ends episodes only by truncation (500 steps); the TD target zeroes the
  bootstrap only on ``terminated``, never set, so every step bootstraps from the next
  state's value, the last step of an episode included.
- One Adam over actor, critics and ``log_alpha``, stepped on the summed losses: the loss
  (:class:`~pipeline.rl.sac_loss.LeanSACLoss`, SACLoss's math on plain tensors) detaches what each loss must not move (critics in the actor loss, the policy in the
  temperature loss), so this is the same update as three optimisers at one learning rate
  (``optim.alpha_lr`` gives ``log_alpha`` a parameter group of its own step size).

The reward is the env's (``reward.kind: env``) or a learned one (``preference``:
:class:`~transforms.PreferenceReward` over a saved :class:`~pipeline.rewards.RewardEnsemble`),
which the online feedback hook (:mod:`pipeline.rl.feedback`) can update from a teacher's
labels during training, relabelling the replay buffer after each update. The learned
reward is the Collector's ``postproc``: SAC's actor never reads the reward, so r̂ is
computed once per collected batch (one forward of the ensemble on every frame of it)
instead of once per env step, which costs ~8-17 % of collection time
(benchmarks/sac_speed.py). The env's own reward travels as ``env_reward``: logged
returns and success are always the task's.

The run directory holds ``config.yaml``, ``logs/`` and ``checkpoints/``; a checkpoint
holds the networks, target critics, optimiser, temperature, replay buffer and, with
feedback, the reward model and every label so far. Running the same config resumes.
"""
from __future__ import annotations

import functools
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.checkpoint import Checkpoint, CheckpointRotation
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import TransformedEnv
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SoftUpdate
from torchrl.trainers import DefaultOptimizationStepper, Trainer

from pipeline.data.preference_sets import check_preference_data
from pipeline.devices import resolve_device
from pipeline.envs import ACTION_DIM, GRIPPER_ACTION, MUJOCO_STATE_KEY, OBS_DIM, make_batched_env
from pipeline.experts import ScriptedExpert
from pipeline.rl.collection import learner_envs, make_collector, register_weight_pushes
from pipeline.rl.colored_noise import ColoredNoisePolicy
from pipeline.rl.feedback import EpisodeIndex, FeedbackHook
from pipeline.rl.state_entropy import StateEntropyReward
from pipeline.rl.hooks import EpisodeStats, Evaluation, OptimizationStats, ReplayBufferHook, make_logger
from pipeline.rl.models import ACTIVATIONS
from pipeline.rl.n_step import N_STEP_KEYS, NStepTargets
from pipeline.rl.prioritized import ProportionalSampler
from pipeline.rl.ppo import EVAL_SEED_OFFSET, envs_and_batch_bytes
from pipeline.rl.rewards import make_reward_postproc
from pipeline.rl.sac_loss import LeanSACLoss
from pipeline.rewards.model import RewardEnsemble
from pipeline.runs import check_training_run, finished_run, load_run_config, resume, seed_process, seeded_generator, train_in_run_dir
from transforms import PinnedAction

__all__ = ["records_state", "make_sac_env", "make_sac_actor", "make_sac_qvalue", "make_sac_loss", "make_sac_trainer", "train_sac", "preflight", "BUFFER_KEYS", "TRANSITION_BYTES", "memory_bytes", "SafeReplayBuffer", "expert_episodes", "rebuild_finished_run"]

#: what the buffer stores: the loss's inputs, the env's reward, and what segments need
#: (``episode`` and ``step_count``, so a segment never crosses an episode boundary).
BUFFER_KEYS = (
    "observation", "action", "step_count", "episode",
    ("next", "observation"), ("next", "reward"), ("next", "env_reward"), ("next", "done"), ("next", "terminated"),
)
#: bytes of one stored transition: float32 observations (2 x 39), action (4), reward and env reward; int64
#: step_count, episode and the storage's index; bool done and terminated (MuJoCo states of a person's feedback not counted).
TRANSITION_BYTES = 4 * (2 * OBS_DIM + ACTION_DIM + 2) + 8 * 3 + 2
#: what ``loss.n_steps > 1`` adds to each (:data:`~pipeline.rl.n_step.N_STEP_KEYS`): float32 observation, reward, gamma; bool terminated
N_STEP_BYTES = 4 * (OBS_DIM + 2) + 1
#: the expert episodes' envs draw other goals than the training and evaluation envs
EXPERT_SEED_OFFSET = 20_000
#: the expert's Gaussian action noise: report 003's behaviour policies (pipeline.experts)
EXPERT_ACTION_NOISE = 0.1
#: the stream of seeded_generator that draws colored action noise (collector.noise_beta)
_NOISE_STREAM = 1


def memory_bytes(cfg) -> int:
    """What a SAC run holds at once (an estimate, checked before it starts): envs, a batch and a full replay buffer."""
    per_transition = TRANSITION_BYTES + (N_STEP_BYTES if cfg.loss.n_steps > 1 else 0)
    return envs_and_batch_bytes(cfg) + cfg.buffer.capacity * per_transition


class SafeReplayBuffer(TensorDictReplayBuffer):
    """TorchRL's replay buffer, whose ``dumps`` writes no pickle.

    ``dumps`` saves storage, sampler and writer as memmaps and JSON, and the prefetch
    queue as a pickle that ``loads`` unpickles. Without prefetching the queue is empty,
    so it is not written at all and never read back: a checkpoint loads without pickle.
    """

    def _dump_prefetch_state(self, path: Path, prefetch_state: dict) -> None:
        if prefetch_state["queue"]:
            raise ValueError("SafeReplayBuffer cannot save a prefetch queue (it would be a pickle); use prefetch=None")

    def _load_prefetch_state(self, path: Path) -> None:
        return None


def records_state(cfg) -> bool:
    """Whether the run stores ``mujoco_state`` per transition: only a person's feedback needs to render segments."""
    return bool(cfg.feedback.budget) and cfg.feedback.teacher == "human"


def make_sac_env(cfg, num_envs: int, seed: int, *, evaluation: bool = False) -> TransformedEnv:
    """The batched task with the env's reward; actions are in ``[-1, 1]`` already.

    Training envs record MuJoCo states when a person labels (:func:`records_state`); ``env.gripper_effort``
    pins the gripper's action (:class:`~transforms.PinnedAction`), so the policy acts on the hand's motion alone.
    """
    env = make_batched_env(
        cfg.env.task, num_envs, seed, num_workers=cfg.env.num_workers, max_episode_steps=cfg.env.max_episode_steps,
        record_state=records_state(cfg) and not evaluation,
    )
    if cfg.env.gripper_effort is not None:
        env.append_transform(PinnedAction(GRIPPER_ACTION, cfg.env.gripper_effort))
    return env


@torch.no_grad()
def expert_episodes(cfg, num_episodes: int) -> TensorDictBase:
    """``[episode, time]`` episodes of the task's scripted expert, as collected batches are (``buffer.expert_episodes``).

    They are numbered ``-1, -2, ...``, ids no collected episode has (:class:`~pipeline.rl.feedback.EpisodeIndex`).
    """
    env = make_sac_env(cfg, num_episodes, cfg.seed + EXPERT_SEED_OFFSET)
    expert = ScriptedExpert(cfg.env.task, action_noise_std=EXPERT_ACTION_NOISE, seed=cfg.seed)
    episodes = env.rollout(cfg.env.max_episode_steps, expert, break_when_any_done=False)
    env.close()
    episodes.set("episode", -1 - torch.arange(num_episodes).view(-1, 1, 1).expand(*episodes.shape, 1))
    return episodes


def make_sac_actor(observation_dim: int, action_spec, hidden_sizes, activation: str = "relu") -> ProbabilisticActor:
    """A tanh-squashed Gaussian policy with a state-dependent scale (``observation`` -> ``action``).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> actor = make_sac_actor(39, Bounded(-1.0, 1.0, shape=(4,)), [8])
        >>> td = actor(TensorDict(observation=torch.zeros(2, 39), batch_size=[2]))
        >>> td["action"].shape, bool(td["action"].abs().max() <= 1)
        (torch.Size([2, 4]), True)
    """
    action_dim = action_spec.shape[-1]
    net = nn.Sequential(
        MLP(in_features=observation_dim, out_features=2 * action_dim, num_cells=list(hidden_sizes),
            activation_class=ACTIVATIONS[activation]),
        NormalParamExtractor(),  # loc, and scale = biased softplus of the second half (TorchRL's SAC)
    )
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=False,
    )


def make_sac_qvalue(observation_dim: int, action_dim: int, hidden_sizes, activation: str = "relu",
                    layer_norm: bool = False) -> ValueOperator:
    """``Q(s, a)``: ``observation``, ``action`` -> ``state_action_value``; SACLoss makes its copies.

    ``layer_norm`` puts a LayerNorm without parameters after every hidden layer, before its activation
    (as RLPD and BRO: it bounds the critic's features, so a jump in the targets cannot blow them up).
    """
    norm = dict(norm_class=nn.LayerNorm, norm_kwargs=[{"normalized_shape": width, "elementwise_affine": False}
                                                      for width in hidden_sizes]) if layer_norm else {}
    net = MLP(in_features=observation_dim + action_dim, out_features=1, num_cells=list(hidden_sizes),
              activation_class=ACTIVATIONS[activation], **norm)
    return ValueOperator(net, in_keys=["observation", "action"], out_keys=["state_action_value"])


def make_sac_loss(
    actor: ProbabilisticActor,
    qvalue: ValueOperator,
    action_spec,
    gamma: float,
    alpha_init: float,
    target_entropy: float | None = None,
    fixed_alpha: bool = False,
    max_reward: float | None = None,
) -> LeanSACLoss:
    """Clipped double-Q SAC (two critics, target copies) with a TD(0) target that bootstraps unless ``terminated``.

    ``target_entropy=None`` is ``-action_dim``. The squared TD error is summed over the two
    critics and averaged over the minibatch (TorchRL's ``l2``). ``max_reward`` (the task's
    largest reward a step) caps the target critics' ``Q(s', a')`` at ``max_reward / (1 - gamma)``,
    the most any state can return; ``None``: no cap (SACLoss's target).
    """
    loss = LeanSACLoss(
        actor, qvalue, num_qvalue_nets=2, loss_function="l2", alpha_init=alpha_init, fixed_alpha=fixed_alpha,
        target_entropy="auto" if target_entropy is None else target_entropy, action_spec=action_spec,
    )
    loss.make_value_estimator(gamma=gamma)  # TD(0): r + gamma * (1 - terminated) * V(s')
    loss.value_max = None if max_reward is None else max_reward / (1 - gamma)
    return loss


def make_sac_trainer(cfg) -> Trainer:
    """Assemble SAC for ``cfg`` (a :class:`~pipeline.config.TrainSACConfig`); resumes the run in ``cfg.run_dir``."""
    # ---- seeding: the same seed gives the same networks, goals, random frames and minibatches
    seed_process(cfg.seed, cfg.num_threads)
    run_dir, device = Path(cfg.run_dir), resolve_device(cfg.device)

    # ---- env, and the learned reward (if any) that relabels each collected batch
    env = make_sac_env(cfg, learner_envs(cfg), cfg.seed)
    relabel = make_reward_postproc(cfg.reward, env, tasks=cfg.env.run_tasks, seed=cfg.seed)  # its transform also relabels the buffer
    # loss.n_steps > 1: each batch also carries its n-step targets, summed after the learned reward labelled it
    n_step = NStepTargets(cfg.loss.gamma, cfg.loss.n_steps, relabel) if cfg.loss.n_steps > 1 else None
    postproc = n_step or relabel
    observation_dim = env.observation_spec["observation"].shape[-1]
    action_spec = env.action_spec_unbatched

    # ---- models: tanh-Gaussian actor, two Q networks (SACLoss clones the second and the targets)
    actor = make_sac_actor(observation_dim, action_spec, cfg.model.hidden_sizes, cfg.model.activation)
    qvalue = make_sac_qvalue(observation_dim, action_spec.shape[-1], cfg.model.hidden_sizes, cfg.model.activation,
                             cfg.model.critic_layer_norm)
    actor, qvalue = actor.to(device), qvalue.to(device)

    # ---- collector: uniformly random actions for the first init_random_frames, then the sampled policy;
    # the learned reward labels each batch with the model's current weights. Envs, batches, the buffer and the
    # learned reward stay on the CPU; the policy's inputs and actions, and each sampled minibatch, cross to the device.
    # Ray: workers step CPU copies of the actor (pipeline/rl/collection.py); the reward still labels batches here
    # collector.noise_beta > 0: the policy's noise correlated over each episode (pipeline/rl/colored_noise.py)
    policy = actor if not cfg.collector.noise_beta else ColoredNoisePolicy(
        actor, cfg.collector.noise_beta, cfg.env.num_envs, action_spec.shape[-1], cfg.env.max_episode_steps,
        seeded_generator(cfg.seed, _NOISE_STREAM))
    collector = make_collector(
        cfg, env, policy, functools.partial(make_sac_env, cfg), postproc=postproc,
        device=device, init_random_frames=cfg.collector.init_random_frames,
    )

    # ---- buffer: memory-mapped, uniform sampling; saved with the checkpoint (TorchRL's dumps). buffer.expert_fraction:
    # the expert episodes apart, that share of every minibatch (rebuilt at every start: they are the seed's)
    expert_rows = round((cfg.buffer.expert_fraction or 0.0) * cfg.buffer.batch_size)
    # buffer.priority_alpha: prioritized by the loss's td_error, written back after every update (ReplayBufferHook)
    sampler = None if cfg.buffer.priority_alpha is None else ProportionalSampler(
        cfg.buffer.capacity, alpha=cfg.buffer.priority_alpha, beta=cfg.buffer.priority_beta)
    buffer = SafeReplayBuffer(storage=LazyMemmapStorage(cfg.buffer.capacity), batch_size=cfg.buffer.batch_size - expert_rows,
                              **({} if sampler is None else {"sampler": sampler}))
    expert_buffer = SafeReplayBuffer(storage=LazyTensorStorage(cfg.buffer.expert_episodes * cfg.env.max_episode_steps),
                                     batch_size=expert_rows) if expert_rows else None

    # ---- loss: clipped double-Q SAC with a learned temperature; the TD(0) target bootstraps
    # unless ``terminated`` (Meta-World only truncates)
    loss = make_sac_loss(actor, qvalue, action_spec, cfg.loss.gamma, cfg.loss.alpha_init, cfg.loss.target_entropy,
                         max_reward=cfg.loss.max_reward).to(device)
    target_updater = SoftUpdate(loss, tau=cfg.optim.tau)

    # ---- optimiser: one Adam over actor, critics and log_alpha (see the module docstring); fused,
    # as PPO's: one kernel for all the tensors (saves ~2 ms per update on CPU, measured with cProfile)
    # optim.alpha_lr gives log_alpha its own step size (a second parameter group)
    alpha_lr = cfg.optim.alpha_lr
    groups = [{"params": [p for p in loss.parameters() if p is not loss.log_alpha]}, {"params": [loss.log_alpha], "lr": alpha_lr}] \
        if alpha_lr is not None else loss.parameters()
    optimizer = torch.optim.Adam(groups, lr=cfg.optim.lr, fused=True)

    # ---- logger: the same metric names as PPO (train/*, eval/*, time/*), so `rewardpipe plot` reads both
    logger = make_logger(cfg.logger.backend, run_dir, cfg.logger.video_format)

    # ---- trainer: per batch, utd_ratio * frames_per_batch updates, each followed by a Polyak step
    trainer = Trainer(
        collector=collector,
        total_frames=cfg.collector.total_frames,
        frame_skip=1,
        optim_steps_per_batch=cfg.optim_steps_per_batch,
        loss_module=loss,
        optimizer=optimizer,
        optimization_stepper=DefaultOptimizationStepper(),
        replay_buffer=buffer,  # checkpointed with the run
        target_net_updater=target_updater,
        clip_grad_norm=cfg.optim.max_grad_norm is not None,
        clip_norm=cfg.optim.max_grad_norm,
        logger=logger,
        log_interval=0,
        progress_bar=cfg.progress,
        checkpoint=Checkpoint(),
        checkpoint_rotation=CheckpointRotation(run_dir / "checkpoints", keep_last=cfg.checkpoint.keep_last),
        save_trainer_interval=cfg.checkpoint.every_frames,
        auto_log_optim_steps=False,
    )
    # batch_process: number the episodes, then store the batch; every step samples a minibatch
    EpisodeIndex(cfg.env.num_envs).register(trainer)
    keys = [key for key in BUFFER_KEYS if cfg.reward.kind != "env" or key != ("next", "env_reward")]  # env: no copy
    keys += [MUJOCO_STATE_KEY] if records_state(cfg) else []  # what a person's clips are rendered from
    keys += list(N_STEP_KEYS) if cfg.loss.n_steps > 1 else []
    store = ReplayBufferHook(buffer, keys=keys, device=device, fixed_buffer=expert_buffer)
    store.register(trainer)
    trainer.register_op("post_optim", target_updater.step)  # after every update, as PEBBLE
    if cfg.feedback.unsupervised_frames:  # PEBBLE's state-entropy phase after the random frames
        until = cfg.collector.init_random_frames + cfg.feedback.unsupervised_frames
        StateEntropyReward(buffer, until, k=cfg.feedback.entropy_k).register(trainer)
    if cfg.feedback.budget:
        FeedbackHook.from_config(cfg, buffer, relabel.transform, n_step=n_step, expert_buffer=expert_buffer).register(trainer)
    EpisodeStats().register(trainer)
    OptimizationStats().register(trainer)
    if cfg.eval.every_frames:
        eval_env = make_sac_env(cfg, cfg.eval.num_episodes, cfg.seed + EVAL_SEED_OFFSET, evaluation=True)
        Evaluation(eval_env, actor, every_frames=cfg.eval.every_frames, max_episode_steps=cfg.env.max_episode_steps).register(trainer)
    register_weight_pushes(trainer, actor)
    resume(trainer)
    # the expert episodes, labelled by the (restored) reward: apart at every start, or once in a fresh run's ring
    # (whole episodes: the learned reward's own transform, not the Collector's BatchRelabel, which keeps batch state)
    if cfg.buffer.expert_episodes and (expert_buffer is not None or not len(buffer)):
        episodes = expert_episodes(cfg, cfg.buffer.expert_episodes)
        episodes = episodes if relabel is None else relabel.transform(episodes)
        store.extend(episodes if n_step is None else n_step.add_targets(episodes), expert_buffer)
    return trainer


def rebuild_finished_run(run_dir: Path):
    """A finished run's config and Trainer as its last checkpoint left them (collector shut down), for scripts that read it.

    A rebuilt Trainer resumes, which drops the log rows after the checkpoint it loads: nothing on a finished run, the
    newest rows of a running one, so an unfinished run is a one-line ``ValueError``.
    """
    if not finished_run(run_dir):
        raise ValueError(f"{run_dir} is no finished run (a config.yaml and a checkpoint at collector.total_frames)")
    cfg = load_run_config(run_dir)
    cfg.progress = False
    trainer = make_sac_trainer(cfg)
    trainer.collector.shutdown()
    return cfg, trainer


def train_sac(cfg) -> Trainer:
    """Train SAC from ``cfg`` in ``cfg.run_dir``, resuming the run there (:func:`~pipeline.runs.train_in_run_dir`)."""
    return train_in_run_dir(cfg, make_sac_trainer)


def preflight(cfg) -> None:
    """What reads disk, once per job before it starts: the saved reward model, the memory estimate, the run dir."""
    path = cfg.reward.preference.path
    if cfg.reward.kind == "preference" and path:
        arch = RewardEnsemble.from_checkpoint(path).architecture
        if (arch.obs_dim, arch.action_dim) != (OBS_DIM, ACTION_DIM):
            raise ValueError(f"reward model {path} takes observation {arch.obs_dim} + action {arch.action_dim} = "
                             f"{arch.input_dim} inputs, {cfg.env.task} gives observation {OBS_DIM} + action "
                             f"{ACTION_DIM} = {OBS_DIM + ACTION_DIM}")
    if cfg.feedback.budget and cfg.feedback.prior_set:
        check_preference_data(cfg.feedback.prior_set, ("valid_prior",), (cfg.env.task,), cfg.feedback.segment_length)
    check_training_run(cfg, memory_bytes(cfg), **{"buffer.capacity": cfg.buffer.capacity})
