"""How well the reward model a SAC feedback run ended with ranks the agent's own behaviour.

Rebuilds each run from its ``config.yaml`` and last checkpoint (TorchRL's Trainer, resumed as a rerun would),
draws ``--pairs`` random pairs of segments from the newest ``feedback.recent_frames`` transitions of its replay
buffer, and scores the learned reward against the env's returns of those segments
(:func:`pipeline.rl.feedback.true_return_accuracy`: what ``feedback/true_return_accuracy`` logs at each session
of newer runs); and, over the whole buffer, the per-step correlation of the learned reward with the env's and
both rewards' standard deviations (a Bradley-Terry model is fit up to its scale). One CSV row per run; the last
line of stdout is one JSON object per method.

    python scripts/feedback_reward_accuracy.py 'runs/sac-feedback/door-close-v3/*' --out runs/sac-feedback/door-close-v3-reward-accuracy.csv
"""
from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import numpy as np
import torch

from pipeline.config import to_config
from pipeline.io import read_config_yaml, write_csv_atomic
from pipeline.rl.feedback import true_return_accuracy
from pipeline.rl.sac import make_sac_trainer


def score_run(run_dir: Path, pairs: int, seed: int) -> dict:
    """The run's method, budget, seed, frames and its final reward model's accuracy on ``pairs`` random pairs."""
    cfg = to_config("train", read_config_yaml(run_dir / "config.yaml"))
    cfg.progress = False
    trainer = make_sac_trainer(cfg)
    hook = trainer.checkpoint.components["trainer_module.feedback"]  # the FeedbackHook, as resumed
    hook.num_candidates, hook.generator = pairs, torch.Generator().manual_seed(seed)
    candidates = hook.candidates()
    stored = trainer.replay_buffer[:]
    learned, env = stored["next", "reward"].flatten(), stored["next", "env_reward"].flatten()
    row = {"run": str(run_dir), "method": cfg.name, "queries": hook.queries_used, "seed": cfg.seed,
           "frames": trainer.collected_frames, "true_return_accuracy": true_return_accuracy(hook.model, candidates),
           "step_correlation": torch.corrcoef(torch.stack([learned, env]))[0, 1].item(),
           "learned_reward_std": learned.std().item(), "env_reward_std": env.std().item()}
    trainer.collector.shutdown()
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs_glob")
    parser.add_argument("--out", type=Path, required=True, help="the CSV written")
    parser.add_argument("--pairs", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.pairs < 1:
        parser.error(f"--pairs must be >= 1, got {args.pairs}")
    runs = sorted(Path(path) for path in glob.glob(args.runs_glob) if (Path(path) / "config.yaml").is_file())
    if not runs:
        parser.error(f"no run dir with a config.yaml matches {args.runs_glob!r}")
    torch.set_num_threads(1)
    rows = [score_run(run, args.pairs, args.seed) for run in runs]
    write_csv_atomic(args.out, rows)
    summary = {}
    for row in rows:
        summary.setdefault(f"{row['method']} q{row['queries']}", []).append(row["true_return_accuracy"])
    for row in rows:
        print(f"{row['method']} q{row['queries']} seed {row['seed']} at {row['frames']} frames: accuracy "
              f"{row['true_return_accuracy']:.3f}, per-step correlation {row['step_correlation']:.2f}, reward std "
              f"{row['learned_reward_std']:.2f} (env {row['env_reward_std']:.2f})")
    print(json.dumps({key: {"mean": round(float(np.mean(v)), 3), "std": round(float(np.std(v)), 3), "runs": len(v)}
                      for key, v in sorted(summary.items())}))


if __name__ == "__main__":
    main()
