"""SubgoalReward against pytorch/rl's transform checklist, with exact values on hand-made states."""
import functools
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Composite, LazyTensorStorage, SliceSampler, TensorDictReplayBuffer, Unbounded
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import Compose, EnvBase, ParallelEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from pipeline.envs import make_batched_env, make_env
from pipeline.planners import MeanPath, Planner, Retrieval
from transforms.subgoal_reward import SubgoalReward

START = torch.tensor([1.0, 0.0, 0.0])


class LineEnv(EnvBase):
    """States move by the action (``s' = s + a``), reward 1, terminated after ``episode_length`` steps."""

    def __init__(self, batch_size=(), episode_length: int = 100):
        super().__init__(batch_size=torch.Size(batch_size))
        shape = (*self.batch_size, 3)
        self.observation_spec = Composite(observation=Unbounded(shape), shape=self.batch_size)
        self.action_spec = Unbounded(shape)
        self.reward_spec = Unbounded((*self.batch_size, 1))
        self.episode_length = episode_length
        self.state = START.expand(shape).clone()
        self.count = torch.zeros((*self.batch_size, 1), dtype=torch.long)

    def _reset(self, tensordict):
        reset = tensordict.get("_reset") if tensordict is not None and "_reset" in tensordict.keys() else None
        reset = torch.ones_like(self.count, dtype=torch.bool) if reset is None else reset
        self.state = torch.where(reset, START, self.state)
        self.count = torch.where(reset, 0, self.count)
        done = torch.zeros_like(self.count, dtype=torch.bool)
        return TensorDict(
            observation=self.state.clone(), done=done, terminated=done.clone(), batch_size=self.batch_size
        )

    def _step(self, tensordict):
        self.state = self.state + tensordict["action"]
        self.count = self.count + 1
        terminated = self.count >= self.episode_length
        return TensorDict(
            observation=self.state.clone(),
            reward=torch.ones_like(self.count, dtype=torch.float32),
            done=terminated,
            terminated=terminated.clone(),
            batch_size=self.batch_size,
        )

    def _set_seed(self, seed):
        return seed


class ShiftPlanner(Planner):
    """Predicts the current state plus ``shift[j]`` for subgoal ``j``: values computable by hand."""

    def __init__(self, shift, state_mean=None, state_std=None, history_length: int = 1):
        shift = torch.as_tensor(shift, dtype=torch.float32)
        dim = shift.shape[-1]
        super().__init__(
            torch.zeros(dim) if state_mean is None else state_mean,
            torch.ones(dim) if state_std is None else state_std,
            horizon=shift.shape[0],
            history_length=history_length,
        )
        self.register_buffer("shift", shift)

    def _predict(self, history, step):
        return history[:, -1:, :] + self.shift


STAY = [[0.0, 0.0, 0.0]]


def line_env(transform, batch_size=(), episode_length=100):
    return TransformedEnv(LineEnv(batch_size, episode_length), transform)


def step(env, td, action):
    """One env step from ``td`` with ``action``; returns (stepped td, td for the next step)."""
    td["action"] = torch.as_tensor(action, dtype=torch.float32).expand(*env.batch_size, 3)
    stepped = env.step(td)
    return stepped, step_mdp(stepped)


# ---- the checklist: single env, batched env, Compose, specs ----


def test_single_metaworld_env_passes_check_env_specs():
    planner = MeanPath(torch.randn(3, 12, 39), horizon=2, history_length=2)
    env = make_env("reach-v3").append_transform(SubgoalReward(planner))
    check_env_specs(env)
    assert env.reward_keys == ["reward"]
    rollout = env.rollout(3)
    assert rollout["next", "subgoal_history"].shape == (3, 2, 39)
    torch.testing.assert_close(rollout["next", "subgoal_history"][:, -1], rollout["next", "observation"])
    torch.testing.assert_close(
        rollout["next", "reward"], rollout["next", "env_reward"] + rollout["next", "subgoal_similarity"]
    )


