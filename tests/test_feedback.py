"""Online feedback (pipeline.rl.feedback): episode ids, segments, schedule, budget, relabelling, updates, resume."""
from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage

from pipeline.cli import check_command_line
from pipeline.meta.algorithms import adapt
from pipeline.preferences import make_teacher
from pipeline.rewards import RewardEnsemble
from pipeline.rl.feedback import EpisodeIndex, FeedbackHook, segment_starts_in, true_return_accuracy
from pipeline.rl.state_entropy import StateEntropyReward
from pipeline.rl.sac import SafeReplayBuffer, make_sac_trainer, train_sac
from tests.scripts import BENCHMARKS, load_script
from transforms import PreferenceReward

NUM_ENVS, STEPS, EPISODE = 2, 30, 40  # batches of 30 steps per env, episodes of 40 steps: episodes span batches


class StubTrainer:
    """What the hooks use of a Trainer: the frame count and registration."""

    def __init__(self):
        self.collected_frames, self.ops = 0, {}

    def register_op(self, dest, op):
        self.ops.setdefault(dest, []).append(op)

    def register_module(self, name, module):
        pass


def batch_at(index: int) -> TensorDict:
    """Batch ``index`` of a fake collector: env e at global step t has env reward 1000 e + t, observation[1] = t."""
    time = index * STEPS + torch.arange(STEPS)
    env = torch.arange(NUM_ENVS).view(NUM_ENVS, 1)
    observation = torch.randn(NUM_ENVS, STEPS, 39, generator=torch.Generator().manual_seed(index))
    observation[..., 0], observation[..., 1] = env.float(), time.float()
    env_reward = (1000 * env + time).float().unsqueeze(-1)
    return TensorDict(
        observation=observation,
        action=torch.rand(NUM_ENVS, STEPS, 4, generator=torch.Generator().manual_seed(-index - 1)) * 2 - 1,
        step_count=(time % EPISODE).expand(NUM_ENVS, STEPS).unsqueeze(-1),
        next=TensorDict(reward=env_reward.clone(), env_reward=env_reward, batch_size=[NUM_ENVS, STEPS]),
        batch_size=[NUM_ENVS, STEPS],
    )


class Recorder:
    """An oracle teacher that keeps the reward pairs it was shown."""

    def __init__(self):
        self.teacher, self.shown = make_teacher("oracle"), []

    def label(self, rewards_pair, generator=None):
        self.shown.append(rewards_pair.clone())
        return self.teacher.label(rewards_pair, generator=generator)


def make_setup(update="train", labeler=None, **overrides):
    trainer, buffer = StubTrainer(), SafeReplayBuffer(storage=LazyMemmapStorage(1000), batch_size=8)
    model = RewardEnsemble(hidden_dim=8, num_members=3, seed=0)
    reward = PreferenceReward(model, scale=2.0, loc=0.5)
    settings = dict(update=update, every_frames=60, start_frame=60, queries_per_session=10, budget=25,
                    method="disagreement", segment_length=5, num_candidates=30, recent_frames=500,
                    adapt_steps=3, adapt_lr=0.05, epochs=2, batch_size=8, seed=0)
    hook = FeedbackHook(buffer, reward, labeler or Recorder(), **{**settings, **overrides})
    index = EpisodeIndex(NUM_ENVS)
    index.register(trainer)
    hook.register(trainer)
    return trainer, buffer, hook, index


def collect(trainer, buffer, index, batch_number):
    """What the Trainer does per batch before the feedback hook: number episodes, store, count frames."""
    batch = index(batch_at(batch_number))
    buffer.extend(batch.reshape(-1))
    trainer.collected_frames += batch.numel()
    return batch


def test_episode_ids_are_unique_per_episode_over_batches():
    trainer, buffer, hook, index = make_setup()
    batches = [collect(trainer, buffer, index, b) for b in range(4)]
    episode = torch.cat([b["episode"] for b in batches], 1).squeeze(-1)  # [env, 120 steps]
    time = torch.arange(4 * STEPS)
    expected = (time - time % EPISODE) * NUM_ENVS + torch.arange(NUM_ENVS).view(-1, 1)  # start step * envs + env
    assert torch.equal(episode, expected)


