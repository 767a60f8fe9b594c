"""The on-disk format of an episode dataset, and its loader.

A dataset is a folder::

    metadata.json          schema version, task, seeds, policy mix, package versions, shards
    shards/00000/ ...      one tensordict memmap per shard, batch shape [episodes, steps]

Each shard is written under a temporary name and renamed into place, and
``metadata.json`` is replaced atomically after it, so a shard listed in the metadata
is complete. Loading memory-maps the shards (nothing is read until used) after
checking the schema, the listed shards, every file's size and that no shard holds a pickle.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from pipeline.io import refuse_pickles

__all__ = [
    "SCHEMA_VERSION",
    "STEP_KEYS",
    "STEP_BYTES",
    "dataset_bytes",
    "DatasetError",
    "EpisodeDataset",
    "load_episodes",
]

SCHEMA_VERSION = 1
METADATA = "metadata.json"
SHARDS = "shards"

#: Keys of every step, with their trailing shape and dtype.
STEP_KEYS: dict[Any, tuple[tuple[int, ...], torch.dtype]] = {
    "observation": ((39,), torch.float32),
    "action": ((4,), torch.float32),
    "step_count": ((1,), torch.int64),
    "goal_index": ((1,), torch.int64),
    "episode": ((1,), torch.int64),
    "policy": ((1,), torch.int64),
    ("next", "observation"): ((39,), torch.float32),
    ("next", "reward"): ((1,), torch.float32),
    ("next", "done"): ((1,), torch.bool),
    ("next", "terminated"): ((1,), torch.bool),
    ("next", "truncated"): ((1,), torch.bool),
    ("next", "success"): ((1,), torch.float32),
}


def _key_bytes(shape: tuple[int, ...], dtype: torch.dtype) -> int:
    return math.prod(shape) * torch.empty((), dtype=dtype).element_size()


#: bytes of one stored step: every key of :data:`STEP_KEYS`, one memmap file each.
STEP_BYTES = sum(_key_bytes(shape, dtype) for shape, dtype in STEP_KEYS.values())


def dataset_bytes(episodes: int, steps: int) -> int:
    """The size of ``episodes`` episodes of ``steps`` steps: on disk, and in memory once read whole (``episodes()``)."""
    return episodes * steps * STEP_BYTES


class DatasetError(ValueError):
    """A dataset on disk that is missing, corrupt, truncated or of another schema."""


def read_metadata(root: Path) -> dict:
    path = Path(root) / METADATA
    if not path.is_file():
        raise DatasetError(f"no dataset at {root}: {METADATA} is missing")
    try:
        metadata = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DatasetError(f"corrupt dataset metadata {path}: {error}") from None
    version = metadata.get("schema_version") if isinstance(metadata, dict) else None
    if version != SCHEMA_VERSION:
        raise DatasetError(f"dataset {root} has schema version {version!r}; this rewardpipe reads version {SCHEMA_VERSION}")
    return metadata


def _check_file_sizes(path: Path, episodes: int, steps: int) -> None:
    # Checked before mapping: mapping a short file silently extends it with zeros.
    for key, (shape, dtype) in STEP_KEYS.items():
        name = key if isinstance(key, str) else "/".join(key)
        file = path / f"{name}.memmap"
        expected = episodes * steps * _key_bytes(shape, dtype)
        if not file.is_file():
            raise DatasetError(f"corrupt shard {path}: {file.relative_to(path)} is missing")
        actual = file.stat().st_size
        if actual != expected:
            raise DatasetError(f"truncated shard {path}: {file.relative_to(path)} has {actual} bytes, expected {expected}")


def _load_shard(path: Path, episodes: int, steps: int) -> TensorDict:
    refuse_pickles(path)
    _check_file_sizes(path, episodes, steps)
    try:
        shard = TensorDict.load_memmap(path, allow_pickle=False)
    except Exception as error:  # tensordict raises several types on a damaged folder
        raise DatasetError(f"corrupt shard {path}: {type(error).__name__}: {_first_line(error)}") from None
    if tuple(shard.batch_size) != (episodes, steps):
        raise DatasetError(f"corrupt shard {path}: batch shape {tuple(shard.batch_size)}, metadata says {(episodes, steps)}")
    for key, (shape, dtype) in STEP_KEYS.items():
        value = shard.get(key, None)
        if value is None or tuple(value.shape[2:]) != shape or value.dtype != dtype:
            found = "missing" if value is None else f"{value.dtype}{list(value.shape)}"
            raise DatasetError(f"corrupt shard {path}: {key!r} is {found}, expected {dtype}{[episodes, steps, *shape]}")
    return shard


def _first_line(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return lines[0] if lines else ""


@dataclass
class EpisodeDataset:
    """A dataset folder with its metadata and memory-mapped shards."""

    root: Path
    metadata: dict
    shards: list[TensorDict]

    @property
    def num_episodes(self) -> int:
        return sum(shard.batch_size[0] for shard in self.shards)

    @property
    def policy_labels(self) -> list[str]:
        return self.metadata["policy_labels"]

    def episodes(self) -> TensorDict:
        """All episodes in memory, batch shape ``[num_episodes, steps]``."""
        if not self.shards:
            raise DatasetError(f"dataset {self.root} holds no complete shard yet")
        return torch.cat([shard.to_tensordict() for shard in self.shards], dim=0)


def load_episodes(root: str | os.PathLike) -> EpisodeDataset:
    """Open a dataset written by :func:`pipeline.data.collect_episodes`, checking every shard.

    Raises:
        DatasetError: one line naming the missing, corrupt or truncated part.
    """
    root = Path(root)
    metadata = read_metadata(root)
    steps = metadata["max_episode_steps"]
    shards = [
        _load_shard(root / SHARDS / shard["name"], shard["episodes"], steps)
        for shard in metadata["shards"]
    ]
    return EpisodeDataset(root, metadata, shards)
