"""Where a PPO minibatch update's time goes: rewardpipe's loss (LeanClipPPOLoss) against the same math in plain PyTorch.

One batch is collected and its advantages estimated as ``rewardpipe train`` does
(configs/train_ppo.yaml, 2048 frames); then the same 64-frame minibatches, drawn once, go
through each row, timed per minibatch over ``--steps`` steps, rows interleaved over
``--repeats`` rounds, each keeping its best:

- LeanClipPPOLoss forward + backward (rewardpipe's loss module, its actor and critic);
- the same clipped surrogate + clipped value loss written in plain PyTorch (CleanRL's lines)
  on the same actor and critic networks, forward + backward;
- gradient clipping + the fused Adam step (on one minibatch's gradients), and sampling the
  TorchRL replay buffer;

and, for the whole picture, the update phase per minibatch of a short ``rewardpipe`` run on
TorchRL's Trainer and of the plain loop of ``ppo_speed.py``.

    python benchmarks/ppo_minibatch.py --clock cpu

The last line is one JSON object (milliseconds per minibatch).
"""
from __future__ import annotations

import argparse
import json
import tempfile

import torch
from common import CLOCKS
from ppo_speed import plain_ppo, ppo_config, rewardpipe_ppo
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.objectives.value import GAE

from pipeline.rl import make_ppo_trainer
from pipeline.rl.ppo import estimate_advantages, loss_inputs


def collected_batch(cfg):
    """One collected batch with advantages, and the trainer's loss module and optimiser."""
    trainer = make_ppo_trainer(cfg)
    loss = trainer.loss_module
    batch = next(iter(trainer.collector))
    gae = GAE(gamma=cfg.loss.gamma, lmbda=cfg.loss.lmbda, value_network=None)
    batch = estimate_advantages(batch, loss.critic_network, gae).reshape(-1).select(*loss_inputs(loss))  # what the buffer keeps
    trainer.collector.shutdown()
    return batch, loss, trainer.optimizer


def plain_loss(loss, minibatch, clip: float, value_coef: float) -> torch.Tensor:
    """CleanRL's clipped surrogate and clipped value loss on rewardpipe's own networks."""
    loc, scale = loss.actor_network.module[0].module(minibatch["observation"])
    new_log_prob = torch.distributions.Normal(loc, scale).log_prob(minibatch["action"]).sum(-1)
    ratio = (new_log_prob - minibatch["action_log_prob"]).exp()
    advantage = minibatch["advantage"].squeeze(-1)
    advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
    policy_loss = torch.max(-advantage * ratio, -advantage * ratio.clamp(1 - clip, 1 + clip)).mean()
    value, old_value, target = (loss.critic_network.module(minibatch["observation"]), minibatch["state_value"],
                                minibatch["value_target"])
    clipped = old_value + (value - old_value).clamp(-clip, clip)
    value_loss = 0.5 * torch.max((value - target) ** 2, (clipped - target) ** 2).mean()
    return policy_loss + value_coef * value_loss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="window-open-v3")
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--steps", type=int, default=320, help="minibatches timed per row and round (one batch's 10 x 32)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--clock", choices=CLOCKS, default="wall", help="cpu: this process's CPU time (shared cores)")
    args = parser.parse_args()
    clock = CLOCKS[args.clock]
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        cfg = ppo_config(args.task, args.num_envs, 3 * 2048, f"{tmp}/run")
        batch, loss, optimizer = collected_batch(cfg)
        minibatch_size = cfg.collector.frames_per_batch // cfg.optim.num_minibatches
        generator = torch.Generator().manual_seed(0)
        minibatches = [batch[torch.randperm(batch.numel(), generator=generator)[:minibatch_size]] for _ in range(args.steps)]
        params = [p for group in optimizer.param_groups for p in group["params"]]
        buffer = ReplayBuffer(storage=LazyTensorStorage(batch.numel()), sampler=SamplerWithoutReplacement(),
                              batch_size=minibatch_size)
        buffer.extend(batch)

        def clip_loss_backward(minibatch):
            out = loss(minibatch)
            sum(value for key, value in out.items() if key.startswith("loss_")).backward()

        def plain_backward(minibatch):
            plain_loss(loss, minibatch, cfg.loss.clip_epsilon, cfg.loss.value_coef).backward()

        def optimiser_step(_):
            torch.nn.utils.clip_grad_norm_(params, cfg.optim.max_grad_norm)
            optimizer.step()

        rows = {
            "LeanClipPPOLoss forward + backward": clip_loss_backward,
            "the same loss in plain PyTorch, same networks": plain_backward,
            "gradient clip + fused Adam step": optimiser_step,
            "replay buffer sample (64 of 2048)": lambda _: buffer.sample(),
        }
        best = {name: float("inf") for name in rows}
        for _ in range(args.repeats):
            for name, step in rows.items():
                optimizer.zero_grad()
                if step is optimiser_step:  # the step needs gradients: one minibatch's, reused
                    clip_loss_backward(minibatches[0])
                start = clock()
                for minibatch in minibatches:
                    step(minibatch)
                best[name] = min(best[name], (clock() - start) / args.steps * 1e3)
            optimizer.zero_grad()
        updates = cfg.optim.num_epochs * cfg.optim.num_minibatches
        runs = [(rewardpipe_ppo(cfg_r, 1, 2, clock), plain_ppo(cfg_r, 1, 2, clock))
                for cfg_r in (ppo_config(args.task, args.num_envs, 3 * 2048, f"{tmp}/run{r}") for r in range(args.repeats))]
        best["rewardpipe update phase (Trainer), per minibatch"] = min(r.update_s for r, _ in runs) / updates * 1e3
        best["plain loop update phase, per minibatch"] = min(p.update_s for _, p in runs) / updates * 1e3

    print(f"task {args.task}, {args.num_envs} envs, minibatches of {minibatch_size}, best of {args.repeats}, {args.clock} clock")
    print(f"{'per minibatch':52s} {'ms':>7s}")
    for name, ms in best.items():
        print(f"{name:52s} {ms:7.3f}")
    print(json.dumps({"task": args.task, "minibatch": minibatch_size, "clock": args.clock,
                      **{name: round(ms, 3) for name, ms in best.items()}}))


if __name__ == "__main__":
    main()