def test_on_top_of_a_batched_metaworld_env_with_partial_reset():
    env = make_batched_env("reach-v3", num_envs=2).append_transform(
        SubgoalReward(MeanPath(torch.randn(3, 12, 39), history_length=3))
    )
    check_env_specs(env)
    rollout = env.rollout(3)
    assert rollout["next", "subgoal_similarity"].shape == (2, 3, 1)
    last = step_mdp(rollout[:, -1])
    kept = last["subgoal_history"][1].clone()
    last["_reset"] = torch.tensor([[True], [False]])
    reset = env.reset(last)
    torch.testing.assert_close(reset["subgoal_history"][0], reset["observation"][0].expand(3, 39))
    torch.testing.assert_close(reset["subgoal_history"][1], kept)


@pytest.mark.parametrize("batch_size", [(), (2,), (2, 4)])
def test_mock_env_specs_over_batch_shapes(batch_size):
    env = line_env(SubgoalReward(ShiftPlanner(STAY, history_length=2), mode="potential"), batch_size)
    check_env_specs(env)
    assert env.observation_spec["subgoal_history"].shape == (*batch_size, 2, 3)
    assert env.observation_spec["env_reward"].shape == (*batch_size, 1)
    assert "env_reward" not in env.full_reward_spec.keys()


def test_inside_compose_with_a_step_reading_planner():
    planner = MeanPath(torch.arange(12.0).reshape(1, 4, 3), time_window=0)
    env = line_env(Compose(StepCounter(), SubgoalReward(planner, distance="mse", normalize=False)))
    check_env_specs(env)
    td = env.reset()
    # at step 0 the window allows only demo time 0, whose successor is (3, 4, 5); s1 = (1, 0, 0).
    stepped, _ = step(env, td, [0.0, 0.0, 0.0])
    torch.testing.assert_close(stepped["next", "subgoal_similarity"], torch.tensor([-(4 + 16 + 25) / 3]))


# ---- exact values on hand-made states ----


@pytest.mark.parametrize(
    "kwargs, similarity",
    [
        ({"distance": "cosine"}, 1 / math.sqrt(2)),  # cos((1, 1, 0), (1, 0, 0))
        ({"distance": "mse"}, -1 / 3),  # -mean((0, 1, 0)^2)
        ({"distance": "mse", "mse_sign": "report"}, 1 / 3),
        ({"distance": "cosine", "dims": [1, 2]}, 0.0),  # cos((1, 0), (0, 0)): zero subgoal
        ({"distance": "cosine", "dims": slice(0, 1)}, 1.0),
        ({"distance": "mse", "dims": [1]}, -1.0),
    ],
)
def test_distances_against_exact_values(kwargs, similarity):
    env = line_env(SubgoalReward(ShiftPlanner(STAY), normalize=False, coef=2.0, **kwargs))
    stepped, _ = step(env, env.reset(), [0.0, 1.0, 0.0])  # s0 = (1, 0, 0) -> s1 = (1, 1, 0)
    torch.testing.assert_close(stepped["next", "subgoal_similarity"], torch.tensor([similarity]))
    torch.testing.assert_close(stepped["next", "env_reward"], torch.tensor([1.0]))
    torch.testing.assert_close(stepped["next", "reward"], torch.tensor([1.0 + 2.0 * similarity]))


def test_normalisation_uses_the_planners_demo_statistics():
    mean, std = torch.tensor([1.0, 0.0, 0.0]), torch.tensor([1.0, 2.0, 4.0])
    planner = ShiftPlanner([[0.0, 0.0, 1.0]], state_mean=mean, state_std=std)
    env = line_env(SubgoalReward(planner, distance="mse"))
    stepped, _ = step(env, env.reset(), [0.0, 1.0, 0.0])
    # s1 = (1, 1, 0) -> (0, 0.5, 0); subgoal (1, 0, 1) -> (0, 0, 0.25)
    torch.testing.assert_close(stepped["next", "subgoal_similarity"], torch.tensor([-(0.25 + 0.0625) / 3]))


