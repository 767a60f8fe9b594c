"""Pre-train a reward ensemble across a preference set's training tasks: the report's first phase.

The job reads top to bottom: pairs of every training task drawn once and labelled by the
teacher (stored as a query table, so reruns and later stages see the same pairs), the
validation tasks' adaptation and held-out pairs, the ensemble and its
:class:`~pipeline.meta.MetaLearner`, the resume point, then the loop of outer steps. Each
outer step draws ``tasks_per_step`` training tasks and, per task, disjoint support and query
minibatches from its pairs, all with one seeded generator whose state is checkpointed.
Files in ``out``::

    settings.json                       what a resumed run must match (outer_steps may grow)
    queries_train.safetensors           every training task's pairs with the teacher's labels (QueryTable)
    queries_valid_adapt.safetensors     K teacher-labelled pairs per valid task, to adapt on
    queries_valid_heldout.safetensors   oracle-labelled pairs of each valid task's held-out episodes
    pretrain_state.pt                   the resume point: step, learner and outer optimiser state, sampler RNG, logs
    reward_ensemble.safetensors         the meta-init (RewardEnsemble.save), for the adaptation stage
    inner_lrs.safetensors               the learned inner step sizes (learn_inner_lr only)
    log.csv                             per outer step: train/pre_adaptation/* and train/post_adaptation/*
    valid.csv                           per validation: val/pre_adaptation/* and val/post_adaptation/*

``log.csv`` holds the report's Figure 2: the query pairs' loss and accuracy at the meta-init
(pre) and after the inner steps (post), means over the step's tasks. Validation adapts a
copy of the meta-init with :func:`~pipeline.meta.adapt` (``valid_adapt_steps`` SGD steps at
``inner_lr``, or at the learned step sizes) on each valid task's K pairs and scores it on
that task's held-out pairs; the columns are means over the valid tasks. For Reptile with an
Adam inner loop the adaptation is still SGD, the report's adaptation rule.

The loop is a plain loop with a tqdm bar, not TorchRL's ``Trainer``: the installed
``Trainer`` counts frames from collector batches, drives ``collector.start()``/``shutdown()``
and writes its own checkpoints, none of which fits a meta-batch of (support, query) pairs
whose exact resumption needs the sampler's RNG and the learner's optimiser in one file.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tqdm.auto import tqdm

from pipeline.config import PretrainConfig
from pipeline.data.preference_sets import load_task_episodes, read_recipe
from pipeline.io import save_safetensors, write_bytes_atomic
from pipeline.meta.algorithms import MetaLearner, adapt
from pipeline.preferences import HS22_DISCOUNT, QueryTable, gather_segments, make_teacher
from pipeline.rewards.bradley_terry import evaluate_reward_model
from pipeline.rewards.model import RewardArchitecture, RewardEnsemble
# The from-scratch job's helpers: the same seeding, settings check and state reading, not copies.
from pipeline.rewards.train import label_pairs, load_training_state, open_run, seeded_generator, split_episodes

__all__ = ["PretrainRun", "INNER_LRS_SCHEMA", "pretrain_reward_model"]

INNER_LRS_SCHEMA = "rewardpipe.inner_lrs.v1"
STATE, MODEL, INNER_LRS = "pretrain_state.pt", "reward_ensemble.safetensors", "inner_lrs.safetensors"
LOG, VALID_LOG = "log.csv", "valid.csv"
TRAIN_QUERIES, ADAPT_QUERIES, HELDOUT_QUERIES = (
    "queries_train.safetensors", "queries_valid_adapt.safetensors", "queries_valid_heldout.safetensors")
_METRICS = ("loss_preference", "preference_nll", "accuracy")
_PHASES = ("pre_adaptation", "post_adaptation")
_LOG_COLUMNS = ("step", *(f"train/{phase}/{name}" for phase in _PHASES for name in _METRICS), "time/step_s")
_VALID_COLUMNS = ("step", *(f"val/{phase}/{name}" for phase in _PHASES for name in _METRICS))
_RESUMABLE = ("outer_steps", "checkpoint_every", "progress", "out")  # may differ between a run and its resumption
_DATA_STREAM, _SAMPLER_STREAM = 0, 1


@dataclass
class PretrainRun:
    """A finished (or resumed-to-the-end) pre-training run: the learner (its ``reward_model`` is the meta-init) and its logs."""

    learner: MetaLearner
    train_queries: QueryTable
    history: list[dict[str, float]]
    valid_history: list[dict[str, float]]

    @property
    def model(self) -> RewardEnsemble:
        return self.learner.reward_model


def _settings(cfg: PretrainConfig) -> dict:
    return {name: value for name, value in dataclasses.asdict(cfg).items() if name not in _RESUMABLE}


def _architecture(cfg: PretrainConfig) -> RewardArchitecture:
    return RewardArchitecture(hidden_dim=cfg.hidden_dim, num_members=cfg.ensemble_size)


def _read_resume_point(path: Path, architecture: RewardArchitecture) -> dict | None:
    """The saved state, or ``None`` for a new run; a state of another architecture is a one-line ``ValueError``."""
    if not path.exists():
        return None
    state = load_training_state(path)
    saved = RewardArchitecture(**state["architecture"])
    if saved != architecture:
        raise ValueError(f"{path} holds a checkpoint of {saved}, this run builds {architecture}; pick another out= or delete it")
    return state


def _concat(tables: list[QueryTable]) -> QueryTable:
    """One table of several tasks' tables; ``label_pairs`` numbers each from 0, so the ids are renumbered first."""
    renumbered, first = [], 0
    for table in tables:
        rows = table.rows.copy()
        rows["query_id"] = torch.arange(first, first + len(table))
        renumbered.append(dataclasses.replace(table, rows=rows))
        first += len(table)
    return QueryTable.concat(renumbered)


