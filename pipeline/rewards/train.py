"""Train a reward ensemble from scratch on one task's preferences: the PEBBLE-style baseline.

The job reads top to bottom: the task's episodes from a preference set, a held-out split of
them, pairs of segments with teacher labels (stored as query tables, so later stages reuse
the same pairs), the ensemble and Adam, then TorchRL's ``Trainer`` over shuffled minibatches
of the training pairs (:class:`EpochMinibatches`: one Adam step on the Bradley-Terry loss per
minibatch) and its resume point, as pretrain, PPO and SAC have theirs. Files in ``out``::

    config.yaml                  the run's config: what a resumed run must match (only ``epochs`` may grow)
    queries_train.safetensors    training pairs with the teacher's labels (QueryTable)
    queries_heldout.safetensors  pairs of held-out episodes with the oracle's labels (QueryTable)
    checkpoints/                 the resume point (torchrl.checkpoint, newest only): ensemble, Adam, shuffling RNG,
                                 logger scalars, Trainer counters, RNG; the architecture in its manifest
    logs/scalars/                the CSVLogger's files, one per metric, against the pairs seen
    reward_ensemble.safetensors  the ensemble (RewardEnsemble.save), for later stages
    log.csv                      per epoch: train/ and val/ loss_preference, preference_nll, accuracy

Held-out pairs are drawn from held-out episodes only and labelled by the oracle (the true,
possibly discounted, segment returns), so ``val/accuracy`` is agreement with the true
preference whatever the training teacher's irrationality. Queries the teacher skips are
dropped (B-Pref). ``train/*`` is measured after each epoch on all training pairs, like ``val/*``.

One Trainer frame is one training pair: an epoch is ``len(train pairs)`` frames, a checkpoint
is written at every epoch's end, and a resumed run continues exactly as an uninterrupted one
(same shuffles, weights and logged values).
"""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase
from torchrl.checkpoint import Checkpoint, CheckpointRotation
from torchrl.record.loggers import CSVLogger
from torchrl.trainers import DefaultOptimizationStepper, Trainer

from pipeline.data.preference_sets import check_preference_data, load_task_episodes
from pipeline.devices import resolve_device
from pipeline.io import write_csv_atomic
from pipeline.preferences import HS22_DISCOUNT, QueryTable, gather_segments, label_pairs, make_teacher, split_episodes
from pipeline.rewards.bradley_terry import BradleyTerryLoss, evaluate_reward_model
from pipeline.rewards.model import RewardArchitecture, RewardEnsemble
from pipeline.runs import CHECKPOINTS, SeededBatches, checkpoint_frames, logged_rows, open_run, refuse_unsafe_checkpoint, resume, seeded_generator

if TYPE_CHECKING:
    from pipeline.config import TrainRewardConfig

__all__ = ["RewardRun", "EpochMinibatches", "preflight", "train_reward_from_scratch"]

MODEL, LOG = "reward_ensemble.safetensors", "log.csv"
TRAIN_QUERIES, HELDOUT_QUERIES = "queries_train.safetensors", "queries_heldout.safetensors"
_METRICS = ("loss_preference", "preference_nll", "accuracy")
_LOG_COLUMNS = ("epoch", *(f"{split}/{name}" for split in ("train", "val") for name in _METRICS), "time/epoch_s")
_RESUMABLE = ("epochs", "progress", "num_threads", "out", "device")  # may differ between a run and its resumption
_DATA_STREAM, _SHUFFLE_STREAM = 0, 1


@dataclass
class RewardRun:
    """A finished (or resumed-to-the-end) run: the ensemble, its queries and its per-epoch log rows."""

    model: RewardEnsemble
    train_queries: QueryTable
    heldout_queries: QueryTable
    history: list[dict[str, float]]


class EpochMinibatches(SeededBatches):
    """The Trainer's data source: the training pairs in shuffled minibatches of ``batch_size``, epoch after epoch.

    Each epoch is one ``randperm`` of the pairs from ``sampler`` (checkpointed:
    :class:`~pipeline.runs.SeededBatches`). Checkpoints fall on epoch ends, before the next
    permutation is drawn, so a resumed run shuffles as an uninterrupted one.
    """

    def __init__(self, pairs: TensorDictBase, batch_size: int, sampler: torch.Generator):
        super().__init__(sampler)
        self.pairs, self.batch_size = pairs, batch_size

    def __iter__(self) -> Iterator[TensorDictBase]:
        while True:
            for index in torch.randperm(len(self.pairs), generator=self.sampler).split(self.batch_size):
                yield self.pairs[index]


def _architecture(cfg: TrainRewardConfig) -> RewardArchitecture:
    return RewardArchitecture(hidden_dim=cfg.hidden_dim, num_members=cfg.ensemble_size)


def _metrics(prefix: str, model: RewardEnsemble, pairs: TensorDictBase) -> dict[str, float]:
    means = evaluate_reward_model(model, pairs, batch_size=1024)
    return {f"{prefix}/{name}": means[name].item() for name in _METRICS}


