"""A run's folder, shared by every command that trains: its settings, its seeding and its resume point.

Every training command reruns into the same folder to resume, so each checks first that the folder
holds a run of the same settings: ``config.yaml``, the job's whole config, compared key by key except
what may change when a run resumes (:func:`check_run_config`). ``rewardpipe train`` (PPO, SAC) checks
before Hydra writes to the run dir and writes the file once its trainer is built (:func:`check_run_dir`,
:func:`write_run_config`); ``train-reward`` and ``pretrain`` check and write it first (:func:`open_run`).

The resume point of every one of them (PPO, SAC, pretrain, train-reward) is TorchRL's Trainer checkpoint in
``checkpoints/`` (:func:`resume`, :func:`refuse_unsafe_checkpoint`; the reward jobs' architecture and progress
are read from its manifest first, :func:`checkpoint_frames`). :func:`seeded_generator` gives each use of
a run's seed its own stream, so that the pairs drawn do not depend on how many shuffles came before.
"""
from __future__ import annotations

import random
from collections.abc import Collection, Sequence
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from torchrl.checkpoint import Checkpoint, CheckpointError, CheckpointRotation
from torchrl.record.loggers import CSVLogger
from torchrl.trainers import Trainer

from pipeline.io import read_config_yaml, refuse_pickles, write_bytes_atomic
from pipeline.resources import check_memory

__all__ = [
    "CHECKPOINTS", "RUN_CONFIG", "RESUMABLE_KEYS", "seed_process", "seeded_generator", "check_run_config", "open_run", "check_run_dir", "check_training_run",
    "write_run_config", "train_in_run_dir", "finished_run", "load_run_config", "refuse_unsafe_checkpoint", "resume", "SeededBatches", "checkpoint_frames", "logged_rows",
]

CHECKPOINTS, RUN_CONFIG = "checkpoints", "config.yaml"
RESUMABLE_KEYS = {"progress", "collector.total_frames", "collector.ray_address", "device"}  # may change when a run resumes
ADDED_KEYS = {  # newer than some run dirs: what their runs had
    "collector.backend": "local", "collector.num_collectors": 1,
    "feedback.prior_fraction": 0.5, "feedback.num_prior_pairs": 0, "reward.preference.output": "tanh",
    "model.critic_layer_norm": False, "loss.n_steps": 1,
}


