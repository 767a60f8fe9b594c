"""End-to-end PPO training speed: rewardpipe's PPO against a plain single-file PyTorch loop.

Both train PPO with CleanRL's ``ppo_continuous_action`` hyperparameters
(configs/train_ppo.yaml: 2048 frames per batch, 10 epochs of 32 minibatches, 64-64 tanh
networks, observation normalisation and return scaling) on the same task, the same
number of envs, in one process with the same ``torch.set_num_threads``. The plain loop
is CleanRL's, written here: a gymnasium ``SyncVectorEnv`` of the same Meta-World envs
in CleanRL's wrappers, a tensor rollout buffer, GAE that bootstraps on truncation,
minibatch updates. Each measures the wall time of ``--batches`` batches (collection +
GAE + updates) after ``--warmup`` batches, and how it splits into collection (with GAE)
and the minibatch updates; the two alternate over ``--repeats`` rounds and each keeps its
best, so a burst of load elsewhere does not pick the winner.

    python benchmarks/ppo_speed.py --task window-open-v3 --num-envs 4

The target: rewardpipe >= 1.0x the plain loop's frames/s. The last line is one JSON
object with the figures and the ratio.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from typing import NamedTuple

import gymnasium as gym
import numpy as np
import torch
from common import CLOCKS
from torch import nn

from pipeline.cli import check_command_line
from pipeline.envs import make_gym_env
from pipeline.rl import make_ppo_trainer


def ppo_config(task: str, num_envs: int, frames: int, run_dir: str):
    """configs/train.yaml with the run's sizes, no evaluation, no checkpoint until the end."""
    overrides = [
        f"env.task={task}", f"env.num_envs={num_envs}", f"collector.total_frames={frames}",
        f"run_dir={run_dir}", "eval.every_frames=0", f"checkpoint.every_frames={frames}", "progress=false",
    ]
    (cfg,) = check_command_line("train", overrides)
    return cfg


class Timing(NamedTuple):
    """Frames/s over the measured batches, and the mean seconds per batch of each phase."""

    fps: float
    collect_s: float  # collection, then GAE (and for rewardpipe the buffer's extend)
    update_s: float  # the epochs of minibatch updates


def timing(collected: list[float], updated: list[float], warmup: int, batches: int, frames_per_batch: int) -> Timing:
    """From each batch's clock stamps, after collection + GAE and after its updates."""
    measured = range(warmup, warmup + batches)
    return Timing(
        batches * frames_per_batch / (updated[warmup + batches - 1] - updated[warmup - 1]),
        sum(collected[i] - updated[i - 1] for i in measured) / batches,
        sum(updated[i] - collected[i] for i in measured) / batches,
    )


def rewardpipe_ppo(cfg, warmup: int, batches: int, clock=time.perf_counter) -> Timing:
    """rewardpipe's PPO: TorchRL Collector, LeanClipPPOLoss, GAE and hooks on TorchRL's Trainer."""
    trainer = make_ppo_trainer(cfg)
    collected, updated = [], []  # the last batch_process op (after GAE and the buffer), and after the updates
    trainer.register_op("batch_process", lambda batch: collected.append(clock()))
    trainer.register_op("post_steps", lambda: updated.append(clock()))
    trainer.train()
    return timing(collected, updated, warmup, batches, cfg.collector.frames_per_batch)


# ---------------------------------------------------------------- the plain loop (CleanRL)
def layer_init(layer: nn.Linear, std: float = np.sqrt(2), bias_const: float = 0.0) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int):
        super().__init__()
        self.critic = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, 1), std=1.0),
        )
        self.actor_mean = nn.Sequential(
            layer_init(nn.Linear(obs_dim, 64)), nn.Tanh(), layer_init(nn.Linear(64, 64)), nn.Tanh(),
            layer_init(nn.Linear(64, act_dim), std=0.01),
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))

    def get_value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x)

    def get_action_and_value(self, x: torch.Tensor, action: torch.Tensor | None = None):
        action_mean = self.actor_mean(x)
        probs = torch.distributions.Normal(action_mean, self.actor_logstd.expand_as(action_mean).exp())
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(x)


