"""Multi-task PPO (report 000): the batched env of several tasks, per-row task ids and planners, a short run, config errors."""
import metaworld
import numpy as np
import pytest
import torch
from torchrl.data import BoundedContinuous
from torchrl.envs import check_env_specs

from pipeline.cli import main
from pipeline.envs import GOAL_SLICE, OBS_DIM, TASKS, make_multitask_env
from pipeline.planners import MeanPath, Retrieval
from pipeline.planners.build import make_planner
from pipeline.planners.multi_task import PerTaskPlanner
from pipeline.rl import make_ppo_env, make_ppo_reward, make_reward_transform, train_ppo
from tests.test_ppo import read_csv, small_config
from transforms import SubgoalReward

TWO = ["reach-v3", "drawer-open-v3"]
MULTITASK = ["+experiment=multitask", f"env.tasks=[{','.join(TWO)}]", "eval.num_episodes=2"]


def fake_demonstrations(demos_root, task, num_demos, seed, progress=False):
    """Demos of each task from their own generator (no collection): the planners differ by task."""
    generator = torch.Generator().manual_seed(TASKS.index(task))
    return torch.randn(num_demos, 30, OBS_DIM, generator=generator)


@pytest.fixture
def fake_demos(monkeypatch):
    monkeypatch.setattr("pipeline.planners.build.demonstrations", fake_demonstrations)


