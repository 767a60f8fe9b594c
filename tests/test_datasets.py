import json

import pytest
import torch

import pipeline.data.collect as collect_module
from pipeline.data import DatasetError, collect_episodes, load_episodes, shard_plan
from pipeline.data.episodes import SCHEMA_VERSION, STEP_KEYS
from pipeline.planners import episode_states

STEPS = 20
MIX = {"expert": 3, "random": 2}


def _collect(root, **kwargs):
    options = dict(task="reach-v3", policy_mix=MIX, seed=0, num_envs=2, max_episode_steps=STEPS, progress=False)
    options.update(kwargs)
    return collect_episodes(root, **options)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return _collect(tmp_path_factory.mktemp("data") / "reach")


def test_round_trip_keys_shapes_labels(dataset):
    episodes = dataset.episodes()
    assert episodes.batch_size == (5, STEPS) and dataset.num_episodes == 5
    for key, (shape, dtype) in STEP_KEYS.items():
        assert episodes[key].shape == (5, STEPS, *shape) and episodes[key].dtype == dtype
    assert episodes["episode"][:, 0, 0].tolist() == [0, 1, 2, 3, 4]
    labels = [dataset.policy_labels[i] for i in episodes["policy"][:, 0, 0].tolist()]
    assert labels == ["expert"] * 3 + ["random"] * 2
    # consecutive steps chain, and the last step is a truncation
    torch.testing.assert_close(episodes["observation"][:, 1:], episodes["next", "observation"][:, :-1])
    assert episodes["next", "truncated"][:, -1].all() and not episodes["next", "terminated"].any()
    assert (episodes["goal_index"] == episodes["goal_index"][:, :1]).all()
    assert episode_states(episodes).shape == (5, STEPS + 1, 39)  # what planners read


def test_metadata(dataset):
    meta = dataset.metadata
    assert meta["schema_version"] == SCHEMA_VERSION and meta["complete"] is True
    assert meta["task"] == "reach-v3" and meta["seed"] == 0 and meta["policy_mix"] == MIX
    assert {"torch", "torchrl", "tensordict", "metaworld", "mujoco", "gymnasium"} <= set(meta["versions"])
    assert [s["episodes"] for s in meta["shards"]] == [2, 1, 2]


def test_same_seed_same_data_other_seed_other_data(dataset, tmp_path):
    again = _collect(tmp_path / "again").episodes()
    assert (again == dataset.episodes()).all()
    other = _collect(tmp_path / "other", seed=1).episodes()
    assert not torch.equal(other["observation"], dataset.episodes()["observation"])


def test_resume_after_a_kill_loses_only_the_unfinished_shard(dataset, tmp_path, monkeypatch):
    root = tmp_path / "killed"
    real_write = collect_module._write_shard
    written = []

    def write_then_die(batch, directory):
        if len(written) == 2:
            directory.with_name(f".tmp-{directory.name}-999").mkdir()  # a half-written shard
            raise KeyboardInterrupt
        written.append(directory.name)
        real_write(batch, directory)

    monkeypatch.setattr(collect_module, "_write_shard", write_then_die)
    with pytest.raises(KeyboardInterrupt):
        _collect(root)
    meta = json.loads((root / "metadata.json").read_text())
    assert [s["name"] for s in meta["shards"]] == ["00000", "00001"] and meta["complete"] is False
    assert load_episodes(root).num_episodes == 3

    monkeypatch.setattr(collect_module, "_write_shard", real_write)
    resumed = _collect(root)
    assert (resumed.episodes() == dataset.episodes()).all()
    assert not list((root / "shards").glob(".tmp-*"))


def test_resume_with_other_settings_is_refused(dataset):
    with pytest.raises(DatasetError, match=r"collected with other settings \(seed: 0 on disk, 1 asked\)"):
        _collect(dataset.root, seed=1)


def _copy(dataset, tmp_path):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(dataset.root, root)
    return root


def test_truncated_memmap_is_one_line_error(dataset, tmp_path):
    root = _copy(dataset, tmp_path)
    file = root / "shards" / "00001" / "next" / "reward.memmap"
    file.write_bytes(file.read_bytes()[:10])
    with pytest.raises(DatasetError, match=r"shards/00001") as info:
        load_episodes(root)
    assert "\n" not in str(info.value)


def test_corrupt_metadata_and_other_schema(dataset, tmp_path):
    root = _copy(dataset, tmp_path)
    (root / "metadata.json").write_text("{not json")
    with pytest.raises(DatasetError, match="corrupt dataset metadata"):
        load_episodes(root)
    (root / "metadata.json").write_text(json.dumps({"schema_version": 99}))
    with pytest.raises(DatasetError, match="schema version 99"):
        load_episodes(root)
    with pytest.raises(DatasetError, match="no dataset at"):
        load_episodes(tmp_path / "nowhere")


def test_missing_shard_is_reported(dataset, tmp_path):
    import shutil

    root = _copy(dataset, tmp_path)
    shutil.rmtree(root / "shards" / "00002")
    with pytest.raises(DatasetError, match="corrupt shard .*00002"):
        load_episodes(root)


