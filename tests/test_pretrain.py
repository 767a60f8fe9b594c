"""rewardpipe pretrain: files written, meta-batches, resume after a kill, errors before work, the command."""
import csv
import json
import shutil
import signal
import subprocess
import sys
import time

import pytest
import torch
from tensordict import TensorDict
from torchrl.trainers import Trainer

import pipeline.meta.pretrain as pretrain_module
from pipeline.cli import STOPPED, main
from pipeline.config import PretrainConfig
from pipeline.data import PreferenceSetRecipe, build_preference_set
from pipeline.data.preference_sets import SET_SCHEMA
from pipeline.envs import MIRROR_PLANE_Y
from pipeline.io import load_safetensors
from pipeline.meta.pretrain import INNER_LRS_SCHEMA, preflight, pretrain_reward_model
from pipeline.preferences import QueryTable
from pipeline.rewards import RewardEnsemble

STEPS, K = 20, 5
TRAIN_TASKS, VALID_TASKS = ("reach-v3", "push-v3", "door-open-v3"), ("drawer-open-v3",)


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("set") / "meta"
    recipe = PreferenceSetRecipe(train_tasks=TRAIN_TASKS, valid_tasks=VALID_TASKS, num_goals=1,
                                 policy_mix={"expert": 2, "expert_other_goal": 2, "random": 2},
                                 num_envs=2, max_episode_steps=STEPS)
    build_preference_set(root, recipe, progress=False)
    return root


def _config(dataset_root, out, **overrides):
    values = dict(dataset_root=str(dataset_root), segment_length=K, discounted_labels=False, teacher="oracle",
                  pairs_per_task=40, support_pairs=8, query_pairs=8, ensemble_size=2, hidden_dim=8, algorithm="maml",
                  inner_lr=0.05, inner_steps=1, outer_lr=1e-2, inner_optimizer="sgd", learn_inner_lr=False,
                  tasks_per_step=2, outer_steps=6, valid_every=3, valid_adapt_pairs=8, valid_heldout_pairs=32,
                  valid_adapt_steps=3, heldout_episode_fraction=0.34, checkpoint_every=2, seed=0, out=str(out),
                  progress=False, num_threads=1)
    values.update(overrides)
    return PretrainConfig(**values)


def _rows(path):
    with open(path) as file:
        return list(csv.DictReader(file))


def _without_time(history):
    return [{key: value for key, value in row.items() if key != "time/step_s"} for row in history]


