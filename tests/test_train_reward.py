"""rewardpipe train-reward: files written, held-out split, resume after a kill, errors before work, learning."""
import csv
import subprocess
import sys

import pytest
import torch

import pipeline.rewards.train as train_module
from pipeline.cli import main
from pipeline.config import TrainRewardConfig
from pipeline.data import PreferenceSetRecipe, build_preference_set
from pipeline.preferences import QueryTable
from pipeline.rewards import RewardEnsemble
from pipeline.rewards.train import train_reward_from_scratch

STEPS, K = 50, 10


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("set") / "reach"
    recipe = PreferenceSetRecipe(train_tasks=("reach-v3",), valid_tasks=(), num_goals=2,
                                 policy_mix={"expert": 3, "expert_other_goal": 3, "random": 2},
                                 num_envs=2, max_episode_steps=STEPS)
    build_preference_set(root, recipe, progress=False)
    return root


def _config(dataset_root, out, **overrides):
    values = dict(dataset_root=str(dataset_root), split="train", task="reach-v3", segment_length=K, discounted_labels=False,
                  teacher="oracle", num_train_pairs=128, num_heldout_pairs=64, heldout_episode_fraction=0.25,
                  ensemble_size=2, hidden_dim=32, epochs=3, batch_size=32, lr=3e-4, seed=0, out=str(out), progress=False)
    values.update(overrides)
    return TrainRewardConfig(**values)


def _log_rows(out):
    with open(out / "log.csv") as file:
        return list(csv.DictReader(file))


def test_run_writes_checkpoint_queries_and_log(dataset_root, tmp_path):
    run = train_reward_from_scratch(_config(dataset_root, tmp_path / "run"))
    out = tmp_path / "run"
    rows = _log_rows(out)
    assert [row["epoch"] for row in rows] == ["1", "2", "3"]
    assert list(rows[0]) == ["epoch", "train/loss_preference", "train/preference_nll", "train/accuracy",
                             "val/loss_preference", "val/preference_nll", "val/accuracy", "time/epoch_s"]
    assert all(0.0 <= float(row["val/accuracy"]) <= 1.0 for row in rows)
    assert float(rows[-1]["train/loss_preference"]) == pytest.approx(2 * float(rows[-1]["train/preference_nll"]), rel=1e-5)
    saved = RewardEnsemble.from_checkpoint(out / "reward_ensemble.safetensors")
    for name, tensor in run.model.state_dict().items():
        assert torch.equal(saved.state_dict()[name], tensor)
    train_table, heldout_table = QueryTable.load(out / "queries_train.safetensors"), QueryTable.load(out / "queries_heldout.safetensors")
    assert len(train_table) == 128 and len(heldout_table) == 64 and train_table.segment_length == K
    assert train_table.teachers == ("oracle",) and heldout_table.teachers == ("oracle",)
    assert (train_table.rows == run.train_queries.rows).all()
    # 16 episodes, 4 held out: pairs of the two tables never share an episode
    train_episodes = set(train_table.rows["episode_index"].flatten().tolist())
    heldout_episodes = set(heldout_table.rows["episode_index"].flatten().tolist())
    assert not train_episodes & heldout_episodes and len(heldout_episodes) <= 4 and train_episodes | heldout_episodes <= set(range(16))


def test_resume_after_a_kill_equals_an_uninterrupted_run(dataset_root, tmp_path, monkeypatch):
    reference = train_reward_from_scratch(_config(dataset_root, tmp_path / "reference"))
    real_write_outputs = train_module._write_outputs
    calls = []

    def write_outputs_then_die(*args):
        calls.append(1)
        real_write_outputs(*args)
        if len(calls) == 2:
            raise KeyboardInterrupt  # killed after epoch 2's files, before its checkpoint

    monkeypatch.setattr(train_module, "_write_outputs", write_outputs_then_die)
    with pytest.raises(KeyboardInterrupt):
        train_reward_from_scratch(_config(dataset_root, tmp_path / "killed"))
    monkeypatch.setattr(train_module, "_write_outputs", real_write_outputs)
    assert len(_log_rows(tmp_path / "killed")) == 2

    resumed = train_reward_from_scratch(_config(dataset_root, tmp_path / "killed"))
    for name, tensor in reference.model.state_dict().items():
        assert torch.equal(resumed.model.state_dict()[name], tensor), name
    drop_time = [{key: value for key, value in row.items() if key != "time/epoch_s"} for row in resumed.history]
    assert drop_time == [{key: value for key, value in row.items() if key != "time/epoch_s"} for row in reference.history]

    longer = train_reward_from_scratch(_config(dataset_root, tmp_path / "killed", epochs=4))  # epochs may grow
    assert len(_log_rows(tmp_path / "killed")) == 4 and longer.history[:3] == resumed.history