def seed_process(seed: int, num_threads: int) -> None:
    """Seed Python's, numpy's and torch's global generators and set torch's threads: a learner's first step,
    so that the same seed gives the same networks, goals, actions and minibatches."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.set_num_threads(num_threads)


def seeded_generator(seed: int, stream: int) -> torch.Generator:
    """An independent generator per use of ``seed`` (data draws vs minibatch shuffles)."""
    return torch.Generator().manual_seed(int(np.random.SeedSequence([seed, stream]).generate_state(1)[0]))


def _flat(tree: dict, prefix: str = "") -> dict:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    flat = {}
    for key, value in tree.items():
        flat.update(_flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
    return flat


def check_run_config(run_dir: str | Path, cfg, resumable: Collection[str], folder_key: str = "run_dir") -> None:
    """One-line ``ValueError`` if ``run_dir/config.yaml`` is unreadable or holds a run of other settings than ``cfg``.

    Every key is compared but those in ``resumable``; a key newer than the file compares as :data:`ADDED_KEYS`
    says its runs had. The message names each differing key with both values and the key of the folder.
    """
    path = Path(run_dir) / RUN_CONFIG
    if not path.exists():
        return
    saved = _flat(OmegaConf.to_container(read_config_yaml(path)))
    current = _flat(OmegaConf.to_container(OmegaConf.structured(cfg)))
    changed = [f"{key}: {saved.get(key, ADDED_KEYS.get(key))!r} on disk, {current.get(key)!r} asked"
               for key in sorted(saved.keys() | current.keys())
               if key not in resumable and saved.get(key, ADDED_KEYS.get(key)) != current.get(key)]
    if changed:
        raise ValueError(f"{run_dir} holds a run with other settings ({'; '.join(changed)}); "
                         f"resume it with those or pick another {folder_key}")


def write_run_config(cfg, run_dir: str | Path | None = None) -> None:
    """Write ``cfg`` as ``config.yaml`` in ``run_dir`` (default ``cfg.run_dir``), atomically."""
    run_dir = cfg.run_dir if run_dir is None else run_dir
    write_bytes_atomic(Path(run_dir) / RUN_CONFIG, OmegaConf.to_yaml(OmegaConf.structured(cfg)).encode())


def check_run_dir(cfg) -> None:
    """``rewardpipe train``'s check of ``cfg.run_dir``: its newest checkpoint holds no pickle, its ``config.yaml``
    the same settings but :data:`RESUMABLE_KEYS`. The schemas call it, before Hydra writes to the run dir."""
    refuse_unsafe_checkpoint(Path(cfg.run_dir) / CHECKPOINTS)
    check_run_config(cfg.run_dir, cfg, RESUMABLE_KEYS)


def check_training_run(cfg, memory_bytes: int, **sizes) -> None:
    """``rewardpipe train``'s preflight (PPO's, SAC's): the run's memory estimate fits this machine, its run dir
    can be resumed (:func:`check_run_dir`)."""
    check_memory(memory_bytes, {"env.num_envs": cfg.env.num_envs, "eval.num_episodes": cfg.eval.num_episodes,
                                "collector.frames_per_batch": cfg.collector.frames_per_batch, **sizes})
    check_run_dir(cfg)


def open_run(out: str | Path, cfg, resumable: Collection[str]) -> None:
    """A reward job's start in ``out``: check a run being resumed has ``cfg``'s settings but ``resumable``, or write them."""
    check_run_config(out, cfg, resumable, folder_key="out")
    if not (Path(out) / RUN_CONFIG).exists():
        write_run_config(cfg, out)


def train_in_run_dir(cfg, make_trainer) -> Trainer:
    """Train ``make_trainer(cfg)`` in ``cfg.run_dir``, resuming the run there; returns the finished Trainer.

    The run dir's settings are checked before the trainer is built and ``config.yaml`` written after;
    SIGINT/SIGTERM stop training after the current batch with a checkpoint, so that the same call resumes it.
    """
    check_run_dir(cfg)
    trainer = make_trainer(cfg)
    write_run_config(cfg)
    with trainer.stop_on_signal():
        trainer.train()
    return trainer


def finished_run(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds a training run's config.yaml and a checkpoint at its ``collector.total_frames``.

    Scripts that read a run rebuild its Trainer, and a rebuilt Trainer resumes: it drops the log rows after the
    checkpoint it loads. That is nothing on a finished run and the loss of a running one's newest rows. A folder
    of another program (``benchmarks/plain_sac.py`` writes a config.yaml of its own) is no finished run either.
    """
    if not (run_dir / RUN_CONFIG).is_file():
        return False
    total = read_config_yaml(run_dir / RUN_CONFIG).get("collector", {}).get("total_frames")
    if total is None:
        return False
    frames = [int(path.name.removeprefix("checkpoint-")) for path in (run_dir / CHECKPOINTS).glob("checkpoint-*")]
    return bool(frames) and max(frames) >= int(total)


def load_run_config(run_dir: Path, command: str = "train"):
    """The checked config of the run in ``run_dir``, a run older than some keys included: each key of
    :data:`ADDED_KEYS` that its schema has and its config.yaml lacks reads as what its runs had.

    ``run_dir`` is the folder given, not the one the config.yaml names: a copied or moved run rebuilt by a script
    resumes (and rewrites logs) where it is, never in the folder it was trained in, which may be running still.
    """
    from pipeline.config import schema_of, to_config

    saved = read_config_yaml(run_dir / RUN_CONFIG)
    saved.run_dir = str(run_dir)
    schema = OmegaConf.structured(schema_of(command, saved))
    for key, value in ADDED_KEYS.items():
        section, name = key.rsplit(".", 1)
        node = OmegaConf.select(schema, section)
        in_schema = node is not None and name in node.keys()  # keys() lists the schema's MISSING ones too
        if in_schema and name not in (OmegaConf.select(saved, section) or {}):
            OmegaConf.update(saved, key, value, force_add=True)
    return to_config(command, saved)