def test_run_writes_checkpoint_queries_and_logs(dataset_root, tmp_path):
    out = tmp_path / "run"
    run = pretrain_reward_model(_config(dataset_root, out))
    rows = _rows(out / "log.csv")
    assert [row["step"] for row in rows] == ["1", "2", "3", "4", "5", "6"]
    assert list(rows[0]) == ["step", *(f"train/{phase}/{name}" for phase in ("pre_adaptation", "post_adaptation")
                                       for name in ("loss_preference", "preference_nll", "accuracy")), "time/step_s"]
    valid = _rows(out / "valid.csv")
    assert [row["step"] for row in valid] == ["3", "6"]
    task, = VALID_TASKS
    assert [column for column in valid[0] if column.count("/") == 3] == [f"val/{task}/pre_adaptation/accuracy", f"val/{task}/post_adaptation/accuracy"]
    for phase in ("pre_adaptation", "post_adaptation"):  # one task: its accuracy is the mean over tasks
        assert [row[f"val/{task}/{phase}/accuracy"] for row in valid] == [row[f"val/{phase}/accuracy"] for row in valid]
    assert all(0.0 <= float(row[column]) <= 1.0 for row in rows + valid for column in row if column.endswith("accuracy"))
    # 2 members: the summed loss is twice the per-member nll
    assert float(rows[-1]["train/post_adaptation/loss_preference"]) == pytest.approx(
        2 * float(rows[-1]["train/post_adaptation/preference_nll"]), rel=1e-5)
    saved = RewardEnsemble.from_checkpoint(out / "reward_ensemble.safetensors")
    for name, tensor in run.model.state_dict().items():
        assert torch.equal(saved.state_dict()[name], tensor), name
    assert not torch.equal(saved.state_dict()["net.0.weight"], RewardEnsemble(hidden_dim=8, num_members=2).state_dict()["net.0.weight"])
    inits = sorted(path.name for path in (out / "inits").iterdir())  # every checkpoint's step (checkpoint_every=2)
    assert inits == ["step-000002", "step-000004", "step-000006"]
    last, first = (RewardEnsemble.from_checkpoint(out / "inits" / step / "reward_ensemble.safetensors") for step in (inits[-1], inits[0]))
    assert all(torch.equal(last.state_dict()[name], tensor) for name, tensor in saved.state_dict().items())
    assert not torch.equal(first.state_dict()["net.0.weight"], saved.state_dict()["net.0.weight"])  # as it was at step 2
    train = QueryTable.load(out / "queries_train.safetensors")
    assert train.tasks == TRAIN_TASKS and len(train) == 3 * 40 and (train.rows == run.train_queries.rows).all()
    adapt, heldout = QueryTable.load(out / "queries_valid_adapt.safetensors"), QueryTable.load(out / "queries_valid_heldout.safetensors")
    assert adapt.tasks == heldout.tasks == VALID_TASKS and len(adapt) == 8 and len(heldout) == 32
    assert heldout.teachers == ("oracle",) and train.segment_length == K
    # 6 valid episodes, 2 held out: adaptation and scoring never share an episode
    adapt_episodes = set(adapt.rows["episode_index"].flatten().tolist())
    heldout_episodes = set(heldout.rows["episode_index"].flatten().tolist())
    assert not adapt_episodes & heldout_episodes and len(heldout_episodes) <= 2


@pytest.mark.parametrize("algorithm, overrides", [("fomaml", {}), ("iterated_maml", {"inner_steps": 2}),
                                                  ("reptile", {"outer_lr": 0.5, "inner_steps": 2})])
def test_every_algorithm_meta_trains(algorithm, overrides, dataset_root, tmp_path):
    run = pretrain_reward_model(_config(dataset_root, tmp_path / "run", algorithm=algorithm, outer_steps=2, valid_every=0,
                                        **overrides))
    assert [row["step"] for row in _rows(tmp_path / "run" / "log.csv")] == ["1", "2"]
    assert _rows(tmp_path / "run" / "valid.csv") == [] and not (tmp_path / "run" / "queries_valid_adapt.safetensors").exists()
    assert not torch.equal(run.model.state_dict()["net.0.weight"], RewardEnsemble(hidden_dim=8, num_members=2).state_dict()["net.0.weight"])


def test_excluded_tasks_are_left_out_of_meta_training(dataset_root, tmp_path):
    run = pretrain_reward_model(_config(dataset_root, tmp_path / "run", exclude_tasks=["door-open-v3"], outer_steps=2,
                                        valid_every=0))
    assert run.train_queries.tasks == ("reach-v3", "push-v3") and len(run.train_queries) == 2 * 40
    with pytest.raises(ValueError, match=r"^exclude_tasks names drawer-open-v3, not a train task of the set \(reach-v3, push-v3, door-open-v3\)$"):
        preflight(_config(dataset_root, tmp_path / "bad", exclude_tasks=["drawer-open-v3"]))
    with pytest.raises(ValueError, match="tasks_per_step=2 exceeds the 1 train tasks"):
        preflight(_config(dataset_root, tmp_path / "bad", exclude_tasks=["door-open-v3", "push-v3"]))


