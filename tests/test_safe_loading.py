"""No loader runs code (issue 20): every input rewardpipe reads from disk, poisoned with a pickle whose
payload would touch a marker file, is refused in one line naming the file; the payload never runs and
no file already written changes."""
import hashlib
import json
import pathlib
import pickle
import shutil
import zipfile
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from pipeline.cli import ConfigError, check_command_line, main
from pipeline.config import PretrainConfig, TrainRewardConfig
from pipeline.data import build_preference_set, collect_episodes, load_episodes, load_task_episodes
from pipeline.data.preference_sets import goal_shard_path, read_recipe
from pipeline.io import UnsafeFileError, refuse_pickles
from pipeline.labelling.answers import AnswerLog, read_answers
from pipeline.meta import pretrain
from pipeline.meta.pretrain import pretrain_reward_model
from pipeline.planners import SequenceModel
from pipeline.planners.build import demonstrations
from pipeline.preferences import QueryTable
from pipeline.rewards import RewardEnsemble
from pipeline.rewards import train as train_reward
from pipeline.rewards.train import train_reward_from_scratch
from pipeline.rl import make_ppo_trainer, train_ppo
from pipeline.rl.sac import make_sac_trainer, train_sac
from tests.labelling_data import K, TASK, adapt_overrides, build_set, query_table
from tests.test_ppo import SMALL as PPO_SMALL
from tests.test_ppo import small_config as ppo_config
from tests.test_sac import small_config as sac_config

COLLECT = ["task=reach-v3", "policy_mix.expert=2", "num_envs=1", "max_episode_steps=5", "progress=false"]


class Payload:
    """Touches ``marker`` when unpickled, where an attacker would run a shell command."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return pathlib.Path(self.marker).touch, ()


def poison_memmap(folder: Path, marker: Path) -> Path:
    """Add a non-tensor entry to the tensordict memmap in ``folder``, pickled as tensordict stores one; returns the pickle."""
    meta = json.loads((folder / "meta.json").read_text())
    (folder / "meta.json").write_text(json.dumps({**meta, "evil": {"type": "NonTensorData"}}))
    (folder / "evil").mkdir()
    (folder / "evil" / "meta.json").write_text(json.dumps(
        {"_type": "<class 'tensordict.tensorclass.NonTensorData'>", "_metadata": None, "_is_non_tensor": True}))
    (folder / "evil" / "other.pickle").write_bytes(pickle.dumps(Payload(marker)))
    return folder / "evil" / "other.pickle"


def snapshot(root: Path) -> dict:
    return {path: hashlib.sha256(path.read_bytes()).hexdigest() for path in sorted(Path(root).rglob("*")) if path.is_file()}


def one_line(error: pytest.ExceptionInfo) -> str:
    message = str(error.value)
    assert "\n" not in message and "Traceback" not in message
    return message


def refused_by_the_cli(capsys, args) -> str:
    """The command's one stderr line: exit 2 from the config check, or from the job (a SystemExit through Hydra)."""
    try:
        code = main(args)
    except SystemExit as exit_info:
        code = exit_info.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.fixture
