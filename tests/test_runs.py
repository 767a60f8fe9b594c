"""pipeline.runs: reading back the config of a run older than some keys."""
from pathlib import Path

import yaml

from pipeline.cli import check_command_line
import pytest

from pipeline.runs import RUN_CONFIG, check_run_config, load_run_config, write_run_config


def older_run(run_dir: Path, overrides: list[str], drop: list[str]) -> Path:
    """A run dir whose config.yaml is today's for ``overrides`` without the keys ``drop`` (section.name)."""
    (cfg,) = check_command_line("train", overrides)
    write_run_config(cfg, run_dir.mkdir(parents=True) or run_dir)
    saved = yaml.safe_load((run_dir / RUN_CONFIG).read_text())
    for key in drop:
        section, name = key.split(".")
        del saved[section][name]
    (run_dir / RUN_CONFIG).write_text(yaml.safe_dump(saved))
    return run_dir


def test_a_run_older_than_a_key_reads_it_as_its_runs_had(tmp_path):
    run = older_run(tmp_path / "sac", ["learner=sac", "optim.tau=0.05"],
                    ["model.critic_layer_norm", "feedback.num_prior_pairs", "loss.n_steps"])
    cfg = load_run_config(run)
    assert cfg.model.critic_layer_norm is False and cfg.feedback.num_prior_pairs == 0 and cfg.optim.tau == 0.05
    assert cfg.loss.n_steps == 1


def test_a_run_older_than_a_key_resumes_with_what_its_runs_had_and_not_with_more(tmp_path):
    run = older_run(tmp_path / "sac", ["learner=sac"], ["model.critic_layer_norm", "loss.n_steps"])
    (same,) = check_command_line("train", ["learner=sac"])
    check_run_config(run, same, resumable=())
    (other,) = check_command_line("train", ["learner=sac", "loss.n_steps=3"])
    with pytest.raises(ValueError, match="loss.n_steps: 1 on disk, 3 asked"):
        check_run_config(run, other, resumable=())


def test_keys_another_schema_lacks_are_not_added(tmp_path):
    run = older_run(tmp_path / "ppo", ["collector.total_frames=4096"], [])
    cfg = load_run_config(run)  # PPO's model section has no critic_layer_norm, and stays without it
    assert not hasattr(cfg.model, "critic_layer_norm") and cfg.collector.total_frames == 4096


def test_a_copied_run_reads_back_in_the_folder_it_is_in_not_the_one_it_was_trained_in(tmp_path):
    """A script that rebuilds a copy's Trainer must resume (and rewrite logs) there: the original may be running."""
    run = older_run(tmp_path / "trained", ["learner=sac", f"run_dir={tmp_path / 'trained'}"], [])
    copy = tmp_path / "copy"
    copy.mkdir()
    (copy / RUN_CONFIG).write_bytes((run / RUN_CONFIG).read_bytes())
    assert load_run_config(copy).run_dir == str(copy) and load_run_config(run).run_dir == str(run)


def test_scripts_rebuild_only_finished_runs(tmp_path):
    """A rebuilt Trainer resumes and drops log rows after its checkpoint: a run without its last checkpoint is refused."""
    from pipeline.rl.sac import rebuild_finished_run

    run = older_run(tmp_path / "running", ["learner=sac", f"run_dir={tmp_path / 'running'}"], [])
    with pytest.raises(ValueError, match="is no finished run"):
        rebuild_finished_run(run)