def test_mirror_tasks_meta_train_on_every_task_and_its_mirror_image(dataset_root, tmp_path, monkeypatch):
    pools, make_collector = [], pretrain_module.MetaBatchCollector
    monkeypatch.setattr(pretrain_module, "MetaBatchCollector",
                        lambda train_pairs, *args: pools.extend(train_pairs) or make_collector(train_pairs, *args))
    plain = pretrain_reward_model(_config(dataset_root, tmp_path / "plain", outer_steps=2, valid_every=0, tasks_per_step=3))
    count = len(pools)
    run = pretrain_reward_model(_config(dataset_root, tmp_path / "run", outer_steps=2, valid_every=0, tasks_per_step=6,
                                        mirror_tasks=True))
    assert count == 3 and len(pools) == 3 + 6
    for pairs, image in zip(pools[3:6], pools[6:]):
        assert torch.equal(image["label"], pairs["label"]) and torch.equal(image["query_id"], pairs["query_id"])
        torch.testing.assert_close(image["observation"][..., 1], 2 * MIRROR_PLANE_Y - pairs["observation"][..., 1])
        assert torch.equal(image["action"][..., 1], -pairs["action"][..., 1])
    assert not torch.equal(run.model.state_dict()["net.0.weight"], plain.model.state_dict()["net.0.weight"])
    with pytest.raises(ValueError, match=r"^tasks_per_step=7 exceeds the 3 train tasks of .* \(twice that with their mirror images\)$"):
        preflight(_config(dataset_root, tmp_path / "bad", tasks_per_step=7, mirror_tasks=True))


