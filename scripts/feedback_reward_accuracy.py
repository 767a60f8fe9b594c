"""How well the reward model a SAC feedback run ended with ranks the agent's own behaviour.

Rebuilds each run from its ``config.yaml`` and last checkpoint (TorchRL's Trainer, resumed as a rerun would),
draws ``--pairs`` random pairs of segments from the newest ``feedback.recent_frames`` transitions of its replay
buffer, and scores the learned reward against the env's returns of those segments
(:func:`pipeline.rl.feedback.true_return_accuracy`: what ``feedback/true_return_accuracy`` logs at each session
of newer runs); and, over the whole buffer, the per-step correlation of the learned reward with the env's and
both rewards' standard deviations (a Bradley-Terry model is fit up to its scale). With ``--expert-set`` (a
preference set holding the run's task), also whether the learned reward prefers the scripted expert's episodes
to the agent's last complete ones: if it does, SAC failing to succeed is a search problem; if it does not, the
reward itself pays more for what the agent does than for solving the task. Beside it, both rewards a step over the
last 50 steps of the expert's and the agent's episodes: a tanh-bounded learned reward at its ceiling on both, where
the env's still pays the expert twice as much, is a reward that cannot point the rest of the way. One CSV row per run; the last line of
stdout is one JSON object per method.

    python scripts/feedback_reward_accuracy.py 'runs/sac-feedback/door-close-v3/*' --out runs/sac-feedback/door-close-v3-reward-accuracy.csv \
        --expert-set data/preference_sets/seed0-goals5
"""
from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import numpy as np
import torch

from pipeline.data.preference_sets import load_task_episodes
from pipeline.experts import POLICY_LABELS
from pipeline.io import write_csv_atomic
from pipeline.rl.feedback import true_return_accuracy
from pipeline.rl.sac import rebuild_finished_run
from pipeline.runs import finished_run


def agent_episodes(stored, episode_steps: int, count: int, end_steps: int = 50) -> dict[str, torch.Tensor]:
    """Learned and env returns ``[count]`` of the newest ``count`` complete episodes of a flat buffer dump, and
    both rewards' means over each one's last ``end_steps`` steps (where a saturated reward stops telling apart)."""
    episode = stored["episode"].flatten()
    ids, lengths = torch.unique(episode, return_counts=True)
    newest = ids[lengths == episode_steps][-count:]  # unique() sorts ids, and ids grow with time
    rows = {"learned": [], "env": [], "learned_end": [], "env_end": []}
    for index in newest:
        steps = stored["next"][episode == index]  # in time order: the buffer is written batch after batch
        for name, key in (("learned", "reward"), ("env", "env_reward")):
            rewards = steps[key].flatten().double()
            rows[name].append(rewards.sum())
            rows[f"{name}_end"].append(rewards[-end_steps:].mean())
    return {name: torch.stack(values) if values else torch.zeros(0, dtype=torch.float64) for name, values in rows.items()}


def expert_comparison(reward, stored, task: str, expert_set: Path, episode_steps: int, count: int = 8,
                      end_steps: int = 50) -> dict:
    """How often the learned return of a scripted expert episode beats that of one of the agent's last ``count``,
    the learned and env rewards of both over their episodes' last ``end_steps`` steps, and the expert's over its
    first ``end_steps`` (the way: a reward that pays the expert's start as much as its end cannot lead there)."""
    episodes = load_task_episodes(expert_set, "valid", task)
    expert = episodes[episodes["policy"][:, 0, 0] == POLICY_LABELS.index("expert")]
    expert_steps = reward.learned_reward(expert["observation"], expert["action"]).squeeze(-1).double()
    expert_env = expert["next", "reward"].squeeze(-1).double()
    agent = agent_episodes(stored, episode_steps, count, end_steps)
    if not len(agent["learned"]):
        raise ValueError(f"the buffer holds no complete {episode_steps}-step episode")
    expert_learned = expert_steps.sum(-1)
    return {"expert_preferred": (expert_learned[:, None] > agent["learned"][None, :]).double().mean().item(),
            "expert_learned_return": expert_learned.mean().item(), "agent_learned_return": agent["learned"].mean().item(),
            "expert_env_return": expert_env.sum(-1).mean().item(), "agent_env_return": agent["env"].mean().item(),
            "expert_learned_start": expert_steps[:, :end_steps].mean().item(),
            "expert_learned_end": expert_steps[:, -end_steps:].mean().item(),
            "agent_learned_end": agent["learned_end"].mean().item(),
            "expert_env_end": expert_env[:, -end_steps:].mean().item(), "agent_env_end": agent["env_end"].mean().item()}