def _draw_queries(cfg: PretrainConfig, train_tasks, valid_tasks) -> tuple[QueryTable, QueryTable | None, QueryTable | None]:
    """Every task's pairs, drawn in a fixed order (training tasks, then valid tasks) from one stream."""
    data = seeded_generator(cfg.seed, _DATA_STREAM)
    discount = HS22_DISCOUNT if cfg.discounted_labels else 1.0
    teacher, oracle = make_teacher(cfg.teacher, discount=discount), make_teacher("oracle", discount=discount)
    k = cfg.segment_length
    train = []
    for task in train_tasks:
        episodes = load_task_episodes(cfg.dataset_root, "train", task)
        train.append(label_pairs(episodes, torch.arange(len(episodes)), cfg.pairs_per_task, k, teacher, task, data))
        kept = len(train[-1])
        if kept < cfg.support_pairs + cfg.query_pairs:
            raise ValueError(f"teacher {cfg.teacher!r} kept {kept} of {cfg.pairs_per_task} pairs of {task}, fewer than "
                             f"support_pairs + query_pairs = {cfg.support_pairs + cfg.query_pairs}; ask for more pairs_per_task")
    if not valid_tasks:
        return _concat(train), None, None
    adapt_tables, heldout_tables = [], []
    for task in valid_tasks:
        episodes = load_task_episodes(cfg.dataset_root, "valid", task)
        adapt_index, heldout_index = split_episodes(len(episodes), cfg.heldout_episode_fraction, data)
        adapt_tables.append(label_pairs(episodes, adapt_index, cfg.valid_adapt_pairs, k, teacher, task, data))
        heldout_tables.append(label_pairs(episodes, heldout_index, cfg.valid_heldout_pairs, k, oracle, task, data))
    return _concat(train), _concat(adapt_tables), _concat(heldout_tables)


def _gather(cfg: PretrainConfig, split: str, tables: list[QueryTable]) -> dict[str, list[TensorDictBase]]:
    """Per task of the tables, the segments of each table's rows (one load of the task's episodes)."""
    pairs = {}
    for task in tables[0].tasks:
        episodes = load_task_episodes(cfg.dataset_root, split, task)
        pairs[task] = [gather_segments(episodes, table.for_task(task), cfg.segment_length) for table in tables]
    return pairs


def _task_batches(train_pairs: list[TensorDictBase], cfg: PretrainConfig, sampler: torch.Generator) -> list[tuple]:
    """One meta-batch: ``tasks_per_step`` tasks without replacement, disjoint support and query pairs per task."""
    batches = []
    for task in torch.randperm(len(train_pairs), generator=sampler)[: cfg.tasks_per_step].tolist():
        order = torch.randperm(len(train_pairs[task]), generator=sampler)
        support = order[: cfg.support_pairs]
        query = order[cfg.support_pairs : cfg.support_pairs + cfg.query_pairs]
        batches.append((train_pairs[task][support], train_pairs[task][query]))
    return batches


def _validate(learner: MetaLearner, valid_pairs: dict[str, list[TensorDictBase]], steps: int, lr) -> dict[str, float]:
    """Means over valid tasks of held-out metrics at the meta-init and after :func:`adapt` on the task's K pairs."""
    sums = {f"val/{phase}/{name}": 0.0 for phase in _PHASES for name in _METRICS}
    for adapt_pairs, heldout_pairs in valid_pairs.values():
        adapted = adapt(learner.reward_model, adapt_pairs, steps, lr)
        for phase, model in zip(_PHASES, (learner.reward_model, adapted)):
            means = evaluate_reward_model(model, heldout_pairs, batch_size=1024)
            for name in _METRICS:
                sums[f"val/{phase}/{name}"] += means[name].item() / len(valid_pairs)
    return sums


def _write_csv(path: Path, columns: tuple[str, ...], rows: list[dict]) -> None:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    write_bytes_atomic(path, text.getvalue().encode())


def _write_logs(out: Path, history: list[dict], valid_history: list[dict]) -> None:
    _write_csv(out / LOG, _LOG_COLUMNS, history)
    _write_csv(out / VALID_LOG, _VALID_COLUMNS, valid_history)


