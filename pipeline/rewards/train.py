"""Train a reward ensemble from scratch on one task's preferences: the PEBBLE-style baseline.

The job reads top to bottom: the task's episodes from a preference set, a held-out split of
them, pairs of segments with teacher labels (stored as query tables, so later stages reuse
the same pairs), the ensemble and Adam, the resume point, then the epoch loop (Adam steps on
the Bradley-Terry loss, evaluation, checkpoint, log). Files in ``out``::

    settings.json                what a resumed run must match (only ``epochs`` may grow)
    queries_train.safetensors    training pairs with the teacher's labels (QueryTable)
    queries_heldout.safetensors  pairs of held-out episodes with the oracle's labels (QueryTable)
    training_state.pt            the resume point: epoch, ensemble and Adam state, shuffling RNG, history
    reward_ensemble.safetensors  the ensemble (RewardEnsemble.save), for later stages
    log.csv                      per epoch: train/ and val/ loss_preference, preference_nll, accuracy

Held-out pairs are drawn from held-out episodes only and labelled by the oracle (the true,
possibly discounted, segment returns), so ``val/accuracy`` is agreement with the true
preference whatever the training teacher's irrationality. Queries the teacher skips are
dropped (B-Pref). ``train/*`` is measured after each epoch on all training pairs, like ``val/*``.

Why the epoch is written here rather than a call to
:func:`~pipeline.rewards.train_reward_model`: that function builds its Adam inside and runs
all epochs in one call, so Adam's moments can neither be checkpointed each epoch nor restored
after a kill. The epoch below is the same step (Adam on :class:`BradleyTerryLoss` over
shuffled minibatches) with the optimizer owned by the job.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase
from tqdm.auto import tqdm

from pipeline.data.preference_sets import load_task_episodes
from pipeline.io import write_bytes_atomic
from pipeline.preferences import HS22_DISCOUNT, QueryTable, gather_segments, label_pairs, make_teacher, split_episodes
from pipeline.rewards.bradley_terry import BradleyTerryLoss, evaluate_reward_model, fit_epoch
from pipeline.devices import resolve_device
from pipeline.rewards.model import RewardEnsemble
from pipeline.runs import TRAINING_STATE, load_training_state, open_run, save_training_state, seeded_generator

if TYPE_CHECKING:
    from pipeline.config import TrainRewardConfig

__all__ = ["RewardRun", "train_reward_from_scratch"]

MODEL, LOG = "reward_ensemble.safetensors", "log.csv"
TRAIN_QUERIES, HELDOUT_QUERIES = "queries_train.safetensors", "queries_heldout.safetensors"
_METRICS = ("loss_preference", "preference_nll", "accuracy")
_LOG_COLUMNS = ("epoch", *(f"{split}/{name}" for split in ("train", "val") for name in _METRICS), "time/epoch_s")
_RESUMABLE = ("epochs", "progress", "out", "device")  # may differ between a run and its resumption
_DATA_STREAM, _SHUFFLE_STREAM = 0, 1


@dataclass
class RewardRun:
    """A finished (or resumed-to-the-end) run: the ensemble, its queries and its per-epoch log rows."""

    model: RewardEnsemble
    train_queries: QueryTable
    heldout_queries: QueryTable
    history: list[dict[str, float]]


def _settings(cfg: TrainRewardConfig) -> dict:
    return {name: value for name, value in dataclasses.asdict(cfg).items() if name not in _RESUMABLE}


def _save_state(path: Path, model, optimizer, shuffle: torch.Generator, history: list[dict]) -> None:
    save_training_state(path, {"epoch": len(history), "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                               "shuffle": shuffle.get_state(), "history": history})


def _write_log(path: Path, history: list[dict]) -> None:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=_LOG_COLUMNS)
    writer.writeheader()
    writer.writerows(history)
    write_bytes_atomic(path, text.getvalue().encode())


def _metrics(prefix: str, model: RewardEnsemble, pairs: TensorDictBase) -> dict[str, float]:
    means = evaluate_reward_model(model, pairs, batch_size=1024)
    return {f"{prefix}/{name}": means[name].item() for name in _METRICS}


def train_reward_from_scratch(cfg: TrainRewardConfig) -> RewardRun:
    """Run (or resume) ``rewardpipe train-reward``: see the module docstring for what is written.

    Raises:
        ValueError: one line, for a run folder of other settings, a damaged dataset shard
            (:class:`~pipeline.data.DatasetError`) or a damaged training state.
    """
    out = Path(cfg.out)
    open_run(out, _settings(cfg))
    episodes = load_task_episodes(cfg.dataset_root, cfg.split, cfg.task)
    k = cfg.segment_length

    # --- pairs and labels: drawn once, then read back from the query tables ---
    state = load_training_state(out / TRAINING_STATE) if (out / TRAINING_STATE).exists() else None
    if state is None:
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
    device = resolve_device(cfg.device)
    train_pairs = gather_segments(episodes, train_queries.rows, k).to(device)
    heldout_pairs = gather_segments(episodes, heldout_queries.rows, k).to(device)
    del episodes  # the pairs hold what training needs

    # --- model, optimizer, resume point ---
    model = RewardEnsemble(hidden_dim=cfg.hidden_dim, num_members=cfg.ensemble_size, seed=cfg.seed).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    shuffle = seeded_generator(cfg.seed, _SHUFFLE_STREAM)
    history: list[dict[str, float]] = []
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        shuffle.set_state(state["shuffle"])
        history = state["history"]
    if len(history) > cfg.epochs:
        raise ValueError(f"run {out} has trained {len(history)} epochs already, epochs={cfg.epochs} asked")
    loss_fn = BradleyTerryLoss(model)

    # --- the loop: one pass of Adam steps, evaluate, checkpoint, log ---
    bar = tqdm(range(len(history), cfg.epochs), initial=len(history), total=cfg.epochs,
               desc=f"reward model {cfg.task}", unit="epoch", disable=not cfg.progress)
    for epoch in bar:
        start = time.perf_counter()
        fit_epoch(loss_fn, optimizer, train_pairs, cfg.batch_size, shuffle)
        row = {"epoch": epoch + 1, **_metrics("train", model, train_pairs), **_metrics("val", model, heldout_pairs)}
        row["time/epoch_s"] = time.perf_counter() - start
        history.append(row)
        _save_state(out / TRAINING_STATE, model, optimizer, shuffle, history)  # the resume point goes first
        model.save(out / MODEL)
        _write_log(out / LOG, history)
        bar.set_postfix(val_accuracy=f"{row['val/accuracy']:.3f}")
    # A kill between the state and the files after it leaves them one epoch behind: catch up.
    model.save(out / MODEL)
    _write_log(out / LOG, history)
    return RewardRun(model, train_queries, heldout_queries, history)
