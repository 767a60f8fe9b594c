"""Preference sets: layout and recipe, resume after a kill, damaged shards, process and Ray backends, CLI."""
import dataclasses
import json
import shutil
import subprocess
import sys

import pytest
import torch

import pipeline.data.collect as collect_module
import pipeline.data.set_build as build_module
from pipeline.cli import main
from pipeline.data import DatasetError, build_preference_set, load_episodes
from pipeline.data.preference_sets import (
    PreferenceSetRecipe,
    goal_shard_path,
    goal_shard_seed,
    load_task_episodes,
    read_recipe,
)
from pipeline.envs import GOAL_SLICE
from pipeline.experts import POLICY_LABELS

STEPS = 20
MIX = {"expert": 1, "expert_other_goal": 1, "other_task_expert": 1}
RECIPE = PreferenceSetRecipe(
    train_tasks=("reach-v3",), valid_tasks=("drawer-open-v3",), num_goals=2, policy_mix=MIX,
    action_noise_std=0.1, prior_policy_mix={"expert": 1}, num_envs=1, max_episode_steps=STEPS, seed=0,
)
TRAIN_ONLY = dataclasses.replace(RECIPE, valid_tasks=())  # its shards are the reference's train shards
TASK_OF_SPLIT = {"train": "reach-v3", "valid": "drawer-open-v3", "valid_prior": "drawer-open-v3"}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    root = tmp_path_factory.mktemp("sets") / "reference"
    summary = build_preference_set(root, RECIPE, progress=False)
    return root, summary


def _episodes(root):
    return {split: load_task_episodes(root, split, task) for split, task in TASK_OF_SPLIT.items()}


def _assert_same_set(root, other):
    for split, episodes in _episodes(root).items():
        assert (episodes == _episodes(other)[split]).all(), split


def test_layout_counts_labels_and_discount(reference):
    root, summary = reference
    assert summary.shards_total == summary.shards_built == 6 and summary.repaired == []
    assert collect_module._pool is None  # an inline build closes its pooled envs when it ends
    assert summary.episodes_built == 2 * 3 + 2 * 3 + 2 * 1
    assert read_recipe(root) == RECIPE
    episodes = _episodes(root)
    assert episodes["train"].batch_size == (6, STEPS) and episodes["valid_prior"].batch_size == (2, STEPS)
    # goal shards in order, each with the recipe's policy mix
    assert episodes["train"]["goal_index"][:, 0, 0].tolist() == [0, 0, 0, 1, 1, 1]
    labels = [POLICY_LABELS[i] for i in episodes["valid"]["policy"][:, 0, 0].tolist()]
    assert labels == ["expert", "expert_other_goal", "other_task_expert"] * 2
    assert episodes["valid_prior"]["policy"].eq(POLICY_LABELS.index("expert")).all()
    # discount = 0.99 * (1 - terminated); Meta-World never terminates
    for split_episodes in episodes.values():
        discount = split_episodes["next", "discount"]
        assert discount.shape == split_episodes["next", "reward"].shape
        torch.testing.assert_close(discount, torch.full_like(discount, 0.99))
    meta = load_episodes(goal_shard_path(root, "valid", "drawer-open-v3", 1)).metadata
    assert meta["goal_index"] == 1 and meta["action_noise_std"] == 0.1 and meta["policy_mix"] == MIX
    assert meta["seed"] == goal_shard_seed(0, "drawer-open-v3", 1)
    prior_meta = load_episodes(goal_shard_path(root, "valid_prior", "drawer-open-v3", 1)).metadata
    assert prior_meta["action_noise_std"] == 0.0 and prior_meta["seed"] == meta["seed"]


def test_prior_shares_goals_with_valid_and_goal_shards_differ(reference):
    episodes = _episodes(reference[0])
    valid_goals = episodes["valid"]["observation"][::3, 0, GOAL_SLICE]
    torch.testing.assert_close(episodes["valid_prior"]["observation"][:, 0, GOAL_SLICE], valid_goals)
    assert not torch.equal(valid_goals[0], valid_goals[1])  # two goal variations


def test_recipe_checks():
    with pytest.raises(ValueError, match="valid_tasks must not repeat training tasks, got reach-v3 in both"):
        PreferenceSetRecipe(train_tasks=("reach-v3",), valid_tasks=("reach-v3",))
    with pytest.raises(ValueError, match=r"num_goals must be in \[1, 50\], got 51"):
        PreferenceSetRecipe(num_goals=51)
    with pytest.raises(ValueError, match="unknown policy label 'oracle'"):
        PreferenceSetRecipe(policy_mix={"oracle": 3})
    with pytest.raises(ValueError, match="unknown task 'reach-v2'"):
        PreferenceSetRecipe(train_tasks=("reach-v2",))
    assert PreferenceSetRecipe.from_dict(RECIPE.to_dict()) == RECIPE


def test_resume_after_a_kill_collects_only_unfinished_shards(reference, tmp_path, monkeypatch):
    root = tmp_path / "killed"
    real_collect = build_module.collect_episodes
    calls = []

    def collect_then_die(out, *args, **kwargs):
        calls.append(out)
        if len(calls) == 3:
            raise KeyboardInterrupt  # killed while collecting the third goal shard
        return real_collect(out, *args, **kwargs)

    monkeypatch.setattr(build_module, "collect_episodes", collect_then_die)
    with pytest.raises(KeyboardInterrupt):
        build_preference_set(root, RECIPE, progress=False)
    monkeypatch.setattr(build_module, "collect_episodes", real_collect)
    resumed = build_preference_set(root, RECIPE, progress=False)
    assert resumed.shards_built == 4 and resumed.repaired == []
    _assert_same_set(root, reference[0])