def test_segment_runs_are_found_in_any_row_order():
    episode = torch.tensor([3, 3, 3, 7, 7, 3, 7])
    step = torch.tensor([0, 2, 1, 4, 5, 3, 9])  # episode 7 has a gap (5 -> 9)
    assert segment_starts_in(episode, step, 3).tolist() == [[0, 2, 1], [2, 1, 5]]
    assert segment_starts_in(episode, step, 5).shape == (0, 5)


def test_a_session_labels_env_rewards_of_segments_inside_episodes():
    trainer, buffer, hook, index = make_setup()
    batch = collect(trainer, buffer, index, 0)
    batch = collect(trainer, buffer, index, 1)
    out = hook(batch)
    assert out["feedback/queries"] == 10 and out["feedback/sessions"] == 1
    (shown,) = hook.labeler.shown
    assert shown.shape == (10, 2, 5)
    env, time = shown // 1000, shown % 1000
    assert (env == env[..., :1]).all() and (time.diff(dim=-1) == 1).all()  # one env, consecutive steps
    assert (time[..., 0] // EPISODE == time[..., -1] // EPISODE).all()  # never across an episode boundary
    assert torch.equal(hook.labelled["observation"][..., 1], time)  # the segments' own observations
    difference = shown.sum(-1)[:, 0] - shown.sum(-1)[:, 1]
    assert torch.equal(hook.labelled["label"], (difference > 0).float() + 0.5 * (difference == 0).float())


def test_true_return_accuracy_scores_the_model_against_the_segments_env_returns_without_drawing():
    model = RewardEnsemble(hidden_dim=8, num_members=1, seed=0)  # one member: its rewards are the ensemble's mean
    pairs = TensorDict(observation=torch.randn(40, 2, 5, 39, generator=torch.Generator().manual_seed(0)),
                       action=torch.rand(40, 2, 5, 4, generator=torch.Generator().manual_seed(1)) * 2 - 1, batch_size=[40])
    own = model.mean(pairs["observation"], pairs["action"])  # [40, 2, 5, 1]: the model's own rewards
    state = torch.get_rng_state()
    pairs["next"] = TensorDict(env_reward=own, batch_size=[40, 2, 5])
    assert true_return_accuracy(model, pairs) == 1.0  # it prefers the larger return of its own rewards
    pairs["next", "env_reward"] = -own
    assert true_return_accuracy(model, pairs) == 0.0
    pairs["next", "env_reward"][:20] = 0.0  # ties are left out: the other 20 pairs still all disagree
    assert true_return_accuracy(model, pairs) == 0.0
    # a session that labelled every agent candidate (160 queries of 200, half against prior segments) leaves none
    assert math.isnan(true_return_accuracy(model, pairs[:0]))
    assert torch.equal(torch.get_rng_state(), state)


def test_a_session_logs_the_models_accuracy_on_its_unchosen_candidates():
    trainer, buffer, hook, index = make_setup()
    collect(trainer, buffer, index, 0)
    out = hook(collect(trainer, buffer, index, 1))
    assert 0.0 <= out["feedback/true_return_accuracy"] <= 1.0


def prior_episodes(count: int = 3, steps: int = 12) -> TensorDict:
    """Expert episodes told apart from the buffer's: observation[0] = -1, env reward 10,000 + step."""
    observation = torch.randn(count, steps, 39, generator=torch.Generator().manual_seed(7))
    observation[..., 0] = -1.0
    reward = (10_000 + torch.arange(steps)).float().expand(count, steps).unsqueeze(-1)
    return TensorDict(observation=observation, action=torch.zeros(count, steps, 4),
                      next=TensorDict(env_reward=reward.clone(), batch_size=[count, steps]), batch_size=[count, steps])


def test_prior_episodes_fill_the_second_segment_of_a_fraction_of_the_candidates():
    trainer, buffer, hook, index = make_setup(prior_episodes=prior_episodes(), prior_fraction=0.2)
    collect(trainer, buffer, index, 0)
    candidates = hook.candidates()
    assert hook.prior_pairs == 6 and candidates["from_prior"].tolist() == [False] * 24 + [True] * 6
    first, second = candidates["observation"][..., 0].unbind(1)  # [C, k] each
    assert (first >= 0).all() and (second[:24] >= 0).all() and (second[24:] == -1).all()
    steps = candidates["next", "env_reward"][24:, 1].squeeze(-1) - 10_000  # the prior segments' own steps
    assert (steps.diff(dim=-1) == 1).all() and (steps[:, 0] <= 12 - 5).all()  # whole segments of one episode
    out = hook(collect(trainer, buffer, index, 1))
    assert out["feedback/queries"] == 10  # the oracle prefers every expert segment (env reward 10,000+)
    (shown,) = hook.labeler.shown
    expert = shown[:, 1, 0] >= 10_000
    assert out["feedback/prior_queries"] == int(expert.sum())
    assert torch.equal(hook.labelled["label"][expert], torch.zeros(int(expert.sum())))


def test_prior_pairs_are_labelled_once_outside_the_budget_and_fit_in_every_update():
    labeler = Recorder()
    trainer, buffer, hook, index = make_setup(labeler=labeler, prior_episodes=prior_episodes(), num_prior_pairs=40)
    (prior_shown,) = labeler.shown  # labelled when the hook is built, before any session
    assert prior_shown.shape == (40, 2, 5) and (prior_shown >= 10_000).all()  # both segments an expert's
    returns = prior_shown.sum(-1)
    expected = (returns[:, 0] > returns[:, 1]).float() + 0.5 * (returns[:, 0] == returns[:, 1]).float()
    assert torch.equal(hook.prior_labelled["label"], expected)  # later expert steps earn more: the way ordered
    assert hook.queries_used == 0
    collect(trainer, buffer, index, 0)
    fitted = []
    hook.update_reward = lambda: fitted.append(len(hook.prior_labelled) + len(hook.labelled))
    out = hook(collect(trainer, buffer, index, 1))
    assert out["feedback/queries"] == 10 and fitted == [50]  # 10 queries spent, fit on 40 + 10 pairs
    again = make_setup(labeler=Recorder(), prior_episodes=prior_episodes(), num_prior_pairs=40)[2]
    assert torch.equal(again.prior_labelled["observation"], hook.prior_labelled["observation"])  # the same on resume


def test_an_update_on_prior_pairs_learns_the_experts_order():
    expert = prior_episodes(count=3, steps=40)
    expert["observation"][..., 1] = torch.arange(40.0) / 40  # the expert's progress, visible in the observation
    trainer, buffer, hook, index = make_setup(prior_episodes=expert, num_prior_pairs=64, epochs=100, lr=1e-2)
    hook.update_reward()  # no query yet: the prior pairs alone
    reward = hook.model.mean(expert["observation"][0], expert["action"][0]).squeeze(-1)
    assert reward[30:].mean() > reward[:10].mean()  # later steps of the way are rewarded more


def test_without_prior_episodes_no_candidate_is_marked_prior():
    trainer, buffer, hook, index = make_setup()
    collect(trainer, buffer, index, 0)
    assert hook.prior_pairs == 0 and not hook.candidates()["from_prior"].any()


def test_sessions_every_n_frames_until_the_budget_and_the_buffer_is_relabelled_exactly():
    trainer, buffer, hook, index = make_setup()
    initial = copy.deepcopy(hook.model.state_dict())
    logged = []
    for number in range(6):  # 60 frames per batch: sessions at 60, 120, 180 (the last one 5 queries), then none
        logged.append(hook(collect(trainer, buffer, index, number)))
    assert [None if out is None else out["feedback/queries"] for out in logged] == [10, 20, 25, None, None, None]
    assert hook.queries_used == 25 and hook.sessions == 3
    assert any(not torch.equal(value, initial[key]) for key, value in hook.model.state_dict().items())
    stored = buffer[:180]  # the rows stored by the last session (the fake env does not apply the transform)
    expected = 2.0 * hook.model.mean(stored["observation"], stored["action"]) + 0.5
    torch.testing.assert_close(stored["next", "reward"], expected, rtol=0, atol=1e-6)  # the current model, not a stale one
    assert torch.equal(stored["next", "env_reward"].squeeze(-1), 1000 * stored["observation"][:, 0] + stored["observation"][:, 1])


def test_reward_std_rescales_the_learned_reward_over_the_buffer_and_the_checkpoint_keeps_it():
    trainer, buffer, hook, index = make_setup(reward_std=2.0)
    collect(trainer, buffer, index, 0)
    hook(collect(trainer, buffer, index, 1))
    stored = buffer[:]["next", "reward"]
    torch.testing.assert_close(stored.mean(), torch.tensor(0.0), atol=1e-4, rtol=0)
    torch.testing.assert_close(stored.std(correction=0), torch.tensor(2.0), atol=1e-4, rtol=0)
    raw = hook.model.mean(buffer[:]["observation"], buffer[:]["action"])
    torch.testing.assert_close(stored, hook.reward.scale * raw + hook.reward.loc)  # the transform's own affine
    scale, loc = hook.reward.scale, hook.reward.loc
    state = hook.state_dict()
    _, _, fresh, _ = make_setup(reward_std=2.0)
    assert (fresh.reward.scale, fresh.reward.loc) == (2.0, 0.5)  # the setup's fixed affine until a session
    fresh.load_state_dict(state)
    assert (fresh.reward.scale, fresh.reward.loc) == pytest.approx((scale, loc))


def test_adapt_re_adapts_the_meta_init_on_every_label_so_far():
    trainer, buffer, hook, index = make_setup(update="adapt")
    meta_init = copy.deepcopy(hook.model)
    for number in range(3):
        hook(collect(trainer, buffer, index, number))
    assert hook.sessions == 3 and hook.queries_used == 25
    expected = adapt(meta_init, hook.labelled, steps=3, lr=0.05)
    for key, value in expected.state_dict().items():
        torch.testing.assert_close(hook.model.state_dict()[key], value)


def test_state_dict_restores_labels_model_and_schedule():
    trainer, buffer, hook, index = make_setup()
    for number in range(2):
        hook(collect(trainer, buffer, index, number))
    state = hook.state_dict()
    _, _, fresh, _ = make_setup()
    fresh.load_state_dict(state)
    assert fresh.queries_used == 20 and fresh.next_frame == hook.next_frame == 180 and fresh.sessions == 2
    torch.testing.assert_close(fresh.labelled.to_dict(), hook.labelled.to_dict())
    for key, value in hook.model.state_dict().items():
        assert torch.equal(fresh.model.state_dict()[key], value)


def test_state_entropy_bonus_is_the_scaled_kth_neighbour_distance_until_its_last_frame():
    trainer, buffer, _, index = make_setup()
    collect(trainer, buffer, index, 0)
    entropy = StateEntropyReward(buffer, until_frame=120, k=3, chunk_size=25)  # chunks: the running top-k merge
    entropy.register(trainer)
    sample = buffer[:7]
    out = entropy(sample.clone())
    brute = torch.cdist(sample["observation"], buffer[:]["observation"]).sort(1).values[:, 3:4]  # 0: itself
    torch.testing.assert_close(out["next", "reward"], brute / entropy.stats.scale.float())
    assert entropy.stats.count.item() == pytest.approx(7, abs=1e-3)
    collect(trainer, buffer, index, 1)  # 120 frames: the phase is over
    assert torch.equal(entropy(sample.clone())["next", "reward"], sample["next", "reward"])


def test_the_plain_sac_state_entropy_bonus_is_rewardpipes():
    """benchmarks/plain_sac.py's bonus, batch after batch, equals StateEntropyReward's (distances and running std)."""
    plain = load_script("plain_sac", BENCHMARKS).StateEntropyBonus(k=3)
    trainer, buffer, _, index = make_setup()
    collect(trainer, buffer, index, 0)
    entropy = StateEntropyReward(buffer, until_frame=120, k=3)
    entropy.register(trainer)
    stored = buffer[:]["observation"]
    for rows in (slice(0, 7), slice(20, 45)):
        sample = buffer[rows]
        torch.testing.assert_close(plain(sample["observation"], stored), entropy(sample.clone())["next", "reward"])


@pytest.mark.parametrize(
    "overrides, message",
    [
        (dict(budget=5), "the query budget (5) must hold at least one session of queries_per_session=10"),
        (dict(num_candidates=4), "num_candidates=4 must be >= queries_per_session=10"),
        (dict(labeler=object()), "the labeler must have a label(rewards_pair) method, got object"),
        (dict(update="finetune"), "update must be one of adapt, train, got 'finetune'"),
        (dict(prior_episodes=prior_episodes(), prior_fraction=1.5), "prior_fraction must be in (0, 1], got 1.5"),
        (dict(prior_episodes=prior_episodes(steps=4)), "prior episodes of 4 steps are shorter than segment_length=5"),
        (dict(num_prior_pairs=3), "num_prior_pairs=3 needs prior_episodes and must be >= 0"),
    ],
)
def test_bad_feedback_settings_are_one_line_errors(overrides, message):
    with pytest.raises(ValueError) as error:
        make_setup(**overrides)
    assert str(error.value) == message


def test_a_stopped_pebble_run_resumes_with_its_reward_model_labels_and_buffer(tmp_path):
    run_dir = tmp_path / "run"
    overrides = [
        "+experiment=sac_pebble", "env.task=reach-v3", "env.num_envs=2", "env.max_episode_steps=100",
        "collector.frames_per_batch=100", "collector.init_random_frames=100", "optim.utd_ratio=0.1",
        "buffer.batch_size=32", "buffer.capacity=1000", "model.hidden_sizes=[16,16]", "eval.every_frames=0",
        "checkpoint.every_frames=100", "progress=false", "reward.preference.hidden_dim=8",
        "feedback.every_frames=100", "feedback.queries_per_session=4", "feedback.budget=12", "feedback.num_candidates=20",
        "feedback.epochs=2", f"run_dir={run_dir}",
    ]
    (cfg,) = check_command_line("train", [*overrides, "collector.total_frames=200"])
    stopped = train_sac(cfg)
    hook = stopped.checkpoint.components["trainer_module.feedback"]
    assert hook.queries_used == 8  # sessions at 100 and 200 frames
    (cfg,) = check_command_line("train", [*overrides, "collector.total_frames=300"])
    resumed = make_sac_trainer(cfg)
    restored = resumed.checkpoint.components["trainer_module.feedback"]
    assert restored is not hook and restored.queries_used == 8 and restored.next_frame == 300
    torch.testing.assert_close(restored.labelled.to_dict(), hook.labelled.to_dict())
    for key, value in hook.model.state_dict().items():
        assert torch.equal(restored.model.state_dict()[key], value)
    assert restored.model is restored.reward.reward_model  # the env's transform holds the restored model
    assert len(resumed.replay_buffer) == 200
    torch.testing.assert_close(resumed.replay_buffer[:]["next", "reward"], stopped.replay_buffer[:]["next", "reward"])
    resumed.train()
    assert restored.queries_used == 12


def test_a_pebble_run_with_n_step_targets_sums_the_relabelled_rewards(tmp_path):
    """Each session relabels the buffer, and every stored n-step sum follows: it is of the newest learned reward."""
    (cfg,) = check_command_line("train", [
        "+experiment=sac_pebble", "env.task=reach-v3", "env.num_envs=2", "env.max_episode_steps=100",
        "collector.frames_per_batch=100", "collector.init_random_frames=100", "optim.utd_ratio=0.1", "buffer.batch_size=32",
        "buffer.capacity=1000", "model.hidden_sizes=[16,16]", "eval.every_frames=0", "progress=false",
        "reward.preference.hidden_dim=8", "feedback.every_frames=100", "feedback.queries_per_session=4",
        "feedback.budget=12", "feedback.num_candidates=20", "feedback.epochs=2", "loss.n_steps=3",
        "collector.total_frames=300", f"run_dir={tmp_path / 'run'}",
    ])
    trainer = train_sac(cfg)
    hook = trainer.checkpoint.components["trainer_module.feedback"]
    assert hook.queries_used == 12  # the last session, at 300 frames, relabelled all 300 stored steps
    stored = trainer.replay_buffer[:]
    reward, sums, gamma = stored["next", "reward"].flatten(), stored["n_step", "reward"].flatten(), cfg.loss.gamma
    torch.testing.assert_close(stored["next", "reward"], hook.reward.scale * hook.model.mean(stored["observation"], stored["action"]) + hook.reward.loc)
    for t in (0, 20, 147, 260):  # inside a batch's 50-step run of one env
        torch.testing.assert_close(sums[t], reward[t] + gamma * reward[t + 1] + gamma**2 * reward[t + 2])
    torch.testing.assert_close(sums[49], reward[49])  # env 0's last step of the first batch: a window of one
