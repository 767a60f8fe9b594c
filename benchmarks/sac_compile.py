"""Does ``torch.compile`` pay for SAC's update? LeanSACLoss eager against compiled, side by side.

Issue 16 asks for a compiled update, kept only if faster. Both learners start from the same weights
(``make_sac_actor``, ``make_sac_qvalue``, ``make_sac_loss`` at the config's sizes) and take the same
update (the three losses summed, one Adam step), on random minibatches of the config's batch size;
rounds of ``--steps`` updates alternate between the two, best round kept. The compile time (the
first ``--warmup`` compiled updates) is reported apart.

    python benchmarks/sac_compile.py --steps 100 --rounds 5

The last line is one JSON object with the figures.
"""
from __future__ import annotations

import argparse
import json
import time
import warnings

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from pipeline.envs import ACTION_DIM, OBS_DIM
from pipeline.rl.sac import make_sac_actor, make_sac_loss, make_sac_qvalue


def make_update(hidden_sizes: list[int], compiled: bool, mode: str):
    """One SAC update, eager or through ``torch.compile(loss, mode=mode)``, from seed 0's weights."""
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(ACTION_DIM,))
    loss = make_sac_loss(make_sac_actor(OBS_DIM, spec, hidden_sizes), make_sac_qvalue(OBS_DIM, ACTION_DIM, hidden_sizes),
                         spec, gamma=0.99, alpha_init=0.1)
    optimizer = torch.optim.Adam(loss.parameters(), lr=3e-4)
    forward = torch.compile(loss, mode=mode) if compiled else loss

    def update(batch: TensorDict) -> None:
        losses = forward(batch)
        total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
        optimizer.zero_grad()
        total.backward()
        optimizer.step()

    return update


def random_batch(size: int) -> TensorDict:
    flags = torch.zeros(size, 1, dtype=torch.bool)
    return TensorDict(observation=torch.randn(size, OBS_DIM), action=torch.rand(size, ACTION_DIM) * 2 - 1,
                      next=TensorDict(observation=torch.randn(size, OBS_DIM), reward=torch.randn(size, 1), done=flags,
                                      terminated=flags, batch_size=[size]), batch_size=[size])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-size", type=int, default=256, help="configs/train_sac.yaml: 256")
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256], help="configs/train_sac.yaml: 256 256")
    parser.add_argument("--mode", default="default", choices=("default", "reduce-overhead", "max-autotune-no-cudagraphs"))
    parser.add_argument("--steps", type=int, default=100, help="updates per round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=3, help="compiled updates before timing (the compile)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    for name in ("batch_size", "steps", "rounds", "warmup", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message="No target network updater")  # the benchmark leaves targets alone

    updates = {"eager": make_update(args.hidden, False, args.mode), "compiled": make_update(args.hidden, True, args.mode)}
    start = time.perf_counter()
    for _ in range(args.warmup):
        updates["compiled"](random_batch(args.batch_size))
    compile_s = time.perf_counter() - start
    for _ in range(args.warmup):
        updates["eager"](random_batch(args.batch_size))
    best = dict.fromkeys(updates, 0.0)
    for _ in range(args.rounds):
        for name, update in updates.items():
            batches = [random_batch(args.batch_size) for _ in range(args.steps)]
            start = time.perf_counter()
            for batch in batches:
                update(batch)
            best[name] = max(best[name], args.steps / (time.perf_counter() - start))
    ratio = best["compiled"] / best["eager"]
    print(f"SAC update, batch {args.batch_size}, networks {args.hidden}, torch {torch.__version__}, "
          f"{args.threads} thread(s), best of {args.rounds} rounds of {args.steps}")
    print(f"{'eager LeanSACLoss':40s} {best['eager']:8.1f} updates/s")
    print(f"{f'torch.compile (mode {args.mode})':40s} {best['compiled']:8.1f} updates/s  {ratio:.2f}x  "
          f"(compile: {compile_s:.0f} s)")
    print(json.dumps({"batch_size": args.batch_size, "hidden": args.hidden, "mode": args.mode, "threads": args.threads,
                      "eager_updates_per_s": round(best["eager"], 1), "compiled_updates_per_s": round(best["compiled"], 1),
                      "compiled_ratio": round(ratio, 3), "compile_s": round(compile_s, 1), "kept": ratio > 1.0}))


if __name__ == "__main__":
    main()