def _save_state(path: Path, learner: MetaLearner, sampler: torch.Generator, history: list, valid_history: list) -> None:
    buffer = io.BytesIO()
    torch.save({"step": len(history), "architecture": dataclasses.asdict(learner.reward_model.architecture),
                "learner": learner.state_dict(), "outer_optimizer": learner.outer_optimizer.state_dict(),
                "sampler": sampler.get_state(), "history": history, "valid_history": valid_history}, buffer)
    write_bytes_atomic(path, buffer.getvalue())


def _save_model(out: Path, learner: MetaLearner) -> None:
    learner.reward_model.save(out / MODEL)
    if len(learner.inner_lrs):
        names = [name for name, _ in learner.reward_model.named_parameters()]
        save_safetensors(out / INNER_LRS, dict(zip(names, learner.inner_lrs)), {"schema": INNER_LRS_SCHEMA})


def pretrain_reward_model(cfg: PretrainConfig) -> PretrainRun:
    """Run (or resume) ``rewardpipe pretrain``: see the module docstring for what is written.

    Raises:
        ValueError: one line, for a run folder of other settings or another architecture, a
            damaged training state or dataset shard, or a teacher that skips too many pairs.
    """
    out = Path(cfg.out)
    architecture = _architecture(cfg)
    state = _read_resume_point(out / STATE, architecture)
    open_run(out, _settings(cfg))
    recipe = read_recipe(cfg.dataset_root)
    train_tasks = recipe.train_tasks
    valid_tasks = recipe.valid_tasks if cfg.valid_every else ()

    # --- pairs and labels: drawn once, then read back from the query tables ---
    if state is None:
        train_queries, adapt_queries, heldout_queries = _draw_queries(cfg, train_tasks, valid_tasks)
        train_queries.save(out / TRAIN_QUERIES)
        if valid_tasks:
            adapt_queries.save(out / ADAPT_QUERIES)
            heldout_queries.save(out / HELDOUT_QUERIES)
    else:
        train_queries = QueryTable.load(out / TRAIN_QUERIES)
        if valid_tasks:
            adapt_queries, heldout_queries = QueryTable.load(out / ADAPT_QUERIES), QueryTable.load(out / HELDOUT_QUERIES)
    train_pairs = [pairs for (pairs,) in _gather(cfg, "train", [train_queries]).values()]
    valid_pairs = _gather(cfg, "valid", [adapt_queries, heldout_queries]) if valid_tasks else {}

    # --- model, meta-learner, resume point ---
    model = RewardEnsemble(hidden_dim=cfg.hidden_dim, num_members=cfg.ensemble_size, seed=cfg.seed)
    learner = MetaLearner(model, cfg.algorithm, cfg.inner_lr, cfg.inner_steps, cfg.outer_lr, cfg.inner_optimizer,
                          cfg.learn_inner_lr)
    sampler = seeded_generator(cfg.seed, _SAMPLER_STREAM)
    history: list[dict[str, float]] = []
    valid_history: list[dict[str, float]] = []
    if state is not None:
        learner.load_state_dict(state["learner"])
        learner.outer_optimizer.load_state_dict(state["outer_optimizer"])
        sampler.set_state(state["sampler"])
        history, valid_history = state["history"], state["valid_history"]
    if len(history) > cfg.outer_steps:
        raise ValueError(f"run {out} has taken {len(history)} outer steps already, outer_steps={cfg.outer_steps} asked")
    adapt_lr = list(learner.inner_lrs) if cfg.learn_inner_lr else cfg.inner_lr

    # --- the loop: meta-batch, outer step, validate, checkpoint, log ---
    bar = tqdm(range(len(history), cfg.outer_steps), initial=len(history), total=cfg.outer_steps,
               desc=f"pretrain {cfg.algorithm}", unit="step", disable=not cfg.progress)
    for step in bar:
        start = time.perf_counter()
        metrics = learner.outer_step(_task_batches(train_pairs, cfg, sampler)).flatten_keys("/")
        row = {"step": step + 1, **{column: metrics[column.removeprefix("train/")].item() for column in _LOG_COLUMNS[1:-1]}}
        row["time/step_s"] = time.perf_counter() - start
        history.append(row)
        if cfg.valid_every and (step + 1) % cfg.valid_every == 0:
            valid_history.append({"step": step + 1, **_validate(learner, valid_pairs, cfg.valid_adapt_steps, adapt_lr)})
            bar.set_postfix(val_post_accuracy=f"{valid_history[-1]['val/post_adaptation/accuracy']:.3f}")
        if (step + 1) % cfg.checkpoint_every == 0 or step + 1 == cfg.outer_steps:
            _save_state(out / STATE, learner, sampler, history, valid_history)  # the resume point goes first
            _save_model(out, learner)
            _write_logs(out, history, valid_history)
    # A kill between the state and the files after it leaves them one checkpoint behind: catch up.
    _save_model(out, learner)
    _write_logs(out, history, valid_history)
    return PretrainRun(learner, train_queries, history, valid_history)
