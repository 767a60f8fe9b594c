"""Preference data: segments and pairs of episodes, simulated teachers, stored query tables.

Choosing which pairs to ask about needs a reward model: :mod:`pipeline.preferences.query_selection`.
"""
from pipeline.preferences.queries import LABEL_VALUES, QUERY_SCHEMA, QueryTable, check_labels
from pipeline.preferences.segments import (
    DEFAULT_SEGMENT_LENGTH,
    HS22_DISCOUNT,
    SEGMENT_KEYS,
    gather_segments,
    sample_pairs,
    segment_return,
    segment_starts,
)
from pipeline.preferences.teachers import TEACHER_PRESETS, Teacher, make_teacher, segment_return_scale
from pipeline.preferences.pairs import label_pairs, split_episodes

__all__ = [
    "DEFAULT_SEGMENT_LENGTH",
    "HS22_DISCOUNT",
    "SEGMENT_KEYS",
    "segment_starts",
    "sample_pairs",
    "gather_segments",
    "segment_return",
    "Teacher",
    "TEACHER_PRESETS",
    "make_teacher",
    "segment_return_scale",
    "QUERY_SCHEMA",
    "LABEL_VALUES",
    "QueryTable",
    "check_labels",
    "split_episodes",
    "label_pairs",
]
