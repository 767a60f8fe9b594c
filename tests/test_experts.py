import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector

from pipeline.envs import GOAL_SLICE, TASKS, goal_positions, make_batched_env
from pipeline.experts import POLICY_LABELS, BehaviourMix, ScriptedExpert, expert_policy_class, make_behaviour_policy


def test_every_task_has_an_expert():
    assert {expert_policy_class(task).__name__ for task in TASKS}.__len__() == 50
    assert expert_policy_class("peg-insert-side-v3").__name__ == "SawyerPegInsertionSideV3Policy"


@pytest.mark.parametrize("task", ["reach-v3", "drawer-open-v3", "window-open-v3", "button-press-topdown-v3"])
def test_experts_succeed_within_a_short_horizon_through_a_collector(task):
    env = make_batched_env(task, num_envs=2, seed=0, max_episode_steps=150)
    collector = Collector(env, ScriptedExpert(task, action_noise_std=0.1), frames_per_batch=300, total_frames=300)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch["next", "success"].amax(dim=(1, 2)).tolist() == [1.0, 1.0]


def _batch(obs: np.ndarray, goal_index=0, is_init=True) -> TensorDict:
    n = obs.shape[0]
    return TensorDict(
        observation=torch.tensor(obs, dtype=torch.float32),
        goal_index=torch.full((n, 1), goal_index),
        is_init=torch.full((n, 1), is_init),
        batch_size=[n],
    )


def _observations(task="drawer-open-v3", n=256) -> np.ndarray:
    env = make_batched_env(task, num_envs=1, seed=0)
    return env.reset()["observation"].expand(n, -1).numpy().copy()


def test_gaussian_noise_has_the_asked_std_and_actions_stay_in_bounds():
    obs = _observations()
    clean = ScriptedExpert("drawer-open-v3")(_batch(obs))["action"]
    noisy = ScriptedExpert("drawer-open-v3", action_noise_std=0.1, seed=3)(_batch(obs))["action"]
    assert noisy.abs().max() <= 1.0
    unclipped = (clean.abs() < 0.6)  # far from the clip, the noise is untouched
    diff = (noisy - clean)[unclipped]
    assert diff.numel() > 200
    assert abs(diff.std().item() - 0.1) < 0.015 and abs(diff.mean().item()) < 0.02


def test_noise_is_seeded():
    obs = _observations(n=8)
    first = ScriptedExpert("drawer-open-v3", action_noise_std=0.1, seed=5)(_batch(obs))["action"]
    again = ScriptedExpert("drawer-open-v3", action_noise_std=0.1, seed=5)(_batch(obs))["action"]
    other = ScriptedExpert("drawer-open-v3", action_noise_std=0.1, seed=6)(_batch(obs))["action"]
    torch.testing.assert_close(first, again)
    assert not torch.allclose(first, other)


def test_epsilon_one_is_uniform_random():
    actions = ScriptedExpert("reach-v3", epsilon=1.0)(_batch(_observations("reach-v3", n=4000)))["action"]
    assert actions.min() >= -1 and actions.max() <= 1
    assert abs(actions.mean().item()) < 0.03 and abs(actions.var().item() - 1 / 3) < 0.02


def test_epsilon_replaces_about_that_share_of_rows():
    obs = _observations(n=2000)
    clean = ScriptedExpert("drawer-open-v3")(_batch(obs))["action"]
    mixed = ScriptedExpert("drawer-open-v3", epsilon=0.25, seed=0)(_batch(obs))["action"]
    replaced = (mixed != clean).any(-1).float().mean().item()
    assert abs(replaced - 0.25) < 4 * (0.25 * 0.75 / 2000) ** 0.5


def test_other_goal_expert_acts_for_another_variation_per_episode():
    positions = goal_positions("reach-v3")
    obs = _observations("reach-v3", n=64)
    expert = ScriptedExpert("reach-v3", other_goals=positions, seed=0)
    expert(_batch(obs, goal_index=4, is_init=True))
    acting = expert._acting_goal.copy()
    assert (acting != 4).all() and ((acting >= 0) & (acting < 50)).all()
    expert(_batch(obs, goal_index=4, is_init=False))  # mid-episode: the goal stays
    assert (expert._acting_goal == acting).all()
    # the action is the true expert's for the substituted goal
    row = obs[0].astype(np.float64).copy()
    row[GOAL_SLICE] = positions[acting[0]]
    expected = np.clip(expert_policy_class("reach-v3")().get_action(row), -1, 1)
    actions = expert(_batch(obs, goal_index=4, is_init=False))["action"]
    np.testing.assert_allclose(actions[0].numpy(), expected, atol=1e-5)


def test_behaviour_policies_by_label():
    assert make_behaviour_policy("other_task_expert", "reach-v3", seed=0).task != "reach-v3"
    assert make_behaviour_policy("other_task_expert", "reach-v3", other_task="push-v3").task == "push-v3"
    assert make_behaviour_policy("random", "reach-v3").epsilon == 1.0
    assert set(POLICY_LABELS) == {"expert", "expert_other_goal", "other_task_expert", "random"}
    with pytest.raises(ValueError, match="unknown policy label 'expret'"):
        make_behaviour_policy("expret", "reach-v3")
    with pytest.raises(ValueError, match="other_task must differ"):
        make_behaviour_policy("other_task_expert", "reach-v3", other_task="reach-v3")
    with pytest.raises(ValueError, match=r"epsilon must be in \[0, 1\], got 2"):
        ScriptedExpert("reach-v3", epsilon=2)


def test_behaviour_mix_rows_act_as_their_own_policies_with_padded_streams():
    """A shard of 2 episodes in a 5-row plan keeps the streams of 5 rows (draw_rows) without stepping 3."""
    obs = _observations(n=7)
    batch = _batch(obs, goal_index=3)
    policies = lambda: [  # noqa: E731
        (make_behaviour_policy("expert_other_goal", "drawer-open-v3", seed=1, action_noise_std=0.1, epsilon=0.3), 5, 5),
        (make_behaviour_policy("random", "drawer-open-v3", seed=2), 2, 5),
    ]
    mixed = BehaviourMix(policies())
    alone = [policy for policy, *_ in policies()]
    for _ in range(3):  # the streams stay in step over several calls
        actions = mixed(batch.clone())["action"]
        torch.testing.assert_close(actions[:5], alone[0](batch[:5].clone())["action"], rtol=0, atol=0)
        padded = _batch(np.concatenate([obs[5:], obs[:3]]), goal_index=3)
        torch.testing.assert_close(actions[5:], alone[1](padded)["action"][:2], rtol=0, atol=0)
