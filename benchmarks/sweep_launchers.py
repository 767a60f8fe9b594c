"""A seed sweep's wall time: one run after another (Hydra's basic launcher) against joblib's worker processes.

Both run the same ``rewardpipe train -m seed=...`` command line, as a user does (process start,
imports and config checks included), with PPO's defaults (configs/train_ppo.yaml) on ``--task``
for ``--frames`` frames, no evaluation and one checkpoint at the end, each sweep into fresh run
dirs; the joblib sweep adds ``hydra/launcher=joblib hydra.launcher.n_jobs=N``. The two alternate
over ``--repeats`` rounds and each keeps its best. Each run trains in one torch thread, so on idle
cores the joblib sweep of 2 runs on 2 cores can approach half the serial time; what it cannot
split is its workers' start (a fresh import of torch, TorchRL and Meta-World each).

    python benchmarks/sweep_launchers.py --task reach-v3 --frames 20480
    python benchmarks/sweep_launchers.py --smoke      # the smallest sizes: checks that it runs, measures nothing

The target: the joblib sweep of 2 runs on 2 cores takes <= 0.6x the serial sweep's wall time.
The last line is one JSON object with the figures and the ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SMOKE = ["env.num_envs=2", "env.max_episode_steps=100", "collector.frames_per_batch=256", "optim.num_minibatches=4",
         "optim.num_epochs=1", "model.hidden_sizes=[16,16]"]


def sweep_seconds(root: Path, overrides: list[str], seeds: list[int], launcher: list[str]) -> float:
    """Wall seconds of one ``rewardpipe train -m`` seed sweep into fresh run dirs under ``root``."""
    command = [sys.executable, "-m", "pipeline.cli", "train", "-m", *overrides, f"seed={','.join(map(str, seeds))}",
               f"run_dir={root}/seed${{seed}}", f"hydra.sweep.dir={root}/sweep", *launcher]
    start = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if result.returncode:
        sys.exit(f"sweep_launchers: {' '.join(launcher) or 'the serial sweep'} failed: {(result.stderr.strip().splitlines() or ['no output'])[-1]}")
    return seconds


def first_losses(root: Path, seeds: list[int]) -> list[str]:
    """Each run's first logged loss_objective row: the same in both sweeps when they train the same runs."""
    return [(root / f"seed{seed}" / "logs" / "scalars" / "train" / "loss_objective.csv").read_text().splitlines()[0]
            for seed in seeds]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="reach-v3")
    parser.add_argument("--frames", type=int, default=20480, help="frames per run (configs/train_ppo.yaml's quick start: 20480)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2], help="one run per seed")
    parser.add_argument("--n-jobs", type=int, default=2, help="joblib's worker processes")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--smoke", action="store_true", help="256 frames of 2 envs and 16-16 networks: checks that it runs")
    args = parser.parse_args()
    frames = 256 if args.smoke else args.frames
    overrides = [f"env.task={args.task}", f"collector.total_frames={frames}", "eval.every_frames=0",
                 f"checkpoint.every_frames={frames}", "progress=false", *(SMOKE if args.smoke else [])]
    joblib = ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={args.n_jobs}"]

    best = {"serial": float("inf"), "joblib": float("inf")}
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            best["serial"] = min(best["serial"], sweep_seconds(Path(tmp, f"serial{repeat}"), overrides, args.seeds, []))
            best["joblib"] = min(best["joblib"], sweep_seconds(Path(tmp, f"joblib{repeat}"), overrides, args.seeds, joblib))
        same = first_losses(Path(tmp, "serial0"), args.seeds) == first_losses(Path(tmp, "joblib0"), args.seeds)

    ratio = best["joblib"] / best["serial"]
    print(f"{len(args.seeds)}-run seed sweep of PPO on {args.task}, {frames} frames each, best of {args.repeats}, "
          f"{os.cpu_count()} cores, wall clock{' (smoke sizes: not a measurement)' if args.smoke else ''}")
    print(f"{'launcher':36s} {'wall s':>8s} {'vs serial':>10s}")
    for label, seconds in (("basic (one run after another)", best["serial"]), (f"joblib, n_jobs={args.n_jobs}", best["joblib"])):
        print(f"{label:36s} {seconds:8.1f} {seconds / best['serial']:9.2f}x")
    print(f"same first losses in both sweeps: {same}")
    print(json.dumps({
        "task": args.task, "frames": frames, "seeds": args.seeds, "n_jobs": args.n_jobs, "cores": os.cpu_count(),
        "repeats": args.repeats, "smoke": args.smoke, "serial_s": round(best["serial"], 2), "joblib_s": round(best["joblib"], 2),
        "ratio": round(ratio, 3), "same_first_losses": same, "target_le_0.6x": ratio <= 0.6,
    }))


if __name__ == "__main__":
    main()