def test_replace_mode_drops_the_env_reward():
    env = line_env(SubgoalReward(ShiftPlanner(STAY), distance="mse", mode="replace", coef=3.0, normalize=False))
    stepped, _ = step(env, env.reset(), [0.0, 1.0, 0.0])
    torch.testing.assert_close(stepped["next", "reward"], torch.tensor([-1.0]))
    torch.testing.assert_close(stepped["next", "env_reward"], torch.tensor([1.0]))


def test_potential_mode_uses_the_previous_similarity_and_zero_at_reset_and_termination():
    transform = SubgoalReward(
        ShiftPlanner(STAY), distance="mse", mode="potential", coef=2.0, gamma=0.5, normalize=False
    )
    env = line_env(transform, episode_length=2)
    stepped, td = step(env, env.reset(), [0.0, 1.0, 0.0])  # Φ1 = -1/3
    torch.testing.assert_close(stepped["next", "reward"], torch.tensor([1.0 + 2.0 * (0.5 * -1 / 3 - 0.0)]))
    stepped, _ = step(env, td, [0.0, 0.0, 3.0])  # Φ2 = -3, but s2 is terminal: potential 0
    assert stepped["next", "terminated"].item()
    torch.testing.assert_close(stepped["next", "subgoal_similarity"], torch.tensor([-3.0]))
    torch.testing.assert_close(stepped["next", "reward"], torch.tensor([1.0 + 2.0 * (0.0 + 1 / 3)]))


# a demo along the y axis: moves 1, then 2, then holds (path fractions 0, 1/3, 1, 1)
LINE_DEMO = torch.tensor([[[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 3.0, 0.0], [1.0, 3.0, 0.0]]])


def test_progress_potential_pays_for_the_fraction_of_the_demo_path_travelled():
    transform = SubgoalReward(Retrieval(LINE_DEMO, num_neighbours=1), distance="progress", mode="potential",
                              coef=3.0, gamma=1.0)
    env = line_env(transform)
    stepped, td = step(env, env.reset(), [0.0, 1.0, 0.0])  # s1 = (1, 1, 0): a third of the path
    torch.testing.assert_close(stepped["next", "subgoal_similarity"], torch.tensor([1 / 3]))
    torch.testing.assert_close(stepped["next", "reward"], torch.tensor([1.0 + 3.0 * (1 / 3 - 0.0)]))
    stepped, td = step(env, td, [0.0, 2.0, 0.0])  # s2 = (1, 3, 0): the end
    torch.testing.assert_close(stepped["next", "reward"], torch.tensor([1.0 + 3.0 * (1.0 - 1 / 3)]))
    stepped, _ = step(env, td, [0.0, 0.0, 0.0])  # holding at the end pays the env reward only (gamma 1)
    torch.testing.assert_close(stepped["next", "reward"], torch.tensor([1.0]))


# the hand (dim 0) moves first, then the object (dim 2): on the object's dim the hand's move earns nothing
HAND_THEN_OBJECT_DEMO = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 1.0]]])  # equal spreads


@pytest.mark.parametrize("dims, hand_moved, object_moved", [(None, 0.5, 1.0), ([2], 0.0, 1.0), ([0, 2], 0.5, 1.0)])
def test_progress_on_chosen_dims_is_searched_and_measured_on_those_dims(dims, hand_moved, object_moved):
    transform = SubgoalReward(Retrieval(HAND_THEN_OBJECT_DEMO, num_neighbours=1), distance="progress",
                              mode="potential", coef=1.0, gamma=1.0, dims=dims)
    states = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 1.0]])  # hand at its end, object unmoved; then both at the end
    progress = transform.potential(states, states[:, None], None)
    torch.testing.assert_close(progress, torch.tensor([[hand_moved], [object_moved]]))


def test_progress_on_dims_needs_a_planner_that_can_restrict_them():
    class ProgressOnly(MeanPath):
        def progress(self, history):
            return history.new_zeros(*history.shape[:-2], 1)

    SubgoalReward(ProgressOnly(LINE_DEMO), distance="progress")  # all dims: progress() is enough
    with pytest.raises(ValueError, match=r"needs a planner with progress\(\) and on_dims\(\)"):
        SubgoalReward(ProgressOnly(LINE_DEMO), distance="progress", dims=[1])


