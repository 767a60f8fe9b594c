"""A plain single-file PyTorch SAC on a Meta-World task: the baseline that rewardpipe's SAC is compared with.

CleanRL's ``sac_continuous_action`` written here as one loop (no TorchRL): two Q networks
and their Polyak targets, a tanh-squashed Gaussian actor, a learned temperature, a tensor
replay buffer. Its hyperparameters are those of ``configs/train_sac.yaml`` (the defaults
below say so key by key), and it steps the same gymnasium envs (``pipeline.envs.make_gym_env``:
Meta-World, a random goal variation per reset, truncation at 500 steps), so a difference
in learning comes from the learner. Truncation is not termination: every TD target bootstraps.

It logs as ``rewardpipe train`` does (``run_dir/config.yaml`` and
``logs/scalars/{train,eval}/<metric>.csv`` with ``frames,value`` rows), so ``rewardpipe plot``
compares the two:

    python benchmarks/plain_sac.py --task door-close-v3 --total-frames 30000 --seed 1 --run-dir runs/plain-sac/door-close-v3/seed1

Every ``--checkpoint-every`` frames it saves ``run_dir/checkpoint.pt`` (networks, optimisers, temperature, replay
buffer, counters, torch's RNG; written atomically, read back with ``weights_only=True``), and the same command resumes
from it (``--total-frames`` may grow): envs restart with new episodes, as rewardpipe's do, and log rows after the
checkpoint are dropped. The last line is one JSON object: the run's final training and evaluation success, and frames/s.
"""
from __future__ import annotations

import argparse
import io
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import yaml
from torch import nn

from pipeline.envs import GRIPPER_ACTION, MAX_EPISODE_STEPS, make_gym_env
from pipeline.experts import expert_policy_class
from pipeline.io import write_bytes_atomic
from pipeline.rl.colored_noise import powerlaw_noise
from pipeline.rl.prioritized import ProportionalSampler

EVAL_SEED_OFFSET = 10_000  # as rewardpipe's: evaluation envs draw other goals than the training envs
EXPERT_SEED_OFFSET, EXPERT_ACTION_NOISE = 20_000, 0.1  # rewardpipe's buffer.expert_episodes: other goals, report 003's noise
CHECKPOINT = "checkpoint.pt"
RESUMABLE = ("total_frames", "name")  # may differ between a run and its resumption (runs before 2026-12-24 logged name: null)


def mlp(sizes: list[int], layer_norm: bool = False) -> nn.Sequential:
    """Linear layers with ReLUs between; ``layer_norm``: a parameter-free LayerNorm before each ReLU."""
    layers = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(fan_in, fan_out), *([nn.LayerNorm(fan_out, elementwise_affine=False)] if layer_norm else []),
                   nn.ReLU()]
    return nn.Sequential(*layers[:-2 if layer_norm else -1])


