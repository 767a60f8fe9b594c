"""Pre-train a reward ensemble across a preference set's training tasks: the report's first phase.

The job reads top to bottom: pairs of every training task drawn once and labelled by the
teacher (stored as a query table, so reruns and later stages see the same pairs), the
validation tasks' adaptation and held-out pairs, the ensemble and its
:class:`~pipeline.meta.MetaLearner`, then TorchRL's ``Trainer`` (:func:`make_pretrain_trainer`)
and its resume point. The Trainer's "collector" is :class:`MetaBatchCollector`: each outer
step draws ``tasks_per_step`` training tasks and, per task, disjoint support and query
minibatches from its pairs, with one seeded generator whose state is checkpointed (with
``mirror_tasks``, each training task's mirror image in y is one more task: :func:`mirrored`). The
learner is the Trainer's loss module: its ``loss_meta`` has the meta-gradient as its
gradient, so ``DefaultOptimizationStepper`` (backward, ``grad_norm``, the outer optimiser's
step) is one outer step. Files in ``out``::

    config.yaml                         the run's config: what a resumed run must match (outer_steps may grow)
    queries_train.safetensors           every training task's pairs with the teacher's labels (QueryTable)
    queries_valid_adapt.safetensors     K teacher-labelled pairs per valid task, to adapt on
    queries_valid_heldout.safetensors   oracle-labelled pairs of each valid task's held-out episodes
    checkpoints/                        the resume point (torchrl.checkpoint, newest only): learner, outer optimiser,
                                        sampler RNG, logger scalars, Trainer counters, RNG; architecture in its manifest
    logs/scalars/                       the CSVLogger's files, one per metric (train/*, val/*, time/step_s)
    reward_ensemble.safetensors         the meta-init (RewardEnsemble.save), for the adaptation stage
    inner_lrs.safetensors               the learned inner step sizes (learn_inner_lr only)
    inits/step-NNNNNN/                  both as they were at each checkpoint's step: the outer steps a user picks
                                        from valid.csv's curve (``adapt init=<out>/inits/step-000300/reward_ensemble.safetensors``)
    log.csv                             per outer step: train/pre_adaptation/* and train/post_adaptation/*
    valid.csv                           per validation: val/pre_adaptation/* and val/post_adaptation/* (means over
                                        the valid tasks), then val/<task>/{pre,post}_adaptation/accuracy per task

``log.csv`` holds the report's Figure 2: the query pairs' loss and accuracy at the meta-init
(pre) and after the inner steps (post), means over the step's tasks. Validation adapts a
copy of the meta-init with :func:`~pipeline.meta.adapt` (``valid_adapt_steps`` SGD steps at
``inner_lr``, or at the learned step sizes) on each valid task's K pairs and scores it on
that task's held-out pairs; the first columns are means over the valid tasks, the last each
task's accuracy before and after adapting (the report's Table 2 is per task). For Reptile with an
Adam inner loop the adaptation is still SGD, the report's adaptation rule.

A meta-batch has batch size ``[]``, so the Trainer counts one frame per outer step: its
``total_frames`` is ``outer_steps`` and the logger's step is the outer step. A resumed run
continues from the newest checkpoint exactly as an uninterrupted one (same meta-batches,
same weights, same logged values).
"""
from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.checkpoint import Checkpoint, CheckpointRotation
from torchrl.record.loggers import CSVLogger
from torchrl.trainers import DefaultOptimizationStepper, Trainer

from pipeline.data.episodes import DatasetError
from pipeline.data.preference_sets import check_preference_data, load_task_episodes, read_recipe
from pipeline.io import load_safetensors, save_safetensors, write_csv_atomic
from pipeline.meta.algorithms import MetaLearner, adapt, meta_batch
from pipeline.preferences import HS22_DISCOUNT, QueryTable, gather_segments, label_pairs, make_teacher, split_episodes
from pipeline.rewards.bradley_terry import evaluate_reward_model
from pipeline.devices import resolve_device
from pipeline.envs import mirror_y
from pipeline.rewards.model import RewardArchitecture, RewardEnsemble
from pipeline.runs import CHECKPOINTS, SeededBatches, checkpoint_frames, logged_rows, open_run, refuse_unsafe_checkpoint, resume, seeded_generator

