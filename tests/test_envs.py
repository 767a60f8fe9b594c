import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from pipeline.envs import (
    GOAL_SLICE,
    MIRROR_PLANE_Y,
    NUM_GOALS,
    TASKS,
    check_task,
    goal_positions,
    make_batched_env,
    make_env,
    make_gym_env,
    mirror_y,
)


def test_all_fifty_v3_tasks_are_known():
    assert len(TASKS) == 50
    assert all(task.endswith("-v3") for task in TASKS)


@pytest.mark.parametrize("task", ["drawer-open-v3", "window-open-v3", "peg-insert-side-v3", "reach-v3"])
def test_single_env_specs(task):
    env = make_env(task, seed=3)
    check_env_specs(env, seed=3)
    td = env.rollout(5)
    assert td["observation"].dtype == torch.float32
    assert td["next", "success"].dtype == torch.float32 and td["next", "success"].shape == (5, 1)
    assert td["next", "step_count"].squeeze(-1).tolist() == [1, 2, 3, 4, 5]
    # the goal is observed and lies inside the (rebuilt) spec, which is not [0, 0]
    spec = env.observation_spec["observation"]
    assert spec.is_in(td["observation"])
    assert (spec.space.high[GOAL_SLICE] > spec.space.low[GOAL_SLICE]).all()
    assert td["observation"][0, GOAL_SLICE].abs().sum() > 0
    # episode_reward is the running sum of the env reward
    torch.testing.assert_close(td["next", "episode_reward"][-1], td["next", "reward"].sum(0))


def test_batched_env_specs_and_goals_per_env():
    env = make_batched_env("drawer-open-v3", num_envs=3, seed=0)
    check_env_specs(env, seed=0)
    td = env.rollout(4)
    assert td.batch_size == (3, 4)
    goals = td["goal_index"][:, 0, 0]
    positions = torch.tensor(goal_positions("drawer-open-v3", 0), dtype=torch.float32)
    torch.testing.assert_close(td["observation"][:, 0, GOAL_SLICE], positions[goals], atol=1e-5, rtol=0)