def marker(tmp_path):
    yield tmp_path / "payload-ran"
    assert not (tmp_path / "payload-ran").exists(), "the payload ran"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A 2-shard dataset written as ``rewardpipe collect`` with :data:`COLLECT` writes it."""
    root = tmp_path_factory.mktemp("dataset") / "reach"
    (cfg,) = check_command_line("collect", [*COLLECT, f"out={root}"])
    collect_episodes(cfg.out, cfg.task, dict(cfg.policy_mix), cfg.seed, cfg.num_envs, cfg.num_workers, cfg.goal_index,
                     cfg.action_noise_std, cfg.epsilon, cfg.max_episode_steps, progress=False)
    return root


@pytest.fixture(scope="module")
def preference_set(tmp_path_factory):
    return build_set(tmp_path_factory.mktemp("set") / "set")


def _copy(source: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(source, tmp_path / source.name, symlinks=True))


# ---------------------------------------------------------------- the check itself
def test_the_poison_runs_when_a_memmap_is_loaded_unchecked(tmp_path):
    folder = tmp_path / "td"
    TensorDict(a=torch.zeros(2), batch_size=[2]).memmap(folder)
    poison_memmap(folder, tmp_path / "ran")
    with pytest.raises(Exception), pytest.warns(FutureWarning):  # tensordict 0.15 unpickles with a warning
        TensorDict.load_memmap(folder)
    assert (tmp_path / "ran").exists()  # the control: what every test below must prevent


@pytest.mark.parametrize("layout", ["other.pickle", "pickle.pkl", "prefetch.pkl", "archive", "symlinked folder"])
def test_refuse_pickles_names_the_first_pickle_or_archive(layout, tmp_path, marker):
    folder = tmp_path / "checkpoint"
    TensorDict(a=torch.zeros(2), batch_size=[2]).memmap(folder / "state")
    if layout == "other.pickle":
        bad = poison_memmap(folder / "state", marker)
    elif layout == "archive":  # a zip (a .torchrl checkpoint, a .tdz tensordict) would be extracted and loaded unchecked
        bad = folder / "state.tdz"
        with zipfile.ZipFile(bad, "w") as archive:
            archive.writestr("evil/other.pickle", pickle.dumps(Payload(marker)))
    elif layout == "symlinked folder":
        elsewhere = tmp_path / "elsewhere"
        bad = poison_memmap(Path(shutil.copytree(folder / "state", elsewhere)), marker)
        (folder / "linked").symlink_to(elsewhere, target_is_directory=True)
        bad = folder / "linked" / bad.relative_to(elsewhere)
    else:
        bad = folder / "state" / layout
        bad.write_bytes(pickle.dumps(Payload(marker)))
    with pytest.raises(UnsafeFileError) as error:
        refuse_pickles(folder)
    assert one_line(error).startswith(f"refusing to load {folder}: {bad} is a ")
    refuse_pickles(folder / "state" / "a.memmap")  # a file is checked as itself; memmaps are never parsed


# ---------------------------------------------------------------- datasets, preference sets, demos
def test_a_poisoned_dataset_shard_is_refused(dataset, tmp_path, marker):
    root = _copy(dataset, tmp_path)
    bad = poison_memmap(root / "shards" / "00000", marker)
    with pytest.raises(UnsafeFileError) as error:
        load_episodes(root)
    assert f"{bad} is a pickle" in one_line(error)


def test_collect_does_not_resume_onto_a_poisoned_dataset(dataset, tmp_path, marker, capsys, monkeypatch):
    root = _copy(dataset, tmp_path)
    metadata = json.loads((root / "metadata.json").read_text())
    (root / "metadata.json").write_text(json.dumps({**metadata, "shards": metadata["shards"][:1], "complete": False}))  # killed
    shutil.rmtree(root / "shards" / "00001")
    bad = poison_memmap(root / "shards" / "00000", marker)
    before = snapshot(root)
    monkeypatch.chdir(tmp_path)
    assert f"{bad} is a pickle" in refused_by_the_cli(capsys, ["collect", *COLLECT, f"out={root}"])
    assert snapshot(root) == before  # no shard collected, the metadata untouched


def test_a_poisoned_preference_set_is_refused_by_every_reader_before_work(preference_set, tmp_path, marker, capsys):
    root = _copy(preference_set, tmp_path)
    bad = {split: poison_memmap(goal_shard_path(root, split, task, 0) / "shards" / "00000", marker)
           for split, task in (("train", "reach-v3"), ("valid", TASK))}
    before = snapshot(root)
    with pytest.raises(UnsafeFileError) as error:
        load_task_episodes(root, "valid", TASK)
    assert f"{bad['valid']} is a pickle" in one_line(error)
    with pytest.raises(UnsafeFileError) as error:  # a resumed build, before any shard is collected or repaired
        build_preference_set(root, read_recipe(root), progress=False)
    assert f"{bad['train']} is a pickle" in one_line(error)
    query_table(preference_set).save(tmp_path / "queries.safetensors")
    for args in (["train-reward", f"dataset_root={root}", f"segment_length={K}", f"out={tmp_path / 'reward'}"],
                 ["pretrain", f"dataset_root={root}", f"segment_length={K}", "tasks_per_step=1", f"out={tmp_path / 'meta'}"],
                 ["adapt", *adapt_overrides(root), f"out={tmp_path / 'adapt'}"],
                 ["label", f"queries={tmp_path / 'queries.safetensors'}", f"dataset_root={root}", "split=valid"]):
        assert "is a pickle, which can run code when loaded" in refused_by_the_cli(capsys, args), args[0]
    assert snapshot(root) == before
    assert not any((tmp_path / out).exists() for out in ("reward", "meta", "adapt"))


def test_poisoned_demos_are_refused(tmp_path, marker):
    demos_root = tmp_path / "demos"
    demonstrations(demos_root, "reach-v3", 1, seed=0)
    (dataset,) = (demos_root / "reach-v3").iterdir()
    bad = poison_memmap(dataset / "shards" / "00000", marker)
    before = snapshot(demos_root)
    with pytest.raises(UnsafeFileError) as error:  # what train does when it builds the planner of reward.planner.demos_root
        demonstrations(demos_root, "reach-v3", 1, seed=0)
    assert f"{bad} is a pickle" in one_line(error)
    assert snapshot(demos_root) == before


# ---------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("ppo") / "run"
    train_ppo(ppo_config(run_dir, "collector.total_frames=256", "eval.every_frames=0", "checkpoint.every_frames=256"))
    return run_dir


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("sac") / "run"
    train_sac(sac_config(run_dir, "collector.total_frames=200", "eval.every_frames=0"))
    return run_dir


def _copy_run(source: Path, tmp_path: Path) -> Path:
    """A copy of a training run that resumes where it is (its config names its run_dir)."""
    run_dir = _copy(source, tmp_path)
    config = run_dir / "config.yaml"
    config.write_text(config.read_text().replace(f"run_dir: {source}\n", f"run_dir: {run_dir}\n"))
    return run_dir


def _component(run_dir: Path, name: str) -> Path:
    (checkpoint,) = (run_dir / "checkpoints").iterdir()
    (component,) = (checkpoint / "components").glob(f"*-{name}")
    return component


def test_ppo_does_not_resume_from_a_poisoned_checkpoint(ppo_run, tmp_path, marker):
    run_dir = _copy_run(ppo_run, tmp_path)
    overrides = (run_dir, "collector.total_frames=512", "eval.every_frames=0", "checkpoint.every_frames=256")
    cfg = ppo_config(*overrides)
    bad = poison_memmap(_component(run_dir, "policy") / "state", marker)
    before = snapshot(run_dir)
    with pytest.raises(ConfigError) as error:  # the command line's check, before Hydra writes to the run dir
        ppo_config(*overrides)
    assert f"{bad} is a pickle" in one_line(error)
    with pytest.raises(UnsafeFileError) as error:  # resume's own check
        make_ppo_trainer(cfg)
    assert f"{bad} is a pickle" in one_line(error)
    assert snapshot(run_dir) == before


@pytest.mark.parametrize("where", ["storage", "prefetch.pkl"])
def test_sac_does_not_resume_from_a_poisoned_replay_buffer(where, sac_run, tmp_path, marker):
    run_dir = _copy_run(sac_run, tmp_path)
    cfg = sac_config(run_dir, "collector.total_frames=300", "eval.every_frames=0")
    buffer = _component(run_dir, "replay_buffer")
    if where == "storage":  # TorchRL loads the storage with allow_pickle=True
        bad = poison_memmap(buffer / "storage", marker)
    else:  # TorchRL's own prefetch queue file, which SafeReplayBuffer never reads
        bad = buffer / "prefetch.pkl"
        bad.write_bytes(pickle.dumps(Payload(marker)))
    before = snapshot(run_dir)
    with pytest.raises(ConfigError) as error:
        sac_config(run_dir, "collector.total_frames=300", "eval.every_frames=0")
    assert f"{bad} is a pickle" in one_line(error)
    with pytest.raises(UnsafeFileError) as error:
        make_sac_trainer(cfg)
    assert f"{bad} is a pickle" in one_line(error)
    assert snapshot(run_dir) == before


def test_pretrain_does_not_resume_from_a_poisoned_checkpoint(preference_set, tmp_path, marker):
    def config(outer_steps):
        return PretrainConfig(
            dataset_root=str(preference_set), segment_length=K, discounted_labels=False, teacher="oracle",
            pairs_per_task=16, support_pairs=4, query_pairs=4, ensemble_size=2, hidden_dim=8, algorithm="reptile",
            inner_lr=0.05, inner_steps=1, outer_lr=0.1, inner_optimizer="sgd", learn_inner_lr=False, tasks_per_step=1,
            outer_steps=outer_steps, valid_every=0, valid_adapt_pairs=4, valid_heldout_pairs=4, valid_adapt_steps=1,
            heldout_episode_fraction=0.5, checkpoint_every=1, seed=0, out=str(tmp_path / "meta"), progress=False,
            num_threads=1)

    pretrain_reward_model(config(2))
    longer = config(3)
    bad = poison_memmap(_component(tmp_path / "meta", "loss_module") / "state", marker)
    before = snapshot(tmp_path / "meta")
    for resume in (lambda steps: pretrain.preflight(config(steps)), lambda _: pretrain_reward_model(longer)):  # preflight, then resume's own
        with pytest.raises(UnsafeFileError) as error:
            resume(3)
        assert f"{bad} is a pickle" in one_line(error)
    assert snapshot(tmp_path / "meta") == before


def test_train_reward_does_not_resume_from_a_poisoned_checkpoint(preference_set, tmp_path, marker):
    def config(epochs):
        return TrainRewardConfig(
            dataset_root=str(preference_set), split="train", task="reach-v3", segment_length=K, discounted_labels=False,
            teacher="oracle", num_train_pairs=16, num_heldout_pairs=8, heldout_episode_fraction=0.5, ensemble_size=2,
            hidden_dim=8, epochs=epochs, batch_size=8, lr=1e-3, seed=0, out=str(tmp_path / "reward"), progress=False)

    train_reward_from_scratch(config(1))
    longer = config(2)
    bad = poison_memmap(_component(tmp_path / "reward", "loss_module") / "state", marker)
    before = snapshot(tmp_path / "reward")
    for resume in (lambda epochs: train_reward.preflight(config(epochs)), lambda _: train_reward_from_scratch(longer)):  # preflight, then the run's own
        with pytest.raises(UnsafeFileError) as error:
            resume(2)
        assert f"{bad} is a pickle" in one_line(error)
    assert snapshot(tmp_path / "reward") == before


# ---------------------------------------------------------------- safetensors and JSON formats: no pickle path at all
@pytest.mark.parametrize("load", [RewardEnsemble.from_checkpoint, SequenceModel.load, QueryTable.load])
def test_a_pickle_given_as_safetensors_is_refused(load, tmp_path, marker):
    path = tmp_path / "model.safetensors"
    path.write_bytes(pickle.dumps(Payload(marker)))
    with pytest.raises(ValueError) as error:
        load(path)
    assert f"{path} is not a readable safetensors file" in one_line(error)


def test_a_pickle_given_as_a_model_or_table_on_the_command_line_is_refused(preference_set, tmp_path, marker, capsys):
    path = tmp_path / "model.safetensors"
    path.write_bytes(pickle.dumps(Payload(marker)))
    for args in (["train", "learner=sac", "reward.kind=preference", f"reward.preference.path={path}", f"run_dir={tmp_path / 'sac'}"],
                 ["train", "reward.kind=subgoal", "reward.planner.kind=sequence_model", f"reward.planner.path={path}",
                  f"run_dir={tmp_path / 'ppo'}"],
                 ["adapt", *adapt_overrides(preference_set), f"init={path}", f"out={tmp_path / 'adapt'}"],
                 ["label", f"queries={path}", f"dataset_root={preference_set}", "split=valid"]):
        assert "is not a readable safetensors file" in refused_by_the_cli(capsys, args), args[0]
    assert not any((tmp_path / out).exists() for out in ("sac", "ppo", "adapt"))


@pytest.mark.parametrize("protocol", [0, pickle.HIGHEST_PROTOCOL])  # a text pickle has lines, a binary one none
def test_a_pickle_given_as_answers_is_refused_and_kept(protocol, preference_set, tmp_path, marker, capsys):
    path = tmp_path / "answers.jsonl"
    path.write_bytes(pickle.dumps(Payload(marker), protocol=protocol))
    before = snapshot(tmp_path)
    for read in (read_answers, AnswerLog):  # the log would otherwise cut it off as a partial last line
        with pytest.raises(ValueError) as error:
            read(path)
        assert one_line(error).startswith(f"{path}")
    assert str(path) in refused_by_the_cli(capsys, ["adapt", *adapt_overrides(preference_set), f"labels={path}"])
    assert snapshot(tmp_path) == before


# ---------------------------------------------------------------- a run's config.yaml on resume
@pytest.mark.parametrize("content", ["!!python/object/apply:os.system ['touch {marker}']\n", "pickle", "folder"])
def test_a_bad_config_yaml_on_resume_is_one_line(content, tmp_path, marker, capsys, monkeypatch):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    if content == "folder":
        (run_dir / "config.yaml").mkdir()
    else:
        data = pickle.dumps(Payload(marker)) if content == "pickle" else content.format(marker=marker).encode()
        (run_dir / "config.yaml").write_bytes(data)
    before = snapshot(run_dir)
    monkeypatch.chdir(tmp_path)
    for learner in ("learner=ppo", "learner=sac"):
        err = refused_by_the_cli(capsys, ["train", learner, *PPO_SMALL[:1], f"run_dir={run_dir}"])
        assert f"{run_dir / 'config.yaml'} " in err and ("is corrupt: " in err or "cannot be read: " in err)
    assert snapshot(run_dir) == before and sorted(path.name for path in run_dir.iterdir()) == ["config.yaml"]  # no .hydra