def make_thunk(task: str, seed: int, gamma: float, clip: float):
    def thunk() -> gym.Env:
        env = make_gym_env(task, seed)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env = gym.wrappers.ClipAction(env)
        env = gym.wrappers.NormalizeObservation(env)
        env = gym.wrappers.TransformObservation(env, lambda obs: np.clip(obs, -clip, clip), env.observation_space)
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        return gym.wrappers.TransformReward(env, lambda reward: np.clip(reward, -clip, clip))

    return thunk


def plain_ppo(cfg, warmup: int, batches: int, clock=time.perf_counter) -> Timing:
    """CleanRL's ppo_continuous_action loop over the same envs; returns frames/s."""
    torch.manual_seed(cfg.seed)
    num_envs, frames_per_batch = cfg.env.num_envs, cfg.collector.frames_per_batch
    num_steps, gamma, lam = frames_per_batch // num_envs, cfg.loss.gamma, cfg.loss.lmbda
    minibatch_size = frames_per_batch // cfg.optim.num_minibatches
    num_iterations = warmup + batches
    envs = gym.vector.SyncVectorEnv(
        [make_thunk(cfg.env.task, cfg.seed + i, gamma, cfg.env.clip) for i in range(num_envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    obs_dim, act_dim = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    agent = Agent(obs_dim, act_dim)
    optimizer = torch.optim.Adam(agent.parameters(), lr=cfg.optim.lr, eps=cfg.optim.adam_eps)

    obs = torch.zeros((num_steps, num_envs, obs_dim))
    actions = torch.zeros((num_steps, num_envs, act_dim))
    logprobs, rewards, values = (torch.zeros((num_steps, num_envs)) for _ in range(3))
    next_obs = torch.tensor(envs.reset(seed=cfg.seed)[0], dtype=torch.float32)
    collected, updated, diagnostics = [], [], []
    for iteration in range(num_iterations):
        optimizer.param_groups[0]["lr"] = (1.0 - iteration / num_iterations) * cfg.optim.lr
        for step in range(num_steps):
            obs[step] = next_obs
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(next_obs)
            values[step], actions[step], logprobs[step] = value.flatten(), action, logprob
            next_np, reward, terminations, truncations, infos = envs.step(action.numpy())
            reward = torch.tensor(reward, dtype=torch.float32)
            if truncations.any():  # bootstrap from the final state (Meta-World never terminates)
                final = torch.tensor(np.stack(infos["final_obs"][truncations]), dtype=torch.float32)
                with torch.no_grad():
                    reward[truncations] += gamma * agent.get_value(final).flatten()
            rewards[step] = reward
            next_obs = torch.tensor(next_np, dtype=torch.float32)

        with torch.no_grad():  # GAE; no step terminates, so every step bootstraps
            next_value = agent.get_value(next_obs).flatten()
            advantages, lastgaelam = torch.zeros_like(rewards), 0
            for t in reversed(range(num_steps)):
                nextvalues = next_value if t == num_steps - 1 else values[t + 1]
                delta = rewards[t] + gamma * nextvalues - values[t]
                advantages[t] = lastgaelam = delta + gamma * lam * lastgaelam
            returns = advantages + values
        collected.append(clock())

        b_obs, b_actions = obs.reshape(-1, obs_dim), actions.reshape(-1, act_dim)
        b_logprobs, b_advantages, b_returns, b_values = (x.reshape(-1) for x in (logprobs, advantages, returns, values))
        clipfracs = []
        for _ in range(cfg.optim.num_epochs):
            b_inds = torch.randperm(frames_per_batch)
            for start in range(0, frames_per_batch, minibatch_size):
                mb = b_inds[start : start + minibatch_size]
                _, newlogprob, entropy, newvalue = agent.get_action_and_value(b_obs[mb], b_actions[mb])
                logratio = newlogprob - b_logprobs[mb]
                ratio = logratio.exp()
                with torch.no_grad():  # CleanRL's diagnostics (rewardpipe logs the same)
                    approx_kl = ((ratio - 1) - logratio).mean()
                    clipfracs.append(((ratio - 1.0).abs() > cfg.loss.clip_epsilon).float().mean().item())
                mb_adv = b_advantages[mb]
                mb_adv = (mb_adv - mb_adv.mean()) / (mb_adv.std() + 1e-8)
                pg_loss = torch.max(-mb_adv * ratio, -mb_adv * ratio.clamp(1 - cfg.loss.clip_epsilon, 1 + cfg.loss.clip_epsilon)).mean()
                newvalue = newvalue.view(-1)
                v_clipped = b_values[mb] + (newvalue - b_values[mb]).clamp(-cfg.loss.clip_epsilon, cfg.loss.clip_epsilon)
                v_loss = 0.5 * torch.max((newvalue - b_returns[mb]) ** 2, (v_clipped - b_returns[mb]) ** 2).mean()
                loss = pg_loss - cfg.loss.entropy_coef * entropy.mean() + v_loss * cfg.loss.value_coef
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), cfg.optim.max_grad_norm)
                optimizer.step()
        diagnostics.append((approx_kl.item(), float(np.mean(clipfracs))))  # what CleanRL logs per batch
        updated.append(clock())
    envs.close()
    return timing(collected, updated, warmup, batches, frames_per_batch)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="window-open-v3")
    parser.add_argument("--num-envs", type=int, default=4, help="configs/train_ppo.yaml: 4")
    parser.add_argument("--batches", type=int, default=2, help="measured batches of 2048 frames")
    parser.add_argument("--warmup", type=int, default=1, help="batches run before the clock starts")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads, the same for both")
    parser.add_argument("--clock", choices=CLOCKS, default="wall", help="cpu: this process's CPU time (shared cores)")
    parser.add_argument("--cleanrl-default", action="store_true",
                        help="also time the plain loop with CleanRL's default of 1 env (not the target's comparison)")
    args = parser.parse_args()
    clock = CLOCKS[args.clock]
    torch.set_num_threads(args.threads)

    none = Timing(0.0, 0.0, 0.0)
    best = {"rewardpipe": none, "plain": none, "plain_1_env": none}
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            frames = (args.warmup + args.batches) * 2048
            cfg = ppo_config(args.task, args.num_envs, frames, f"{tmp}/run{repeat}")
            best["rewardpipe"] = max(best["rewardpipe"], rewardpipe_ppo(cfg, args.warmup, args.batches, clock))
            best["plain"] = max(best["plain"], plain_ppo(cfg, args.warmup, args.batches, clock))
            if args.cleanrl_default:  # CleanRL's own num_envs=1, the loop its users run
                one_env = ppo_config(args.task, 1, frames, f"{tmp}/one{repeat}")
                best["plain_1_env"] = max(best["plain_1_env"], plain_ppo(one_env, args.warmup, args.batches, clock))

    rewardpipe, plain = best["rewardpipe"], best["plain"]
    ratio = rewardpipe.fps / plain.fps
    print(f"task {args.task}, {args.num_envs} envs, {args.batches} batches of 2048 frames after {args.warmup} "
          f"warm-up, best of {args.repeats}, {args.threads} torch thread(s), {args.clock} clock")
    print(f"{'PPO training (collection + GAE + 10 x 32 updates)':52s} {'frames/s':>9s} {'vs plain':>9s} "
          f"{'collect+GAE s':>14s} {'updates s':>10s}  (per batch)")
    for label, row in (("rewardpipe (TorchRL Collector, LeanClipPPOLoss, Trainer)", rewardpipe),
                       ("plain single-file PyTorch loop (CleanRL-style)", plain)):
        print(f"{label:52s} {row.fps:9.0f} {row.fps / plain.fps:8.2f}x {row.collect_s:14.3f} {row.update_s:10.3f}")
    summary = {
        "task": args.task, "num_envs": args.num_envs, "batches": args.batches, "threads": args.threads, "clock": args.clock,
        "rewardpipe_fps": round(rewardpipe.fps), "plain_fps": round(plain.fps),
        "rewardpipe_collect_s": round(rewardpipe.collect_s, 3), "plain_collect_s": round(plain.collect_s, 3),
        "rewardpipe_update_s": round(rewardpipe.update_s, 3), "plain_update_s": round(plain.update_s, 3),
        "ratio": round(ratio, 3), "target_ge_1.0x": ratio >= 1.0,
    }
    if args.cleanrl_default:
        one = best["plain_1_env"]
        print(f"{'  the same loop with 1 env (CleanRL default)':52s} {one.fps:9.0f} "
              f"{one.fps / plain.fps:8.2f}x   (rewardpipe: {rewardpipe.fps / one.fps:.2f}x it)")
        summary |= {"plain_1_env_fps": round(one.fps), "ratio_vs_1_env": round(rewardpipe.fps / one.fps, 3)}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