def score_run(run_dir: Path, pairs: int, seed: int, expert_set: Path | None = None) -> dict:
    """The run's method, budget, seed, frames and its final reward model's accuracy on ``pairs`` random pairs."""
    cfg, trainer = rebuild_finished_run(run_dir)
    hook = trainer.checkpoint.components["trainer_module.feedback"]  # the FeedbackHook, as resumed
    hook.num_candidates, hook.generator = pairs, torch.Generator().manual_seed(seed)
    candidates = hook.candidates()
    stored = trainer.replay_buffer[:]
    learned, env = stored["next", "reward"].flatten(), stored["next", "env_reward"].flatten()
    row = {"run": str(run_dir), "method": cfg.name, "queries": hook.queries_used, "seed": cfg.seed,
           "frames": trainer.collected_frames, "true_return_accuracy": true_return_accuracy(hook.model, candidates),
           "step_correlation": torch.corrcoef(torch.stack([learned, env]))[0, 1].item(),
           "learned_reward_std": learned.std().item(), "env_reward_std": env.std().item()}
    if expert_set is not None:
        row |= expert_comparison(hook.reward, stored, cfg.env.task, expert_set, cfg.env.max_episode_steps)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs_glob")
    parser.add_argument("--out", type=Path, required=True, help="the CSV written")
    parser.add_argument("--pairs", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--expert-set", type=Path, help="a preference set whose valid split holds the runs' task")
    args = parser.parse_args()
    if args.pairs < 1:
        parser.error(f"--pairs must be >= 1, got {args.pairs}")
    runs = []
    for path in sorted(Path(path) for path in glob.glob(args.runs_glob)):
        if not finished_run(path):  # rebuilding a running run's Trainer would cut its logs back to its last checkpoint
            print(f"left out (no config.yaml or not finished): {path}")
            continue
        runs.append(path)
    if not runs:
        parser.error(f"no finished run dir (a config.yaml and a checkpoint at collector.total_frames) matches {args.runs_glob!r}")
    torch.set_num_threads(1)
    rows = [score_run(run, args.pairs, args.seed, args.expert_set) for run in runs]
    write_csv_atomic(args.out, rows)
    summary = {}
    for row in rows:
        summary.setdefault(f"{row['method']} q{row['queries']}", []).append(row["true_return_accuracy"])
    for row in rows:
        print(f"{row['method']} q{row['queries']} seed {row['seed']} at {row['frames']} frames: accuracy "
              f"{row['true_return_accuracy']:.3f}, per-step correlation {row['step_correlation']:.2f}, reward std "
              f"{row['learned_reward_std']:.2f} (env {row['env_reward_std']:.2f})"
              + (f", expert preferred {row['expert_preferred']:.2f} (learned return {row['expert_learned_return']:.0f} "
                 f"vs the agent's {row['agent_learned_return']:.0f}; env {row['expert_env_return']:.0f} vs "
                 f"{row['agent_env_return']:.0f}); reward a step over the episodes' last 50: learned "
                 f"{row['expert_learned_end']:.3f} vs {row['agent_learned_end']:.3f}, env {row['expert_env_end']:.2f} vs "
                 f"{row['agent_env_end']:.2f}; the expert's first 50: learned {row['expert_learned_start']:.3f})"
                 if "expert_preferred" in row else ""))
    print(json.dumps({key: {"mean": round(float(np.mean(v)), 3), "std": round(float(np.std(v)), 3), "runs": len(v)}
                      for key, v in sorted(summary.items())}))


if __name__ == "__main__":
    main()
