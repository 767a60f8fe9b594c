"""Segments, pairs and the stored query table."""
import json
import math

import pytest
import torch
from safetensors.torch import save_file
from tensordict import TensorDict

from pipeline.preferences import (
    QUERY_SCHEMA,
    QueryTable,
    check_labels,
    gather_segments,
    sample_pairs,
    segment_return,
    segment_starts,
)


def make_episodes(num_episodes=3, num_steps=12):
    """Observation[e, t] = [1000 e + t, -t]: a gathered value names the step it came from."""
    e = torch.arange(num_episodes).view(-1, 1).float()
    t = torch.arange(num_steps).view(1, -1).float()
    code = 1000 * e + t
    return TensorDict(
        {
            "observation": torch.stack([code, -t.expand_as(code)], dim=-1),
            "action": code.unsqueeze(-1) + 0.5,
            "next": {"reward": (t / 10).expand_as(code).unsqueeze(-1).clone()},
        },
        batch_size=[num_episodes, num_steps],
    )


# ---------------------------------------------------------------- segments and pairs


def test_segment_starts_back_to_back_and_strided():
    assert segment_starts(12, 4).tolist() == [0, 4, 8]
    assert segment_starts(13, 4).tolist() == [0, 4, 8]  # the tail step is unused
    assert segment_starts(10, 4, stride=1).tolist() == [0, 1, 2, 3, 4, 5, 6]
    assert segment_starts(500, 25).numel() == 20 and segment_starts(500, 50).numel() == 10


def test_sample_pairs_shapes_ranges_and_distinct_sides():
    episodes = make_episodes(num_episodes=3, num_steps=12)
    pairs = sample_pairs(episodes, num_pairs=2000, segment_length=4, generator=torch.Generator().manual_seed(0))
    assert pairs.batch_size == (2000,)
    assert pairs["episode_index"].shape == pairs["start"].shape == (2000, 2)
    assert pairs["episode_index"].dtype == torch.int64
    assert set(pairs["episode_index"].unique().tolist()) == {0, 1, 2}
    assert set(pairs["start"].unique().tolist()) == {0, 4, 8}
    same = (pairs["episode_index"][:, 0] == pairs["episode_index"][:, 1]) & (pairs["start"][:, 0] == pairs["start"][:, 1])
    assert not same.any()