def test_batched_env_rows_are_the_gym_envs_stepped_by_hand():
    """Row i is a gym env reset with seed + i (by ``set_seed``), then by ``reset``, stepped with that row's actions,
    reset again when truncated."""
    task, seed, steps, length = "window-open-v3", 5, 8, 3
    actions = torch.rand(2, steps, 4, generator=torch.Generator().manual_seed(0)) * 2 - 1
    env = make_batched_env(task, num_envs=2, seed=seed, max_episode_steps=length)
    td = env.reset()
    rows = []
    for t in range(steps):
        td["action"] = actions[:, t]
        step, td = env.step_and_maybe_reset(td)
        rows.append(step.clone())
    batched = torch.stack(rows, 1)
    for row in range(2):
        gym_env = make_gym_env(task, seed, max_episode_steps=length)
        gym_env.reset(seed=seed + row)
        obs, info = gym_env.reset()
        for t in range(steps):
            assert batched["goal_index"][row, t].item() == info["goal_index"]
            np.testing.assert_array_equal(batched["observation"][row, t].numpy(), obs.astype(np.float32))
            obs, reward, terminated, truncated, info = gym_env.step(actions[row, t].numpy())
            np.testing.assert_array_equal(batched["next", "observation"][row, t].numpy(), obs.astype(np.float32))
            assert batched["next", "reward"][row, t].item() == np.float32(reward)
            assert batched["next", "success"][row, t].item() == info["success"]
            assert batched["next", "truncated"][row, t].item() == truncated and not batched["next", "terminated"][row, t]
            if truncated:
                obs, info = gym_env.reset()
    assert batched["next", "truncated"].sum() == 2 * (steps // length)


def test_a_partial_reset_resets_only_the_marked_rows():
    task, seed, action = "reach-v3", 5, torch.full((2, 4), 0.5)
    env = make_batched_env(task, num_envs=2, seed=seed).base_env
    env.reset()
    for _ in range(3):
        env.step(TensorDict(action=action, batch_size=[2]))
    out = env.reset(TensorDict(_reset=torch.tensor([[False], [True]]), batch_size=[2]))
    after = env.step(TensorDict(action=action, batch_size=[2]))["next", "observation"]
    references = []
    for row in range(2):  # the rows' gym envs by hand: 4 steps for row 0; 3 steps, a reset and a step for row 1
        gym_env = make_gym_env(task, seed)
        gym_env.reset(seed=seed + row)
        gym_env.reset()
        for _ in range(3):
            gym_env.step(action[row].numpy())
        if row == 1:
            obs, info = gym_env.reset()
            np.testing.assert_array_equal(out["observation"][1].numpy(), obs.astype(np.float32))
            assert out["goal_index"][1].item() == info["goal_index"]
        references.append(gym_env.step(action[row].numpy())[0].astype(np.float32))
    np.testing.assert_array_equal(after.numpy(), np.stack(references))
    assert env.reset(TensorDict(_reset=torch.zeros(2, 1, dtype=torch.bool), batch_size=[2]))["observation"].shape == (2, 39)


def test_batched_env_across_processes():
    env = make_batched_env("reach-v3", num_envs=2, seed=0, num_workers=2)
    try:
        check_env_specs(env, seed=0)
        assert env.batch_size == (2, 1)
    finally:
        env.close()


def test_fixed_goal_index_and_seed_reproducibility():
    env = make_env("reach-v3", seed=7, goal_index=11)
    first = env.reset()
    again = make_env("reach-v3", seed=7, goal_index=11).reset()
    other = make_env("reach-v3", seed=8, goal_index=11).reset()
    torch.testing.assert_close(first["observation"], again["observation"])
    assert not torch.allclose(first["observation"], other["observation"])
    td = env.rollout(3, break_when_any_done=False)
    assert (td["goal_index"] == 11).all()
    expected = torch.tensor(goal_positions("reach-v3", 7)[11], dtype=torch.float32)
    torch.testing.assert_close(td["observation"][0, GOAL_SLICE], expected)


def test_random_goal_per_reset_is_seeded():
    env = make_env("reach-v3", seed=1)
    env.set_seed(5)
    goals = [env.reset()["goal_index"].item() for _ in range(6)]
    env.set_seed(5)
    assert [env.reset()["goal_index"].item() for _ in range(6)] == goals
    assert len(set(goals)) > 1 and all(0 <= g < NUM_GOALS for g in goals)


def test_mirror_y_turns_a_forward_move_into_a_backward_one_and_is_its_own_inverse():
    env = make_env("reach-v3", seed=0, max_episode_steps=10)
    forward = torch.tensor([0.0, 1.0, 0.0, 0.0])
    td = env.rollout(10, policy=lambda td: td.set("action", forward.clone()))
    observation, action = mirror_y(td["observation"], td["action"])
    hand_y, mirrored_hand_y = td["observation"][:, 1], observation[:, 1]
    assert (hand_y.diff() > 0).all() and (mirrored_hand_y.diff() < 0).all()
    torch.testing.assert_close(mirrored_hand_y, 2 * MIRROR_PLANE_Y - hand_y)
    assert (action[:, 1] == -1).all() and torch.equal(action[:, [0, 2, 3]], td["action"][:, [0, 2, 3]])
    untouched = [i for i in range(39) if i not in (1, 5, 12, 19, 23, 30, 37)]
    assert torch.equal(observation[:, untouched], td["observation"][:, untouched])
    assert (td["observation"][:, 12] == 0).all() and (observation[:, 12] == 0).all()  # reach-v3 has no second object
    twice = mirror_y(*mirror_y(td["observation"], td["action"]))
    torch.testing.assert_close(twice[0], td["observation"])
    torch.testing.assert_close(twice[1], td["action"])
    with pytest.raises(ValueError, match=r"^mirror_y takes Meta-World observations \(39\) and actions \(4\), got 43 and 4$"):
        mirror_y(torch.zeros(2, 43), torch.zeros(2, 4))


def test_episodes_end_by_truncation_only():
    env = make_env("reach-v3", seed=0, max_episode_steps=10)
    td = env.rollout(20, break_when_any_done=True)
    assert td.batch_size == (10,)
    assert td["next", "truncated"][-1].item() and not td["next", "terminated"].any()
    assert td["next", "done"].squeeze(-1).tolist() == [False] * 9 + [True]


def test_unknown_task_is_one_line_with_close_matches():
    with pytest.raises(ValueError, match=r"unknown task 'drawer-opn-v3'; close matches: drawer-open-v3") as info:
        make_env("drawer-opn-v3")
    assert "\n" not in str(info.value)
    assert check_task("reach-v3") == "reach-v3"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(num_envs=0), "num_envs must be >= 1, got 0"),
        (dict(num_envs=3, num_workers=2), "num_workers must be >= 1 and divide num_envs=3"),
        (dict(goal_index=50), r"goal_index must be in \[0, 50\)"),
    ],
)
def test_batched_env_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_batched_env("reach-v3", **kwargs)


def test_goal_positions_are_read_only_and_distinct():
    positions = goal_positions("drawer-open-v3", 0)
    assert positions.shape == (NUM_GOALS, 3)
    assert len(np.unique(positions.round(6), axis=0)) > 1
    with pytest.raises(ValueError):
        positions[0, 0] = 1.0