if TYPE_CHECKING:
    from pipeline.config import PretrainConfig

__all__ = ["PretrainRun", "INNER_LRS_SCHEMA", "MetaBatchCollector", "load_inner_lrs", "make_pretrain_trainer", "meta_training_tasks",
           "mirrored", "preflight", "pretrain_reward_model"]

INNER_LRS_SCHEMA = "rewardpipe.inner_lrs.v1"
MODEL, INNER_LRS, INITS = "reward_ensemble.safetensors", "inner_lrs.safetensors", "inits"
LOG, VALID_LOG = "log.csv", "valid.csv"
TRAIN_QUERIES, ADAPT_QUERIES, HELDOUT_QUERIES = (
    "queries_train.safetensors", "queries_valid_adapt.safetensors", "queries_valid_heldout.safetensors")
_METRICS = ("loss_preference", "preference_nll", "accuracy")
_PHASES = ("pre_adaptation", "post_adaptation")
_LOG_COLUMNS = ("step", *(f"train/{phase}/{name}" for phase in _PHASES for name in _METRICS), "time/step_s")
_VALID_COLUMNS = ("step", *(f"val/{phase}/{name}" for phase in _PHASES for name in _METRICS))


def _valid_columns(valid_tasks) -> tuple[str, ...]:
    """valid.csv's columns: the means over the valid tasks, then each task's accuracy before and after adapting."""
    return _VALID_COLUMNS + tuple(f"val/{task}/{phase}/accuracy" for task in valid_tasks for phase in _PHASES)
_RESUMABLE = ("outer_steps", "checkpoint_every", "progress", "num_threads", "out", "device")  # may differ between a run and its resumption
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


def meta_training_tasks(train_tasks: Sequence[str], exclude: Sequence[str] | None) -> tuple[str, ...]:
    """The set's training tasks less ``exclude`` (e.g. a test task's reversed twin: drawer-close-v3 for drawer-open-v3).

    Examples:
        >>> meta_training_tasks(("reach-v3", "drawer-close-v3"), ["drawer-close-v3"])
        ('reach-v3',)
        >>> meta_training_tasks(("reach-v3",), ["push-v3"])
        Traceback (most recent call last):
        ...
        ValueError: exclude_tasks names push-v3, not a train task of the set (reach-v3)
    """
    unknown = [task for task in exclude or () if task not in train_tasks]
    if unknown:
        raise ValueError(f"exclude_tasks names {', '.join(unknown)}, not a train task of the set ({', '.join(train_tasks)})")
    return tuple(task for task in train_tasks if task not in (exclude or ()))


def _architecture(cfg: PretrainConfig) -> RewardArchitecture:
    return RewardArchitecture(hidden_dim=cfg.hidden_dim, num_members=cfg.ensemble_size)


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


def mirrored(pairs: TensorDictBase) -> TensorDictBase:
    """A task's pairs as its mirror image in y (:func:`~pipeline.envs.mirror_y`), the labels kept: one more training task."""
    observation, action = mirror_y(pairs["observation"], pairs["action"])
    return pairs.clone().set("observation", observation).set("action", action)


def _task_batches(train_pairs: list[TensorDictBase], cfg: PretrainConfig, sampler: torch.Generator) -> list[tuple]:
    """One meta-batch: ``tasks_per_step`` tasks without replacement, disjoint support and query pairs per task."""
    batches = []
    for task in torch.randperm(len(train_pairs), generator=sampler)[: cfg.tasks_per_step].tolist():
        order = torch.randperm(len(train_pairs[task]), generator=sampler)
        support = order[: cfg.support_pairs]
        query = order[cfg.support_pairs : cfg.support_pairs + cfg.query_pairs]
        batches.append((train_pairs[task][support], train_pairs[task][query]))
    return batches


