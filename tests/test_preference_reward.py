"""PreferenceReward against pytorch/rl's transform checklist, with hand-set models."""
import functools

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from pipeline.envs import make_batched_env, make_env
from pipeline.rewards import RewardEnsemble
from transforms import BatchRelabel, PreferenceReward


class HandSet(nn.Module):
    """r̂_m(s, a) = w * s[0] + a[0] + c_m, members stacked first when ``constants`` has several."""

    def __init__(self, constants=(0.0,), weight=2.0):
        super().__init__()
        self.weight = nn.Parameter(torch.tensor(weight))
        self.register_buffer("constants", torch.tensor(constants))

    def forward(self, obs, action):
        base = self.weight * obs[..., :1] + action[..., :1]
        if len(self.constants) == 1:
            return base + self.constants[0]
        return base.unsqueeze(0) + self.constants.view(-1, *([1] * base.ndim))


def fixed_actions(env):
    """A policy that always pushes 0.3 on every action dimension."""
    return TensorDictModule(lambda obs: torch.full((*obs.shape[:-1], 4), 0.3), in_keys=["observation"], out_keys=["action"])


def test_single_env_exact_values_and_env_reward_kept():
    plain = make_env("reach-v3", seed=1).rollout(4, fixed_actions(None))
    env = make_env("reach-v3", seed=1).append_transform(PreferenceReward(HandSet()))
    check_env_specs(env)
    td = make_env("reach-v3", seed=1).append_transform(PreferenceReward(HandSet())).rollout(4, fixed_actions(None))
    torch.testing.assert_close(td["next", "reward"], 2 * td["observation"][:, :1] + 0.3)
    torch.testing.assert_close(td["next", "env_reward"], plain["next", "reward"])
    torch.testing.assert_close(td["next", "episode_reward"], plain["next", "episode_reward"])  # the env's return
    assert "env_reward" in env.observation_spec.keys() and env.reward_key == "reward"


def test_ensemble_mean_scale_and_loc():
    transform = PreferenceReward(HandSet(constants=(1.0, 2.0, 6.0), weight=0.0), scale=0.5, loc=-1.0)
    td = TensorDict({"observation": torch.zeros(3, 39), "action": torch.ones(3, 4), ("next", "reward"): torch.zeros(3, 1)}, [3])
    out = transform(td)
    torch.testing.assert_close(out["next", "reward"], torch.full((3, 1), 0.5 * (1.0 + 3.0) - 1.0))


@pytest.mark.parametrize("batch", [[], [2], [2, 4]])
def test_offline_relabel_any_batch_shape_and_twice(batch):
    transform = PreferenceReward(HandSet())
    obs, action = torch.randn(*batch, 39), torch.randn(*batch, 4)
    td = TensorDict({"observation": obs, "action": action, ("next", "reward"): torch.full((*batch, 1), 7.0)}, batch)
    transform(td)
    torch.testing.assert_close(td["next", "reward"], 2 * obs[..., :1] + action[..., :1])
    assert (td["next", "env_reward"] == 7.0).all()
    transform.reward_model.weight.data.fill_(0.0)
    transform(td)  # the env's reward is read back from env_reward, not from the relabelled reward
    torch.testing.assert_close(td["next", "reward"], action[..., :1])
    assert (td["next", "env_reward"] == 7.0).all()


def test_weight_update_takes_effect_in_the_running_env():
    model = HandSet(weight=0.0)
    env = make_batched_env("reach-v3", num_envs=2, seed=0).append_transform(PreferenceReward(model))
    td = env.reset()
    td = env.step(fixed_actions(None)(td))
    torch.testing.assert_close(td["next", "reward"], torch.full((2, 1), 0.3))
    model.weight.data.fill_(10.0)  # e.g. an online feedback session adapted the model
    nxt = env.step(fixed_actions(None)(step_mdp(td)))
    torch.testing.assert_close(nxt["next", "reward"], 10 * nxt["observation"][:, :1] + 0.3)


def test_on_top_of_batched_env_and_in_compose():
    env = TransformedEnv(make_batched_env("reach-v3", num_envs=2, seed=0), Compose(PreferenceReward(RewardEnsemble(hidden_dim=8))))
    check_env_specs(env)
    assert env.rollout(3)["next", "reward"].shape == (2, 3, 1)


def test_on_top_of_serial_env():
    env = TransformedEnv(SerialEnv(2, lambda: make_env("reach-v3")), PreferenceReward(HandSet()))
    check_env_specs(env)


def _reach_under(model):
    return TransformedEnv(make_env("reach-v3"), PreferenceReward(model))


