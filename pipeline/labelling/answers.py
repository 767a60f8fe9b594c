"""A person's answers: one JSON line each, appended, flushed and fsync'd before it is acknowledged.

Adaptation and the online loop read this file directly. A line is::

    {"session": "queries_adapt", "query_id": 7, "label": "left", "value": 1.0, "task": "drawer-open-v3",
     "episode_index": [3, 11], "start": [25, 0], "time": 1765749600.0}

``value`` is the :class:`~pipeline.preferences.QueryTable` label (left = segment 0 preferred = 1,
right = 0, equal = 0.5, skip = null) of the pair as it was shown. The pair is stored with the
id, so answers are never applied to another table's query of the same id, and an answer to a
pair shown the other way round (:func:`show_sides` puts segment 0 on the right for about half
the queries, against a person's side bias) is read back as ``1 - value``. The server answers a submission only
after its line is on disk; a crash while writing can leave only an unacknowledged partial
last line, which :class:`AnswerLog` cuts off when it reopens the file and
:func:`read_answers` ignores.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
import time
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from pipeline.preferences import QueryTable

__all__ = ["LABELS", "Answer", "AnswerLog", "read_answers", "latest_answers", "new_answer", "show_sides", "apply_answers"]

#: label on the page -> QueryTable label (None: skipped, no label).
LABELS: dict[str, float | None] = {"left": 1.0, "right": 0.0, "equal": 0.5, "skip": None}


@dataclass(frozen=True)
class Answer:
    """One submitted answer to query ``query_id`` of ``session``."""

    session: str
    query_id: int
    label: str
    task: str
    episode_index: tuple[int, int]
    start: tuple[int, int]
    time: float

    @property
    def value(self) -> float | None:
        return LABELS[self.label]

    def to_json(self) -> str:
        return json.dumps({**asdict(self), "episode_index": list(self.episode_index), "start": list(self.start),
                           "value": self.value}, sort_keys=True)

    @classmethod
    def from_json(cls, line: str) -> Answer:
        record = json.loads(line)
        if not isinstance(record, dict) or record.get("label") not in LABELS:
            raise ValueError(f"not an answer record (label must be one of {', '.join(LABELS)})")
        return cls(str(record["session"]), int(record["query_id"]), record["label"], str(record["task"]),
                   tuple(int(v) for v in record["episode_index"]), tuple(int(v) for v in record["start"]),
                   float(record["time"]))


def _parse(path: Path, data: bytes) -> tuple[list[Answer], int]:
    """The answers of ``data`` and the length of its complete lines (a partial last line is not counted).

    A partial last line is the start of a JSON object, as a cut write leaves it; other bytes (another
    file given as answers, a pickle) are refused in one line rather than cut off.
    """
    answers, end = [], data.rfind(b"\n") + 1
    if data[end:].strip() and not data[end:].lstrip().startswith(b"{"):
        raise ValueError(f"{path} is not an answers file: its last line is not a JSON record")
    try:
        text = data[:end].decode()
    except UnicodeDecodeError as error:
        raise ValueError(f"{path} is not an answers file (not UTF-8 text: {error})") from None
    for number, line in enumerate(text.splitlines(), start=1):
        if line.strip():
            try:
                answers.append(Answer.from_json(line))
            except (ValueError, KeyError, TypeError) as error:
                raise ValueError(f"{path}: line {number} is not an answer: {error}") from None
    return answers, end


def read_answers(path: str | os.PathLike) -> list[Answer]:
    """Every answer in the file, in submission order; a missing file has none."""
    path = Path(path)
    return _parse(path, path.read_bytes())[0] if path.exists() else []


def latest_answers(answers: list[Answer], session: str | None = None) -> dict[int, Answer]:
    """``query_id -> answer`` (the last one, where a query was answered twice) of one session, or of all."""
    return {answer.query_id: answer for answer in answers if session is None or answer.session == session}


class AnswerLog:
    """The answers file, opened for appending by one process; thread-safe."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        data = self.path.read_bytes() if self.path.exists() else b""
        self._answers, end = _parse(self.path, data)
        self._lock = threading.Lock()
        self._file = open(self.path, "ab")
        if end < len(data):  # a write cut by a crash, never acknowledged
            self._file.truncate(end)
            os.fsync(self._file.fileno())

    def append(self, answer: Answer) -> None:
        """Write one line and return only once it is on disk."""
        with self._lock:
            self._file.write((answer.to_json() + "\n").encode())
            self._file.flush()
            os.fsync(self._file.fileno())
            self._answers.append(answer)

    def answers(self, session: str | None = None) -> dict[int, Answer]:
        with self._lock:
            return latest_answers(self._answers, session)

    def close(self) -> None:
        self._file.close()


def new_answer(session: str, table: QueryTable, row: int, label: str) -> Answer:
    """The answer ``label`` to row ``row`` of ``table``."""
    if label not in LABELS:
        raise ValueError(f"label must be one of {', '.join(LABELS)}, got {label!r}")
    query = table.rows[row]
    return Answer(session, int(query["query_id"]), label, table.tasks[int(query["task_id"])],
                  tuple(query["episode_index"].tolist()), tuple(query["start"].tolist()), time.time())


def show_sides(table: QueryTable, session: str, side_seed: int | None) -> tuple[QueryTable, torch.Tensor]:
    """``table`` as a person sees it, and bool ``swapped`` ``[Q]``: the queries shown with segment 0 on the right.

    Each query's sides are a coin drawn from ``(side_seed, session)``, so the same session shows
    the same sides after a restart; ``side_seed=None`` shows every segment 0 on the left.
    """
    if side_seed is None:
        return table, torch.zeros(len(table), dtype=torch.bool)
    generator = torch.Generator().manual_seed(side_seed * 2**32 + zlib.crc32(session.encode()))
    swapped = torch.rand(len(table), generator=generator) < 0.5
    shown = table.rows.clone()
    for key in ("episode_index", "start"):
        shown[key] = torch.where(swapped[:, None], shown[key].flip(-1), shown[key])
    return dataclasses.replace(table, rows=shown), swapped


def apply_answers(table: QueryTable, answers: list[Answer], teacher: str = "person") -> tuple[QueryTable, torch.Tensor]:
    """``table`` labelled by the answers matched by query id, and bool ``keep`` ``[Q]`` (answered, not skipped).

    An answer about the query's pair shown the other way round gives ``1 - value``. Unanswered
    and skipped queries keep a nan label. Raises a one-line ``ValueError`` when an answer names
    the id of a query with another pair or task (answers to another table).
    """
    by_id = {}
    for answer in answers:
        by_id[answer.query_id] = answer
    labels = torch.full((len(table),), math.nan)
    for row, query in enumerate(table.rows):
        answer = by_id.get(int(query["query_id"]))
        if answer is None:
            continue
        task, episodes, starts = table.tasks[int(query["task_id"])], tuple(query["episode_index"].tolist()), tuple(query["start"].tolist())
        if (answer.task, answer.episode_index, answer.start) == (task, episodes, starts):
            value = answer.value
        elif (answer.task, answer.episode_index, answer.start) == (task, episodes[::-1], starts[::-1]):
            value = None if answer.value is None else 1.0 - answer.value  # shown with segment 0 on the right
        else:
            raise ValueError(f"the answer to query {answer.query_id} is about {answer.task} episodes {list(answer.episode_index)} "
                             f"from {list(answer.start)}, the table's query {answer.query_id} about {task} episodes "
                             f"{list(episodes)} from {list(starts)}: the answers are to another query table")
        labels[row] = math.nan if value is None else value
    return table.with_labels(labels, teacher), ~torch.isnan(labels)
