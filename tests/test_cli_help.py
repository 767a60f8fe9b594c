"""``rewardpipe --help`` and ``rewardpipe <command> --help``: summaries, and every key beside its comment."""
import re
import textwrap

import pytest
from omegaconf import OmegaConf

from pipeline.cli import COMMANDS, command_help, config_name, main
from pipeline.config.help import command_summary, documented_yaml, key_comments

KEY_WITH_VALUE = re.compile(r"^ *[\w-]+: \S")


def test_help_lists_every_command_with_the_first_line_of_its_config(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for command in COMMANDS:
        summary = command_summary("configs", config_name(command))
        assert summary and not summary.startswith("rewardpipe")
        assert re.search(rf"^  {re.escape(command)} +{re.escape(summary)}$", out, re.MULTILINE), command
    assert "K chosen queries" in out  # adapt's line, from configs/adapt.yaml


@pytest.mark.parametrize("command, overrides", [*((command, []) for command in COMMANDS), ("train", ["learner=sac"])])
def test_every_key_of_every_command_is_documented(command, overrides):
    keys = command_help(command, overrides).split("\n\n", 2)[2].splitlines()
    undocumented = [line for line in keys if KEY_WITH_VALUE.match(line) and "  # " not in line]
    assert keys and not undocumented, f"keys without a comment in configs/: {undocumented}"


def test_command_help_shows_the_values_the_overrides_give(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    args = ["train", "learner=sac", "+experiment=sac_env_reward", "env.task=door-close-v3", "optim.tau=0.05", "--help"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.startswith("rewardpipe train: PPO by default")
    assert "configs/train_sac.yaml" in out and "configs/experiment/sac_env_reward.yaml" in out
    assert re.search(r"^  task: door-close-v3  # Meta-World v3 task name", out, re.MULTILINE)
    assert re.search(r"^  tau: 0.05  # Polyak rate of the target critics", out, re.MULTILINE)
    assert re.search(r"^  kind: env  # env: the task's reward", out, re.MULTILINE)
    assert re.search(r"^  utd_ratio: 0.5  # updates per collected frame", out, re.MULTILINE)
    assert "run_dir: runs/train/${env.task}/${name}-seed${seed}" in out  # interpolations as written
    assert not list(tmp_path.iterdir())  # nothing ran
    assert main(["train", "--help"]) == 0  # PPO's keys without learner=sac
    ppo = capsys.readouterr().out
    assert "utd_ratio" not in ppo and re.search(r"^  clip_epsilon: ", ppo, re.MULTILINE)


def test_help_with_a_bad_override_is_a_one_line_error(capsys):
    assert main(["train", "tsk=1", "--help"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rewardpipe train: error: unknown config key 'tsk'")


def test_comments_follow_nesting_continuation_lines_and_later_files(tmp_path):
    base = tmp_path / "base.yaml"
    base.write_text(textwrap.dedent("""\
        # header: not a key's comment
        defaults:
          - base_schema   # a schema
        seed: 1          # seeds everything
        env:
          task: reach-v3   # a task name
                           # (continued here)
          num_envs: 2
        # --- a section ---
        lr: 0.1          # the step size
    """))
    experiment = tmp_path / "experiment.yaml"
    experiment.write_text("# @package _global_\nlr: 0.5          # the experiment's step size\n")
    comments = key_comments([base, experiment])
    assert comments == {"seed": "seeds everything", "env.task": "a task name (continued here)",
                        "lr": "the experiment's step size"}
    cfg = OmegaConf.create({"seed": 1, "env": {"task": "reach-v3", "num_envs": 2}, "lr": 0.5, "hydra": {"x": 1}})
    assert documented_yaml(cfg, comments).splitlines() == [
        "seed: 1  # seeds everything", "env:", "  task: reach-v3  # a task name (continued here)", "  num_envs: 2",
        "lr: 0.5  # the experiment's step size"]
