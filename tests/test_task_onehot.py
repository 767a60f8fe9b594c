"""TaskOneHot against pytorch/rl's transform checklist (STYLE.md)."""
import functools

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, LazyTensorStorage, ReplayBuffer, Unbounded
from torchrl.envs import Compose, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.modules import ValueOperator

from pipeline.envs import OBS_DIM, make_batched_env, make_env
from transforms import TaskOneHot


@pytest.mark.parametrize("batch", [[], [2], [2, 4]])
def test_no_env_closed_form(batch):
    obs = torch.randn(*batch, 3)
    out = TaskOneHot(task_index=2, num_tasks=4)(TensorDict(observation=obs, batch_size=batch))["observation"]
    assert out.shape == (*batch, 7)
    torch.testing.assert_close(out[..., :3], obs)
    torch.testing.assert_close(out[..., 3:], torch.tensor([0.0, 0.0, 1.0, 0.0]).expand(*batch, 4))


def test_nested_keys_and_separate_out_key():
    td = TensorDict({("agent", "obs"): torch.zeros(2, 1)}, batch_size=[2])
    out = TaskOneHot(0, 2, in_keys=[("agent", "obs")], out_keys=["with_task"])(td)
    assert out["with_task"].tolist() == [[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]]
    assert out["agent", "obs"].shape == (2, 1)


def test_single_env_specs_and_values():
    env = TransformedEnv(make_env("reach-v3", seed=0), TaskOneHot(1, 3))
    check_env_specs(env)
    spec = env.observation_spec["observation"]
    assert isinstance(spec, Bounded) and spec.shape == (OBS_DIM + 3,)
    assert spec.space.low[-3:].tolist() == [0, 0, 0] and spec.space.high[-3:].tolist() == [1, 1, 1]
    td = env.rollout(3)
    assert td["observation"][:, -3:].tolist() == [[0.0, 1.0, 0.0]] * 3
    assert td["next", "observation"][:, -3:].tolist() == [[0.0, 1.0, 0.0]] * 3


def test_unbounded_spec():
    spec = TaskOneHot(0, 2).transform_observation_spec(
        make_env("reach-v3").observation_spec.clone().set("observation", Unbounded((OBS_DIM,)))
    )
    assert isinstance(spec["observation"], Unbounded) and spec["observation"].shape == (OBS_DIM + 2,)


def test_on_top_of_batched_env_and_in_compose():
    env = TransformedEnv(make_batched_env("reach-v3", num_envs=2, seed=0), Compose(TaskOneHot(0, 2)))
    check_env_specs(env)
    assert env.rollout(2)["observation"].shape == (2, 2, OBS_DIM + 2)


def test_one_task_per_env_in_serial_env():
    """The multi-task recipe: one env per task, each with its own id, batched together."""
    tasks = ["reach-v3", "drawer-open-v3"]
    env = SerialEnv(2, [lambda i=i: TransformedEnv(make_env(tasks[i]), TaskOneHot(i, 2)) for i in range(2)])
    check_env_specs(env)
    ids = env.rollout(2)["observation"][:, 0, -2:]
    assert ids.tolist() == [[1.0, 0.0], [0.0, 1.0]]


def _reach_with_task_id(task_index, num_tasks):
    return TransformedEnv(make_env("reach-v3"), TaskOneHot(task_index, num_tasks))


def test_in_parallel_env_workers():
    env = ParallelEnv(2, functools.partial(_reach_with_task_id, 1, 2), mp_start_method="spawn")
    try:
        assert env.rollout(2)["observation"][..., -2:].reshape(-1, 2).tolist() == [[0.0, 1.0]] * 4
    finally:
        env.close()


def test_replay_buffer_transform():
    buffer = ReplayBuffer(storage=LazyTensorStorage(10), transform=TaskOneHot(0, 3), batch_size=4)
    buffer.extend(TensorDict(observation=torch.ones(10, 2), batch_size=[10]))
    assert buffer.sample()["observation"][:, 2:].tolist() == [[1.0, 0.0, 0.0]] * 4


def test_in_nn_sequential():
    seq = torch.nn.Sequential(TaskOneHot(1, 2))
    assert seq(TensorDict(observation=torch.zeros(1, 1), batch_size=[1]))["observation"].tolist() == [[0.0, 0.0, 1.0]]


@pytest.mark.parametrize("task_index, num_tasks, message", [(2, 2, r"task_index must be in \[0, 2\), got 2"), (0, 0, "num_tasks must be >= 1")])
def test_bad_arguments(task_index, num_tasks, message):
    with pytest.raises(ValueError, match=message):
        TaskOneHot(task_index, num_tasks)


def test_state_dict_carries_the_id():
    assert TaskOneHot(1, 3).state_dict()["one_hot"].tolist() == [0, 1, 0]


def test_on_top_of_a_parallel_env_specs_and_values():
    """Trans-parallel: on top of make_batched_env's ParallelEnv of two worker processes."""
    env = TransformedEnv(make_batched_env("reach-v3", num_envs=2, seed=0, num_workers=2), TaskOneHot(1, 3))
    try:
        check_env_specs(env)
        td = env.rollout(2)
        assert td["observation"].shape == (2, 1, 2, OBS_DIM + 3)
        assert td["next", "observation"][..., -3:].reshape(-1, 3).tolist() == [[0.0, 1.0, 0.0]] * 4
    finally:
        env.close()


def test_in_compose_without_an_env():
    obs = torch.randn(2, 3)
    out = Compose(TaskOneHot(0, 2), TaskOneHot(1, 3))(TensorDict(observation=obs, batch_size=[2]))["observation"]
    torch.testing.assert_close(out, torch.cat([obs, torch.tensor([[1.0, 0.0, 0.0, 1.0, 0.0]]).expand(2, 5)], -1))


def test_in_nn_sequential_before_a_critic():
    critic = ValueOperator(torch.nn.Linear(OBS_DIM + 2, 1), in_keys=["observation"])
    torch.nn.init.zeros_(critic.module.weight)
    torch.nn.init.zeros_(critic.module.bias)
    with torch.no_grad():
        critic.module.weight[0, -1] = 2.0  # the value reads the second task's id only
    seq = torch.nn.Sequential(TaskOneHot(1, 2), critic)
    out = seq(TensorDict(observation=torch.randn(3, OBS_DIM), batch_size=[3]))
    assert out["state_value"].tolist() == [[2.0]] * 3
