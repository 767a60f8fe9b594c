"""RewardRelabel (what the reward transforms share) and BatchRelabel (one as the Collector's postproc)."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.testing.mocking_classes import NestedCountingEnv

from tests.test_subgoal_reward import LineEnv
from transforms import BatchRelabel, ReturnScaling, RewardRelabel, TaskOneHot
from transforms.reward_relabel import parent_done_key


class PlusOne(RewardRelabel):
    """reward = the env's reward + 1: nothing but what the base gives."""

    def __init__(self, **keys):
        super().__init__([], [], **keys)

    def _step(self, tensordict, next_tensordict):
        next_tensordict.set(self.reward_key, self.keep_env_reward(next_tensordict) + 1)
        return next_tensordict

    def forward(self, tensordict):
        next_tensordict = tensordict.get("next")
        next_tensordict.set(self.reward_key, self.keep_env_reward(next_tensordict, trajectory=True) + 1)
        return tensordict


class StepsSeen(PlusOne):
    """reward = the number of steps of the trajectory ``forward`` saw; looks back ``context`` steps."""

    def __init__(self, context: int):
        super().__init__()
        self.context = context

    @property
    def context_steps(self) -> int:
        return self.context

    def forward(self, tensordict):
        env_reward = self.keep_env_reward(tensordict.get("next"), trajectory=True)
        tensordict.set(("next", self.reward_key), torch.full_like(env_reward, float(tensordict.shape[-1])))
        return tensordict


# ---- RewardRelabel ----


def test_relabelling_twice_starts_from_the_kept_env_reward():
    td = TensorDict({("next", "reward"): torch.full((2, 3, 1), 7.0)}, [2, 3])
    transform = PlusOne()
    transform(td)
    transform(td)  # the env's reward is read back from env_reward, not from the relabelled reward
    assert (td["next", "env_reward"] == 7.0).all() and (td["next", "reward"] == 8.0).all()


def test_on_an_env_env_reward_is_in_the_observation_spec_and_each_step_reads_its_own_reward():
    env = TransformedEnv(LineEnv(), PlusOne())
    check_env_specs(env)
    assert "env_reward" in env.observation_spec.keys() and env.reward_key == "reward"
    td = env.reset()
    assert td["env_reward"].item() == 0.0
    td["action"] = torch.zeros(3)
    td["next", "env_reward"] = torch.full((1,), 99.0)  # a reused step input (the Collector's) still holds the last step's
    stepped = env.step(td)
    assert stepped["next", "env_reward"].item() == 1.0 and stepped["next", "reward"].item() == 2.0


def test_done_keys_come_from_the_parent_beside_the_reward_or_default_without_one():
    transform = PlusOne()
    assert (transform.terminated_key, transform.done_key) == ("terminated", "done")  # e.g. a replay buffer's
    nested = TransformedEnv(NestedCountingEnv(nest_obs_action=False, has_root_done=True),
                            PlusOne(reward_key=("data", "reward")))
    assert "done" in nested.done_keys  # a root done too, not beside the reward
    assert (nested.transform.terminated_key, nested.transform.done_key) == (("data", "terminated"), ("data", "done"))
    top = TransformedEnv(LineEnv(), PlusOne())
    assert (top.transform.terminated_key, top.transform.done_key) == ("terminated", "done")


def test_parent_done_key_takes_the_entry_beside_the_reward_then_the_first_of_its_name():
    class Parent:
        done_keys = ["done", ("agent", "done"), ("agent", "terminated")]

    assert parent_done_key(Parent(), "done", ("agent", "reward")) == ("agent", "done")
    assert parent_done_key(Parent(), "done") == "done"
    assert parent_done_key(Parent(), "terminated") == ("agent", "terminated")  # none beside "reward"
    assert parent_done_key(Parent(), "truncated") == "truncated"
    assert parent_done_key(None, "terminated") == "terminated"


def test_return_scaling_reads_terminated_beside_its_reward():
    env = TransformedEnv(NestedCountingEnv(nest_obs_action=False), ReturnScaling(0.9, in_keys=[("data", "reward")]))
    assert env.transform.terminated_key == ("data", "terminated")


def test_a_transform_reads_no_context_steps_by_default():
    assert PlusOne().context_steps == 0


# ---- BatchRelabel ----


def collected(batch_size, reward: float) -> TensorDict:
    return TensorDict({"observation": torch.zeros(*batch_size, 1), ("next", "reward"): torch.full((*batch_size, 1), reward)},
                      batch_size)


def test_batch_relabel_puts_the_last_batchs_tail_in_front_and_cuts_it_off():
    relabel = BatchRelabel(StepsSeen(context=2))
    assert (relabel(collected([2, 5], 1.0))["next", "reward"] == 5.0).all()  # nothing before the first batch
    second = relabel(collected([2, 5], 1.0))
    assert second.batch_size == (2, 5) and (second["next", "reward"] == 7.0).all()  # 2 steps of context + 5
    assert (relabel(collected([3, 5], 1.0))["next", "reward"] == 5.0).all()  # other envs: no context


def test_batch_relabel_drops_what_the_last_call_left_in_the_collectors_batch():
    relabel = BatchRelabel(PlusOne())
    relabel(collected([2, 4], 1.0))
    reused = collected([2, 4], 3.0)
    reused["next", "env_reward"] = torch.full((2, 4, 1), 1.0)  # the last batch's, still in the Collector's TensorDict
    out = relabel(reused)
    assert (out["next", "env_reward"] == 3.0).all() and (out["next", "reward"] == 4.0).all()


def test_batch_relabel_needs_a_reward_relabel():
    with pytest.raises(TypeError, match="BatchRelabel needs a transforms.RewardRelabel .* got TaskOneHot"):
        BatchRelabel(TaskOneHot(0, 1))