def _history(logger: CSVLogger, epoch_frames: int) -> list[dict]:
    """log.csv's rows: the logged epoch-end metrics, their step (pairs seen) turned into the epoch."""
    return [{**row, "epoch": row["epoch"] // epoch_frames} for row in logged_rows(logger, _LOG_COLUMNS)]


def _write_outputs(out: Path, model: RewardEnsemble, logger: CSVLogger, epoch_frames: int) -> None:
    model.save(out / MODEL)
    write_csv_atomic(out / LOG, _history(logger, epoch_frames), _LOG_COLUMNS)


def make_reward_trainer(cfg: TrainRewardConfig, model: RewardEnsemble, train_pairs: TensorDictBase,
                        heldout_pairs: TensorDictBase) -> Trainer:
    """TorchRL's Trainer over :class:`EpochMinibatches`: per minibatch one Adam step on ``loss_preference``.

    At each epoch's end (``post_steps_log``) the ensemble is scored on all training and held-out
    pairs, logged with the epoch's time, and the ensemble and ``log.csv`` are written, just
    before the Trainer's checkpoint of the same step.
    """
    out, epoch_frames = Path(cfg.out), len(train_pairs)
    architecture = dataclasses.asdict(model.architecture)
    trainer = Trainer(
        collector=EpochMinibatches(train_pairs, cfg.batch_size, seeded_generator(cfg.seed, _SHUFFLE_STREAM)),
        total_frames=cfg.epochs * epoch_frames,
        frame_skip=1,
        optim_steps_per_batch=1,
        loss_module=BradleyTerryLoss(model),
        optimizer=torch.optim.Adam(model.parameters(), lr=cfg.lr),
        optimization_stepper=DefaultOptimizationStepper(),
        clip_norm=None,  # no clipping (PEBBLE's)
        logger=CSVLogger(exp_name="logs", log_dir=str(out)),
        log_interval=0,
        progress_bar=cfg.progress,
        checkpoint=Checkpoint(),
        checkpoint_rotation=CheckpointRotation(out / CHECKPOINTS, keep_last=1),
        checkpoint_metadata=lambda trainer: {"architecture": architecture},  # read before work on resumption
        save_trainer_interval=epoch_frames - 1,  # the Trainer saves once more than this many frames passed: each epoch
        auto_log_optim_steps=False,
    )
    clock = {"start": time.perf_counter()}

    def end_of_epoch(batch) -> dict | None:
        if trainer.collected_frames % epoch_frames:
            return None
        row = {**_metrics("train", model, train_pairs), **_metrics("val", model, heldout_pairs),
               "time/epoch_s": time.perf_counter() - clock["start"]}
        clock["start"] = time.perf_counter()
        return row

    def write_outputs(batch) -> None:
        if trainer.collected_frames % epoch_frames == 0:
            _write_outputs(out, model, trainer.logger, epoch_frames)

    trainer.register_op("post_steps_log", end_of_epoch)
    trainer.register_op("post_steps_log", write_outputs)
    return trainer


def train_reward_from_scratch(cfg: TrainRewardConfig) -> RewardRun:
    """Run (or resume) ``rewardpipe train-reward``: see the module docstring for what is written.

    Raises:
        ValueError: one line, for a run folder of other settings, a damaged dataset shard
            (:class:`~pipeline.data.DatasetError`) or a damaged checkpoint.
    """
    out = Path(cfg.out)
    torch.set_num_threads(cfg.num_threads)
    open_run(out, cfg, _RESUMABLE)
    frames_done = checkpoint_frames(out, _architecture(cfg))
    episodes = load_task_episodes(cfg.dataset_root, cfg.split, cfg.task)
    k = cfg.segment_length

    # --- pairs and labels: drawn once, then read back from the query tables ---
    if not frames_done:
        data = seeded_generator(cfg.seed, _DATA_STREAM)
        train_index, heldout_index = split_episodes(len(episodes), cfg.heldout_episode_fraction, data)
        discount = HS22_DISCOUNT if cfg.discounted_labels else 1.0
        teacher, oracle = make_teacher(cfg.teacher, discount=discount), make_teacher("oracle", discount=discount)
        train_queries = label_pairs(episodes, train_index, cfg.num_train_pairs, k, teacher, cfg.task, data)
        heldout_queries = label_pairs(episodes, heldout_index, cfg.num_heldout_pairs, k, oracle, cfg.task, data)
        train_queries.save(out / TRAIN_QUERIES)
        heldout_queries.save(out / HELDOUT_QUERIES)
    else:
        train_queries, heldout_queries = QueryTable.load(out / TRAIN_QUERIES), QueryTable.load(out / HELDOUT_QUERIES)
        if frames_done > cfg.epochs * len(train_queries):
            raise ValueError(f"run {out} has trained {frames_done // len(train_queries)} epochs already, "
                             f"epochs={cfg.epochs} asked")
    device = resolve_device(cfg.device)
    train_pairs = gather_segments(episodes, train_queries.rows, k).to(device)
    heldout_pairs = gather_segments(episodes, heldout_queries.rows, k).to(device)
    del episodes  # the pairs hold what training needs

    # --- model, the Trainer and its resume point, then the epochs ---
    model = RewardEnsemble(hidden_dim=cfg.hidden_dim, num_members=cfg.ensemble_size, seed=cfg.seed).to(device)
    trainer = make_reward_trainer(cfg, model, train_pairs, heldout_pairs)
    resume(trainer)
    if trainer.collected_frames < trainer.total_frames:
        with trainer.stop_on_signal():
            trainer.train()
    # A kill between the files and the checkpoint, or a stop by signal, leaves them behind: catch up.
    _write_outputs(out, model, trainer.logger, len(train_pairs))
    return RewardRun(model, train_queries, heldout_queries, _history(trainer.logger, len(train_pairs)))


def preflight(cfg: TrainRewardConfig) -> None:
    """``rewardpipe train-reward``'s checks before it starts: the task's data, complete; a poisoned checkpoint to
    resume is refused now, not mid-run."""
    check_preference_data(cfg.dataset_root, [cfg.split], [cfg.task], cfg.segment_length)
    refuse_unsafe_checkpoint(Path(cfg.out) / CHECKPOINTS)
