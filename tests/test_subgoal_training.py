"""PPO with the subgoal reward: the config section, the env it builds, a short run."""
import pytest
import torch

from pipeline.cli import main
from pipeline.rl import make_ppo_env
from transforms import SubgoalReward
from tests.test_ppo import SMALL, read_csv, small_config


@pytest.fixture(scope="module")
def demos_root(tmp_path_factory):
    return tmp_path_factory.mktemp("demos")


def subgoal_config(run_dir, demos_root, *overrides):
    return small_config(run_dir, "reward.kind=subgoal", f"reward.planner.demos_root={demos_root}",
                        "reward.planner.num_demos=2", *overrides)


@pytest.mark.parametrize("planner", ["retrieval", "mean_path"])
def test_training_env_adds_the_subgoal_term_on_top_of_the_batch(planner, demos_root, tmp_path):
    cfg = subgoal_config(tmp_path / "run", demos_root, f"reward.planner.kind={planner}", "env.normalize_rewards=false",
                         "reward.subgoal.coef=2.0")
    env = make_ppo_env(cfg, num_envs=2, seed=0)
    subgoal = [t for t in env.transform if isinstance(t, SubgoalReward)]
    assert len(subgoal) == 1 and type(subgoal[0].planner).__name__ == {"retrieval": "Retrieval", "mean_path": "MeanPath"}[planner]
    assert subgoal[0].planner.num_demos == 2 and subgoal[0].dims.tolist() == [0, 1, 2, 4, 5, 6]
    td = env.rollout(5)
    torch.testing.assert_close(td["next", "reward"], td["next", "env_reward"] + 2.0 * td["next", "subgoal_similarity"])
    assert (td["next", "subgoal_similarity"] <= 0).all()  # -MSE
    # the demos were collected once and are reused
    assert len(list(demos_root.glob("reach-v3/expert-2-seed1000/shards/*"))) == 1


def test_short_subgoal_run_logs_the_env_return(demos_root, tmp_path):
    run_dir = tmp_path / "run"
    assert main(["train", *SMALL, f"run_dir={run_dir}", "reward.kind=subgoal", f"reward.planner.demos_root={demos_root}",
                 "reward.planner.num_demos=2"]) == 0
    returns = read_csv(run_dir, "train/episode_return")
    assert returns and all(value > 0 for _, value in returns)  # the env's return, not the shaped reward
    assert [frames for frames, _ in read_csv(run_dir, "train/lr")][-1] == 512


@pytest.mark.parametrize(
    "override, message",
    [
        ("reward.subgoal.distance=l1", "reward.subgoal.distance must be one of cosine, mse, got 'l1'"),
        ("reward.subgoal.mode=multiply", "reward.subgoal.mode must be one of add, replace, potential"),
        ("reward.planner.kind=knn", "reward.planner.kind must be one of mean_path, retrieval, sequence_model, got 'knn'"),
        ("reward.subgoal.num_subgoals=3", "reward.subgoal.num_subgoals=3 must be in [1, reward.planner.horizon=1]"),
        ("reward.planner.num_demos=0", "reward.planner.num_demos must be >= 1, got 0"),
        ("reward.planner.horizon=600", "reward.planner.horizon=600 must be < the demos' 501 states"),
        ("reward.planner.demo_tasks=[door-opn-v3]", "unknown task 'door-opn-v3'"),
        ("reward.subgoal.dims=[0,39]", "reward.subgoal.dims must index the 39 observation dims"),
    ],
)
def test_bad_subgoal_config_is_one_line_before_training(override, message, tmp_path, capsys):
    assert main(["train", f"run_dir={tmp_path / 'run'}", "reward.kind=subgoal", override]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "run").exists()