def test_meta_batches_are_distinct_tasks_with_disjoint_support_and_query(dataset_root, tmp_path):
    cfg = _config(dataset_root, tmp_path, support_pairs=3, query_pairs=4, tasks_per_step=2)
    pools = [TensorDict({"query_id": torch.arange(10) + 100 * task}, [10]) for task in range(3)]
    batches = pretrain_module._task_batches(pools, cfg, torch.Generator().manual_seed(0))
    assert len(batches) == 2 and len({int(support["query_id"][0]) // 100 for support, _ in batches}) == 2
    for support, query in batches:
        assert len(support) == 3 and len(query) == 4
        assert not set(support["query_id"].tolist()) & set(query["query_id"].tolist())
        assert len({int(i) // 100 for i in torch.cat([support["query_id"], query["query_id"]])}) == 1
    again = pretrain_module._task_batches(pools, cfg, torch.Generator().manual_seed(0))
    assert all((a[0] == b[0]).all() and (a[1] == b[1]).all() for a, b in zip(batches, again))


@pytest.mark.parametrize("overrides", [{"learn_inner_lr": True},
                                       {"algorithm": "reptile", "inner_optimizer": "adam", "inner_steps": 2, "outer_lr": 0.5},
                                       {"mirror_tasks": True, "tasks_per_step": 4}])
def test_resume_after_a_kill_equals_an_uninterrupted_run(overrides, dataset_root, tmp_path, monkeypatch):
    reference = pretrain_reward_model(_config(dataset_root, tmp_path / "reference", **overrides))
    real_save = Trainer._save_trainer
    calls = []

    def save_then_die(trainer):
        calls.append(trainer.collected_frames)
        real_save(trainer)
        if len(calls) == 2:
            raise KeyboardInterrupt  # killed right after step 4's checkpoint

    monkeypatch.setattr(Trainer, "_save_trainer", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        pretrain_reward_model(_config(dataset_root, tmp_path / "killed", **overrides))
    monkeypatch.setattr(Trainer, "_save_trainer", real_save)
    assert calls == [2, 4]
    assert len(_rows(tmp_path / "killed" / "log.csv")) == 4 and len(_rows(tmp_path / "killed" / "valid.csv")) == 1
    # the Trainer's CSVLogger: one file per metric, one row per step
    assert (tmp_path / "killed" / "logs" / "scalars" / "train" / "post_adaptation" / "accuracy.csv").read_text().count("\n") == 4

    resumed = pretrain_reward_model(_config(dataset_root, tmp_path / "killed", **overrides))
    for name, tensor in reference.learner.state_dict().items():
        assert torch.equal(resumed.learner.state_dict()[name], tensor), name
    assert _without_time(resumed.history) == _without_time(reference.history)
    assert resumed.valid_history == reference.valid_history
    if overrides.get("learn_inner_lr"):
        lrs, _ = load_safetensors(tmp_path / "killed" / "inner_lrs.safetensors", INNER_LRS_SCHEMA)
        assert sorted(lrs) == sorted(name for name, _ in resumed.model.named_parameters())
        assert torch.equal(lrs["net.0.weight"], resumed.learner.inner_lrs[0].detach())
        step_lrs, _ = load_safetensors(tmp_path / "killed" / "inits" / "step-000006" / "inner_lrs.safetensors", INNER_LRS_SCHEMA)
        assert torch.equal(step_lrs["net.0.weight"], lrs["net.0.weight"])  # beside its step's init, where adapt reads them

    longer = pretrain_reward_model(_config(dataset_root, tmp_path / "killed", outer_steps=7, **overrides))  # may grow
    assert len(_rows(tmp_path / "killed" / "log.csv")) == 7 and longer.history[:6] == resumed.history


def test_resume_with_other_settings_or_architecture_is_refused(dataset_root, tmp_path):
    pretrain_reward_model(_config(dataset_root, tmp_path / "run", outer_steps=2))
    with pytest.raises(ValueError, match=r"holds a run with other settings \(inner_lr: 0.05 on disk, 0.1 asked\)"):
        pretrain_reward_model(_config(dataset_root, tmp_path / "run", inner_lr=0.1))
    with pytest.raises(ValueError, match="has taken 2 outer steps already, outer_steps=1 asked"):
        pretrain_reward_model(_config(dataset_root, tmp_path / "run", outer_steps=1))
    other = tmp_path / "other"
    other.mkdir()
    shutil.copytree(tmp_path / "run" / "checkpoints", other / "checkpoints")
    with pytest.raises(ValueError, match=r"holds a checkpoint of RewardArchitecture\(.*hidden_dim=8, num_members=2, output=.tanh.\), "
                                         r"this run builds RewardArchitecture\(.*hidden_dim=16"):
        pretrain_reward_model(_config(dataset_root, other, hidden_dim=16))
    assert sorted(path.name for path in other.iterdir()) == ["checkpoints"]  # no work started


def test_a_teacher_that_skips_too_many_pairs_is_refused(dataset_root, tmp_path, monkeypatch):
    real_make_teacher = pretrain_module.make_teacher

    def skipping_teacher(name, **overrides):  # skips pairs whose best return is below the mean: about half
        return real_make_teacher(name, eps_skip=1.0, **overrides) if name == "skip" else real_make_teacher(name, **overrides)

    monkeypatch.setattr(pretrain_module, "make_teacher", skipping_teacher)
    with pytest.raises(ValueError, match=r"teacher 'skip' kept \d+ of 40 pairs of reach-v3, fewer than support_pairs \+ query_pairs = 32"):
        pretrain_reward_model(_config(dataset_root, tmp_path / "run", teacher="skip", support_pairs=16, query_pairs=16))


@pytest.fixture
def set_without_train_tasks(tmp_path):
    root = tmp_path / "valid_only"
    root.mkdir()
    recipe = PreferenceSetRecipe(train_tasks=(), valid_tasks=("reach-v3",))
    (root / "preference_set.json").write_text(json.dumps({"schema": SET_SCHEMA, "recipe": recipe.to_dict()}))
    return root


@pytest.mark.parametrize(
    "override, message",
    [
        ("algorithm=imaml", "algorithm must be one of maml, fomaml, reptile, iterated_maml, got 'imaml'"),
        ("dataset_root={empty}", "preference set {empty} has no train tasks to meta-train on"),
        ("tasks_per_step=4", "tasks_per_step=4 exceeds the 3 train tasks of {root}"),
        ("support_pairs=40", "support_pairs + query_pairs = 48 must be <= pairs_per_task=40"),
        ("inner_optimizer=adam", "inner_optimizer='adam' is for reptile; maml takes SGD inner steps"),
        ("segment_length=21", "segment_length=21 is longer than the episodes of {root} (20 steps)"),
        ("teacher=lazy", "unknown teacher 'lazy'"),
    ],
)
def test_bad_command_lines_are_one_line_errors(override, message, dataset_root, set_without_train_tasks, tmp_path,
                                               monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    names = dict(empty=set_without_train_tasks, root=dataset_root)
    args = ["pretrain", f"dataset_root={dataset_root}", f"segment_length={K}", "pairs_per_task=40", "support_pairs=8",
            "query_pairs=8", "tasks_per_step=2", override.format(**names)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"rewardpipe pretrain: error: {message.format(**names)}")
    assert not (tmp_path / "runs").exists()  # no work started


def test_pretrain_command(dataset_root, tmp_path):
    out = tmp_path / "cli"
    result = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "pretrain", f"dataset_root={dataset_root}", f"segment_length={K}",
         "pairs_per_task=30", "support_pairs=8", "query_pairs=8", "hidden_dim=8", "tasks_per_step=2", "outer_steps=4",
         "valid_every=2", "valid_adapt_pairs=8", "valid_heldout_pairs=16", "heldout_episode_fraction=0.34",
         "checkpoint_every=2", f"out={out}", "progress=false"],
        capture_output=True, text=True, cwd=tmp_path, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "meta-trained a reward ensemble with maml for 4 outer steps: query accuracy" in result.stdout
    assert "valid post-adaptation accuracy" in result.stdout
    assert len(_rows(out / "log.csv")) == 4 and len(_rows(out / "valid.csv")) == 2
    assert RewardEnsemble.from_checkpoint(out / "reward_ensemble.safetensors").architecture.hidden_dim == 8


def test_a_run_stopped_by_sigterm_checkpoints_and_exits_75_so_a_script_does_not_go_on(dataset_root, tmp_path):
    """Exit 0 after a stop let ``set -e`` scripts adapt an unfinished init; a stop is "try again" (75) instead."""
    out = tmp_path / "stopped"
    job = subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "pretrain", f"dataset_root={dataset_root}", f"segment_length={K}",
         "pairs_per_task=30", "support_pairs=8", "query_pairs=8", "hidden_dim=8", "tasks_per_step=2",
         "outer_steps=100000", "valid_every=1000", "heldout_episode_fraction=0.34", "checkpoint_every=2",
         f"out={out}", "progress=false"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )
    deadline = time.monotonic() + 240
    while not any((out / "checkpoints").glob("checkpoint-*")):  # the outer loop, and its signal handler, are running
        assert job.poll() is None and time.monotonic() < deadline, job.communicate()
        time.sleep(0.2)
    job.send_signal(signal.SIGTERM)
    stdout, stderr = job.communicate(timeout=120)
    assert job.returncode == STOPPED, stderr[-2000:]
    assert "(stopped before 100000: the same command resumes)" in stdout
    steps = int(_rows(out / "log.csv")[-1]["step"])
    saved = [int(path.name.removeprefix("checkpoint-")) for path in (out / "checkpoints").glob("checkpoint-*")]
    assert 2 <= steps < 100000 and max(saved) == steps  # the step it stopped at, not the last checkpoint_every


def test_a_set_whose_train_data_is_not_built_yet_is_a_one_line_error(dataset_root, tmp_path, monkeypatch, capsys):
    root = tmp_path / "partial"
    shutil.copytree(dataset_root, root)
    (root / "train" / "push-v3" / "goal_00" / "metadata.json").unlink()  # as while `rewardpipe dataset` is still building it
    monkeypatch.chdir(tmp_path)
    assert main(["pretrain", f"dataset_root={root}", f"segment_length={K}", "pairs_per_task=40", "support_pairs=8",
                 "query_pairs=8", "tasks_per_step=2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(
        f"rewardpipe pretrain: error: preference set {root} has no complete train data for push-v3 yet")
    assert not (tmp_path / "runs").exists()
