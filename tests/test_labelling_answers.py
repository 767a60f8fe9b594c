"""The answer log: durable appends, reading back, a crash's partial line, applying answers to a query table."""
import math
import os

import pytest
import torch
from tensordict import TensorDict

from pipeline.labelling.answers import AnswerLog, apply_answers, new_answer, read_answers, show_sides
from pipeline.preferences import QueryTable

TASK = "drawer-open-v3"


@pytest.fixture
def table():
    pairs = TensorDict({"episode_index": torch.tensor([[0, 1], [2, 3], [4, 5], [6, 7]]),
                        "start": torch.tensor([[0, 4], [4, 0], [0, 0], [8, 4]])}, [4])
    return QueryTable.from_pairs(TASK, pairs, segment_length=4, first_query_id=10)


def test_appends_are_fsynced_and_read_back_in_order(table, tmp_path, monkeypatch):
    synced = []
    monkeypatch.setattr(os, "fsync", lambda fd: synced.append(fd))
    log = AnswerLog(tmp_path / "a" / "answers.jsonl")
    for row, label in enumerate(["left", "right", "equal", "skip"]):
        log.append(new_answer("batch", table, row, label))
        assert len(synced) == row + 1  # on disk before append returns
    log.close()
    answers = read_answers(tmp_path / "a" / "answers.jsonl")
    assert [(a.query_id, a.label, a.value) for a in answers] == [(10, "left", 1.0), (11, "right", 0.0), (12, "equal", 0.5), (13, "skip", None)]
    assert answers[1].episode_index == (2, 3) and answers[1].start == (4, 0) and answers[1].task == TASK
    assert read_answers(tmp_path / "missing.jsonl") == []


def test_a_partial_last_line_is_ignored_and_cut_on_reopen(table, tmp_path):
    path = tmp_path / "answers.jsonl"
    log = AnswerLog(path)
    log.append(new_answer("batch", table, 0, "left"))
    log.close()
    whole = path.read_bytes()
    path.write_bytes(whole + b'{"session": "batch", "query_id": 11, "lab')  # a crash mid-write: never acknowledged
    assert [a.query_id for a in read_answers(path)] == [10]
    log = AnswerLog(path)
    assert path.read_bytes() == whole and list(log.answers("batch")) == [10]
    log.append(new_answer("batch", table, 1, "right"))
    log.close()
    assert [(a.query_id, a.label) for a in read_answers(path)] == [(10, "left"), (11, "right")]


def test_a_damaged_complete_line_is_a_one_line_error(table, tmp_path):
    path = tmp_path / "answers.jsonl"
    path.write_text(new_answer("batch", table, 0, "left").to_json() + "\n" + '{"label": "up"}\n')
    with pytest.raises(ValueError, match=r"answers.jsonl: line 2 is not an answer: not an answer record \(label must be one of left, right, equal, skip\)"):
        read_answers(path)
    with pytest.raises(ValueError, match="label must be one of left, right, equal, skip, got 'up'"):
        new_answer("batch", table, 0, "up")


def test_answers_label_the_table_by_id_and_pair(table, tmp_path):
    answers = [new_answer("batch", table, 0, "right"), new_answer("batch", table, 2, "skip"),
               new_answer("batch", table, 3, "equal"), new_answer("batch", table, 0, "left")]  # the last answer counts
    labelled, keep = apply_answers(table, answers)
    assert labelled.teachers == ("oracle", "person") and labelled.rows["teacher_id"].tolist() == [1, 1, 1, 1]
    labels = labelled.rows["label"].tolist()
    assert labels[0] == 1.0 and math.isnan(labels[1]) and math.isnan(labels[2]) and labels[3] == 0.5
    assert keep.tolist() == [True, False, False, True]
    other = QueryTable.from_pairs(TASK, table.rows[[1, 0, 2, 3]].select("episode_index", "start"), 4, first_query_id=10)
    with pytest.raises(ValueError, match=r"the answer to query 10 is about drawer-open-v3 episodes \[0, 1\] from \[0, 4\], the table's "
                                         r"query 10 about drawer-open-v3 episodes \[2, 3\] from \[4, 0\]: the answers are to another query table"):
        apply_answers(other, answers)


def test_answers_to_pairs_shown_the_other_way_round_read_back_as_one_minus(table):
    shown, swapped = show_sides(table, "batch", side_seed=3)
    again, same = show_sides(table, "batch", side_seed=3)
    assert swapped.tolist() == same.tolist() and torch.equal(shown.rows["episode_index"], again.rows["episode_index"])
    assert 0 < swapped.sum() < len(table)  # this seed shows some pairs each way
    for row in range(len(table)):
        expected = table.rows["episode_index"][row].flip(0) if swapped[row] else table.rows["episode_index"][row]
        assert shown.rows["episode_index"][row].tolist() == expected.tolist()
    answers = [new_answer("batch", shown, row, label) for row, label in enumerate(["left", "right", "equal", "skip"])]
    labelled, keep = apply_answers(table, answers)
    shown_values = [1.0, 0.0, 0.5]
    expected = [1.0 - v if s else v for v, s in zip(shown_values, swapped.tolist())]
    assert labelled.rows["label"][:3].tolist() == expected and math.isnan(labelled.rows["label"][3])
    assert keep.tolist() == [True, True, True, False]
    unshown, none_swapped = show_sides(table, "batch", side_seed=None)
    assert unshown is table and not none_swapped.any()
