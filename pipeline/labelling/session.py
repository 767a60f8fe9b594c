"""A person as a teacher of the online loop: the same call as :meth:`~pipeline.preferences.Teacher.label`.

:class:`HumanLabeler` publishes the queries of one call as a session of a running
:class:`~pipeline.labelling.server.LabelServer`, waits for the person's answers and returns
``(labels, keep)`` like a simulated teacher. What happens to queries still unanswered after
``timeout_s`` is the ``on_timeout`` policy: ``skip`` them (``keep`` False), or let a
simulated ``teacher`` label them from their true rewards. Answers are in the server's answer
log. Default session names are unique per labeler (``<name>-<start time>-NNNN``); a call that
passes the ``session`` of an earlier call (e.g. the same feedback round after a resumed run)
reuses what was already answered, and must then ask about the same pairs (else a one-line
``ValueError``).

Side bias: with ``side_seed``, each query shows its segment 0 on the left or the right by a
coin drawn from ``(side_seed, session name)`` (:func:`~pipeline.labelling.answers.show_sides`;
the same session gets the same sides after a restart); the published table and the answer
log hold the pair as shown, and the labels returned are in the caller's order.
"""
from __future__ import annotations

import itertools
import time

import torch

from pipeline.labelling.answers import apply_answers, show_sides
from pipeline.labelling.server import LabelServer, SegmentRenderer, Session
from pipeline.preferences import QueryTable, Teacher

__all__ = ["ON_TIMEOUT", "HumanLabeler", "check_human_config"]

ON_TIMEOUT = ("skip", "teacher")


def check_human_config(human, task: str) -> None:
    """One-line errors for a ``feedback.human`` section (configs/train_sac.yaml) that cannot serve ``task``'s clips."""
    from pipeline.labelling.clips import check_camera
    from pipeline.preferences import TEACHER_PRESETS

    human.check("feedback.human.")  # the page's own keys (pipeline.config.preferences.PageConfig)
    if not human.timeout_s > 0:
        raise ValueError(f"feedback.human.timeout_s must be > 0, got {human.timeout_s}")
    if human.on_timeout not in ON_TIMEOUT:
        raise ValueError(f"feedback.human.on_timeout must be one of {', '.join(ON_TIMEOUT)}, got {human.on_timeout!r}")
    if human.on_timeout == "teacher" and human.fallback_teacher not in TEACHER_PRESETS:
        raise ValueError(f"feedback.human.on_timeout=teacher needs feedback.human.fallback_teacher, a simulated "
                         f"teacher ({', '.join(TEACHER_PRESETS)}), got {human.fallback_teacher!r}")
    try:
        check_camera(task, human.camera)
    except ValueError as error:
        raise ValueError(f"feedback.human.{error}") from None


class HumanLabeler:
    """Labels pairs by asking a person on the labelling page.

    Args:
        server (LabelServer): a started server (its answer log is where answers go).
        renderer (SegmentRenderer): renders the segments the query tables name.
        timeout_s (float): how long one call waits for the person.
        on_timeout (str): ``skip`` or ``teacher`` (see the module docstring).
        teacher (Teacher, optional): the fallback of ``on_timeout="teacher"``.
        name (str, optional): prefix of the session names, ``<name>-<start time>-0000``, ``-0001``, ...
        side_seed (int, optional): shows segment 0 left or right at random (see the module docstring);
            ``None``: always left.
    """

    def __init__(self, server: LabelServer, renderer: SegmentRenderer, timeout_s: float, on_timeout: str = "skip",
                 teacher: Teacher | None = None, name: str = "online", side_seed: int | None = None):
        if on_timeout not in ON_TIMEOUT:
            raise ValueError(f"on_timeout must be one of {', '.join(ON_TIMEOUT)}, got {on_timeout!r}")
        if on_timeout == "teacher" and teacher is None:
            raise ValueError("on_timeout='teacher' needs a teacher to fall back to")
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.server, self.renderer, self.timeout_s = server, renderer, timeout_s
        self.on_timeout, self.teacher, self.name, self.side_seed = on_timeout, teacher, name, side_seed
        self._count, self._started = itertools.count(), time.strftime("%Y%m%d-%H%M%S")

    def label(
        self,
        rewards_pair: torch.Tensor,
        generator: torch.Generator | None = None,
        return_scale: float | None = None,
        *,
        queries: QueryTable,
        session: str | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Ask the person about ``queries`` (row ``i`` is the pair of ``rewards_pair[i]``).

        Args:
            rewards_pair (torch.Tensor): ``[P, 2, k]`` true rewards, used only by the ``teacher`` fallback.
            generator, return_scale: passed to the fallback teacher.
            queries (QueryTable): the ``P`` pairs, one task, named as ``renderer`` reads them.
            session (str, optional): the session's name. Defaults to the next ``<name>-<start time>-NNNN``.

        Returns:
            ``labels`` (float32 ``[P]``, 1: segment 0 preferred, 0.5 equal) and ``keep``
            (bool ``[P]``, False for skipped queries and, with ``on_timeout="skip"``, unanswered ones).
        """
        if rewards_pair.shape[0] != len(queries):
            raise ValueError(f"rewards_pair holds {rewards_pair.shape[0]} pairs, queries {len(queries)}")
        name = session or f"{self.name}-{self._started}-{next(self._count):04d}"
        shown, _ = show_sides(queries, name, self.side_seed)
        self.server.publish(Session(name, shown, self.renderer))
        try:
            self.server.wait(name, self.timeout_s)
        finally:
            self.server.withdraw(name)
        answered, keep = apply_answers(queries, list(self.server.log.answers(name).values()))  # back to the caller's sides
        labels = torch.nan_to_num(answered.rows["label"], nan=0.5)
        unanswered = ~torch.tensor([int(q) in self.server.log.answers(name) for q in queries.rows["query_id"]])
        if self.on_timeout == "teacher" and unanswered.any():
            fallback, fallback_keep = self.teacher.label(rewards_pair, generator, return_scale)
            labels = torch.where(unanswered, fallback, labels)
            keep = torch.where(unanswered, fallback_keep, keep)
        return labels, keep