def test_resume_with_other_settings_is_refused(dataset_root, tmp_path):
    train_reward_from_scratch(_config(dataset_root, tmp_path / "run", epochs=2))
    with pytest.raises(ValueError, match=r"holds a run with other settings \(num_train_pairs: 128 on disk, 64 asked\); resume it with those or pick another out$"):
        train_reward_from_scratch(_config(dataset_root, tmp_path / "run", num_train_pairs=64))
    with pytest.raises(ValueError, match="has trained 2 epochs already, epochs=1 asked"):
        train_reward_from_scratch(_config(dataset_root, tmp_path / "run", epochs=1))


def test_teacher_labels_and_skips(dataset_root, tmp_path):
    run = train_reward_from_scratch(_config(dataset_root, tmp_path / "skip", teacher="skip", epochs=1))
    assert run.train_queries.teachers == ("skip",) and run.heldout_queries.teachers == ("oracle",)
    assert 0 < len(run.train_queries) <= 128 and len(run.heldout_queries) == 64
    labels = run.train_queries.rows["label"]
    assert ((labels == 0) | (labels == 0.5) | (labels == 1)).all()


def test_oracle_preferences_are_learned(dataset_root, tmp_path):
    run = train_reward_from_scratch(_config(dataset_root, tmp_path / "learn", num_train_pairs=256, epochs=10, lr=3e-3))
    first, last = run.history[0], run.history[-1]
    assert last["val/accuracy"] > 0.75 and last["val/preference_nll"] < first["val/preference_nll"]  # chance: 0.5, log 2


@pytest.mark.parametrize(
    "override, message",
    [
        ("task=reach-v2", "unknown task 'reach-v2'"),
        ("dataset_root={tmp}/nowhere", "no preference set at {tmp}/nowhere: preference_set.json is missing"),
        ("segment_length=51", "segment_length=51 is longer than the episodes of {root} (50 steps)"),
        ("teacher=lazy", "unknown teacher 'lazy'; presets: oracle, noisy, mistake, skip, myopic, equal"),
        ("task=push-v3", "preference set {root} has no train task 'push-v3'; its train tasks: reach-v3"),
        ("heldout_episode_fraction=1.0", "heldout_episode_fraction must be in (0, 1), got 1.0"),
    ],
)
def test_bad_command_lines_are_one_line_errors(override, message, dataset_root, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    args = ["train-reward", f"dataset_root={dataset_root}", "split=train", "task=reach-v3", f"segment_length={K}",
            override.format(tmp=tmp_path, root=dataset_root)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"rewardpipe train-reward: error: {message.format(tmp=tmp_path, root=dataset_root)}")
    assert not (tmp_path / "runs").exists()  # no work started


def test_train_reward_command(dataset_root, tmp_path):
    out = tmp_path / "cli"
    result = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "train-reward", f"dataset_root={dataset_root}", "split=train", "task=reach-v3",
         f"segment_length={K}", "num_train_pairs=64", "num_heldout_pairs=32", "epochs=2", "hidden_dim=16", f"out={out}",
         "progress=false"],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "trained a reward ensemble on 64 pairs of reach-v3 for 2 epochs: held-out accuracy" in result.stdout
    assert len(_log_rows(out)) == 2 and (out / "reward_ensemble.safetensors").is_file()
