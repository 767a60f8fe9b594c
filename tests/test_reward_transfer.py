"""scripts/reward_transfer.py and label_features.py: the source x target accuracy matrix, its pooled sources, its files; feature agreement."""
import csv
import json
import sys

import pytest

from pipeline.data import PreferenceSetRecipe, build_preference_set
from tests.scripts import load_script


@pytest.fixture(scope="module")
def transfer():
    return load_script("reward_transfer")


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("set") / "transfer"
    recipe = PreferenceSetRecipe(train_tasks=("reach-v3", "drawer-close-v3"), valid_tasks=("drawer-open-v3",), num_goals=1,
                                 policy_mix={"expert": 2, "expert_other_goal": 2, "random": 2}, num_envs=2, max_episode_steps=20)
    build_preference_set(root, recipe, progress=False)
    return root


def test_matrix_has_every_source_target_and_seed_and_pools_as_named(transfer, dataset_root, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    monkeypatch.setattr(sys, "argv", ["reward_transfer.py", "--root", str(dataset_root), "--exclude", "drawer-close-v3",
                                      "--pairs", "20", "--heldout-pairs", "20", "--epochs", "2", "--segment-length", "5",
                                      "--seeds", "0", "1", "--out", str(out)])
    transfer.main()
    with open(out / "transfer.csv") as file:
        rows = list(csv.DictReader(file))
    sources = ["reach-v3", "drawer-close-v3", "all", "all-but"]
    assert sorted((r["source"], r["seed"]) for r in rows) == sorted((s, seed) for s in sources for seed in ("0", "1"))
    assert {r["target"] for r in rows} == {"drawer-open-v3"} and all(0.0 <= float(r["accuracy"]) <= 1.0 for r in rows)
    by = {(r["source"], r["seed"]): r["accuracy"] for r in rows}
    # 'all-but' pools every train task but drawer-close-v3, i.e. reach-v3 alone: the same pairs, weights and steps
    assert by["all-but", "0"] == by["reach-v3", "0"] and by["all-but", "1"] == by["reach-v3", "1"]
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    with open(out / "transfer_mean.csv") as file:
        means = list(csv.DictReader(file))
    assert summary["below_chance"] == [f"{m['source']}->{m['target']}" for m in means if float(m["mean"]) < 0.45]
    assert (out / "transfer.png").stat().st_size > 0 and (out / "transfer.pdf").stat().st_size > 0


def test_task_streams_are_stable_and_distinct(transfer):
    assert transfer.task_stream("reach-v3") == transfer.task_stream("reach-v3") != transfer.task_stream("push-v3")


def test_label_features_score_each_rule_against_the_labels():
    module = load_script("label_features")
    import torch

    observation = torch.zeros(4, 2, 3, 39)
    observation[:, 0, :, 1] = 1.0  # segment 0 is further forward in every pair
    observation[:, 1, :, 2] = 1.0  # segment 1 is higher in every pair
    label = torch.tensor([1, 1, 1, 0])  # segment 0 preferred in 3 of 4 pairs
    scores = module.feature_agreement(observation, label)
    assert scores["hand_y"] == 0.75 and scores["hand_z"] == 0.25 and scores["hand_x"] == 0.25  # ties prefer segment 1