class Actor(nn.Module):
    """A tanh-squashed Gaussian; the scale is a biased softplus of the net's second half, as TorchRL's SAC actor."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int]):
        super().__init__()
        self.net = mlp([obs_dim, *hidden, 2 * act_dim])
        self.scale_bias = float(np.log(np.expm1(1.0)))  # softplus(0 + bias) = 1

    def forward(self, obs: torch.Tensor, deterministic: bool = False, noise: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """``noise``: the standard normal draws of the sample (``--noise-beta``'s colored sequences); default: white."""
        loc, raw_scale = self.net(obs).chunk(2, -1)
        if deterministic:
            return torch.tanh(loc), torch.zeros(obs.shape[0], 1)
        scale = nn.functional.softplus(raw_scale + self.scale_bias).clamp_min(1e-4)
        u = loc + scale * (torch.randn_like(loc) if noise is None else noise)
        action = torch.tanh(u)
        normal_log_prob = (-0.5 * ((u - loc) / scale) ** 2 - scale.log() - 0.5 * np.log(2 * np.pi)).sum(-1, keepdim=True)
        # log |d tanh(u) / du| = 2 (log 2 - u - softplus(-2u)): stable where 1 - tanh^2 underflows
        log_det = (2 * (np.log(2.0) - u - nn.functional.softplus(-2 * u))).sum(-1, keepdim=True)
        return action, normal_log_prob - log_det


class PlainSAC:
    """The networks, their three Adam optimisers and CleanRL's update, on plain tensors."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], lr: float, alpha_init: float, gamma: float, tau: float,
                 alpha_loss: str = "cleanrl", update_order: str = "sequential", critic_layer_norm: bool = False,
                 alpha_lr: float | None = None, max_reward: float | None = None):
        self.actor = Actor(obs_dim, act_dim, hidden)
        self.q1, self.q2, self.q1_target, self.q2_target = (
            mlp([obs_dim + act_dim, *hidden, 1], critic_layer_norm) for _ in range(4))
        self.q1_target.load_state_dict(self.q1.state_dict())
        self.q2_target.load_state_dict(self.q2.state_dict())
        self.log_alpha = torch.tensor([np.log(alpha_init)], dtype=torch.float32, requires_grad=True)
        self.target_entropy, self.gamma, self.tau, self.alpha_loss = -float(act_dim), gamma, tau, alpha_loss
        self.update_order = update_order
        self.value_max = None if max_reward is None else max_reward / (1 - gamma)  # rewardpipe's loss.max_reward cap
        self.q_optim = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=lr)
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=lr)
        self.alpha_optim = torch.optim.Adam([self.log_alpha], lr=lr if alpha_lr is None else alpha_lr)

    def modules(self) -> dict:
        """What a checkpoint holds of the learner: networks, targets, temperature and optimisers."""
        return {"actor": self.actor, "q1": self.q1, "q2": self.q2, "q1_target": self.q1_target, "q2_target": self.q2_target,
                "q_optim": self.q_optim, "actor_optim": self.actor_optim, "alpha_optim": self.alpha_optim}

    def state_dict(self) -> dict:
        return {"log_alpha": self.log_alpha.detach().clone(), **{name: part.state_dict() for name, part in self.modules().items()}}

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        for name, part in self.modules().items():
            part.load_state_dict(state[name])

    def update(self, o: torch.Tensor, a: torch.Tensor, r: torch.Tensor, o2: torch.Tensor, discount: torch.Tensor,
               weight: torch.Tensor | None = None) -> torch.Tensor:
        """One update on a minibatch of transitions (Meta-World never terminates: every target bootstraps), each
        bootstrapping from ``o2`` with its ``discount`` (gamma, or gamma^k after a k-step reward sum); ``weight``: each
        row's importance weight on its squared TD errors (``--priority-alpha``). Returns each row's larger |TD error|."""
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2 = self.actor(o2)
            oa2 = torch.cat([o2, a2], -1)
            next_q = torch.min(self.q1_target(oa2), self.q2_target(oa2))
            next_q = next_q if self.value_max is None else next_q.clamp(max=self.value_max)
            target = r + discount * (next_q - alpha * logp2)
        oa = torch.cat([o, a], -1)
        errors = torch.stack([self.q1(oa) - target, self.q2(oa) - target]).squeeze(-1)  # [2, B]
        q_loss = (errors.pow(2) if weight is None else errors.pow(2) * weight).mean(-1).sum()
        if self.update_order == "joint":  # rewardpipe's: the actor moves against the critics as they were before this update
            actor_params = list(self.actor.parameters())
            pi, logp = self.actor(o)
            opi = torch.cat([o, pi], -1)
            actor_grads = torch.autograd.grad((alpha * logp - torch.min(self.q1(opi), self.q2(opi))).mean(), actor_params)
        self.q_optim.zero_grad()
        q_loss.backward()
        self.q_optim.step()
        if self.update_order == "joint":
            for param, grad in zip(actor_params, actor_grads):
                param.grad = grad
        else:  # CleanRL's: the actor moves against the critics just updated
            pi, logp = self.actor(o)
            opi = torch.cat([o, pi], -1)
            self.actor_optim.zero_grad()
            (alpha * logp - torch.min(self.q1(opi), self.q2(opi))).mean().backward()
        self.actor_optim.step()
        # CleanRL's -alpha (log pi + H), or TorchRL's -log(alpha) (log pi + H): a gradient 1/alpha times larger
        scale = self.log_alpha.exp() if self.alpha_loss == "cleanrl" else self.log_alpha
        alpha_loss = (-scale * (logp.detach() + self.target_entropy)).mean()
        self.alpha_optim.zero_grad()
        alpha_loss.backward()
        self.alpha_optim.step()
        with torch.no_grad():
            for net, target_net in ((self.q1, self.q1_target), (self.q2, self.q2_target)):
                for p, tp in zip(net.parameters(), target_net.parameters()):
                    tp.lerp_(p, self.tau)
        return errors.detach().abs().max(0).values


class NStepWindow:
    """One env's transitions whose n-step target is still open (rewardpipe's ``loss.n_steps``, TorchRL's MultiStep).

    Each transition leaves with its discounted reward sum over up to ``n`` steps, the observation it bootstraps from
    and ``gamma^k``: after ``n`` steps, or earlier when its episode or the batch ends (:meth:`close`). With ``n = 1``
    every transition leaves at once, as ``(obs, action, reward, next_obs, gamma)``.
    """

    def __init__(self, n: int, gamma: float):
        self.n, self.gamma, self.open = n, gamma, []

    def push(self, obs, action, reward: float, next_obs) -> list[tuple]:
        self.open.append((obs, action, reward))
        return self.close(next_obs, keep=self.n - 1)

    def close(self, next_obs, keep: int = 0) -> list[tuple]:
        """The open transitions but the newest ``keep``, bootstrapping from ``next_obs``."""
        closed = []
        while len(self.open) > keep:
            rewards = [reward for _, _, reward in self.open]
            obs, action, _ = self.open.pop(0)
            closed.append((obs, action, sum(self.gamma**j * r for j, r in enumerate(rewards)), next_obs,
                           self.gamma ** len(rewards)))
        return closed


class StateEntropyBonus:
    """PEBBLE's unsupervised reward: each state's distance to its k-th nearest stored state, over its running std.

    The running statistics are gymnasium's ``RunningMeanStd`` (a prior of count 1e-4, variance 1), as rewardpipe's.
    """

    def __init__(self, k: int):
        self.k, self.count, self.mean, self.var = k, 1e-4, 0.0, 1.0

    @torch.no_grad()
    def __call__(self, obs: torch.Tensor, stored: torch.Tensor) -> torch.Tensor:
        distances = torch.cdist(obs, stored)  # the state itself is its nearest neighbour, as PEBBLE's
        bonus = distances.topk(min(self.k + 1, stored.shape[0]), dim=1, largest=False).values[:, -1:]
        values = bonus.double()
        batch_mean, batch_var, batch_count = values.mean().item(), values.var(correction=0).item(), values.numel()
        delta, total = batch_mean - self.mean, self.count + batch_count
        self.var = (self.var * self.count + batch_var * batch_count + delta**2 * self.count * batch_count / total) / total
        self.mean, self.count = self.mean + delta * batch_count / total, total
        return bonus / (self.var + 1e-8) ** 0.5


class PinnedGripper(gym.ActionWrapper):
    """The gripper's effort held at ``effort`` (rewardpipe's ``env.gripper_effort``): the policy moves the hand alone."""

    def __init__(self, env: gym.Env, effort: float):
        super().__init__(env)
        self.effort = effort
        free = [entry for entry in range(env.action_space.shape[0]) if entry != GRIPPER_ACTION]
        self.action_space = gym.spaces.Box(env.action_space.low[free], env.action_space.high[free], dtype=env.action_space.dtype)

    def action(self, action: np.ndarray) -> np.ndarray:
        return np.insert(action, GRIPPER_ACTION, self.effort).astype(self.env.action_space.dtype)


def make_env(task: str, seed: int, gripper_effort: float | None) -> gym.Env:
    """The task's gymnasium env, as rewardpipe's, with the gripper pinned when ``gripper_effort`` is set."""
    env = make_gym_env(task, seed)
    return env if gripper_effort is None else PinnedGripper(env, gripper_effort)


def expert_episode(task: str, seed: int, rng: np.random.Generator) -> list[tuple]:
    """One episode of the task's scripted expert with Gaussian action noise: ``(obs, action, reward, next_obs)`` steps."""
    env, expert = make_gym_env(task, seed), expert_policy_class(task)()
    obs, _ = env.reset(seed=seed)
    steps, done = [], False
    while not done:
        action = np.clip(expert.get_action(obs) + rng.normal(0.0, EXPERT_ACTION_NOISE, size=env.action_space.shape), -1, 1)
        next_obs, reward, terminated, truncated, _ = env.step(action.astype(np.float32))
        steps.append((obs, action, float(reward), next_obs))
        obs, done = next_obs, terminated or truncated
    env.close()
    return steps


