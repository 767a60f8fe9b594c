"""PPO with the subgoal reward: the config section, the batch reward it builds, per-batch = per-step, a short run."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ClipTransform, Compose
from torchrl.envs.utils import RandomPolicy

from pipeline.cli import main
from pipeline.envs import OBS_DIM, make_batched_env
from pipeline.planners import SequenceModel
from pipeline.rl import EpisodeStats, make_ppo_env, make_ppo_reward
from transforms import BatchRelabel, ReturnScaling, SubgoalReward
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
    reward, scaling = make_ppo_reward(cfg, env)
    batches, _ = reward  # the subgoal reward, then its copy for train/shaped_return
    subgoal = batches.transform
    assert isinstance(batches, BatchRelabel) and isinstance(subgoal, SubgoalReward) and scaling is None
    assert subgoal.context_steps == 1
    assert type(subgoal.planner).__name__ == {"retrieval": "Retrieval", "mean_path": "MeanPath"}[planner]
    assert subgoal.planner.num_demos == 2 and subgoal.dims.tolist() == [0, 1, 2, 4, 5, 6]
    td = reward(env.rollout(5))
    torch.testing.assert_close(td["next", "reward"], td["next", "env_reward"] + 2.0 * td["next", "subgoal_similarity"])
    torch.testing.assert_close(td["next", "shaped_reward"], td["next", "reward"])
    assert (td["next", "subgoal_similarity"] <= 0).all()  # -MSE
    # the demos were collected once and are reused
    assert len(list(demos_root.glob("reach-v3/expert-2-seed1000/shards/*"))) == 1


@pytest.mark.parametrize("mode", ["add", "potential"])
def test_batches_relabelled_in_turn_get_the_rewards_of_the_per_step_transforms(mode):
    """What PPO learns from is computed per collected batch; cut anywhere, even mid-episode, it equals the env's per-step rewards."""
    torch.manual_seed(0)
    planner = SequenceModel(OBS_DIM, horizon=2, history_length=3)  # a fixed function of the last 3 states
    planner.fit(torch.rand(2, 10, OBS_DIM), epochs=1)

    def reward_transforms():
        return SubgoalReward(planner, mode=mode, num_subgoals=2), ReturnScaling(gamma=0.9)

    subgoal, scaling = reward_transforms()
    per_step = make_batched_env("reach-v3", num_envs=2, seed=0, max_episode_steps=7)
    per_step.append_transform(subgoal).append_transform(scaling).append_transform(ClipTransform(in_keys=["reward"], low=-1, high=1))
    torch.manual_seed(1)
    stepped = per_step.rollout(20, RandomPolicy(per_step.action_spec), break_when_any_done=False)

    subgoal, scaling = reward_transforms()
    batch_reward = Compose(BatchRelabel(subgoal), scaling, ClipTransform(in_keys=[("next", "reward")], low=-1, high=1))
    plain = make_batched_env("reach-v3", num_envs=2, seed=0, max_episode_steps=7)
    torch.manual_seed(1)
    collected = plain.rollout(20, RandomPolicy(plain.action_spec), break_when_any_done=False)
    torch.testing.assert_close(collected["next", "observation"], stepped["next", "observation"])
    batches = [batch_reward(collected[..., start:end].clone()) for start, end in ((0, 2), (2, 9), (9, 20))]  # episodes of 7

    relabelled = torch.cat([batch["next", "reward"] for batch in batches], dim=-2)
    torch.testing.assert_close(relabelled, stepped["next", "reward"])
    similarity = torch.cat([batch["next", "subgoal_similarity"] for batch in batches], dim=-2)
    torch.testing.assert_close(similarity, stepped["next", "subgoal_similarity"])
    assert relabelled.std() > 0 and (relabelled.abs() < 1).any()


def test_short_subgoal_run_logs_the_env_return(demos_root, tmp_path):
    run_dir = tmp_path / "run"
    assert main(["train", *SMALL, f"run_dir={run_dir}", "reward.kind=subgoal", f"reward.planner.demos_root={demos_root}",
                 "reward.planner.num_demos=2"]) == 0
    returns = read_csv(run_dir, "train/episode_return")
    assert returns and all(value > 0 for _, value in returns)  # the env's return, not the shaped reward
    shaped = read_csv(run_dir, "train/shaped_return")  # and beside it what the agent was trained on (-MSE added)
    assert [frames for frames, _ in shaped] == [frames for frames, _ in returns]
    assert all(trained < env for (_, trained), (_, env) in zip(shaped, returns))
    assert [frames for frames, _ in read_csv(run_dir, "train/lr")][-1] == 512


@pytest.mark.parametrize(
    "override, message",
    [
        ("reward.subgoal.distance=l1", "reward.subgoal.distance must be one of cosine, mse, progress, got 'l1'"),
        ("reward.subgoal.mode=multiply", "reward.subgoal.mode must be one of add, replace, potential"),
        ("reward.planner.kind=knn", "reward.planner.kind must be one of mean_path, retrieval, sequence_model, got 'knn'"),
        ("reward.subgoal.num_subgoals=3", "reward.subgoal.num_subgoals=3 must be in [1, reward.planner.horizon=1]"),
        ("reward.planner.num_demos=0", "reward.planner.num_demos must be >= 1, got 0"),
        ("reward.planner.horizon=600", "reward.planner.horizon=600 must be < the demos' 501 states"),
        ("reward.planner.demo_tasks=[door-opn-v3]", "unknown task 'door-opn-v3'"),
        ("reward.subgoal.dims=[0,39]", "reward.subgoal.dims must index the 39 observation dims"),
        ("reward.subgoal.distance=progress reward.planner.kind=mean_path",
         "reward.subgoal.distance=progress needs reward.planner.kind=retrieval and history_length=1, got mean_path"),
    ],
)
def test_bad_subgoal_config_is_one_line_before_training(override, message, tmp_path, capsys):
    assert main(["train", f"run_dir={tmp_path / 'run'}", "reward.kind=subgoal", *override.split()]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "run").exists()


def test_shaped_returns_are_summed_over_episodes_that_span_batches():
    stats = EpisodeStats(shaped_key=("next", "shaped_reward"))

    def batch(shaped, done):  # one env, three steps; the env return is not what is checked here
        column = lambda values: torch.tensor(values).view(1, 3, 1)  # noqa: E731
        return TensorDict(next=TensorDict(
            success=column([0.0] * 3), done=column(done), episode_reward=column([0.0] * 3),
            shaped_reward=column(shaped), batch_size=[1, 3]), batch_size=[1, 3])

    assert stats(batch([1.0, 2.0, 3.0], [False, False, False])) is None
    first = stats(batch([4.0, 5.0, 6.0], [True, False, False]))  # ends the episode begun in the first batch
    assert first["train/shaped_return"] == 10.0
    second = stats(batch([1.0, 1.0, 1.0], [False, True, False]))
    assert second["train/shaped_return"] == 5.0 + 6.0 + 1.0 + 1.0
