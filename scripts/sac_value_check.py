"""Why a SAC run failed: did it never reach success (exploration), or did its critic not value it (learning)?

Rebuilds each finished run from its ``config.yaml`` and last checkpoint (TorchRL's Trainer, resumed as a rerun
would) and reads its replay buffer: how many stored transitions earned the task's success reward (``--success-reward``:
Meta-World v3 pays 10 a step once solved), and when they were collected; then, over the newest ``--recent`` frames,
the critic's ``Q(s, a)`` (the smaller of the two, as the TD target uses) against the discounted return the episode
actually collected from that step on (Monte Carlo, cut at the episode's end, so late steps read low), by step of the
episode. A critic far below the returns it has seen has not propagated the reward back to where the policy decides.
It also reads ``Q`` on the stored success steps, and its largest value over the buffer, against the most any step can
return, ``success_reward / (1 - gamma)`` (the env's largest reward forever, less the entropy term): a critic above it
has diverged upwards, and an actor that follows it chases the error.
One CSV row per run and step; the last line of stdout is one JSON object per run. ``--episodes CSV`` also writes where
each stored episode left the hand, the gripper's opening and the first object (Meta-World v3's observation: hand x, y, z
at 0-2, the fingers' distance apart at 3, 0 shut to 1 open, the object at 4-6), at its 100th and last stored step, with
its return: a run that stopped succeeding shows where its policy went.

    python scripts/sac_value_check.py 'runs/sac-gt/door-close-v3/*' --out runs/sac-gt/door-close-v3-values.csv
"""
from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import torch

from pipeline.io import write_csv_atomic
from pipeline.rl.sac import rebuild_finished_run
from pipeline.runs import finished_run

STEPS = (0, 10, 25, 50, 100, 200, 300, 400)  # steps of the episode where Q and the return are compared


def returns_to_go(reward: torch.Tensor, episode: torch.Tensor, gamma: float) -> torch.Tensor:
    """``sum_k gamma^k r_{t+k}`` within each episode, for a flat buffer dump whose rows of one episode are in time order.

    Examples:
        >>> returns_to_go(torch.tensor([1.0, 1.0, 2.0, 4.0]), torch.tensor([0, 0, 1, 1]), 0.5)
        tensor([1.5000, 1.0000, 4.0000, 4.0000], dtype=torch.float64)
    """
    out = torch.zeros_like(reward, dtype=torch.float64)
    for index in episode.unique():
        rows = (episode == index).nonzero().flatten()
        discounts = gamma ** torch.arange(len(rows), dtype=torch.float64)
        steps = reward[rows].double() * discounts
        out[rows] = steps.flip(0).cumsum(0).flip(0) / discounts  # sum over k >= t of gamma^(k-t) r_k
    return out


def time_order(stored, collected_frames: int):
    """A buffer dump in the order it was written, and the frame its first row holds: a full ring holds the newest
    ``len(stored)`` frames with the oldest at the write position (every collected frame is stored once)."""
    oldest = collected_frames - len(stored)
    return (stored[torch.arange(len(stored)).roll(-(collected_frames % len(stored)))] if oldest else stored), oldest


def env_reward(stored) -> torch.Tensor:
    """The env's reward of each stored transition: ``env_reward`` where a learned reward took ``reward``'s place."""
    return stored["next", "env_reward" if "env_reward" in stored["next"].keys() else "reward"].flatten()


def episode_ends(stored, oldest: int, at_step: int = 100) -> list[dict]:
    """Per stored episode (time-ordered dump): its first frame, return, and the hand's and the first object's position at
    step ``at_step`` (or its last stored step, if shorter) and at its last stored step."""
    episode, step = stored["episode"].flatten(), stored["step_count"].flatten()
    reward, observation = env_reward(stored), stored["observation"]
    rows = []
    for index in episode.unique(sorted=True).tolist():
        at = (episode == index).nonzero().flatten()
        last = at[step[at].argmax()]
        middle = at[step[at] == at_step][0] if (step[at] == at_step).any() else last
        row = {"episode": index, "first_frame": oldest + int(at[0]), "steps": len(at), "return": float(reward[at].sum())}
        for name, where in (("mid", middle), ("end", last)):
            for axis, value in zip("xyz", observation[where, 0:3].tolist()):
                row[f"hand_{axis}_{name}"] = round(value, 3)
            row[f"gripper_{name}"] = round(float(observation[where, 3]), 3)
            for axis, value in zip("xyz", observation[where, 4:7].tolist()):
                row[f"object_{axis}_{name}"] = round(value, 3)
        rows.append(row)
    return rows