def evaluate(actor: Actor, envs: list) -> tuple[float, float]:
    """One deterministic episode per env, each on the next goal variation its seed draws: (success rate, mean return)."""
    successes, returns = [], []
    for env in envs:
        obs, _ = env.reset()
        done, episode_return, success = False, 0.0, 0.0
        while not done:
            with torch.no_grad():
                action, _ = actor(torch.as_tensor(obs, dtype=torch.float32)[None], deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action[0].numpy())
            episode_return += reward
            success = max(success, float(info["success"]))
            done = terminated or truncated
        successes.append(success)
        returns.append(episode_return)
    return float(np.mean(successes)), float(np.mean(returns))


class ScalarLog:
    """``frames,value`` rows under ``run_dir/logs/scalars``, the layout of rewardpipe's CSV logger."""

    def __init__(self, run_dir: Path):
        self.root = run_dir / "logs" / "scalars"

    def __call__(self, name: str, frames: int, value: float) -> None:
        path = self.root / f"{name}.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("a") as file:
            file.write(f"{frames},{value}\n")

    def drop_after(self, frames: int) -> None:
        """Remove the rows logged after ``frames`` (by a run killed after its last checkpoint)."""
        for path in self.root.rglob("*.csv"):
            rows = path.read_text().splitlines(keepends=True)
            write_bytes_atomic(path, "".join(row for row in rows if int(row.split(",", 1)[0]) <= frames).encode())


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # ---- every hyperparameter, with configs/train_sac.yaml's key
    parser.add_argument("--task", default="door-close-v3")                            # env.task
    parser.add_argument("--seed", type=int, default=1)                                # seed
    parser.add_argument("--num-envs", type=int, default=4)                            # env.num_envs
    parser.add_argument("--gripper-effort", type=float)                               # env.gripper_effort (default: free)
    parser.add_argument("--frames-per-batch", type=int, default=200)                  # collector.frames_per_batch
    parser.add_argument("--total-frames", type=int, default=30_000)                   # collector.total_frames
    parser.add_argument("--init-random-frames", type=int, default=2000)               # collector.init_random_frames
    parser.add_argument("--noise-beta", type=float, default=0.0)                      # collector.noise_beta
    parser.add_argument("--buffer-size", type=int, default=100_000)                   # buffer.capacity
    parser.add_argument("--batch-size", type=int, default=256)                        # buffer.batch_size
    parser.add_argument("--expert-episodes", type=int, default=0)                     # buffer.expert_episodes
    parser.add_argument("--expert-fraction", type=float)                              # buffer.expert_fraction
    parser.add_argument("--priority-alpha", type=float)                               # buffer.priority_alpha (default: uniform)
    parser.add_argument("--priority-beta", type=float, default=0.4)                   # buffer.priority_beta
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])          # model.hidden_sizes
    parser.add_argument("--critic-layer-norm", action="store_true")                  # model.critic_layer_norm
    parser.add_argument("--gamma", type=float, default=0.99)                          # loss.gamma
    parser.add_argument("--alpha-init", type=float, default=0.1)                      # loss.alpha_init
    parser.add_argument("--max-reward", type=float)                                  # loss.max_reward (default: no cap)
    parser.add_argument("--n-steps", type=int, default=1)                             # loss.n_steps
    parser.add_argument("--lr", type=float, default=3e-4)                             # optim.lr
    parser.add_argument("--alpha-lr", type=float)                                    # optim.alpha_lr (default: --lr)
    parser.add_argument("--tau", type=float, default=0.005)                           # optim.tau
    parser.add_argument("--utd-ratio", type=float, default=0.5)                       # optim.utd_ratio
    parser.add_argument("--alpha-loss", choices=("cleanrl", "log_alpha"), default="cleanrl")  # (TorchRL: log_alpha)
    parser.add_argument("--update-order", choices=("sequential", "joint"), default="sequential")  # (rewardpipe: joint)
    parser.add_argument("--unsupervised-frames", type=int, default=0)                 # feedback.unsupervised_frames
    parser.add_argument("--entropy-k", type=int, default=5)                           # feedback.entropy_k
    parser.add_argument("--eval-every", type=int, default=2500)                       # eval.every_frames
    parser.add_argument("--eval-episodes", type=int, default=4)                       # eval.num_episodes
    parser.add_argument("--checkpoint-every", type=int, default=10_000)               # checkpoint.every_frames
    parser.add_argument("--run-dir", type=Path, required=True)
    parser.add_argument("--name", help="the run's name in its config.yaml (rewardpipe plot's group); default: from the options")
    return parser