class MetaBatchCollector(SeededBatches):
    """The Trainer's data source: an endless stream of meta-batches, one per outer step.

    Each batch is :func:`~pipeline.meta.algorithms.meta_batch` of :func:`_task_batches` (batch
    size ``[]``: one frame per outer step, so the Trainer's ``total_frames`` is the number of
    outer steps); the sampler's state is checkpointed (:class:`~pipeline.runs.SeededBatches`).
    """

    def __init__(self, train_pairs: list[TensorDictBase], cfg: PretrainConfig, sampler: torch.Generator):
        super().__init__(sampler)
        self.train_pairs, self.cfg = train_pairs, cfg

    def __iter__(self) -> Iterator[TensorDict]:
        while True:
            yield meta_batch(_task_batches(self.train_pairs, self.cfg, self.sampler))


def _validate(learner: MetaLearner, valid_pairs: dict[str, list[TensorDictBase]], steps: int, lr) -> dict[str, float]:
    """Held-out metrics at the meta-init and after :func:`adapt` on each valid task's K pairs: means, and accuracy per task."""
    row = {f"val/{phase}/{name}": 0.0 for phase in _PHASES for name in _METRICS}
    for task, (adapt_pairs, heldout_pairs) in valid_pairs.items():
        adapted = adapt(learner.reward_model, adapt_pairs, steps, lr)
        for phase, model in zip(_PHASES, (learner.reward_model, adapted)):
            means = evaluate_reward_model(model, heldout_pairs, batch_size=1024)
            for name in _METRICS:
                row[f"val/{phase}/{name}"] += means[name].item() / len(valid_pairs)
            row[f"val/{task}/{phase}/accuracy"] = means["accuracy"].item()
    return row


def _save_init(directory: Path, learner: MetaLearner) -> None:
    """The meta-init (and learned step sizes) in ``directory``: what ``adapt init=`` and :func:`load_inner_lrs` read."""
    directory.mkdir(parents=True, exist_ok=True)
    learner.reward_model.save(directory / MODEL)
    if len(learner.inner_lrs):
        names = [name for name, _ in learner.reward_model.named_parameters()]
        save_safetensors(directory / INNER_LRS, dict(zip(names, learner.inner_lrs)), {"schema": INNER_LRS_SCHEMA})


def _write_outputs(out: Path, learner: MetaLearner, logger: CSVLogger, valid_columns: tuple[str, ...], step: int) -> None:
    """The meta-init, newest and as of ``step`` (``inits/``), and the wide log.csv / valid.csv tables."""
    _save_init(out, learner)
    _save_init(out / INITS / f"step-{step:06d}", learner)
    write_csv_atomic(out / LOG, logged_rows(logger, _LOG_COLUMNS), _LOG_COLUMNS)
    write_csv_atomic(out / VALID_LOG, logged_rows(logger, valid_columns), valid_columns)


def load_inner_lrs(checkpoint: str | os.PathLike, reward_model: RewardEnsemble) -> list[torch.Tensor]:
    """The learned inner step sizes saved beside a Meta-SGD meta-init (``inner_lrs.safetensors``), one per parameter of
    ``reward_model``, or a one-line ``ValueError`` where the run learned none or they do not fit the model."""
    path = Path(checkpoint).parent / INNER_LRS
    if not path.is_file():
        raise ValueError(f"{checkpoint} has no {INNER_LRS} beside it: only a pretrain run with learn_inner_lr=true "
                         f"learns step sizes; adapt it with learned_lr=false")
    tensors, _ = load_safetensors(path, INNER_LRS_SCHEMA)
    shapes = {name: tuple(p.shape) for name, p in reward_model.named_parameters()}
    if {name: tuple(t.shape) for name, t in tensors.items()} != shapes:
        raise ValueError(f"{path} holds step sizes for other parameters than {checkpoint}'s ensemble")
    return [tensors[name] for name in shapes]


