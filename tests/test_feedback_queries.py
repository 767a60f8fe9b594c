"""scripts/feedback_queries.py (final success per method and query budget, Welch's p, fewest queries to a target)
and scripts/feedback_reward_accuracy.py (a finished run's reward model against the env's returns)."""
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from pipeline.cli import check_command_line
from pipeline.plot import Run
from pipeline.rl.sac import make_sac_trainer, train_sac
from pipeline.runs import finished_run
from tests.scripts import load_script


@pytest.fixture(scope="module")
def script():
    return load_script("feedback_queries")


def _run(method: str, budget: int, seed: int, late_success: float) -> Run:
    """A 100-frame run whose success is 0 until frame 89 and ``late_success`` from frame 90 (the last 10%)."""
    frames = np.arange(0, 101, 10, dtype=float)
    success = np.where(frames >= 90, late_success, 0.0)
    return Run(Path(f"/runs/{method}-q{budget}-seed{seed}"), (method, str(budget)), seed,
               {"train/episode_success": (frames, success), "eval/success_rate": (frames, success / 2),
                "train/episode_return": (frames, 1000 * success)})


def test_a_run_is_as_far_as_its_latest_logged_metric(script):
    run = _run("pebble", 25, 1, 1.0)
    frames, success = run.curves["train/episode_success"]
    run.curves["train/episode_success"] = (frames[:-1] - 4, success[:-1])  # episodes ended at 86, the run at 100
    assert script.logged_frames(run) == 100


def test_rows_average_the_last_window_per_method_and_budget(script):
    runs = [_run("sac-pebble", 10, s, v) for s, v in ((1, 0.0), (2, 0.2))]
    runs += [_run("sac-few-shot", 10, s, v) for s, v in ((1, 0.9), (2, 1.0))]
    runs += [_run("sac-few-shot", 25, s, 1.0) for s in (1, 2)]
    rows = {(row["method"], row["queries"]): row for row in script.summarise(runs, last=0.1, baseline="sac-pebble")}
    assert set(rows) == {("sac-pebble", 10), ("sac-few-shot", 10), ("sac-few-shot", 25)}
    few = rows["sac-few-shot", 10]
    assert few["seeds"] == 2 and few["train success mean"] == pytest.approx(0.95) and few["train success std"] == pytest.approx(0.05)
    assert few["eval success mean"] == pytest.approx(0.475) and few["env return mean"] == pytest.approx(950.0)
    assert few["train success p vs sac-pebble"] < 0.05  # 0.95 +- 0.05 against 0.1 +- 0.1
    assert rows["sac-pebble", 10]["train success p vs sac-pebble"] is None
    assert rows["sac-few-shot", 25]["train success p vs sac-pebble"] is None  # no PEBBLE runs at 25


def test_a_run_extended_past_at_frames_is_scored_as_it_stood_there(script):
    extended = _run("sac-pebble", 10, 1, 1.0)  # success 1.0 over 90-100
    frames, success = extended.curves["train/episode_success"]
    longer = np.arange(110, 201, 10, dtype=float)
    extended.curves["train/episode_success"] = (np.concatenate([frames, longer]), np.concatenate([success, 0.0 * longer]))
    (row,) = script.summarise([extended], last=0.1, baseline="sac-pebble", at_frames=100)
    assert row["train success mean"] == pytest.approx(1.0)  # frames 90-100, not the extension's 180-200
    (row,) = script.summarise([extended], last=0.1, baseline="sac-pebble")
    assert row["train success mean"] == pytest.approx(0.0)


def test_queries_to_target_is_the_smallest_budget_whose_mean_reaches_it(script):
    rows = [{"method": "a", "queries": q, "train success mean": m, "eval success mean": e}
            for q, m, e in ((10, 0.5, 0.1), (25, 0.85, 0.2), (100, 0.9, 0.3))]
    (entry,) = script.queries_to_target(rows, target=0.8)
    assert entry == {"method": "a", "budgets run": "10 25 100", "train success >= 0.8": 25, "eval success >= 0.8": None}


def test_queries_saved_against_the_baseline_are_a_ratio_or_a_lower_bound(script):
    rows = [{"method": method, "queries": q, "train success mean": m, "eval success mean": e}
            for method, q, m, e in (("pebble", 25, 0.0, 0.0), ("pebble", 100, 0.9, 0.0), ("pebble", 400, 0.9, 0.2),
                                    ("few-shot", 10, 0.5, 0.5), ("few-shot", 25, 0.9, 0.85))]
    entries = {entry["method"]: entry for entry in script.queries_to_target(rows, target=0.8, baseline="pebble")}
    few = entries["few-shot"]
    assert few["train success: pebble's queries / these"] == 4.0  # 100 against 25
    assert few["eval success: pebble's queries / these"] == "> 16"  # pebble never reaches it by 400
    assert entries["pebble"]["train success: pebble's queries / these"] is None
    assert "train success: pebble's queries / these" not in script.queries_to_target(rows, 0.8, baseline="sac")[0]