@pytest.mark.parametrize(
    "planner, message",
    [
        (MeanPath(LINE_DEMO), "distance 'progress' needs a planner with progress"),
        (Retrieval(LINE_DEMO, history_length=2, num_neighbours=1), "got Retrieval with history_length 2"),
    ],
)
def test_progress_needs_a_retrieval_planner_of_one_state(planner, message):
    with pytest.raises(ValueError, match=message):
        SubgoalReward(planner, distance="progress")


@pytest.mark.parametrize(
    "weights, similarity",
    [("uniform", -(1 / 3 + 4 / 3) / 2), ("discounted", -(2 / 3 * 1 / 3 + 1 / 3 * 4 / 3))],  # weights 2/3, 1/3
)
def test_several_subgoals_with_both_weightings(weights, similarity):
    planner = ShiftPlanner([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]])  # s1 - subgoals: (0, 1, 0), (0, -2, 0)
    transform = SubgoalReward(planner, distance="mse", weights=weights, subgoal_discount=0.5, normalize=False)
    env = line_env(transform)
    stepped, _ = step(env, env.reset(), [0.0, 1.0, 0.0])
    torch.testing.assert_close(stepped["next", "subgoal_similarity"], torch.tensor([similarity]))


def test_num_subgoals_uses_the_first_predictions():
    planner = ShiftPlanner([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    env = line_env(SubgoalReward(planner, distance="mse", num_subgoals=1, normalize=False))
    stepped, _ = step(env, env.reset(), [0.0, 1.0, 0.0])
    torch.testing.assert_close(stepped["next", "subgoal_similarity"], torch.tensor([-1 / 3]))


def test_subgoals_from_step_t_are_compared_with_the_next_state():
    env = line_env(SubgoalReward(ShiftPlanner(STAY, history_length=2), distance="mse", normalize=False))
    td = env.reset()
    torch.testing.assert_close(td["subgoal_history"], START.expand(2, 3))
    torch.testing.assert_close(td["subgoal_similarity"], torch.zeros(1))
    _, td = step(env, td, [0.0, 1.0, 0.0])
    stepped, td = step(env, td, [0.0, 0.0, 2.0])  # "stay" at s1 = (1, 1, 0) vs s2 = (1, 1, 2)
    torch.testing.assert_close(stepped["next", "subgoal_similarity"], torch.tensor([-4 / 3]))
    torch.testing.assert_close(td["subgoal_history"], torch.tensor([[1.0, 1.0, 0.0], [1.0, 1.0, 2.0]]))


# ---- resets in a batch ----


def test_partial_reset_refills_only_the_reset_env():
    env = line_env(SubgoalReward(ShiftPlanner(STAY, history_length=2), mode="potential"), batch_size=(2,))
    td = env.reset()
    td["action"] = torch.tensor([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    td = step_mdp(env.step(td))
    kept_history, kept_similarity = td["subgoal_history"][1].clone(), td["subgoal_similarity"][1].clone()
    td["_reset"] = torch.tensor([[True], [False]])
    td = env.reset(td)
    torch.testing.assert_close(td["subgoal_history"][0], START.expand(2, 3))
    torch.testing.assert_close(td["subgoal_similarity"][0], torch.zeros(1))
    torch.testing.assert_close(td["subgoal_history"][1], kept_history)
    torch.testing.assert_close(td["subgoal_similarity"][1], kept_similarity)
    torch.testing.assert_close(kept_history, torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 1.0]]))


def _line_env_with_mse_reward(batch_size=()):
    """A worker's env: LineEnv under its own SubgoalReward (the current state as subgoal, plain MSE)."""
    return line_env(SubgoalReward(ShiftPlanner(STAY), distance="mse", normalize=False), batch_size)


@pytest.mark.parametrize("batched", [SerialEnv, ParallelEnv])
def test_inside_serial_and_parallel_env_workers(batched):
    """Each worker steps its own copy: a fixed planner gives the same rewards there as on top."""
    env = batched(2, functools.partial(_line_env_with_mse_reward))
    on_top = _line_env_with_mse_reward(batch_size=(2,))
    try:
        check_env_specs(env)
        for target in (env, on_top):
            td = target.reset()
            td["action"] = torch.full((2, 3), 0.5)
            out = target.step(td)
            # s' - s = a = 0.5 on 3 dims: MSE to the subgoal s is 0.25, added to the env's reward of 1
            torch.testing.assert_close(out["next", "subgoal_similarity"], torch.full((2, 1), -0.25))
            torch.testing.assert_close(out["next", "reward"], torch.full((2, 1), 0.75))
    finally:
        env.close()


# ---- offline: forward on trajectories ----


def test_forward_relabels_a_hand_built_trajectory():
    observation = torch.tensor([[[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [5.0, 5.0, 5.0]]])
    next_observation = torch.tensor([[[1.0, 1.0, 0.0], [1.0, 1.0, 2.0], [5.0, 5.0, 8.0]]])
    trajectory = TensorDict(
        {
            "observation": observation,
            "next": {
                "observation": next_observation,
                "reward": torch.full((1, 3, 1), 7.0),
                "done": torch.tensor([[[False], [True], [False]]]),  # a new episode starts at t=2
            },
        },
        batch_size=[1, 3],
    )
    transform = SubgoalReward(ShiftPlanner(STAY), distance="mse", mode="potential", gamma=1.0, normalize=False)
    out = transform(trajectory)
    similarity = torch.tensor([-1 / 3, -4 / 3, -3.0]).reshape(1, 3, 1)
    torch.testing.assert_close(out["next", "subgoal_similarity"], similarity)
    # Φ of the previous step, 0 at each episode's first step (t=0 and t=2)
    previous = torch.tensor([0.0, -1 / 3, 0.0]).reshape(1, 3, 1)
    torch.testing.assert_close(out["next", "reward"], 7.0 + similarity - previous)
    torch.testing.assert_close(out["next", "env_reward"], torch.full((1, 3, 1), 7.0))
    # relabelling again starts from env_reward, not from the already shaped reward
    torch.testing.assert_close(transform(out.clone())["next", "reward"], out["next", "reward"])


def test_with_no_env_inside_compose_and_nn_sequential():
    """Called on a hand-built trajectory with no parent env, alone, in Compose, and before a critic in nn.Sequential."""
    trajectory = TensorDict({"observation": torch.tensor([[[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]]]),
                             "next": {"observation": torch.tensor([[[1.0, 1.0, 0.0], [1.0, 1.0, 2.0]]]),
                                      "reward": torch.ones(1, 2, 1), "done": torch.zeros(1, 2, 1, dtype=torch.bool)}},
                            batch_size=[1, 2])
    critic = TensorDictModule(lambda obs: obs.sum(-1, keepdim=True), in_keys=["observation"], out_keys=["state_value"])

    def make():
        return SubgoalReward(ShiftPlanner(STAY), distance="mse", normalize=False)

    for module in (make(), Compose(make()), nn.Sequential(make(), critic)):
        out = module(trajectory.clone())
        torch.testing.assert_close(out["next", "reward"], 1.0 + torch.tensor([-1 / 3, -4 / 3]).reshape(1, 2, 1))
    torch.testing.assert_close(out["state_value"], torch.tensor([[[1.0], [2.0]]]))


@pytest.mark.parametrize("kind", ["subgoals", "progress"])
def test_forward_matches_the_online_rewards_across_episode_ends(kind):
    torch.manual_seed(0)
    if kind == "subgoals":
        transform = SubgoalReward(MeanPath(torch.randn(4, 6, 3), horizon=2, history_length=3), mode="potential",
                                  weights="discounted")
    else:
        transform = SubgoalReward(Retrieval(torch.randn(3, 8, 3).cumsum(1), num_neighbours=2), distance="progress",
                                  mode="potential", coef=5.0, gamma=0.9)
    env = line_env(transform, batch_size=(2,), episode_length=3)
    torch.manual_seed(0)
    rollout = env.rollout(8, break_when_any_done=False)
    assert rollout["next", "done"].any() and rollout["next", "subgoal_similarity"].std() > 0
    offline = rollout.exclude("subgoal_history", "subgoal_similarity", "env_reward")
    offline["next"] = offline["next"].exclude("subgoal_history", "subgoal_similarity", "env_reward")
    offline["next", "reward"] = rollout["next", "env_reward"]
    transform(offline)
    torch.testing.assert_close(offline["next", "subgoal_similarity"], rollout["next", "subgoal_similarity"])
    torch.testing.assert_close(offline["next", "reward"], rollout["next", "reward"])


def test_in_a_replay_buffer_slices_are_relabelled_like_online():
    env = line_env(SubgoalReward(ShiftPlanner(STAY)), batch_size=(2,))
    torch.manual_seed(0)
    rollout = env.rollout(6)
    rollout["episode"] = torch.tensor([[0], [1]]).expand(2, 6)
    online = rollout["next", "reward"].clone()
    rollout["next", "reward"] = torch.zeros_like(online)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(12),
        sampler=SliceSampler(slice_len=3, traj_key="episode"),
        batch_size=6,
        transform=SubgoalReward(ShiftPlanner(STAY)),
    )
    buffer.extend(rollout.reshape(-1))
    sample = buffer.sample()
    # each sampled step finds its online reward again (looked up by its observation)
    match = (sample["observation"][:, None] == rollout["observation"].reshape(1, 12, 3)).all(-1)
    assert (match.sum(-1) == 1).all()
    torch.testing.assert_close(sample["next", "reward"], online.reshape(12, 1)[match.float().argmax(-1)])


def test_stepping_without_a_reset_history_names_the_missing_key():
    env = line_env(SubgoalReward(ShiftPlanner(STAY)))
    with pytest.raises(KeyError, match="'subgoal_history' is missing from the step's input"):
        env.step(env.reset().exclude("subgoal_history").set("action", torch.zeros(3)))


def test_forward_needs_a_time_dimension():
    with pytest.raises(ValueError, match="needs a time dimension"):
        SubgoalReward(ShiftPlanner(STAY))(TensorDict({"observation": torch.zeros(3)}, batch_size=[]))


# ---- errors at construction ----


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"distance": "l1"}, "distance must be one of cosine, mse, progress, got 'l1'"),
        ({"mode": "multiply"}, "mode must be one of add, replace, potential, got 'multiply'"),
        ({"weights": "linear"}, "weights must be one of uniform, discounted, got 'linear'"),
        ({"mse_sign": "positive"}, "mse_sign must be one of negative, report, got 'positive'"),
        ({"num_subgoals": 3}, r"num_subgoals must be an int in \[1, planner.horizon=2\], got 3"),
        ({"num_subgoals": 0}, r"num_subgoals must be an int in \[1, planner.horizon=2\], got 0"),
        ({"gamma": 1.5}, r"gamma must be in \(0, 1\], got 1.5"),
        ({"subgoal_discount": 0.0}, r"subgoal_discount must be in \(0, 1\], got 0.0"),
        ({"coef": float("nan")}, "coef must be a finite number, got nan"),
        ({"dims": [0, 3]}, "dims must select at least one of the 3 state dimensions"),
        ({"dims": slice(5, 9)}, "dims must select at least one of the 3 state dimensions"),
    ],
)
def test_bad_arguments_fail_at_construction(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SubgoalReward(ShiftPlanner([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), **kwargs)


def test_planner_type_and_state_dim_are_checked_when_the_env_is_built():
    with pytest.raises(ValueError, match="planner must be a pipeline.planners.Planner, got Linear"):
        SubgoalReward(torch.nn.Linear(3, 3))
    with pytest.raises(ValueError, match="planner.state_dim=5 differs from the env's 'observation' dimension 3"):
        line_env(SubgoalReward(ShiftPlanner([[0.0] * 5])))
    with pytest.raises(ValueError, match="planner.state_dim=5 differs"):
        line_env(Compose(StepCounter(), SubgoalReward(ShiftPlanner([[0.0] * 5]))))
    with pytest.raises(ValueError, match="'step_count' is not in the env's observation spec; add StepCounter"):
        line_env(SubgoalReward(MeanPath(torch.zeros(1, 4, 3), time_window=1)))
