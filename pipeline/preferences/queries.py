"""A table of labelled (or still unlabelled) queries, stored once and read by every stage.

A query is a pair of segments named by reference, ``(episode index, start)`` for each side
into one task's episode dataset, plus its label and the teacher that gave it. Meta-training,
adaptation and the labelling page all read the same table, so the pairs are never drawn
again and the segments are gathered from the episodes on demand
(:func:`~pipeline.preferences.segments.gather_segments`).

On disk a table is one safetensors file: the columns as tensors, the task and teacher names,
the segment length and a schema tag in its string metadata. Writes are atomic; loading checks
the schema and the labels and raises a one-line ``ValueError`` naming the file.
"""
from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from pipeline.envs import check_task
from pipeline.io import load_safetensors, save_safetensors

__all__ = [
    "QUERY_SCHEMA",
    "LABEL_VALUES",
    "QueryTable",
    "check_labels",
]

QUERY_SCHEMA = "rewardpipe.queries.v1"
LABEL_VALUES = (0.0, 0.5, 1.0)  # 1: segment 0 preferred, 0.5: equally preferable; nan: not labelled yet
# column -> (dtype, shape after the query dim)
_COLUMNS: dict[str, tuple[torch.dtype, tuple[int, ...]]] = {
    "query_id": (torch.int64, ()),
    "task_id": (torch.int64, ()),
    "teacher_id": (torch.int64, ()),
    "episode_index": (torch.int64, (2,)),
    "start": (torch.int64, (2,)),
    "label": (torch.float32, ()),
}


def check_labels(labels: torch.Tensor) -> torch.Tensor:
    """Return ``labels`` if every value is 0, 0.5, 1 or nan (unlabelled), else raise a one-line ``ValueError``."""
    allowed = torch.isnan(labels)
    for value in LABEL_VALUES:
        allowed |= labels == value
    if not allowed.all():
        index = int((~allowed).nonzero()[0, 0])
        raise ValueError(
            f"labels must be one of {LABEL_VALUES} or nan (unlabelled); "
            f"query row {index} has {labels[index].item()}"
        )
    return labels