@pytest.fixture(scope="module")
def ppo_env(tmp_path_factory):
    """PPO's training env of a two-task run (one env per task) and the subgoal reward PPO relabels its batches with."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("pipeline.planners.build.demonstrations", fake_demonstrations)
        cfg = small_config(tmp_path_factory.mktemp("multitask") / "run", *MULTITASK, "env.normalize_rewards=false")
        env = make_ppo_env(cfg, num_envs=2, seed=0)
        reward, _ = make_ppo_reward(cfg, env)
    env.reward = reward
    yield env
    env.close()


def test_each_row_runs_its_task_with_its_one_hot_and_the_union_of_the_goal_bounds(ppo_env):
    check_env_specs(ppo_env)
    td = ppo_env.rollout(3)
    assert td.shape == (2, 1, 3) and td["observation"].shape[-1] == OBS_DIM + 2
    assert td["observation"][..., OBS_DIM:].tolist() == [[[[1.0, 0.0]] * 3], [[[0.0, 1.0]] * 3]]
    spec = ppo_env.observation_spec["observation"]  # one Bounded spec (not a lazy stack), float32 throughout
    assert type(spec) is BoundedContinuous and spec.dtype == spec.space.low.dtype == torch.float32
    goals = [metaworld.ALL_V3_ENVIRONMENTS[task]().goal_space for task in TWO]
    assert not np.array_equal(goals[0].high, goals[1].high)  # reach's goal space lies inside drawer-open's
    low, high = spec.space.low[..., GOAL_SLICE], spec.space.high[..., GOAL_SLICE]
    assert low.tolist() == [[np.minimum(goals[0].low, goals[1].low).astype(np.float32).tolist()]] * 2
    assert high.tolist() == [[np.maximum(goals[0].high, goals[1].high).astype(np.float32).tolist()]] * 2
    assert spec.space.high[..., OBS_DIM:].tolist() == [[[1.0, 1.0]]] * 2


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(tasks=[]), "tasks must name at least one task, each once, got []"),
        (dict(tasks=["reach-v3", "reach-v3"]), "tasks must name at least one task, each once"),
        (dict(tasks=TWO, num_envs=3), "num_envs must be a positive multiple of the 2 tasks, got 3"),
        (dict(tasks=TWO, num_workers=3), "num_workers must be 1 or one per task (2), got 3"),
    ],
)
def test_bad_multitask_env_arguments(kwargs, message):
    with pytest.raises(ValueError) as error:
        make_multitask_env(**kwargs)
    assert str(error.value).startswith(message)


def test_rewards_come_from_each_rows_task_planner(ppo_env):
    batches, _ = ppo_env.reward  # the subgoal reward, then its copy for train/shaped_return
    reward = batches.transform
    assert isinstance(reward, SubgoalReward)
    planners = reward.planner.planners
    assert isinstance(reward.planner, PerTaskPlanner) and [type(p) for p in planners] == [Retrieval, Retrieval]
    assert not torch.equal(planners[0].demos, planners[1].demos)  # task i's planner holds task i's demos
    td = ppo_env.reward(ppo_env.rollout(4))
    assert td["next", "observation"][..., OBS_DIM:].argmax(-1).tolist() == [[[0] * 4], [[1] * 4]]

    dims = [0, 1, 2, 4, 5, 6]
    def similarity(planner, row):  # -MSE of the next state to the planner's subgoal, as a single-task run computes it
        history, state = td[row]["observation"][..., None, :OBS_DIM], td[row]["next", "observation"][..., :OBS_DIM]
        subgoal = planner(history)[..., 0, :]
        return -(planner.normalize(state) - planner.normalize(subgoal))[..., dims].square().mean(-1, keepdim=True)

    for row in range(2):
        torch.testing.assert_close(td[row]["next", "subgoal_similarity"], similarity(planners[row], row))
        assert not torch.allclose(td[row]["next", "subgoal_similarity"], similarity(planners[1 - row], row))
    torch.testing.assert_close(td["next", "reward"], td["next", "env_reward"] + td["next", "subgoal_similarity"])


def test_one_planner_across_tasks_when_the_demo_tasks_are_given(fake_demos, tmp_path):
    shared = small_config(tmp_path / "run", *MULTITASK, "reward.planner.demo_tasks=[door-open-v3]")
    planners = make_reward_transform(shared.reward, tasks=TWO, seed=0).planner.planners
    assert planners[0] is planners[1] and torch.equal(planners[0].demos, fake_demonstrations("", "door-open-v3", 10, 0))
    per_task = make_reward_transform(small_config(tmp_path / "run", *MULTITASK).reward, tasks=TWO, seed=0).planner.planners
    assert per_task[0] is not per_task[1] and not torch.equal(per_task[0].demos, per_task[1].demos)


def test_short_multitask_run_logs_per_task_and_feeds_the_one_hot_to_the_networks(fake_demos, tmp_path):
    cfg = small_config(tmp_path / "run", *MULTITASK, "collector.total_frames=256")
    trainer = train_ppo(cfg)
    assert trainer.collected_frames == 256
    first_layer = next(m for m in trainer.loss_module.actor_network.modules() if isinstance(m, torch.nn.Linear))
    assert first_layer.in_features == OBS_DIM + 2
    for task in TWO:  # 128 steps per env, episodes of 100: each task's env ended one episode
        assert [frames for frames, _ in read_csv(cfg.run_dir, f"train/{task}/episode_return")] == [256]
        (_, success), = read_csv(cfg.run_dir, f"eval/{task}/success_rate")
        assert success in (0.0, 1.0)  # one evaluation episode per task
    assert read_csv(cfg.run_dir, "train/episodes") == [(256, 2.0)]


@pytest.mark.parametrize(
    "override, message",
    [
        ("env.tasks=[]", "env.tasks must list at least one task (or be null: the single task env.task), got []"),
        ("env.tasks=[reach-v3,drawer-opn-v3]", "env.tasks: unknown task 'drawer-opn-v3'; close matches: drawer-open-v3"),
        ("env.tasks=[reach-v3,reach-v3]", "env.tasks must name each task once, got reach-v3 more than once"),
        ("env.num_envs=4", "env.num_envs=4 must be a positive multiple of the 3 tasks of env.tasks"),
        ("eval.num_episodes=4", "eval.num_episodes=4 must be a positive multiple of the 3 tasks of env.tasks"),
        ("env.num_workers=2", "env.num_workers=2 must be 1 or 3 (one process per task of env.tasks)"),
    ],
)
def test_bad_multitask_config_is_one_line_before_training(override, message, tmp_path, capsys):
    assert main(["train", f"run_dir={tmp_path / 'run'}", "+experiment=multitask", override]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "run").exists()


def test_per_task_planner_checks_its_planners_and_the_task_ids():
    demos = torch.arange(12.0).view(1, 4, 3)
    with pytest.raises(ValueError, match=r"planners must share \(state_dim, horizon, history_length\)"):
        PerTaskPlanner([MeanPath(demos), MeanPath(demos, horizon=2)])
    planner = PerTaskPlanner([MeanPath(demos), MeanPath(demos * 10)])
    assert planner.state_dim == 5
    with pytest.raises(ValueError, match="the last 2 dims of every state must be a one-hot task id"):
        planner(torch.zeros(1, 1, 5))
    # each row is normalised with its own task's demo statistics
    states = torch.tensor([[4.0, 5.0, 6.0, 1.0, 0.0], [40.0, 50.0, 60.0, 0.0, 1.0]])
    torch.testing.assert_close(planner.normalize(states)[:, :3], torch.stack([
        planner.planners[0].normalize(states[0, :3]), planner.planners[1].normalize(states[1, :3])]))
    torch.testing.assert_close(planner.normalize(states)[:, 3:], states[:, 3:])


def test_demos_400_experiment_searches_a_time_window(fake_demos, tmp_path):
    cfg = small_config(tmp_path / "run", "+experiment=demos_400")
    planner = make_planner(cfg.reward.planner, cfg.env.task)
    assert isinstance(planner, MeanPath) and planner.num_demos == 400
    assert planner.time_window == 50 and planner.uses_step


def test_one_task_in_env_tasks_is_a_single_task_run_without_a_one_hot(tmp_path):
    """Tasks are always a tuple in the schema: one task is a 1-tuple, and the one-hot id comes only with several."""
    single, listed = (small_config(tmp_path / name, *overrides) for name, overrides in
                      (("single", ["env.task=reach-v3"]), ("listed", ["env.tasks=[reach-v3]"])))
    assert single.env.run_tasks == listed.env.run_tasks == ("reach-v3",)
    assert small_config(tmp_path / "two", *MULTITASK).env.run_tasks == tuple(TWO)
    for cfg in (single, listed):
        env = make_ppo_env(cfg, num_envs=2, seed=0)
        assert env.batch_size == torch.Size([2]) and env.observation_spec["observation"].shape == (2, OBS_DIM)
        env.close()