def test_sample_pairs_uniform_over_segments():
    # 2 episodes x 3 starts = 6 segments: each side is uniform, so each segment has frequency 1/6.
    pairs = sample_pairs(make_episodes(2, 12), 12000, 4, torch.Generator().manual_seed(1))
    flat = (pairs["episode_index"] * 3 + pairs["start"] // 4).flatten()
    counts = torch.bincount(flat, minlength=6).float()
    n, p = flat.numel(), 1 / 6
    assert ((counts - n * p).abs() < 4 * math.sqrt(n * p * (1 - p))).all()


def test_sample_pairs_is_reproducible_from_the_generator():
    episodes = make_episodes()
    first = sample_pairs(episodes, 50, 4, torch.Generator().manual_seed(7), stride=1)
    again = sample_pairs(episodes, 50, 4, torch.Generator().manual_seed(7), stride=1)
    other = sample_pairs(episodes, 50, 4, torch.Generator().manual_seed(8), stride=1)
    assert torch.equal(first["start"], again["start"]) and torch.equal(first["episode_index"], again["episode_index"])
    assert not torch.equal(first["start"], other["start"])


def test_gather_segments_exact_values():
    episodes = make_episodes(num_episodes=3, num_steps=12)
    pairs = TensorDict({"episode_index": torch.tensor([[0, 2], [1, 1]]), "start": torch.tensor([[0, 5], [8, 2]])}, [2])
    segments = gather_segments(episodes, pairs, segment_length=4)
    assert segments.batch_size == (2,)
    assert segments["observation"].shape == (2, 2, 4, 2)
    assert segments["action"].shape == (2, 2, 4, 1)
    assert segments["next", "reward"].shape == (2, 2, 4, 1)
    assert segments["observation"][..., 0].tolist() == [
        [[0, 1, 2, 3], [2005, 2006, 2007, 2008]],
        [[1008, 1009, 1010, 1011], [1002, 1003, 1004, 1005]],
    ]
    assert segments["observation"][1, 0, :, 1].tolist() == [-8, -9, -10, -11]
    assert segments["action"][0, 1, 0, 0].item() == 2005.5
    assert torch.allclose(segments["next", "reward"][0, 1, :, 0], torch.tensor([0.5, 0.6, 0.7, 0.8]))
    assert torch.equal(segments["start"], pairs["start"])  # the references travel with the tensors


def test_gather_segments_selected_keys():
    segments = gather_segments(make_episodes(), sample_pairs(make_episodes(), 3, 4), 4, keys=["observation"])
    assert set(segments.keys()) == {"episode_index", "start", "observation"}


def test_segment_return_undiscounted_and_discounted():
    rewards = torch.tensor([[1.0, 2.0, 4.0], [0.0, 0.0, 1.0]])
    assert segment_return(rewards).tolist() == [7.0, 1.0]
    assert torch.allclose(segment_return(rewards, discount=0.5), torch.tensor([1 + 1 + 1.0, 0.25]))
    assert torch.allclose(segment_return(rewards, 0.99), torch.tensor([1 + 2 * 0.99 + 4 * 0.99**2, 0.99**2]))


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda e: sample_pairs(e, 5, segment_length=13), r"segment_length must be in \[1, 12\] \(the episode length\), got 13"),
        (lambda e: sample_pairs(e, 5, segment_length=0), r"segment_length must be in \[1, 12\]"),
        (lambda e: sample_pairs(e, 0, 4), r"num_pairs must be >= 1, got 0"),
        (lambda e: sample_pairs(e, 5, 4, stride=0), r"stride must be >= 1 or None"),
        (lambda e: sample_pairs(e[:1], 5, 12), r"a pair needs 2 distinct segments; 1 episode\(s\) of 12 steps hold 1"),
        (lambda e: sample_pairs(e[0], 5, 4), r"episodes must be a TensorDict of batch shape \[E, T\], got \(12,\)"),
        (lambda e: segment_return(torch.ones(3), discount=1.5), r"discount must be in \(0, 1\], got 1.5"),
    ],
)
def test_bad_arguments_raise_one_line_errors(call, message):
    with pytest.raises(ValueError, match=message) as info:
        call(make_episodes())
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    "episode_index, start, message",
    [
        ([[0, 3]], [[0, 0]], r"episode_index must be in \[0, 3\), got values in \[0, 3\]"),
        ([[0, 1]], [[0, 9]], r"start must be in \[0, 8\] for segments of length 4"),
        ([[0, 1]], [[-1, 0]], r"start must be in \[0, 8\]"),
    ],
)
def test_gather_segments_rejects_references_outside_the_episodes(episode_index, start, message):
    pairs = TensorDict({"episode_index": torch.tensor(episode_index), "start": torch.tensor(start)}, [1])
    with pytest.raises(ValueError, match=message):
        gather_segments(make_episodes(), pairs, 4)


# ---------------------------------------------------------------- query table


def reach_table(labels=(1.0, 0.5, 0.0)):
    pairs = TensorDict({"episode_index": torch.tensor([[0, 1], [2, 0], [1, 1]]), "start": torch.tensor([[0, 4], [8, 0], [0, 8]])}, [3])
    return QueryTable.from_pairs("reach-v3", pairs, 4, labels=torch.tensor(labels), teacher="oracle")


def test_query_table_round_trip(tmp_path):
    push = QueryTable.from_pairs(
        "push-v3",
        TensorDict({"episode_index": torch.tensor([[5, 6]]), "start": torch.tensor([[1, 2]])}, [1]),
        4,
        labels=None,
        teacher="person",
        first_query_id=3,
    )
    table = QueryTable.concat([reach_table(), push])
    path = table.save(tmp_path / "queries" / "mt.safetensors")
    assert sorted(p.name for p in path.parent.iterdir()) == ["mt.safetensors"]  # no temp file left behind

    loaded = QueryTable.load(path)
    assert loaded.tasks == ("reach-v3", "push-v3") and loaded.teachers == ("oracle", "person")
    assert loaded.segment_length == 4 and len(loaded) == 4
    assert loaded.rows["query_id"].tolist() == [0, 1, 2, 3]
    assert loaded.labelled.tolist() == [True, True, True, False]
    assert torch.equal(loaded.rows["episode_index"], table.rows["episode_index"])
    assert loaded.for_task("push-v3")["start"].tolist() == [[1, 2]]
    assert loaded.for_task("reach-v3")["label"].tolist() == [1.0, 0.5, 0.0]
    assert loaded.rows["teacher_id"].tolist() == [0, 0, 0, 1]