def make_pretrain_trainer(cfg: PretrainConfig, learner: MetaLearner, collector: MetaBatchCollector,
                          valid_pairs: dict[str, list[TensorDictBase]]) -> Trainer:
    """TorchRL's Trainer over meta-batches: one batch, one ``DefaultOptimizationStepper`` step on ``loss_meta``.

    Hooks, in the order they run each outer step: ``pre_optim_steps`` starts the step's clock;
    ``post_optim_complete_log`` logs ``train/*`` (the step's pre/post-adaptation query metrics,
    ``train/grad_norm``) and ``time/step_s``; ``post_steps_log`` validates every
    ``valid_every`` steps (``val/*``) and, every ``checkpoint_every`` steps, writes the model
    and the CSV tables just before the Trainer's checkpoint of the same step. Everything goes
    through a CSVLogger against the step (``out/logs/scalars``). The checkpoint
    (``out/checkpoints``, ``torchrl.checkpoint``) holds the learner, its outer optimiser, the
    collector's sampler, the logger's scalars, the Trainer's counters and the global RNG.
    """
    out = Path(cfg.out)
    architecture = dataclasses.asdict(learner.reward_model.architecture)
    trainer = Trainer(
        collector=collector,
        total_frames=cfg.outer_steps,
        frame_skip=1,
        optim_steps_per_batch=1,
        loss_module=learner,
        optimizer=learner.outer_optimizer,
        optimization_stepper=DefaultOptimizationStepper(),
        clip_norm=None,  # no clipping (the report's outer step); grad_norm is still logged
        logger=CSVLogger(exp_name="logs", log_dir=str(out)),
        log_interval=0,  # every metric at every step
        progress_bar=cfg.progress,
        checkpoint=Checkpoint(),
        checkpoint_rotation=CheckpointRotation(out / CHECKPOINTS, keep_last=1),
        checkpoint_metadata=lambda trainer: {"architecture": architecture},  # read before work on resumption
        save_trainer_interval=cfg.checkpoint_every - 1,  # the Trainer saves once more than this many steps passed
        auto_log_optim_steps=False,
    )
    adapt_lr = list(learner.inner_lrs) if cfg.learn_inner_lr else cfg.inner_lr
    clock, on_bar = {}, {}  # on_bar: the one metric per stage shown on the progress bar, logged by its own hook

    def start_clock() -> None:
        clock["start"] = time.perf_counter()

    def log_step(optim_steps: int, losses: TensorDictBase) -> dict:
        row = {f"train/{key}": value.item() for key, value in losses.exclude("loss_meta").flatten_keys("/").items()}
        on_bar["train/post_adaptation/accuracy"] = row.pop("train/post_adaptation/accuracy")
        return {**row, "time/step_s": time.perf_counter() - clock["start"]}

    def validate(batch) -> dict | None:
        if not cfg.valid_every or trainer.collected_frames % cfg.valid_every:
            return None
        row = _validate(learner, valid_pairs, cfg.valid_adapt_steps, adapt_lr)
        on_bar["val/post_adaptation/accuracy"] = row.pop("val/post_adaptation/accuracy")
        return row

    def show_on_bar(*args) -> dict | None:
        return {**on_bar, "log_pbar": True} if on_bar else None

    def write_outputs(batch) -> None:
        on_bar.clear()
        if trainer.collected_frames % cfg.checkpoint_every == 0 or trainer.collected_frames == cfg.outer_steps:
            _write_outputs(out, learner, trainer.logger, _valid_columns(valid_pairs), trainer.collected_frames)

    trainer.register_op("pre_optim_steps", start_clock)
    trainer.register_op("post_optim_complete_log", log_step)
    trainer.register_op("post_steps_log", validate)
    trainer.register_op("post_steps_log", show_on_bar)
    trainer.register_op("post_steps_log", write_outputs)
    return trainer