def run_config(args: argparse.Namespace) -> dict:
    """The run's ``config.yaml``: every option, and ``name`` (``--name``, or one made from the options that differ
    from the defaults) and ``env.task`` where ``rewardpipe plot`` reads them."""
    name = args.name or "plain-sac" + ("" if args.alpha_loss == "cleanrl" else "-log-alpha") \
        + ("-ln" if args.critic_layer_norm else "") + ("-unsup" if args.unsupervised_frames else "") \
        + ("" if args.max_reward is None else "-vmax") + ("" if args.n_steps == 1 else f"-n{args.n_steps}") \
        + (f"-expert{args.expert_episodes}" if args.expert_episodes else "") \
        + (f"-frac{args.expert_fraction}" if args.expert_fraction else "") \
        + (f"-beta{args.noise_beta}" if args.noise_beta else "") \
        + (f"-per{args.priority_alpha}" if args.priority_alpha else "") \
        + ("" if args.gripper_effort is None else f"-grip{args.gripper_effort:g}")
    options = {key: (str(value) if isinstance(value, Path) else value) for key, value in vars(args).items()}
    return options | {"name": name, "env": {"task": args.task}}


def train(args: argparse.Namespace) -> dict:
    """Run the loop with ``args`` (:func:`parser`'s); returns the last training and evaluation success and frames/s."""
    if args.num_envs < 1 or args.frames_per_batch % args.num_envs:
        raise ValueError(f"--frames-per-batch {args.frames_per_batch} must be a multiple of --num-envs {args.num_envs}")
    if args.unsupervised_frames < 0 or args.entropy_k < 1:
        raise ValueError(f"--unsupervised-frames must be >= 0 and --entropy-k >= 1, got {args.unsupervised_frames} "
                         f"and {args.entropy_k}")
    in_ring = 0 if args.expert_fraction is not None else args.expert_episodes * MAX_EPISODE_STEPS  # apart: not in the ring
    if args.expert_episodes < 0 or in_ring + args.frames_per_batch > args.buffer_size:
        raise ValueError(f"--expert-episodes must be >= 0 and fit the --buffer-size {args.buffer_size} with one batch, "
                         f"got {args.expert_episodes}")
    if args.expert_fraction is not None and not (args.expert_episodes and 0 < round(args.expert_fraction * args.batch_size)
                                                 < args.batch_size):
        raise ValueError(f"--expert-fraction {args.expert_fraction} needs --expert-episodes > 0 and a share of "
                         f"--batch-size {args.batch_size} of at least one row and not all of it")
    if args.priority_alpha is not None and not (0.0 < args.priority_alpha <= 1.0 and 0.0 <= args.priority_beta <= 1.0
                                                 and args.expert_fraction is None):
        raise ValueError(f"--priority-alpha must be in (0, 1], --priority-beta in [0, 1], without --expert-fraction, got "
                         f"{args.priority_alpha}, {args.priority_beta} and {args.expert_fraction}")
    if args.gripper_effort is not None and not (-1.0 <= args.gripper_effort <= 1.0 and not args.expert_episodes):
        raise ValueError(f"--gripper-effort must be in [-1, 1] (-1 open, +1 shut) and without --expert-episodes (their "
                         f"actions hold all 4 entries), got {args.gripper_effort} and {args.expert_episodes}")
    if not 0.0 <= args.noise_beta <= 2.0:
        raise ValueError(f"--noise-beta must be in [0, 2] (0 white, 1 pink, 2 red), got {args.noise_beta}")
    if args.n_steps < 1 or (args.n_steps > 1 and args.unsupervised_frames):
        raise ValueError(f"--n-steps must be >= 1, and 1 with --unsupervised-frames (the bonus is a one-step reward), got "
                         f"{args.n_steps} and {args.unsupervised_frames}")

    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    torch.set_num_threads(1)
    args.run_dir.mkdir(parents=True, exist_ok=True)
    config = run_config(args)
    checkpoint = args.run_dir / CHECKPOINT
    if checkpoint.exists():
        saved = yaml.safe_load((args.run_dir / "config.yaml").read_text())
        defaults = make_parser()  # an option newer than the run reads as its default, which the run had
        changed = [key for key in saved.keys() | config.keys()
                   if key not in RESUMABLE and saved.get(key, defaults.get_default(key)) != config.get(key)]
        if changed:
            raise ValueError(f"--run-dir {args.run_dir} holds a run with other settings ({', '.join(sorted(changed))})")
    elif (args.run_dir / "logs").exists():
        raise ValueError(f"--run-dir {args.run_dir} holds a run without a checkpoint to resume from")
    write_bytes_atomic(args.run_dir / "config.yaml", yaml.safe_dump(config).encode())
    log = ScalarLog(args.run_dir)

    envs = [make_env(args.task, args.seed, args.gripper_effort) for _ in range(args.num_envs)]
    eval_envs = [make_env(args.task, args.seed + EVAL_SEED_OFFSET, args.gripper_effort) for _ in range(args.eval_episodes)]
    for i, env in enumerate(eval_envs):  # row i draws its goals from seed + i, as rewardpipe's batched envs
        env.reset(seed=args.seed + EVAL_SEED_OFFSET + i)
    obs_dim, act_dim = envs[0].observation_space.shape[0], envs[0].action_space.shape[0]
    sac = PlainSAC(obs_dim, act_dim, args.hidden, args.lr, args.alpha_init, args.gamma, args.tau, args.alpha_loss,
                   args.update_order, args.critic_layer_norm, args.alpha_lr, args.max_reward)
    bonus = StateEntropyBonus(args.entropy_k)  # in place of the reward until init_random_frames + unsupervised_frames
    buffer = {name: torch.zeros(args.buffer_size, size) for name, size in
              (("obs", obs_dim), ("action", act_dim), ("reward", 1), ("next_obs", obs_dim), ("discount", 1))}
    counters = {"stored": 0, "cursor": 0, "frames": 0, "next_eval": args.eval_every, "updates_due": 0.0}
    # --priority-alpha: rewardpipe's buffer.priority_alpha sampler, on this loop's ring (its len() is the rows stored)
    sampler = None if args.priority_alpha is None else ProportionalSampler(args.buffer_size, args.priority_alpha, args.priority_beta)
    if checkpoint.exists():  # the resume point: learner, buffer, counters, torch's RNG; envs start new episodes
        state = torch.load(checkpoint, weights_only=True)
        sac.load_state_dict(state["sac"])
        buffer["discount"].fill_(args.gamma)  # a checkpoint from before --n-steps holds one-step transitions
        for name, tensor in state["buffer"].items():
            buffer[name].copy_(tensor)
        counters = state["counters"]
        bonus.count, bonus.mean, bonus.var = counters.pop("bonus", (1e-4, 0.0, 1.0))
        torch.set_rng_state(state["torch_rng"])
        if sampler is not None:
            sampler.load_state_dict(state["priorities"])
        log.drop_after(counters["frames"])
    stored, cursor, frames, next_eval, updates_due = (counters[k] for k in ("stored", "cursor", "frames", "next_eval", "updates_due"))

    observations = [env.reset(seed=args.seed + i + frames)[0] for i, env in enumerate(envs)]
    # --noise-beta: each env's sampling noise is one colored sequence per episode, drawn anew at every reset
    noise_generator = torch.Generator().manual_seed(args.seed + frames)
    noise, noise_step = powerlaw_noise(args.noise_beta, (args.num_envs, act_dim), MAX_EPISODE_STEPS, noise_generator), [0] * args.num_envs
    windows = [NStepWindow(args.n_steps, args.gamma) for _ in envs]  # all closed at every batch's end (and checkpoint)

    def store(transitions: list[tuple]) -> None:
        nonlocal cursor, stored
        for row in transitions:
            for name, value in zip(("obs", "action", "reward", "next_obs", "discount"), row):
                buffer[name][cursor] = torch.as_tensor(value)
            if sampler is not None:
                sampler.add(cursor)
            cursor, stored = (cursor + 1) % args.buffer_size, min(stored + 1, args.buffer_size)

    # the expert episodes: kept apart (--expert-fraction, rebuilt at every start) or once in a fresh run's ring
    expert_rows = round((args.expert_fraction or 0.0) * args.batch_size)
    demos = [] if expert_rows or not checkpoint.exists() else None
    rng = np.random.default_rng(args.seed)
    for episode in range(args.expert_episodes if demos is not None else 0):
        window = NStepWindow(args.n_steps, args.gamma)
        for obs, action, reward, next_obs in expert_episode(args.task, args.seed + EXPERT_SEED_OFFSET + episode, rng):
            demos += window.push(torch.as_tensor(obs, dtype=torch.float32), torch.as_tensor(action, dtype=torch.float32),
                                 reward, next_obs)
        demos += window.close(next_obs)
    if demos and not expert_rows:
        store(demos)
    demo_buffer = {name: torch.stack([torch.as_tensor(row[i], dtype=torch.float32).reshape(-1) for row in demos])
                   for i, name in enumerate(("obs", "action", "reward", "next_obs", "discount"))} if expert_rows else None

    episode_return, episode_success = np.zeros(args.num_envs), np.zeros(args.num_envs)
    start, start_frames, next_checkpoint = time.perf_counter(), frames, frames + args.checkpoint_every
    last_success, last_eval = float("nan"), float("nan")
    while frames < args.total_frames:
        ended_returns, ended_successes = [], []
        for _ in range(args.frames_per_batch // args.num_envs):  # one batch: every env steps in turn
            obs = torch.as_tensor(np.stack(observations), dtype=torch.float32)
            if frames < args.init_random_frames:
                actions = torch.rand(args.num_envs, act_dim) * 2 - 1
            else:
                with torch.no_grad():
                    eps = torch.stack([noise[i, :, step % MAX_EPISODE_STEPS] for i, step in enumerate(noise_step)]) \
                        if args.noise_beta else None  # white noise: the actor's own draws, nothing more per step
                    actions, _ = sac.actor(obs, noise=eps)
            for i, env in enumerate(envs):
                next_obs, reward, terminated, truncated, info = env.step(actions[i].numpy())
                store(windows[i].push(obs[i], actions[i], float(reward), next_obs))
                episode_return[i] += reward
                episode_success[i] = max(episode_success[i], float(info["success"]))
                if terminated or truncated:
                    store(windows[i].close(next_obs))
                    ended_returns.append(episode_return[i])
                    ended_successes.append(episode_success[i])
                    episode_return[i], episode_success[i] = 0.0, 0.0
                    next_obs, _ = env.reset()
                    if args.noise_beta:
                        noise[i], noise_step[i] = powerlaw_noise(args.noise_beta, (act_dim,), MAX_EPISODE_STEPS, noise_generator), -1
                observations[i] = next_obs
                noise_step[i] += 1
            frames += args.num_envs
        for i, window in enumerate(windows):  # the batch's end closes every window, as rewardpipe's
            store(window.close(observations[i]))
        if ended_returns:
            last_success = float(np.mean(ended_successes))
            log("train/episode_return", frames, float(np.mean(ended_returns)))
            log("train/episode_success", frames, last_success)
        if frames >= args.init_random_frames:  # then utd_ratio updates per collected frame, after each batch
            updates_due += args.utd_ratio * args.frames_per_batch
            while updates_due >= 1:
                if sampler is None:
                    index, weight = torch.randint(stored, (args.batch_size - expert_rows,)), None
                else:
                    index, info = sampler.sample(range(stored), args.batch_size)
                    weight = info["priority_weight"]
                obs, action, reward, next_obs, discount = (
                    buffer[name][index] for name in ("obs", "action", "reward", "next_obs", "discount"))
                if demo_buffer is not None:  # RLPD's symmetric sampling, as rewardpipe's buffer.expert_fraction
                    demo = torch.randint(len(demo_buffer["obs"]), (expert_rows,))
                    obs, action, reward, next_obs, discount = (torch.cat([part, demo_buffer[name][demo]]) for part, name in zip(
                        (obs, action, reward, next_obs, discount), ("obs", "action", "reward", "next_obs", "discount")))
                if frames < args.init_random_frames + args.unsupervised_frames:
                    reward = bonus(obs, buffer["obs"][:stored])
                td_error = sac.update(obs, action, reward, next_obs, discount, weight)
                if sampler is not None:
                    sampler.update_priority(index, td_error)
                updates_due -= 1
        if args.eval_every and frames >= next_eval:
            next_eval = (frames // args.eval_every + 1) * args.eval_every
            last_eval, eval_return = evaluate(sac.actor, eval_envs)
            log("eval/success_rate", frames, last_eval)
            log("eval/return", frames, eval_return)
            print(f"frames {frames}: train success {last_success:.2f}, eval success {last_eval:.2f}, eval return "
                  f"{eval_return:.0f}, {(frames - start_frames) / (time.perf_counter() - start):.0f} frames/s", flush=True)
        if frames >= next_checkpoint or frames >= args.total_frames:
            next_checkpoint = frames + args.checkpoint_every
            counters = {"stored": stored, "cursor": cursor, "frames": frames, "next_eval": next_eval, "updates_due": updates_due,
                        "bonus": (bonus.count, bonus.mean, bonus.var)}
            data = io.BytesIO()
            torch.save({"sac": sac.state_dict(), "buffer": buffer, "counters": counters, "torch_rng": torch.get_rng_state(),
                        **({} if sampler is None else {"priorities": sampler.state_dict()})}, data)
            write_bytes_atomic(checkpoint, data.getvalue())
    return {"task": args.task, "seed": args.seed, "frames": frames, "train_success": last_success, "eval_success": last_eval,
            "frames_per_s": round((frames - start_frames) / max(time.perf_counter() - start, 1e-9), 1)}


if __name__ == "__main__":
    arguments = make_parser()
    try:
        print(json.dumps(train(arguments.parse_args())))
    except ValueError as error:
        arguments.error(str(error))