def test_truncated_shard_is_one_line_error_and_rebuilt_on_resume(reference, tmp_path):
    root = tmp_path / "damaged"
    shutil.copytree(reference[0], root)
    shard = goal_shard_path(root, "train", "reach-v3", 1)
    file = shard / "shards" / "00001" / "next" / "reward.memmap"
    file.write_bytes(file.read_bytes()[:10])
    with pytest.raises(DatasetError, match=r"truncated shard .*train/reach-v3/goal_01/shards/00001") as info:
        load_task_episodes(root, "train", "reach-v3")
    assert "\n" not in str(info.value)
    assert load_task_episodes(root, "valid", "drawer-open-v3").batch_size == (6, STEPS)  # other tasks unharmed
    summary = build_preference_set(root, RECIPE, progress=False)
    assert summary.shards_built == 1 and summary.repaired == [str(shard)]
    _assert_same_set(root, reference[0])


def test_unfinished_shard_and_unknown_task_are_reported(reference, tmp_path):
    root = tmp_path / "unfinished"
    shutil.copytree(reference[0], root)
    meta_path = goal_shard_path(root, "valid", "drawer-open-v3", 0) / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta.update(complete=False, shards=meta["shards"][:1])
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"unfinished goal shard .*goal_00 \(1 of 3 episodes\); run `rewardpipe dataset"):
        load_task_episodes(root, "valid", "drawer-open-v3")
    with pytest.raises(DatasetError, match="has no train task 'push-v3'; its train tasks: reach-v3"):
        load_task_episodes(root, "train", "push-v3")
    with pytest.raises(DatasetError, match="no preference set at .*nowhere: preference_set.json is missing"):
        load_task_episodes(tmp_path / "nowhere", "train", "reach-v3")


def test_other_recipe_is_refused_before_work(reference):
    root = reference[0]
    with pytest.raises(DatasetError, match=r"built with another recipe \(num_goals: 2 on disk, 3 asked\)"):
        build_preference_set(root, dataclasses.replace(RECIPE, num_goals=3), progress=False)


def test_failed_shards_do_not_stop_the_others(tmp_path, monkeypatch):
    real_collect = build_module.collect_episodes

    def fail_on_goal_0(out, task, *args, **kwargs):
        if out.name == "goal_00" and task == "drawer-open-v3":
            raise RuntimeError("simulated crash")
        return real_collect(out, task, *args, **kwargs)

    monkeypatch.setattr(build_module, "collect_episodes", fail_on_goal_0)
    with pytest.raises(DatasetError, match=r"2 of 6 goal shards failed \(4 done\); first: .*goal_00: RuntimeError: simulated crash"):
        build_preference_set(tmp_path / "partly", RECIPE, progress=False)
    assert load_task_episodes(tmp_path / "partly", "train", "reach-v3").batch_size == (6, STEPS)


def _assert_same_train_split(root, reference_root):
    assert (load_task_episodes(root, "train", "reach-v3") == load_task_episodes(reference_root, "train", "reach-v3")).all()


def test_process_pool_builds_the_same_shards(reference, tmp_path):
    summary = build_preference_set(tmp_path / "pool", TRAIN_ONLY, num_workers=2, progress=False)
    assert summary.shards_built == 2
    _assert_same_train_split(tmp_path / "pool", reference[0])


def test_ray_backend_builds_the_same_shards(reference, tmp_path):
    ray = pytest.importorskip("ray", reason="the ray extra is not installed: pip install 'rewardpipe[ray]'")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        summary = build_preference_set(tmp_path / "ray", TRAIN_ONLY, num_workers=2, backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert summary.shards_built == 2
    _assert_same_train_split(tmp_path / "ray", reference[0])


SMALL = ["train_tasks=[reach-v3]", "valid_tasks=[]", "num_goals=2", "policy_mix.expert=1", "policy_mix.expert_other_goal=1",
         "policy_mix.other_task_expert=0", "policy_mix.random=1", "num_envs=1", f"max_episode_steps={STEPS}", "num_workers=1",
         "progress=false"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["valid_tasks=[reach-v3]"], "valid_tasks must not repeat training tasks, got reach-v3 in both"),
        (["train_tasks=[reach-v2]"], "unknown task 'reach-v2'"),
        (["num_goals=0"], "num_goals must be in [1, 50], got 0"),
        (["backend=spark"], "backend must be one of process, ray, got 'spark'"),
        (["policy_mix.random=-1"], "policy_mix.random must be an integer in [0, 2**63), got -1"),
    ],
)
def test_bad_dataset_command_lines_are_one_line_errors(args, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["dataset", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"rewardpipe dataset: error: {message}")
    assert not (tmp_path / "data").exists() and not (tmp_path / "runs").exists()


def test_dataset_command_builds_a_small_set(tmp_path):
    result = subprocess.run([sys.executable, "-m", "pipeline.cli", "dataset", *SMALL, f"root={tmp_path}/set"],
                            capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "collected 2 of 2 goal shards (0 rebuilt after damage), 6 episodes" in result.stdout
    assert load_task_episodes(tmp_path / "set", "train", "reach-v3").batch_size == (6, STEPS)
    assert not (tmp_path / "set" / "valid").exists()