def _drop_rows_after(scalars: Path, frames: int) -> None:
    """Remove the CSV rows logged after ``frames`` (by a run killed after its last checkpoint)."""
    for path in scalars.rglob("*.csv"):
        rows = path.read_text().splitlines(keepends=True)
        write_bytes_atomic(path, "".join(row for row in rows if int(row.split(",", 1)[0]) <= frames).encode())


def refuse_unsafe_checkpoint(directory: str | Path) -> None:
    """:func:`~pipeline.io.refuse_pickles` on the newest checkpoint of a rotation ``directory``, if there is one.

    The config checks run it, so a poisoned run is refused before Hydra writes to it; :func:`resume` checks again.
    """
    latest = CheckpointRotation(directory, keep_last=1).latest()
    if latest is not None:
        refuse_pickles(latest)


def resume(trainer: Trainer) -> bool:
    """Restore the newest checkpoint of the Trainer's ``checkpoint_rotation``; ``False`` if there is none.

    Everything the Trainer registered comes back: the policy and critic (with their
    observation statistics), the optimizer, the collector (its frame count and the env
    transforms' state, e.g. the return scaling), every hook with a state (learning-rate
    schedule, next evaluation), the logger's counters and the RNG states. Tensors are read with
    ``weights_only=True``; the checkpoint (replay buffer included) is refused first if it holds
    a pickle, which torchrl's loaders would unpickle. Rows that a CSV logger wrote after the
    checkpoint are dropped, so no frame is logged twice; envs restart with new episodes.
    """
    latest = None if trainer.checkpoint_rotation is None else trainer.checkpoint_rotation.latest()
    if latest is None:
        return False
    refuse_pickles(latest)
    try:
        trainer.load_from_file(latest, weights_only=True)
    except CheckpointError as error:  # e.g. a run of an older rewardpipe, whose Trainer held other parts
        raise ValueError(f"cannot resume from {latest}: {error}; "
                         "resume it with the rewardpipe that wrote it, or pick another run_dir") from None
    if isinstance(trainer.logger, CSVLogger):
        _drop_rows_after(Path(trainer.logger.experiment.log_dir) / "scalars", trainer.collected_frames)
    return True


class SeededBatches:
    """Base of a Trainer's in-memory data source (no env): batches drawn with one seeded ``sampler``.

    The sampler's state is the source's ``state_dict``, which the Trainer's checkpoint holds, so a
    resumed run draws the batches an uninterrupted one would. Subclasses write ``__iter__``.
    """

    init_random_frames = 0  # read by Trainer.train: optimise from the first batch

    def __init__(self, sampler: torch.Generator):
        self.sampler = sampler

    def state_dict(self) -> dict:
        return {"sampler": self.sampler.get_state()}

    def load_state_dict(self, state_dict: dict) -> None:
        self.sampler.set_state(state_dict["sampler"])

    def shutdown(self) -> None:
        pass  # nothing runs in the background


def checkpoint_frames(out: Path, architecture) -> int:
    """Frames (outer steps, pairs) the newest checkpoint in ``out/checkpoints`` was saved at, 0 without one.

    Read from the checkpoint's manifest (JSON) before any work, with the reward model's ``architecture``
    it holds: one-line ``ValueError`` for an unreadable manifest or another architecture.
    """
    latest = CheckpointRotation(out / CHECKPOINTS, keep_last=1).latest()
    if latest is None:
        return 0
    try:
        metadata = Checkpoint.manifest(latest)["metadata"]
        saved, frames = type(architecture)(**metadata["architecture"]), int(metadata["collected_frames"])
    except (CheckpointError, KeyError, TypeError, OSError) as error:
        raise ValueError(f"{latest} is not a readable checkpoint of this job ({error}); delete it to start the run over") from None
    if saved != architecture:
        raise ValueError(f"{latest} holds a checkpoint of {saved}, this run builds {architecture}; pick another out= or delete it")
    return frames


def logged_rows(logger: CSVLogger, columns: Sequence[str]) -> list[dict]:
    """The logger's scalars of ``columns[1:]`` as rows by logged step (``columns[0]``); the logger's state is
    checkpointed with the Trainer, so this is the whole history of a resumed run too."""
    values = {column: dict(logger.experiment.scalars.get(column, [])) for column in columns[1:]}
    steps = sorted(set().union(*(column.keys() for column in values.values())))
    return [{columns[0]: step, **{column: values[column][step] for column in columns[1:]}} for step in steps]
