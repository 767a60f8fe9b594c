"""Time per outer step of each meta-learning algorithm on TorchRL's Trainer against a plain-autograd loop, side by side.

    python benchmarks/meta_step.py --steps 10 --repeats 3

One fixed meta-batch of ``--tasks`` tasks x (``--pairs`` support + ``--pairs`` query) pairs of
``--segment-length``-step segments (random data: the time does not depend on it) and the
reward ensemble of ``configs/pretrain.yaml`` (3 members, 256 hidden units). For each algorithm (``meta_sgd``:
MAML with ``learn_inner_lr``, one learned inner step size per parameter entry, HS22's Meta-SGD):

* ``trainer``: ``rewardpipe pretrain``'s path, :func:`~pipeline.meta.pretrain.make_pretrain_trainer`
  (Trainer, ``DefaultOptimizationStepper``, :class:`~pipeline.meta.MetaLearner`, hooks,
  CSVLogger), fed the same batch every step; the time between two steps' ends;
* ``plain``: the same update written with ``torch.func.functional_call`` and
  ``torch.autograd.grad``, the same optimiser, and the same pre-adaptation metrics forward.

Times are the process's CPU time (``time.process_time``, one torch thread), which other jobs
sharing the cores do not inflate as they do wall-clock time. Each configuration runs in its
own process, so that its peak resident memory
(``ru_maxrss`` above the resident size before the first step) is its own; rounds are
interleaved over ``--repeats`` and each keeps its best median. Target: ``trainer`` within
1.1x of ``plain``. The last line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import resource
import statistics
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch.func import functional_call

from pipeline.meta import MetaLearner, meta_batch
from pipeline.meta.pretrain import make_pretrain_trainer
from pipeline.rewards import RewardEnsemble

ALGORITHMS = ("maml", "fomaml", "reptile", "iterated_maml", "meta_sgd")  # meta_sgd: maml with learned inner step sizes


def _pairs(num_pairs: int, k: int, generator: torch.Generator) -> TensorDict:
    return TensorDict({"observation": torch.randn(num_pairs, 2, k, 39, generator=generator),
                       "action": torch.rand(num_pairs, 2, k, 4, generator=generator) * 2 - 1,
                       "label": torch.randint(0, 2, (num_pairs,), generator=generator).float()}, batch_size=[num_pairs])


def _bt_loss(model, params: dict, pairs: TensorDict) -> torch.Tensor:
    """The Bradley-Terry loss, summed over members, written out."""
    returns = functional_call(model, params, (pairs["observation"], pairs["action"])).squeeze(-1).sum(-1)
    logits = returns[..., 0] - returns[..., 1]
    return F.binary_cross_entropy_with_logits(logits, pairs["label"].expand_as(logits), reduction="none").mean(-1).sum()


def _plain_step(model, optimizer, algorithm: str, tasks, inner_lrs: list, inner_steps: int) -> None:
    names, params = zip(*model.named_parameters())
    optimizer.zero_grad()
    mean_adapted = [torch.zeros_like(p) for p in params]
    for support, query in tasks:
        with torch.no_grad():
            _bt_loss(model, dict(zip(names, params)), query)  # the pre-adaptation metrics
        fast = list(params)
        for _ in range(inner_steps):
            grads = torch.autograd.grad(_bt_loss(model, dict(zip(names, fast)), support), fast,
                                        create_graph=algorithm in ("maml", "iterated_maml"))
            fast = [p - lr * g for p, g, lr in zip(fast, grads, inner_lrs)]
        if algorithm == "reptile":
            with torch.no_grad():
                _bt_loss(model, dict(zip(names, fast)), query)  # the post-adaptation metrics
                for total, adapted in zip(mean_adapted, fast):
                    total.add_(adapted, alpha=1 / len(tasks))
            continue
        if algorithm == "fomaml":
            fast = [f.detach().requires_grad_() for f in fast]
            grads = torch.autograd.grad(_bt_loss(model, dict(zip(names, fast)), query) / len(tasks), fast)
            for p, g in zip(params, grads):
                p.grad = g if p.grad is None else p.grad + g
        else:
            (_bt_loss(model, dict(zip(names, fast)), query) / len(tasks)).backward()
    if algorithm == "reptile":
        for p, adapted in zip(params, mean_adapted):
            p.grad = p.detach() - adapted
    optimizer.step()


def _rss_bytes() -> int:
    return int(Path("/proc/self/statm").read_text().split()[1]) * resource.getpagesize()


def _measure(args, algorithm: str, variant: str, queue) -> None:
    torch.set_num_threads(1)
    generator = torch.Generator().manual_seed(0)
    tasks = [(_pairs(args.pairs, args.segment_length, generator), _pairs(args.pairs, args.segment_length, generator))
             for _ in range(args.tasks)]
    inner_steps = {"iterated_maml": args.iterated_steps, "reptile": args.reptile_steps}.get(algorithm, 1)
    outer_lr = 0.5 if algorithm == "reptile" else 1e-3
    learned = algorithm == "meta_sgd"
    algorithm = "maml" if learned else algorithm
    learner = MetaLearner(RewardEnsemble(hidden_dim=args.hidden_dim, num_members=args.members, seed=0), algorithm,
                          inner_lr=0.01, inner_steps=inner_steps, outer_lr=outer_lr, learn_inner_lr=learned)
    inner_lrs = list(learner.inner_lrs) if learned else [0.01] * len(list(learner.reward_model.parameters()))
    stamps = []
    before = _rss_bytes()
    if variant == "plain":
        for _ in range(args.steps + 1):  # the first is a warm-up
            _plain_step(learner.reward_model, learner.outer_optimizer, algorithm, tasks, inner_lrs, inner_steps)
            stamps.append(time.process_time())
    else:
        batch = meta_batch(tasks)
        with tempfile.TemporaryDirectory() as out:
            cfg = SimpleNamespace(outer_steps=args.steps + 1, checkpoint_every=10**9, valid_every=0, out=out, progress=False,
                                  learn_inner_lr=learned, inner_lr=0.01, valid_adapt_steps=1)
            trainer = make_pretrain_trainer(cfg, learner, _Repeat(batch), {})
            trainer.register_op("post_steps_log", lambda batch: stamps.append(time.process_time()))
            trainer.train()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    queue.put((statistics.median(b - a for a, b in zip(stamps, stamps[1:])), max(peak - before, 0)))


class _Repeat:
    """A "collector" yielding the same meta-batch forever."""

    init_random_frames = 0

    def __init__(self, batch):
        self.batch = batch

    def __iter__(self):
        while True:
            yield self.batch

    def state_dict(self):
        return {}

    def load_state_dict(self, state_dict):
        pass

    def shutdown(self):
        pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=5)
    parser.add_argument("--pairs", type=int, default=64, help="support pairs and query pairs per task")
    parser.add_argument("--segment-length", type=int, default=25)
    parser.add_argument("--members", type=int, default=3)
    parser.add_argument("--hidden-dim", type=int, default=256)
    parser.add_argument("--iterated-steps", type=int, default=3, help="inner steps of iterated_maml (maml, fomaml: 1)")
    parser.add_argument("--reptile-steps", type=int, default=5, help="inner steps of reptile")
    parser.add_argument("--steps", type=int, default=10, help="timed outer steps per run, after one warm-up")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=ALGORITHMS)
    args = parser.parse_args()

    context = multiprocessing.get_context("spawn")
    best = {(a, v): (float("inf"), 0) for a in args.algorithms for v in ("plain", "trainer")}
    for _ in range(args.repeats):
        for algorithm, variant in best:
            queue = context.Queue()
            process = context.Process(target=_measure, args=(args, algorithm, variant, queue))
            process.start()
            seconds, peak = queue.get()
            process.join()
            best[algorithm, variant] = (min(best[algorithm, variant][0], seconds), max(best[algorithm, variant][1], peak))

    print(f"{args.tasks} tasks x {args.pairs}+{args.pairs} pairs x {args.segment_length} steps, ensemble {args.members} x "
          f"{args.hidden_dim}, inner steps: iterated_maml {args.iterated_steps}, reptile {args.reptile_steps}, 1 thread, best median of {args.repeats} x "
          f"{args.steps} steps")
    print(f"{'algorithm':<14} {'plain ms':>9} {'trainer ms':>11} {'ratio':>6} {'plain MiB':>10} {'trainer MiB':>12}")
    result = {}
    for algorithm in args.algorithms:
        (plain, plain_mem), (trainer, trainer_mem) = best[algorithm, "plain"], best[algorithm, "trainer"]
        ratio = trainer / plain
        print(f"{algorithm:<14} {plain * 1e3:9.1f} {trainer * 1e3:11.1f} {ratio:6.2f} {plain_mem / 2**20:10.0f} "
              f"{trainer_mem / 2**20:12.0f}")
        result[algorithm] = {"plain_s": plain, "trainer_s": trainer, "ratio": ratio, "plain_peak_mib": plain_mem / 2**20,
                             "trainer_peak_mib": trainer_mem / 2**20}
    result["target_ratio"] = 1.1
    result["within_target"] = all(result[a]["ratio"] <= 1.1 for a in args.algorithms)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
