"""The command line: one-line errors before work, a real collection, a multirun sweep."""
import subprocess
import sys

import pytest

from pipeline.cli import main
from pipeline.data import load_episodes


def rewardpipe(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.mark.parametrize(
    "args, message",
    [
        (["collect", "task=drawer-opn-v3"], "rewardpipe collect: error: unknown task 'drawer-opn-v3'; close matches: drawer-open-v3"),
        (["collect", "tsk=reach-v3"], "rewardpipe collect: error: unknown config key 'tsk' for 'rewardpipe collect'; did you mean task?"),
        (["collect", "num_envs=many"], "rewardpipe collect: error: bad value in num_envs=many: Value 'many' of type 'str' could not be converted to Integer"),
        (["collect", "epsilon=1.5"], "rewardpipe collect: error: epsilon must be in [0, 1], got 1.5"),
        (["collect", "-m", "seed=0,1", "goal_index=50"], "rewardpipe collect: error: goal_index must be null or in [0, 50), got 50"),
        (["collect", "policy_mix.expert=0"], "rewardpipe collect: error: policy_mix must ask for at least one episode"),
        (["collect", "seed=1,2"], "rewardpipe collect: error: 'seed=1,2' is a sweep: add -m to sweep"),
        (["colect"], "rewardpipe: error: unknown command 'colect'; did you mean 'collect'?"),
    ],
)
def test_bad_command_lines_are_one_line_errors(args, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(message)
    assert not (tmp_path / "data").exists() and not (tmp_path / "runs").exists()  # no work started


@pytest.mark.parametrize("args", [["collect", "task=drawer-opn-v3"], ["collect", "tsk=reach-v3"]])
def test_errors_from_the_installed_command_have_no_traceback(args, tmp_path):
    result = rewardpipe(*args, cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr


def test_collect_writes_a_dataset_that_loads_back(tmp_path):
    result = rewardpipe("collect", "task=reach-v3", "policy_mix.expert=2", "num_envs=2", "max_episode_steps=30",
                        f"out={tmp_path}/reach", "progress=false", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "wrote 2 episodes of reach-v3" in result.stdout
    dataset = load_episodes(tmp_path / "reach")
    assert dataset.episodes().batch_size == (2, 30)


def test_multirun_seed_sweep(tmp_path):
    result = rewardpipe("collect", "-m", "seed=0,1", "policy_mix.expert=1", "num_envs=1", "max_episode_steps=10",
                        "out=" + str(tmp_path) + "/s${seed}", "progress=false", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    first, second = (load_episodes(tmp_path / f"s{seed}") for seed in (0, 1))
    assert first.metadata["seed"] == 0 and second.metadata["seed"] == 1
    assert not (first.episodes()["observation"] == second.episodes()["observation"]).all()


def test_each_combination_is_preflighted_once_and_the_job_does_not_repeat_it(tmp_path, monkeypatch):
    """The disk checks (the job module's ``preflight``) run in the command-line check, not again in the job."""
    from pipeline import cli
    from pipeline.data import collect

    calls, jobs = [], []
    monkeypatch.setattr(collect, "preflight", lambda cfg: calls.append(cfg.seed))
    monkeypatch.setitem(cli.COMMANDS, "collect", lambda cfg: jobs.append(cfg.seed))
    monkeypatch.chdir(tmp_path)
    assert main(["collect", "-m", "task=reach-v3", "seed=3,4", "policy_mix.expert=1", f"out={tmp_path}/d${{seed}}"]) in (0, None)
    assert sorted(calls) == [3, 4] and sorted(jobs) == [3, 4]