def test_shard_plan():
    plan = shard_plan({"expert": 5, "random": 1}, num_envs=2)
    assert [(s["policy"], s["episodes"], s["first_episode"]) for s in plan] == [
        ("expert", 2, 0), ("expert", 2, 2), ("expert", 1, 4), ("random", 1, 5)]
    with pytest.raises(ValueError, match="unknown policy label 'oracle'"):
        shard_plan({"oracle": 1}, 2)
    with pytest.raises(ValueError, match="at least one episode"):
        shard_plan({"expert": 0}, 2)


def test_zero_count_labels_do_not_change_the_settings(dataset):
    """The CLI lists every label (zeros included); the same episodes must resume, not be refused."""
    again = _collect(dataset.root, policy_mix={**MIX, "expert_other_goal": 0, "other_task_expert": 0})
    assert again.metadata["policy_mix"] == MIX and again.num_episodes == 5


def test_shards_stepped_together_or_alone_give_the_same_bytes(dataset, tmp_path, monkeypatch):
    """Packing shards into one rollout (envs kept across datasets) must not change the data."""
    monkeypatch.setattr(collect_module, "ROLLOUT_ENVS", {True: 1, False: 1})  # one shard per rollout
    alone = _collect(tmp_path / "alone", policy_mix={**MIX, "expert_other_goal": 2}, action_noise_std=0.1, goal_index=4)
    monkeypatch.setattr(collect_module, "ROLLOUT_ENVS", {True: 20, False: 20})
    together = _collect(tmp_path / "together", policy_mix={**MIX, "expert_other_goal": 2}, action_noise_std=0.1, goal_index=4)
    assert (alone.episodes() == together.episodes()).all()
    assert (_collect(tmp_path / "again").episodes() == dataset.episodes()).all()  # random goals on the reused envs


def test_one_reset_per_episode(tmp_path, monkeypatch):
    """The Collector's own resets (when it is built, when a batch ends) are skipped: a Meta-World reset costs ~60 steps."""
    from pipeline.data.collect import shard_seed
    from pipeline.envs import GoalVariation

    seeds = []
    real_reset = GoalVariation.reset

    def counting_reset(self, **kwargs):
        seeds.append(kwargs.get("seed"))
        return real_reset(self, **kwargs)

    monkeypatch.setattr(GoalVariation, "reset", counting_reset)
    monkeypatch.setattr(collect_module, "_pool", None)  # the pool's envs are built here, not reset when built
    _collect(tmp_path / "counted", goal_index=4)
    assert seeds == [shard_seed(0, 0), shard_seed(0, 0) + 1, shard_seed(0, 1), shard_seed(0, 2), shard_seed(0, 2) + 1]


def test_a_pool_compiles_its_model_once_as_it_grows(tmp_path, monkeypatch):
    """Rollouts of 1 then 3 envs build 3 envs from one compilation (a Meta-World XML takes ~0.2 s to compile)."""
    import mujoco

    compiled = []
    real_compile = mujoco.MjModel.from_xml_path
    monkeypatch.setattr(mujoco.MjModel, "from_xml_path", lambda path, *a, **k: compiled.append(path) or real_compile(path, *a, **k))
    monkeypatch.setattr(collect_module, "ROLLOUT_ENVS", {True: 3, False: 3})
    monkeypatch.setattr(collect_module, "_pool", None)
    _collect(tmp_path / "grown", policy_mix={"expert": 1, "random": 3}, num_envs=3)  # rollouts of 1 row, then 3
    assert len(collect_module._pool.gym_envs) == 3 and len(compiled) == 1


def test_fixed_goal_rows_share_one_model_and_give_the_data_of_own_copies(tmp_path, monkeypatch):
    """A fixed goal's pool steps every row on one MuJoCo model; envs with their own copies give the same bytes."""
    mix = {"expert": 2, "expert_other_goal": 2, "random": 1}
    monkeypatch.setattr(collect_module, "_pool", None)
    shared = _collect(tmp_path / "shared", policy_mix=mix, action_noise_std=0.1, goal_index=7)
    models = {id(env.unwrapped.model) for env in collect_module._pool.gym_envs}
    assert len(collect_module._pool.gym_envs) == 5 and len(models) == 1
    monkeypatch.setattr(collect_module, "_pool", None)
    _collect(tmp_path / "random", policy_mix=mix)  # a random goal per row: every env owns a copy
    assert len({id(env.unwrapped.model) for env in collect_module._pool.gym_envs}) == 5
    monkeypatch.setattr(collect_module, "_rows_share_a_model", lambda goal_index: False)
    monkeypatch.setattr(collect_module, "_pool", None)
    copies = _collect(tmp_path / "copies", policy_mix=mix, action_noise_std=0.1, goal_index=7)
    assert len({id(env.unwrapped.model) for env in collect_module._pool.gym_envs}) == 5
    assert (shared.episodes() == copies.episodes()).all()
