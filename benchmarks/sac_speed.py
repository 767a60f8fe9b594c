"""SAC speed: PreferenceReward's share of collection time, and SAC updates/s against a plain PyTorch loop.

Two measurements, each side by side, alternating over ``--repeats`` rounds, best kept:

1. Collection: TorchRL's Collector stepping SAC's actor on ``make_sac_env`` (the batched
   task), one batch of each in turn: with the env's reward; with PreferenceReward over a
   default reward ensemble (3 members, 43-256-256-1) as the Collector's ``postproc``, which
   labels each collected batch at once (what ``rewardpipe train learner=sac`` runs); and
   with the same transform on the env, labelling every step. The share is the extra time
   per frame over that collector's time per frame. Target: <= 5 %.
2. Updates: rewardpipe's SAC Trainer (LeanSACLoss, SoftUpdate after every step, replay-buffer
   sampling, DefaultOptimizationStepper), timed from the first to the last update of
   each batch, against the update of ``benchmarks/plain_sac.py`` (CleanRL's
   ``sac_continuous_action``: two Q nets, target nets, tanh-Gaussian actor, learned
   temperature, one sampled minibatch per step from a tensor buffer), both at the
   config's batch and networks.
3. End to end: ``rewardpipe train learner=sac`` against ``benchmarks/plain_sac.py`` (the
   plain loop grown into a full training run), the same frames, envs, batch and
   update-to-data ratio, no evaluation: frames/s of each (``--end-to-end-frames``; 0 skips it).

    python benchmarks/sac_speed.py --task drawer-open-v3 --num-envs 4
    python benchmarks/sac_speed.py --num-envs 16 --batches 0 --clock cpu  # collection only, CPU time (shared cores)

The last line is one JSON object with the figures.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time

import torch
from torchrl.collectors import Collector

import plain_sac
from common import CLOCKS

from pipeline.cli import check_command_line
from pipeline.rewards import RewardEnsemble
from pipeline.rl.rewards import make_reward_postproc
from pipeline.rl.sac import make_sac_actor, make_sac_env, make_sac_trainer, train_sac


def sac_config(task: str, num_envs: int, run_dir: str, *overrides: str):
    (cfg,) = check_command_line("train", [
        "learner=sac", f"env.task={task}", f"env.num_envs={num_envs}", f"run_dir={run_dir}", "eval.every_frames=0",
        "progress=false", "checkpoint.every_frames=1000000", *overrides,
    ])
    return cfg


PLACEMENTS = ("env reward", "postproc", "on the env")


def collectors_side_by_side(cfg, pref_cfg, frames: int, clock=time.perf_counter) -> dict[str, float]:
    """Frames/s of each of :data:`PLACEMENTS`, batch by batch in turn (same actor, same envs).

    Alternating single batches of the collectors spreads any load from elsewhere over all
    of them, which separate runs on a shared machine do not.
    """
    runs = {}
    for placement in PLACEMENTS:
        torch.manual_seed(0)
        env = make_sac_env(cfg, cfg.env.num_envs, cfg.seed)
        relabel = None
        if placement != "env reward":
            relabel = make_reward_postproc(pref_cfg.reward, env, tasks=pref_cfg.env.run_tasks, seed=pref_cfg.seed)
        if placement == "on the env":
            env.append_transform(relabel.transform)
        actor = make_sac_actor(39, env.action_spec_unbatched, cfg.model.hidden_sizes, cfg.model.activation)
        collector = Collector(env, actor, frames_per_batch=cfg.collector.frames_per_batch, total_frames=-1,
                              postproc=relabel if placement == "postproc" else None)
        batches = iter(collector)
        next(batches)  # warm-up: first reset, lazy allocations
        runs[placement] = (collector, batches)
    elapsed, collected = dict.fromkeys(PLACEMENTS, 0.0), 0
    while collected < frames:
        for placement, (_, batches) in runs.items():
            start = clock()
            numel = next(batches).numel()
            elapsed[placement] += clock() - start
        collected += numel
    for collector, _ in runs.values():
        collector.shutdown()
    return {placement: collected / seconds for placement, seconds in elapsed.items()}


def rewardpipe_updates(cfg, batches: int) -> float:
    """Updates/s of rewardpipe's SAC Trainer: the time from each batch's first update to its last."""
    trainer = make_sac_trainer(cfg)
    spans, start = [], []
    trainer.register_op("pre_optim_steps", lambda: start.append(time.perf_counter()))
    trainer.register_op("post_steps", lambda: spans.append(time.perf_counter() - start[-1]) if start else None)
    trainer.train()
    measured = spans[-batches:]
    return batches * cfg.optim_steps_per_batch / sum(measured)


def end_to_end(task: str, frames: int, tmp: str, repeat: int, clock) -> tuple[float, float]:
    """Frames/s of a whole rewardpipe SAC run and of the plain loop's, same settings (plain_sac.py's defaults)."""
    random_frames, batch = frames // 4, 256
    cfg = sac_config(task, 4, f"{tmp}/e2e{repeat}", f"collector.total_frames={frames}", f"buffer.batch_size={batch}",
                     f"collector.init_random_frames={random_frames}", "optim.utd_ratio=0.5")
    start = clock()
    train_sac(cfg)
    rewardpipe = frames / (clock() - start)
    args = plain_sac.make_parser().parse_args([
        "--task", task, "--total-frames", str(frames), "--init-random-frames", str(random_frames), "--batch-size", str(batch),
        "--utd-ratio", "0.5", "--eval-every", "0", "--run-dir", f"{tmp}/plain{repeat}"])
    start = clock()
    plain_sac.train(args)
    return rewardpipe, frames / (clock() - start)


# ---------------------------------------------------------------- the plain loop's update (benchmarks/plain_sac.py)
def plain_updates(cfg, steps: int, buffer_size: int) -> float:
    """Updates/s of plain_sac.py's update on random transitions (the config's sizes, batch and hyperparameters)."""
    torch.manual_seed(0)
    sac = plain_sac.PlainSAC(39, 4, list(cfg.model.hidden_sizes), cfg.optim.lr, cfg.loss.alpha_init, cfg.loss.gamma,
                             cfg.optim.tau)
    obs, act = torch.randn(buffer_size, 39), torch.rand(buffer_size, 4) * 2 - 1
    rew, next_obs = torch.randn(buffer_size, 1), torch.randn(buffer_size, 39)
    discount = torch.full((buffer_size, 1), cfg.loss.gamma)

    def step():
        index = torch.randint(buffer_size, (cfg.buffer.batch_size,))
        sac.update(obs[index], act[index], rew[index], next_obs[index], discount[index])

    for _ in range(10):  # warm-up
        step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="drawer-open-v3")
    parser.add_argument("--num-envs", type=int, default=4, help="configs/train_sac.yaml: 4")
    parser.add_argument("--frames", type=int, default=2000, help="frames collected per collection measurement")
    parser.add_argument("--batches", type=int, default=2,
                        help="measured batches of 200 updates (after one warm-up); 0 measures collection only")
    parser.add_argument("--end-to-end-frames", type=int, default=2000, help="frames of each whole run (0: skip)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads, the same for all")
    parser.add_argument("--clock", choices=CLOCKS, default="wall", help="cpu: this process's CPU time (shared cores)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    best = {"fps": dict.fromkeys(PLACEMENTS, 0.0), "rewardpipe_ups": 0.0, "plain_ups": 0.0, "e2e": (0.0, 0.0)}
    with tempfile.TemporaryDirectory() as tmp:
        model_path = RewardEnsemble().save(f"{tmp}/reward_ensemble.safetensors")  # the report's 3 x 43-256-256-1
        for repeat in range(args.repeats):
            batch = f"collector.frames_per_batch={-(-200 // args.num_envs) * args.num_envs}"  # ~200, a multiple of num_envs
            env_cfg = sac_config(args.task, args.num_envs, f"{tmp}/env{repeat}", batch)
            pref_cfg = sac_config(args.task, args.num_envs, f"{tmp}/pref{repeat}", batch, "reward.kind=preference",
                                  f"reward.preference.path={model_path}")
            fps = collectors_side_by_side(env_cfg, pref_cfg, args.frames, CLOCKS[args.clock])
            if sum(fps.values()) > sum(best["fps"].values()):  # the least disturbed round
                best["fps"] = fps
            if args.end_to_end_frames:
                e2e = end_to_end(args.task, args.end_to_end_frames, tmp, repeat, CLOCKS[args.clock])
                best["e2e"] = tuple(max(old, new) for old, new in zip(best["e2e"], e2e))
            if not args.batches:
                continue
            frames = 200 * (args.batches + 1)
            update_cfg = sac_config(args.task, args.num_envs, f"{tmp}/upd{repeat}", f"collector.total_frames={frames}",
                                    "collector.init_random_frames=200")
            best["rewardpipe_ups"] = max(best["rewardpipe_ups"], rewardpipe_updates(update_cfg, args.batches))
            best["plain_ups"] = max(best["plain_ups"], plain_updates(update_cfg, 200 * args.batches, frames))

    fps = best["fps"]
    share = {placement: 1.0 - fps[placement] / fps["env reward"] for placement in PLACEMENTS[1:]}
    ratio = best["rewardpipe_ups"] / best["plain_ups"] if best["plain_ups"] else float("nan")
    print(f"task {args.task}, {args.num_envs} envs, best of {args.repeats}, {args.threads} torch thread(s), {args.clock} clock; "
          f"SAC actor and critics {list(env_cfg.model.hidden_sizes)}, batch {env_cfg.buffer.batch_size}")
    print(f"{'collection (Collector + SAC actor)':56s} {'frames/s':>9s} {'share':>9s}")
    print(f"{'env reward':56s} {fps['env reward']:9.0f} {'':>9s}")
    print(f"{'PreferenceReward as postproc, per batch (SAC runs this)':56s} {fps['postproc']:9.0f} {share['postproc']:8.1%}")
    print(f"{'PreferenceReward on the env, per step':56s} {fps['on the env']:9.0f} {share['on the env']:8.1%}")
    print(f"{f'SAC updates (batch {env_cfg.buffer.batch_size})':56s} {'updates/s':>9s} {'vs plain':>9s}")
    print(f"{'rewardpipe (LeanSACLoss, SoftUpdate, buffer, Trainer)':56s} {best['rewardpipe_ups']:9.1f} {ratio:8.2f}x")
    print(f"{'plain single-file PyTorch update (CleanRL-style)':56s} {best['plain_ups']:9.1f} {1.0:8.2f}x")
    e2e_rp, e2e_plain = best["e2e"]
    e2e_ratio = e2e_rp / e2e_plain if e2e_plain else float("nan")
    print(f"{'whole runs, batch 256, 0.5 updates/frame':56s} {'frames/s':>9s} {'vs plain':>9s}")
    print(f"{'rewardpipe train learner=sac':56s} {e2e_rp:9.1f} {e2e_ratio:8.2f}x")
    print(f"{'benchmarks/plain_sac.py':56s} {e2e_plain:9.1f} {1.0:8.2f}x")
    print(json.dumps({
        "task": args.task, "num_envs": args.num_envs, "threads": args.threads, "clock": args.clock,
        "env_fps": round(fps["env reward"]), "postproc_fps": round(fps["postproc"]), "on_env_fps": round(fps["on the env"]),
        "preference_share": round(share["postproc"], 4), "on_env_share": round(share["on the env"], 4),
        "target_share_le_5pct": share["postproc"] <= 0.05,
        "rewardpipe_updates_per_s": round(best["rewardpipe_ups"], 1), "plain_updates_per_s": round(best["plain_ups"], 1),
        "updates_ratio": round(ratio, 3), "target_updates_ge_1x": ratio >= 1.0,
        "e2e_rewardpipe_fps": round(e2e_rp, 1), "e2e_plain_fps": round(e2e_plain, 1), "e2e_ratio": round(e2e_ratio, 3),
    }))


if __name__ == "__main__":
    main()