def test_inside_serial_env_workers_share_the_model_and_its_updates():
    model = HandSet()
    env = SerialEnv(2, functools.partial(_reach_under, model))  # its workers are built in this process
    td = env.rollout(2, fixed_actions(None))
    torch.testing.assert_close(td["next", "reward"], 2 * td["observation"][..., :1] + 0.3)
    with torch.no_grad():
        model.weight.fill_(10.0)
    nxt = env.step(fixed_actions(None)(step_mdp(td[:, -1])))
    torch.testing.assert_close(nxt["next", "reward"], 10 * nxt["observation"][:, :1] + 0.3)


def test_inside_parallel_env_workers_it_is_refused_with_the_reason(capfd):
    """A worker's model would be a frozen copy that feedback never updates: the worker refuses to build it."""
    model = HandSet()
    with pytest.raises(EOFError):  # the worker died while building its env; its reason is on stderr
        env = ParallelEnv(2, functools.partial(_reach_under, model))
        try:
            env.rollout(2, fixed_actions(None))
        finally:
            env.close(raise_if_closed=False)
    err = capfd.readouterr().err
    assert "RuntimeError: PreferenceReward is stepped inside a ParallelEnv or collector worker" in err
    assert "TransformedEnv(ParallelEnv(...), PreferenceReward(model))" in err


def test_stepped_in_another_process_than_its_owner_it_is_refused(monkeypatch):
    env = _reach_under(HandSet())
    env.rollout(1, fixed_actions(None))  # its own process: fine
    monkeypatch.setattr("transforms.preference_reward.os.getpid", lambda: -1)  # as in a worker it was pickled to
    with pytest.raises(RuntimeError, match=r"^PreferenceReward is stepped inside a ParallelEnv or collector worker"):
        env.rollout(1, fixed_actions(None))


def test_with_no_env_inside_compose_and_nn_sequential():
    obs, action = torch.randn(5, 39), torch.randn(5, 4)
    td = TensorDict({"observation": obs, "action": action, ("next", "reward"): torch.zeros(5, 1)}, [5])
    critic = TensorDictModule(lambda o, a: o[..., :1] - a[..., :1], in_keys=["observation", "action"],
                              out_keys=["state_action_value"])
    for module in (Compose(PreferenceReward(HandSet())), nn.Sequential(PreferenceReward(HandSet()), critic)):
        out = module(td.clone())
        torch.testing.assert_close(out["next", "reward"], 2 * obs[:, :1] + action[:, :1])
    torch.testing.assert_close(out["state_action_value"], obs[:, :1] - action[:, :1])


def test_replay_buffer_transform_relabels_samples():
    transform = PreferenceReward(HandSet())
    buffer = ReplayBuffer(storage=LazyTensorStorage(8), transform=transform, batch_size=4)
    obs = torch.arange(8.0).view(8, 1).expand(8, 39)
    buffer.extend(TensorDict({"observation": obs, "action": torch.zeros(8, 4), ("next", "reward"): torch.zeros(8, 1)}, [8]))
    sample = buffer.sample()
    torch.testing.assert_close(sample["next", "reward"], 2 * sample["observation"][:, :1])


def test_dimension_mismatch_is_one_line_error_when_the_env_is_built():
    with pytest.raises(ValueError, match=r"reward model takes observation 38 \+ action 4, the env has observation 39 \+ action 4") as info:
        make_env("reach-v3").append_transform(PreferenceReward(RewardEnsemble(obs_dim=38, hidden_dim=8)))
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("kwargs, message", [(dict(scale=float("nan")), "scale must be a finite number"), (dict(loc=float("inf")), "loc must be a finite number")])
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PreferenceReward(HandSet(), **kwargs)
    with pytest.raises(ValueError, match="reward_model must be an nn.Module, got function"):
        PreferenceReward(lambda obs, action: obs)


def test_as_the_collectors_postproc_every_batch_gets_the_per_step_rewards():
    """SAC labels collected batches (BatchRelabel); the Collector reuses its batch, so stale keys must not leak."""
    from torchrl.collectors import Collector
    from torchrl.envs.utils import RandomPolicy

    def batches(postproc: bool) -> list[TensorDict]:
        env = make_batched_env("reach-v3", num_envs=2, seed=0, max_episode_steps=7)
        transform = PreferenceReward(HandSet((0.0, 1.0)))
        if not postproc:
            env.append_transform(transform)
        torch.manual_seed(0)
        collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=10, total_frames=30,
                              postproc=BatchRelabel(transform) if postproc else None)
        return [batch.select("observation", "action", ("next", "reward"), ("next", "env_reward")).clone() for batch in collector]

    per_step, per_batch = torch.cat(batches(False), -1), torch.cat(batches(True), -1)
    torch.testing.assert_close(per_batch, per_step)
    expected = 2.0 * per_step["observation"][..., :1] + per_step["action"][..., :1] + 0.5
    torch.testing.assert_close(per_batch["next", "reward"], expected)
    assert not torch.allclose(per_batch["next", "env_reward"][..., :5, :], per_batch["next", "env_reward"][..., 5:10, :])
