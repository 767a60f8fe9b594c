"""ReturnScaling: gymnasium's NormalizeReward per env step, and the same rewards over collected batches."""
import gymnasium as gym
import numpy as np
import torch
from torchrl.envs.utils import RandomPolicy

from pipeline.envs import make_batched_env
from transforms import ReturnScaling


def test_return_scaling_matches_gymnasium_normalize_reward():
    gamma = 0.9
    env = make_batched_env("reach-v3", num_envs=1, seed=0).append_transform(ReturnScaling(gamma=gamma))
    torch.manual_seed(0)
    rollout = env.rollout(20, RandomPolicy(env.action_spec))
    # The env's own rewards, from the return RewardSum records before the scaling.
    raw = torch.diff(rollout["next", "episode_reward"].flatten().double(), prepend=torch.zeros(1, dtype=torch.float64))
    stats, accumulated, expected = gym.wrappers.utils.RunningMeanStd(shape=()), 0.0, []
    for reward in raw.tolist():
        accumulated = accumulated * gamma + reward
        stats.update(np.array([accumulated]))
        expected.append(reward / np.sqrt(stats.var + 1e-8))
    np.testing.assert_allclose(rollout["next", "reward"].flatten().numpy(), expected, rtol=1e-4)



def test_batches_in_time_order_get_the_per_step_rewards_and_state_dict_holds_the_statistics():
    per_step = make_batched_env("reach-v3", num_envs=2, seed=0, max_episode_steps=7).append_transform(ReturnScaling(0.9))
    torch.manual_seed(1)
    stepped = per_step.rollout(12, RandomPolicy(per_step.action_spec), break_when_any_done=False)
    plain = make_batched_env("reach-v3", num_envs=2, seed=0, max_episode_steps=7)
    torch.manual_seed(1)
    collected = plain.rollout(12, RandomPolicy(plain.action_spec), break_when_any_done=False)
    scaling = ReturnScaling(0.9)
    batches = [scaling(collected[..., start:end].clone()) for start, end in ((0, 5), (5, 12))]
    relabelled = torch.cat([batch["next", "reward"] for batch in batches], dim=-2)
    torch.testing.assert_close(relabelled, stepped["next", "reward"])
    assert set(scaling.state_dict()) == {f"return_stats.{name}" for name in ("count", "mean", "var")}