def check_run(run_dir: Path, success_reward: float, recent: int, chunk: int) -> tuple[list[dict], list[dict]]:
    """The run's success transitions per ``chunk`` frames of its buffer (from the oldest stored frame on), ``Q``
    against the collected return by episode step, and each stored episode's ends (:func:`episode_ends`)."""
    cfg, trainer = rebuild_finished_run(run_dir)
    loss, stored = trainer.loss_module, trainer.replay_buffer[:]
    stored, oldest = time_order(stored, trainer.collected_frames)
    reward = env_reward(stored)
    solved = reward >= success_reward
    base = {"run": str(run_dir), "name": cfg.name, "seed": cfg.seed, "frames": trainer.collected_frames,
            "success_transitions": int(solved.sum()),
            "first_success_frame": oldest + int(solved.nonzero()[0]) if solved.any() else -1,
            "success_per_chunk": " ".join(str(int(part.sum())) for part in solved.split(chunk)),
            "alpha": float(loss._alpha)}
    with torch.no_grad():
        q = loss._critics(loss.qvalue_network_params, stored["observation"], stored["action"]).min(0).values.flatten()
    gamma = loss.value_estimator.gamma
    base |= {"q_success": q[solved].mean().item() if solved.any() else float("nan"), "q_max": q.max().item(),
             "q_ceiling": success_reward / (1 - gamma)}
    collected = returns_to_go(reward, stored["episode"].flatten(), gamma)
    newest = torch.arange(len(reward)) >= len(reward) - recent
    step = stored["step_count"].flatten()
    rows = []
    for t in STEPS:
        at = newest & (step == t)
        if at.any():
            rows.append(base | {"step": t, "q": q[at].mean().item(), "return_to_go": collected[at].mean().item()})
    ends = [{"run": str(run_dir), "name": cfg.name, "seed": cfg.seed} | row for row in episode_ends(stored, oldest)]
    return rows, ends


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs_glob")
    parser.add_argument("--out", type=Path, required=True, help="the CSV written")
    parser.add_argument("--episodes", type=Path, help="also write each stored episode's ends to this CSV")
    parser.add_argument("--success-reward", type=float, default=10.0, help="the env reward a step of a solved task earns")
    parser.add_argument("--recent", type=int, default=6000, help="newest frames whose Q is compared")
    parser.add_argument("--chunk", type=int, default=2000, help="frames per count of success transitions")
    args = parser.parse_args()
    for name in ("recent", "chunk"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    runs = [path for path in sorted(Path(path) for path in glob.glob(args.runs_glob)) if finished_run(path)]
    if not runs:
        parser.error(f"no finished run dir (a config.yaml and a checkpoint at collector.total_frames) matches {args.runs_glob!r}")
    torch.set_num_threads(1)
    checked = [check_run(run, args.success_reward, args.recent, args.chunk) for run in runs]
    rows = [row for run_rows, _ in checked for row in run_rows]
    write_csv_atomic(args.out, rows)
    if args.episodes:
        write_csv_atomic(args.episodes, [row for _, ends in checked for row in ends])
    summary = {}
    for row in rows:
        entry = summary.setdefault(f"{row['name']} seed {row['seed']}", {
            "success_transitions": row["success_transitions"], "first_success_frame": row["first_success_frame"],
            "success_per_chunk": row["success_per_chunk"],
            "q_success_max_ceiling": f"{row['q_success']:.0f}/{row['q_max']:.0f}/{row['q_ceiling']:.0f}",
            "q_over_return": {}})
        entry["q_over_return"][row["step"]] = f"{row['q']:.0f}/{row['return_to_go']:.0f}"
    for key, entry in summary.items():
        print(key, entry)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
