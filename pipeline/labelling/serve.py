"""``rewardpipe label``: serve one query table to a person until every query is answered."""
from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.data.preference_sets import check_preference_data
from pipeline.labelling.answers import AnswerLog, read_answers, show_sides
from pipeline.labelling.clips import RenderSettings, ReplayRenderer, check_camera
from pipeline.labelling.server import LabelServer, Session
from pipeline.preferences import QueryTable

if TYPE_CHECKING:
    from pipeline.config import LabelConfig

__all__ = ["LabelSummary", "answers_path", "preflight", "serve_table"]


@dataclass(frozen=True)
class LabelSummary:
    path: Path
    count: int
    total: int
    skipped: int


def answers_path(cfg: LabelConfig) -> Path:
    """``cfg.answers``, or ``answers.jsonl`` next to the queries file."""
    return Path(cfg.answers) if cfg.answers else Path(cfg.queries).with_name("answers.jsonl")


def serve_table(cfg: LabelConfig, on_ready: Callable[[str], None] | None = None) -> LabelSummary:
    """Serve ``cfg.queries`` on ``cfg.host:cfg.port``, resuming at its first unanswered query.

    Each query's segment 0 is shown left or right by a coin from ``(cfg.side_seed, session)``
    (:func:`~pipeline.labelling.answers.show_sides`); the answers log the pairs as shown, and
    :func:`~pipeline.labelling.answers.apply_answers` reads them back onto the table's sides.
    Returns when every query is answered (``exit_when_done``) or on Ctrl-C / SIGTERM;
    ``on_ready`` is called with the page's URL once the server listens.
    """
    table = QueryTable.load(cfg.queries)
    name = cfg.session or Path(cfg.queries).name.removesuffix(".safetensors")
    settings = RenderSettings(cfg.width, cfg.height, cfg.camera, cfg.frame_stride)
    log = AnswerLog(answers_path(cfg))
    server = LabelServer(log, cfg.host, cfg.port, cfg.fps, cfg.render_ahead)
    shown, _ = show_sides(table, name, cfg.side_seed)
    server.publish(Session(name, shown, ReplayRenderer(cfg.dataset_root, cfg.split, table.tasks[0], settings, cfg.tolerance)))
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
    server.start()
    print(f"labelling {len(server.pending(name))} of {len(table)} queries of {table.tasks[0]} at {server.url} "
          f"(answers: {log.path}); Ctrl-C stops, the same command resumes", flush=True)
    if on_ready is not None:
        on_ready(server.url)
    try:
        while not stop.is_set():  # checked every 0.1 s: SIGTERM stops the server within a second
            if cfg.exit_when_done and server.wait(name, timeout=0.1):
                break
            if not cfg.exit_when_done:
                stop.wait(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        log.close()
    answered = log.answers(name)
    skipped = sum(answer.label == "skip" for answer in answered.values())
    return LabelSummary(log.path, len(answered), len(table), skipped)


def preflight(cfg: LabelConfig) -> None:
    """``rewardpipe label``'s checks before it serves: the query table (one task, a camera that shows it), its
    task's data, complete, and the answers so far."""
    table = QueryTable.load(cfg.queries)
    if len(table.tasks) != 1:
        raise ValueError(f"{cfg.queries} holds queries of {', '.join(table.tasks)}; label one task's table at a time")
    check_camera(table.tasks[0], cfg.camera)
    check_preference_data(cfg.dataset_root, [cfg.split], [table.tasks[0]])
    read_answers(answers_path(cfg))  # a damaged or foreign answers file is reported now, not once Hydra has started
