"""Planners on tiny hand-made demonstrations: exact outputs, alignment, saving, fitting, errors."""
import json

import pytest
import torch
from tensordict import TensorDict

from pipeline.io import load_safetensors, save_safetensors
from pipeline.planners import MeanPath, Retrieval, SequenceModel, demo_statistics, episode_states
from pipeline.planners.sequence_model import SEQUENCE_MODEL_SCHEMA


def lines(*slopes: float, length: int = 5) -> torch.Tensor:
    """``[N, length, 1]`` demos ``0, s, 2s, ...``, one per slope."""
    return torch.arange(float(length)).reshape(1, length, 1) * torch.tensor(slopes).reshape(-1, 1, 1)


def history(*states: float) -> torch.Tensor:
    """``[1, H, 1]`` history of 1-d states."""
    return torch.tensor(states).reshape(1, -1, 1)


# ---- statistics and episodes ----


def test_demo_statistics_exact_and_constant_dimension_unscaled():
    demos = torch.tensor([[[0.0, 5.0], [2.0, 5.0]], [[4.0, 5.0], [6.0, 5.0]]])
    mean, std = demo_statistics(demos)
    torch.testing.assert_close(mean, torch.tensor([3.0, 5.0]))
    torch.testing.assert_close(std, torch.tensor([5.0**0.5, 1.0]))
    planner = MeanPath(demos)
    torch.testing.assert_close(planner.state_mean, mean)
    torch.testing.assert_close(planner.state_std, std)


def test_episode_states_reads_only_observations():
    observation = torch.arange(12.0).reshape(2, 3, 2)
    episodes = TensorDict(
        {
            "observation": observation,
            "action": torch.full((2, 3, 4), float("nan")),
            "next": {"observation": observation + 100, "reward": torch.full((2, 3, 1), float("nan"))},
        },
        batch_size=[2, 3],
    )
    states = episode_states(episodes)
    assert states.shape == (2, 4, 2)
    torch.testing.assert_close(states[:, :3], observation)
    torch.testing.assert_close(states[:, 3], observation[:, 2] + 100)
    planner = Retrieval.from_episodes(episodes, num_neighbours=1)
    torch.testing.assert_close(planner.demos, states)


def test_episode_states_rejects_flat_batch():
    with pytest.raises(ValueError, match=r"batch shape \[E, T\], got \(3,\)"):
        episode_states(TensorDict({"observation": torch.zeros(3, 2)}, batch_size=[3]))


# ---- MeanPath ----


def test_mean_path_averages_each_demos_successors_clamped_at_the_end():
    planner = MeanPath(lines(1.0, 2.0), horizon=2)
    # demo 0 (0..4) is nearest at 4, its last state; demo 1 (0, 2, .., 8) at 4, then 6, 8.
    torch.testing.assert_close(planner(history(3.9)), torch.tensor([[[5.0], [6.0]]]))
    assert (planner.state_dim, planner.horizon, planner.history_length) == (1, 2, 1)


def test_mean_path_keeps_batch_shape():
    planner = MeanPath(lines(1.0), horizon=1)
    histories = torch.tensor([[0.0, 1.0, 2.0], [0.1, 1.1, 3.2]]).reshape(2, 3, 1, 1)
    torch.testing.assert_close(planner(histories), torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 4.0]]).reshape(2, 3, 1, 1))


def test_mean_path_aligns_by_state_when_the_agent_is_off_the_demo_timing():
    planner = MeanPath(lines(1.0, length=10))
    # the agent is at state 5 at its step 2: a time-indexed average would say demo[3] = 3.
    torch.testing.assert_close(planner(history(5.0)), torch.tensor([[[6.0]]]))
    windowed = MeanPath(lines(1.0, length=10), time_window=1)
    assert windowed.uses_step and not planner.uses_step
    # within one step of step 2, state 3 is nearest to 5, and 4 follows it.
    torch.testing.assert_close(windowed(history(5.0), step=torch.tensor([2])), torch.tensor([[[4.0]]]))
    # a step past the demo's end is clamped to its last time (9, searched from 8 to 9).
    torch.testing.assert_close(windowed(history(0.0), step=torch.tensor([[50]])), torch.tensor([[[9.0]]]))