@dataclass(frozen=True)
class QueryTable:
    """Queries of one segment length, over any number of tasks and teachers.

    Args:
        rows (TensorDictBase): batch ``[Q]`` with int64 ``query_id``, ``task_id`` and
            ``teacher_id`` (indices into ``tasks`` / ``teachers``), int64 ``episode_index``
            and ``start`` of shape ``[Q, 2]``, float32 ``label`` (nan: not labelled yet).
        tasks (tuple of str): Meta-World task names.
        teachers (tuple of str): teacher names (a preset, or e.g. ``"person"``).
        segment_length (int): ``k`` of every segment.

    Examples:
        >>> pairs = TensorDict({"episode_index": torch.tensor([[0, 1]]), "start": torch.tensor([[0, 25]])}, [1])
        >>> table = QueryTable.from_pairs("reach-v3", pairs, segment_length=25, labels=torch.tensor([1.0]), teacher="oracle")
        >>> table.for_task("reach-v3")["label"], len(table)
        (tensor([1.]), 1)
    """

    rows: TensorDictBase
    tasks: tuple[str, ...]
    teachers: tuple[str, ...]
    segment_length: int

    def __post_init__(self):
        object.__setattr__(self, "tasks", tuple(check_task(task) for task in self.tasks))
        object.__setattr__(self, "teachers", tuple(str(teacher) for teacher in self.teachers))
        if len(set(self.tasks)) != len(self.tasks) or len(set(self.teachers)) != len(self.teachers):
            raise ValueError(f"task and teacher names must be unique, got {self.tasks} and {self.teachers}")
        if self.segment_length < 1:
            raise ValueError(f"segment_length must be >= 1, got {self.segment_length}")
        if self.rows.batch_dims != 1:
            raise ValueError(f"rows must have batch shape [Q], got {tuple(self.rows.batch_size)}")
        missing = sorted(set(_COLUMNS) - set(self.rows.keys()))
        if missing:
            raise ValueError(f"query table lacks columns {missing} (needs {sorted(_COLUMNS)})")
        for name, (dtype, shape) in _COLUMNS.items():
            column = self.rows[name]
            if column.dtype != dtype or column.shape[1:] != shape:
                expected = "[" + ", ".join(["Q", *map(str, shape)]) + "]"
                raise ValueError(f"column {name!r} must be {dtype} of shape {expected}, got {column.dtype} {tuple(column.shape)}")
        for name, names in (("task_id", self.tasks), ("teacher_id", self.teachers)):
            ids = self.rows[name]
            if ids.numel() and not (0 <= ids.min() and ids.max() < len(names)):
                raise ValueError(f"column {name!r} must be in [0, {len(names)}), got values up to {ids.max().item()}")
        if self.rows["query_id"].unique().numel() != len(self.rows):
            raise ValueError("query_id must be unique within a table")
        if (self.rows["start"] < 0).any() or (self.rows["episode_index"] < 0).any():
            raise ValueError("episode_index and start must be >= 0")
        check_labels(self.rows["label"])

    def __len__(self) -> int:
        return len(self.rows)

    @classmethod
    def from_pairs(
        cls,
        task: str,
        pairs: TensorDictBase,
        segment_length: int,
        labels: torch.Tensor | None = None,
        teacher: str = "oracle",
        first_query_id: int = 0,
    ) -> QueryTable:
        """A table of one task's pairs (from :func:`~pipeline.preferences.segments.sample_pairs`).

        ``labels=None`` stores the queries unlabelled, for a person to label later;
        query ids are ``first_query_id, first_query_id + 1, ...``.
        """
        num_queries = len(pairs)
        labels = torch.full((num_queries,), math.nan) if labels is None else labels.float()
        if labels.shape != (num_queries,):
            raise ValueError(f"labels must have shape [{num_queries}] (one per pair), got {tuple(labels.shape)}")
        rows = TensorDict(
            {
                "query_id": torch.arange(first_query_id, first_query_id + num_queries),
                "task_id": torch.zeros(num_queries, dtype=torch.int64),
                "teacher_id": torch.zeros(num_queries, dtype=torch.int64),
                "episode_index": pairs["episode_index"].long(),
                "start": pairs["start"].long(),
                "label": labels,
            },
            batch_size=[num_queries],
        )
        return cls(rows, (task,), (teacher,), segment_length)

    @classmethod
    def concat(cls, tables: Sequence[QueryTable]) -> QueryTable:
        """One table from several (e.g. one per task), names merged and ids remapped."""
        if not tables:
            raise ValueError("concat needs at least one table, got none")
        lengths = {table.segment_length for table in tables}
        if len(lengths) != 1:
            raise ValueError(f"tables to concat must share one segment_length, got {sorted(lengths)}")
        tasks = tuple(dict.fromkeys(task for table in tables for task in table.tasks))
        teachers = tuple(dict.fromkeys(teacher for table in tables for teacher in table.teachers))
        parts = []
        for table in tables:
            part = table.rows.copy()
            part["task_id"] = torch.tensor([tasks.index(task) for task in table.tasks])[table.rows["task_id"]]
            part["teacher_id"] = torch.tensor([teachers.index(name) for name in table.teachers])[table.rows["teacher_id"]]
            parts.append(part)
        return cls(torch.cat(parts), tasks, teachers, lengths.pop())

    def for_task(self, task: str) -> TensorDictBase:
        """The rows of one task: ``episode_index`` and ``start`` ready for ``gather_segments``, and ``label``."""
        if task not in self.tasks:
            raise ValueError(f"task {task!r} is not in this query table; it holds {', '.join(self.tasks)}")
        return self.rows[self.rows["task_id"] == self.tasks.index(task)]

    @property
    def labelled(self) -> torch.Tensor:
        """Bool ``[Q]``: which queries have a label."""
        return ~torch.isnan(self.rows["label"])

    def with_labels(self, labels: torch.Tensor, teacher: str) -> QueryTable:
        """The same queries, labelled by ``teacher`` (e.g. what a person entered on the labelling page)."""
        if labels.shape != (len(self),):
            raise ValueError(f"labels must have shape [{len(self)}] (one per query), got {tuple(labels.shape)}")
        teachers = self.teachers if teacher in self.teachers else (*self.teachers, teacher)
        rows = self.rows.copy()
        rows["label"] = labels.float()
        rows["teacher_id"] = torch.full_like(rows["teacher_id"], teachers.index(teacher))
        return QueryTable(rows, self.tasks, teachers, self.segment_length)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the table to one safetensors file, atomically."""
        metadata = {
            "schema": QUERY_SCHEMA,
            "tasks": json.dumps(list(self.tasks)),
            "teachers": json.dumps(list(self.teachers)),
            "segment_length": str(self.segment_length),
        }
        return save_safetensors(path, {name: self.rows[name] for name in _COLUMNS}, metadata)

    @classmethod
    def load(cls, path: str | os.PathLike) -> QueryTable:
        """Read a table written by :meth:`save`; a wrong schema or label raises a one-line ``ValueError``."""
        tensors, metadata = load_safetensors(path, QUERY_SCHEMA)
        missing = sorted({"tasks", "teachers", "segment_length"} - set(metadata))
        if missing:
            raise ValueError(f"{path}: metadata lacks {missing}")
        try:
            num_queries = len(tensors["query_id"]) if "query_id" in tensors else 0
            rows = TensorDict(tensors, batch_size=[num_queries])
            tasks, teachers = json.loads(metadata["tasks"]), json.loads(metadata["teachers"])
            return cls(rows, tuple(tasks), tuple(teachers), int(metadata["segment_length"]))
        except (ValueError, RuntimeError) as err:
            raise ValueError(f"{path}: {str(err).splitlines()[0]}") from None