def test_stored_references_gather_the_same_segments(tmp_path):
    episodes = make_episodes()
    pairs = sample_pairs(episodes, 6, 4, torch.Generator().manual_seed(3))
    path = QueryTable.from_pairs("reach-v3", pairs, 4, torch.ones(6)).save(tmp_path / "q.safetensors")
    table = QueryTable.load(path)
    again = gather_segments(episodes, table.for_task("reach-v3"), table.segment_length)
    assert torch.equal(again["observation"], gather_segments(episodes, pairs, 4)["observation"])
    assert again["label"].tolist() == [1.0] * 6


def test_with_labels_records_the_teacher():
    unlabelled = QueryTable.from_pairs("reach-v3", reach_table().rows, 4, labels=None, teacher="person")
    assert not unlabelled.labelled.any()
    labelled = unlabelled.with_labels(torch.tensor([0.0, 1.0, 0.5]), teacher="mistake")
    assert labelled.teachers == ("person", "mistake") and labelled.rows["teacher_id"].tolist() == [1, 1, 1]
    assert labelled.rows["label"].tolist() == [0.0, 1.0, 0.5]


def test_check_labels():
    labels = torch.tensor([0.0, 0.5, 1.0, math.nan])
    assert check_labels(labels) is labels
    with pytest.raises(ValueError, match=r"labels must be one of \(0.0, 0.5, 1.0\) or nan \(unlabelled\); query row 1 has 0.25"):
        check_labels(torch.tensor([1.0, 0.25]))


def write_raw_table(path, label=(1.0,), **metadata_overrides):
    tensors = {
        "query_id": torch.tensor([0]),
        "task_id": torch.tensor([0]),
        "teacher_id": torch.tensor([0]),
        "episode_index": torch.tensor([[0, 1]]),
        "start": torch.tensor([[0, 4]]),
        "label": torch.tensor(label),
    }
    metadata = {"schema": QUERY_SCHEMA, "tasks": json.dumps(["reach-v3"]), "teachers": json.dumps(["oracle"]), "segment_length": "4"}
    metadata.update(metadata_overrides)
    save_file(tensors, str(path), metadata)
    return path


@pytest.mark.parametrize(
    "label, overrides, message",
    [
        ((2.0,), {}, r"q.safetensors: labels must be one of \(0.0, 0.5, 1.0\) or nan \(unlabelled\); query row 0 has 2.0"),
        ((1.0,), {"schema": "other.v0"}, r"q.safetensors has schema 'other.v0', expected 'rewardpipe.queries.v1'"),
        ((1.0,), {"tasks": json.dumps(["reach-v9"])}, r"q.safetensors: unknown task 'reach-v9'"),
        ((1.0,), {"teachers": json.dumps([])}, r"column 'teacher_id' must be in \[0, 0\)"),
    ],
)
def test_load_rejects_bad_files_in_one_line(tmp_path, label, overrides, message):
    path = write_raw_table(tmp_path / "q.safetensors", label, **overrides)
    with pytest.raises(ValueError, match=message) as info:
        QueryTable.load(path)
    assert "\n" not in str(info.value)


def test_load_rejects_missing_columns_and_non_safetensors(tmp_path):
    path = tmp_path / "q.safetensors"
    save_file({"query_id": torch.tensor([0])}, str(path), {"schema": QUERY_SCHEMA, "tasks": "[]", "teachers": "[]", "segment_length": "4"})
    with pytest.raises(ValueError, match=r"query table lacks columns \['episode_index', 'label', 'start', 'task_id', 'teacher_id'\]"):
        QueryTable.load(path)
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match=r"junk.safetensors is not a readable safetensors file"):
        QueryTable.load(junk)


def test_table_construction_errors():
    with pytest.raises(ValueError, match=r"labels must have shape \[3\] \(one per pair\), got \(2,\)"):
        QueryTable.from_pairs("reach-v3", reach_table().rows, 4, labels=torch.ones(2))
    with pytest.raises(ValueError, match=r"tables to concat must share one segment_length, got \[4, 5\]"):
        QueryTable.concat([reach_table(), QueryTable.from_pairs("push-v3", reach_table().rows, 5)])
    with pytest.raises(ValueError, match=r"query_id must be unique"):
        QueryTable.concat([reach_table(), reach_table()])
    with pytest.raises(ValueError, match=r"task 'push-v3' is not in this query table; it holds reach-v3"):
        reach_table().for_task("push-v3")