def test_mean_path_history_window_tells_going_out_from_coming_back():
    there_and_back = torch.tensor([0.0, 1.0, 2.0, 3.0, 2.0, 1.0, 0.0]).reshape(1, 7, 1)
    # state 1 is seen at t=1 (then 2) and t=5 (then 0); one state cannot tell them apart.
    torch.testing.assert_close(MeanPath(there_and_back)(history(1.0)), torch.tensor([[[2.0]]]))
    planner = MeanPath(there_and_back, history_length=2)
    torch.testing.assert_close(planner(history(2.0, 1.0)), torch.tensor([[[0.0]]]))
    torch.testing.assert_close(planner(history(0.0, 1.0)), torch.tensor([[[2.0]]]))
    # a history padded with the first state, as after a reset, matches the demo's start.
    torch.testing.assert_close(planner(history(0.0, 0.0)), torch.tensor([[[1.0]]]))


def test_mean_path_matches_in_normalised_space():
    demos = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 10.0], [0.0, 20.0]]])
    # in raw units (0, 10) is nearest to (1.3, 6); per-dimension std (0.8, 8) makes it (1, 0).
    torch.testing.assert_close(MeanPath(demos)(torch.tensor([[[1.3, 6.0]]])), torch.tensor([[[2.0, 0.0]]]))


# ---- Retrieval ----


def test_retrieval_averages_successors_of_nearest_moments_over_all_demos():
    demos = torch.tensor([[[0.0], [1.0], [2.0]], [[10.0], [11.0], [12.0]]])
    torch.testing.assert_close(Retrieval(demos, num_neighbours=2)(history(0.9)), torch.tensor([[[1.5]]]))
    torch.testing.assert_close(Retrieval(demos, num_neighbours=1)(history(0.9)), torch.tensor([[[2.0]]]))
    # both neighbours from demo 1: 10 (then 11) and 11 (then 12); demo 0 does not pull the mean.
    torch.testing.assert_close(Retrieval(demos, num_neighbours=2)(history(10.4)), torch.tensor([[[11.5]]]))
    torch.testing.assert_close(
        Retrieval(demos, horizon=2, num_neighbours=1)(history(11.9)), torch.tensor([[[12.0], [12.0]]])
    )


# ---- SequenceModel ----


def fitted_line_model(seed: int = 0) -> tuple[SequenceModel, list[float]]:
    model = SequenceModel(1, horizon=2, history_length=2, hidden_sizes=(16,), seed=seed)
    return model, model.fit(torch.linspace(0, 1, 11).reshape(1, 11, 1), epochs=300, lr=1e-2, seed=seed)


def test_sequence_model_fit_reduces_loss_and_learns_the_line():
    model, losses = fitted_line_model()
    assert len(losses) == 300 and losses[-1] < 0.01 * losses[0]
    prediction = model(history(0.4, 0.5))
    torch.testing.assert_close(prediction, torch.tensor([[[0.6], [0.7]]]), atol=0.03, rtol=0)
    assert prediction.shape == (1, 2, 1)


def test_sequence_model_fit_is_seeded():
    assert fitted_line_model(seed=3)[1] == fitted_line_model(seed=3)[1]
    assert fitted_line_model(seed=3)[1] != fitted_line_model(seed=4)[1]


def test_sequence_model_fits_several_tasks_and_keeps_statistics_when_fine_tuned():
    model = SequenceModel(1, horizon=1, history_length=1, hidden_sizes=(8,))
    model.fit([lines(1.0, length=4), lines(2.0, 3.0, length=6)], epochs=2)
    # statistics of all 4 + 12 states: mean of 0..3 and of both 0..10 / 0..15 lines
    states = torch.cat([lines(1.0, length=4).flatten(), lines(2.0, 3.0, length=6).flatten()])
    torch.testing.assert_close(model.state_mean, states.mean().reshape(1))
    model.fit(lines(100.0, length=4), epochs=1)
    torch.testing.assert_close(model.state_mean, states.mean().reshape(1))


def test_sequence_model_before_fit_refuses_to_predict():
    with pytest.raises(RuntimeError, match="not fitted"):
        SequenceModel(1, history_length=1)(history(0.0))


def test_sequence_model_save_load_round_trip(tmp_path):
    model, _ = fitted_line_model()
    path = tmp_path / "planner.safetensors"
    model.save(path)
    _, metadata = load_safetensors(path, SEQUENCE_MODEL_SCHEMA)
    assert json.loads(metadata["hyperparameters"]) == {
        "state_dim": 1,
        "horizon": 2,
        "history_length": 2,
        "hidden_sizes": [16],
    }
    loaded = SequenceModel.load(path)
    histories = torch.rand(4, 2, 1)
    torch.testing.assert_close(loaded(histories), model(histories), rtol=0, atol=0)
    torch.testing.assert_close(loaded.state_std, model.state_std, rtol=0, atol=0)