def test_reward_accuracy_of_a_finished_run_is_read_from_its_checkpoint_and_repeatable(tmp_path):
    run_dir = tmp_path / "run"
    (cfg,) = check_command_line("train", [
        "+experiment=sac_pebble", "env.task=reach-v3", "env.num_envs=2", "env.max_episode_steps=100",
        "collector.frames_per_batch=100", "collector.init_random_frames=100", "collector.total_frames=200",
        "optim.utd_ratio=0.1", "buffer.batch_size=32", "buffer.capacity=1000", "model.hidden_sizes=[16,16]",
        "eval.every_frames=0", "checkpoint.every_frames=100", "progress=false", "reward.preference.hidden_dim=8",
        "feedback.every_frames=100", "feedback.queries_per_session=4", "feedback.budget=12", "feedback.num_candidates=20",
        "feedback.epochs=2", f"run_dir={run_dir}"])
    trained = train_sac(cfg)
    model = trained.checkpoint.components["trainer_module.feedback"].model
    script = load_script("feedback_reward_accuracy")
    row = script.score_run(run_dir, pairs=30, seed=0)
    assert (row["method"], row["queries"], row["seed"], row["frames"]) == ("sac-pebble", 8, cfg.seed, 200)
    assert 0.0 <= row["true_return_accuracy"] <= 1.0 and -1.0 <= row["step_correlation"] <= 1.0
    assert row["learned_reward_std"] > 0 and row["env_reward_std"] > 0
    assert script.score_run(run_dir, pairs=30, seed=0) == row  # the same pairs, the same model: the same score
    resumed = make_sac_trainer(cfg)  # what score_run rebuilds: the model the run ended with
    for key, value in model.state_dict().items():
        assert torch.equal(resumed.checkpoint.components["trainer_module.feedback"].model.state_dict()[key], value)
    resumed.collector.shutdown()


def test_agent_episodes_are_the_newest_complete_ones_with_both_returns():
    script = load_script("feedback_reward_accuracy")
    episode = torch.tensor([5, 5, 5, 9, 9, 9, 12, 12]).unsqueeze(-1)  # 12 is still running
    stored = TensorDict(episode=episode, next=TensorDict(reward=torch.arange(8.0).unsqueeze(-1),
                                                         env_reward=torch.ones(8, 1), batch_size=[8]), batch_size=[8])
    newest = script.agent_episodes(stored, episode_steps=3, count=1, end_steps=2)
    assert newest["learned"].tolist() == [3 + 4 + 5] and newest["env"].tolist() == [3]
    assert newest["learned_end"].tolist() == [(4 + 5) / 2] and newest["env_end"].tolist() == [1]
    both = script.agent_episodes(stored, episode_steps=3, count=5, end_steps=2)
    assert both["learned"].tolist() == [0 + 1 + 2, 3 + 4 + 5] and both["learned_end"].tolist() == [1.5, 4.5]


class FirstFeatureReward:
    """A stand-in PreferenceReward whose reward is the observation's first entry."""

    def learned_reward(self, observation, action):
        return observation[..., :1]


def test_expert_comparison_ranks_the_sets_expert_episodes_against_the_agents(tmp_path):
    from pipeline.data import build_preference_set
    from pipeline.data.preference_sets import PreferenceSetRecipe, load_task_episodes

    root = tmp_path / "set"
    build_preference_set(root, PreferenceSetRecipe(train_tasks=("push-v3",), valid_tasks=("reach-v3",), num_goals=1,
                                                   policy_mix={"expert": 2, "random": 1}, num_envs=3,
                                                   max_episode_steps=20), progress=False)
    episodes = load_task_episodes(root, "valid", "reach-v3")
    expert = episodes[episodes["policy"][:, 0, 0] == 0]
    expert_learned = expert["observation"][..., 0].double().sum(-1)  # [2]
    threshold = expert_learned.mean().item() / 20  # an agent episode paying the mean, per step: one expert above
    steps = torch.full((20, 1), threshold)
    stored = TensorDict(episode=torch.zeros(20, 1, dtype=torch.long),
                        next=TensorDict(reward=steps, env_reward=torch.zeros(20, 1), batch_size=[20]), batch_size=[20])
    result = load_script("feedback_reward_accuracy").expert_comparison(FirstFeatureReward(), stored, "reach-v3", root, 20,
                                                                     end_steps=5)
    assert result["expert_preferred"] == pytest.approx((expert_learned > 20 * threshold).double().mean().item())
    assert result["expert_learned_return"] == pytest.approx(expert_learned.mean().item())
    assert result["agent_learned_return"] == pytest.approx(20 * threshold) and result["agent_env_return"] == 0.0
    assert result["expert_env_return"] == pytest.approx(expert["next", "reward"].double().sum().item() / 2)
    assert result["agent_learned_end"] == pytest.approx(threshold) and result["agent_env_end"] == 0.0
    assert result["expert_learned_end"] == pytest.approx(expert["observation"][:, -5:, 0].double().mean().item())
    assert result["expert_learned_start"] == pytest.approx(expert["observation"][:, :5, 0].double().mean().item())
    assert result["expert_env_end"] == pytest.approx(expert["next", "reward"][:, -5:].double().mean().item())


def test_only_finished_runs_are_scored(tmp_path):
    run = tmp_path / "run"
    assert not finished_run(run)
    (run / "checkpoints" / "checkpoint-000000000100").mkdir(parents=True)
    (run / "config.yaml").write_text("collector:\n  total_frames: 200\n")
    assert not finished_run(run)  # still running: rebuilding its Trainer would drop its rows after frame 100
    (run / "checkpoints" / "checkpoint-000000000200").mkdir()
    assert finished_run(run)
    (run / "config.yaml").write_text("name: plain-sac\ntotal_frames: 200\n")  # benchmarks/plain_sac.py's folder
    assert not finished_run(run)