def pretrain_reward_model(cfg: PretrainConfig) -> PretrainRun:
    """Run (or resume) ``rewardpipe pretrain``: see the module docstring for what is written.

    Raises:
        ValueError: one line, for a run folder of other settings or another architecture, a
            damaged checkpoint or dataset shard, or a teacher that skips too many pairs.
    """
    out = Path(cfg.out)
    torch.set_num_threads(cfg.num_threads)
    steps_taken = checkpoint_frames(out, _architecture(cfg))
    if steps_taken > cfg.outer_steps:
        raise ValueError(f"run {out} has taken {steps_taken} outer steps already, outer_steps={cfg.outer_steps} asked")
    resuming = steps_taken > 0
    open_run(out, cfg, _RESUMABLE)
    recipe = read_recipe(cfg.dataset_root)
    train_tasks = meta_training_tasks(recipe.train_tasks, cfg.exclude_tasks)
    valid_tasks = recipe.valid_tasks if cfg.valid_every else ()

    # --- pairs and labels: drawn once, then read back from the query tables ---
    if not resuming:
        train_queries, adapt_queries, heldout_queries = _draw_queries(cfg, train_tasks, valid_tasks)
        train_queries.save(out / TRAIN_QUERIES)
        if valid_tasks:
            adapt_queries.save(out / ADAPT_QUERIES)
            heldout_queries.save(out / HELDOUT_QUERIES)
    else:
        train_queries = QueryTable.load(out / TRAIN_QUERIES)
        if valid_tasks:
            adapt_queries, heldout_queries = QueryTable.load(out / ADAPT_QUERIES), QueryTable.load(out / HELDOUT_QUERIES)
    device = resolve_device(cfg.device)
    train_pairs = [pairs.to(device) for (pairs,) in _gather(cfg, "train", [train_queries]).values()]
    if cfg.mirror_tasks:
        train_pairs += [mirrored(pairs) for pairs in train_pairs]
    valid_pairs = {task: [pairs.to(device) for pairs in tables]
                   for task, tables in (_gather(cfg, "valid", [adapt_queries, heldout_queries]) if valid_tasks else {}).items()}

    # --- model, meta-learner, meta-batches, the Trainer and its resume point ---
    model = RewardEnsemble(hidden_dim=cfg.hidden_dim, num_members=cfg.ensemble_size, seed=cfg.seed).to(device)
    learner = MetaLearner(model, cfg.algorithm, cfg.inner_lr, cfg.inner_steps, cfg.outer_lr, cfg.inner_optimizer,
                          cfg.learn_inner_lr)
    collector = MetaBatchCollector(train_pairs, cfg, seeded_generator(cfg.seed, _SAMPLER_STREAM))
    trainer = make_pretrain_trainer(cfg, learner, collector, valid_pairs)
    resume(trainer)

    # --- the outer steps; SIGINT/SIGTERM stop after the current one with a checkpoint ---
    if trainer.collected_frames < cfg.outer_steps:
        with trainer.stop_on_signal():
            trainer.train()
    # A kill between the checkpoint and the files, or a stop by signal, leaves them behind: catch up.
    valid_columns = _valid_columns(valid_pairs)
    _write_outputs(out, learner, trainer.logger, valid_columns, trainer.collected_frames)
    return PretrainRun(learner, train_queries, logged_rows(trainer.logger, _LOG_COLUMNS),
                       logged_rows(trainer.logger, valid_columns))


def preflight(cfg: PretrainConfig) -> None:
    """``rewardpipe pretrain``'s checks before it starts: the set's train (and valid) tasks, complete; a poisoned
    checkpoint to resume is refused now."""
    recipe = read_recipe(cfg.dataset_root)
    tasks = meta_training_tasks(recipe.train_tasks, cfg.exclude_tasks)
    if not tasks:
        raise DatasetError(f"preference set {cfg.dataset_root} has no train tasks to meta-train on "
                           f"(exclude_tasks={cfg.exclude_tasks})")
    if cfg.tasks_per_step > len(tasks) * (2 if cfg.mirror_tasks else 1):
        raise ValueError(f"tasks_per_step={cfg.tasks_per_step} exceeds the {len(tasks)} train tasks "
                         f"of {cfg.dataset_root} meta-trained on" + (" (twice that with their mirror images)" if cfg.mirror_tasks else ""))
    if cfg.valid_every and not recipe.valid_tasks:
        raise DatasetError(f"preference set {cfg.dataset_root} has no valid tasks; set valid_every=0 to skip validation")
    check_preference_data(cfg.dataset_root, ["train"], tasks, cfg.segment_length, recipe)
    if cfg.valid_every:
        check_preference_data(cfg.dataset_root, ["valid"], recipe.valid_tasks, recipe=recipe)
    refuse_unsafe_checkpoint(Path(cfg.out) / CHECKPOINTS)