def test_sequence_model_corrupt_files_give_one_line_errors(tmp_path):
    model, _ = fitted_line_model()
    path = tmp_path / "planner.safetensors"
    model.save(path)
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(ValueError, match=r"cannot load a SequenceModel from .*planner\.safetensors") as error:
        SequenceModel.load(path)
    assert "\n" not in str(error.value)
    wrong = {"state_dim": 1, "horizon": 2, "history_length": 2, "hidden_sizes": [32]}
    save_safetensors(path, model.state_dict(), {"schema": SEQUENCE_MODEL_SCHEMA, "hyperparameters": json.dumps(wrong)})
    with pytest.raises(ValueError, match="size mismatch") as error:
        SequenceModel.load(path)
    assert "\n" not in str(error.value)
    save_safetensors(path, model.state_dict(), {"schema": SEQUENCE_MODEL_SCHEMA, "hyperparameters": "{not json"})
    with pytest.raises(ValueError, match="cannot load a SequenceModel"):
        SequenceModel.load(path)
    save_safetensors(path, model.state_dict(), {"schema": "rewardpipe.queries.v1"})
    with pytest.raises(ValueError, match="has schema 'rewardpipe.queries.v1'"):
        SequenceModel.load(path)
    with pytest.raises(ValueError, match=r"path must end in \.safetensors, got '.*planner\.pt'"):
        model.save(tmp_path / "planner.pt")


# ---- errors ----


@pytest.mark.parametrize("cls", [MeanPath, Retrieval])
def test_demo_planners_reject_bad_demos(cls):
    with pytest.raises(ValueError, match=r"demos are empty \(shape \(0, 5, 2\)\)"):
        cls(torch.zeros(0, 5, 2))
    with pytest.raises(ValueError, match=r"\[N, T, D\] tensor of states, got shape \(5, 2\)"):
        cls(torch.zeros(5, 2))
    with pytest.raises(ValueError, match="finite"):
        cls(torch.full((1, 5, 2), float("nan")))
    with pytest.raises(ValueError, match=r"horizon k=5 must be smaller than the demos' length T=5"):
        cls(torch.zeros(1, 5, 2), horizon=5)
    with pytest.raises(ValueError, match="horizon must be a positive int, got 0"):
        cls(torch.zeros(1, 5, 2), horizon=0)


@pytest.mark.parametrize(
    "planner", [MeanPath(lines(1.0)), Retrieval(lines(1.0), num_neighbours=1), fitted_line_model()[0]]
)
def test_planners_reject_histories_of_the_wrong_shape(planner):
    h = planner.history_length
    with pytest.raises(ValueError, match=rf"history must have shape \[\*B, H={h}, D=1\], got \(1, {h}, 3\)"):
        planner(torch.zeros(1, h, 3))
    with pytest.raises(ValueError, match=r"got \(1, 7, 1\)"):
        planner(torch.zeros(1, 7, 1))


def test_planner_argument_errors():
    with pytest.raises(ValueError, match="num_neighbours=11 exceeds the 10 demo states"):
        Retrieval(lines(1.0, 2.0), num_neighbours=11)
    with pytest.raises(ValueError, match="time_window must be a non-negative int or None, got -1"):
        MeanPath(lines(1.0), time_window=-1)
    with pytest.raises(ValueError, match="needs step=, got None"):
        MeanPath(lines(1.0), time_window=2)(history(0.0))
    with pytest.raises(ValueError, match=r"step must have shape \[\*B\] or \[\*B, 1\] with B=\(1,\), got \(2,\)"):
        MeanPath(lines(1.0), time_window=2)(history(0.0), step=torch.tensor([1, 2]))
    with pytest.raises(ValueError, match="demos have state dimension 2, the model expects 1"):
        SequenceModel(1).fit(torch.zeros(1, 5, 2))
    with pytest.raises(ValueError, match=r"horizon k=3 must be smaller than the demos' length T=3"):
        SequenceModel(1, horizon=3).fit(lines(1.0, length=3))
    with pytest.raises(ValueError, match="demos are empty"):
        SequenceModel(1).fit([])
    with pytest.raises(ValueError, match="lr must be > 0, got 0"):
        SequenceModel(1).fit(lines(1.0), lr=0)
