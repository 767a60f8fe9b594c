"""A person as the online loop's teacher: recorded MuJoCo states, clips of buffer segments, sides, the hook, config."""
from __future__ import annotations

import json
import threading
import time

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage

from pipeline.cli import main
from pipeline.envs import MUJOCO_STATE_KEY, RecordMujocoState, make_batched_env, make_gym_env, set_mujoco_state
from pipeline.labelling import AnswerLog, HumanLabeler, LabelServer, RenderSettings, read_answers, show_sides
from pipeline.labelling.clips import offscreen_env, render_frame
from pipeline.labelling.live import LiveSegments, StateRenderer
from pipeline.preferences import QueryTable, make_teacher
from pipeline.rewards import RewardEnsemble
from pipeline.rl.feedback import EpisodeIndex, FeedbackHook
from pipeline.rl.sac import SafeReplayBuffer
from tests.labelling_data import request
from transforms import PreferenceReward

TASK, K = "drawer-open-v3", 5
TINY = RenderSettings(width=32, height=32, frame_stride=1)


def test_a_recorded_state_renders_the_frame_the_env_showed_at_that_step():
    env = RecordMujocoState(offscreen_env(TASK, TINY, seed=0, goal=7))  # another goal than the renderer's env
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=3)
    # Meta-World moves the drawer's body after its last mj_forward at reset, so its own reset
    # frame shows the drawer where it was until the first step; forwarded, it shows it where it is
    mujoco.mj_forward(env.unwrapped.model, env.unwrapped.data)
    states, frames = [info[MUJOCO_STATE_KEY]], [render_frame(env)]
    for _ in range(12):
        _, *_, info = env.step(rng.uniform(-1, 1, 4))
        states.append(info[MUJOCO_STATE_KEY])
        frames.append(render_frame(env))
    env.close()
    frames, states = np.stack(frames).astype(int), np.stack(states).astype(np.float32)  # float32, as the buffer stores
    renderer = StateRenderer(TASK, TINY)
    stop = threading.Event()
    try:
        rendered = renderer.render_states(states, stop).astype(int)
        stop.set()  # the labelling server is stopping: the next frame is not rendered
        with pytest.raises(InterruptedError, match="rendering stopped: the labelling server is stopping"):
            renderer.render_states(states, stop)
    finally:
        renderer.close()
    assert rendered.shape == (13, 32, 32, 3)
    assert np.abs(rendered - frames).max() <= 2  # same pixels up to float32 rounding of the state
    assert np.abs(frames[-1] - frames[0]).max() > 20  # the hand moved: a frame of another step would not pass


def test_state_recording_is_off_by_default_and_the_state_is_that_of_the_observation():
    assert MUJOCO_STATE_KEY not in make_batched_env(TASK, 2, 0).observation_spec.keys()
    env = make_batched_env(TASK, 2, 0, record_state=True, max_episode_steps=6)
    rollout = env.rollout(8, break_when_any_done=False)  # crosses a reset at step 6
    assert rollout[MUJOCO_STATE_KEY].shape == (2, 8, 162) and rollout[MUJOCO_STATE_KEY].dtype == torch.float32
    check = make_gym_env(TASK, 0)
    for e in range(2):
        for t in (1, 5, 7):
            set_mujoco_state(check, rollout[MUJOCO_STATE_KEY][e, t].double().numpy())
            hand_and_objects = check.unwrapped._get_curr_obs_combined_no_goal()
            assert np.abs(hand_and_objects - rollout["observation"][e, t, :18].double().numpy()).max() < 1e-6
    with pytest.raises(ValueError, match=r"a MuJoCo state of SawyerDrawerOpenEnvV3 has 162 values, got shape \(3,\)"):
        set_mujoco_state(check, np.zeros(3))


class FixedRenderer:
    settings = RenderSettings(width=16, height=16, frame_stride=K)

    def render_segment(self, episode_index, start, length, stop=None):
        return np.full((1, 16, 16, 3), episode_index, dtype=np.uint8)


def _person(server, choose, stop):
    """Answers every query published on ``server`` with ``choose(answer_record_pair) -> label`` until ``stop``."""
    while not stop.is_set():
        state = json.loads(request(server.url + "api/state")[1])
        query = state["query"]
        if query is None:
            time.sleep(0.01)
            continue
        session = server.sessions.get(state["session"])
        row = session.table.rows[session.rows[query["query_id"]]] if session else None
        if row is None:
            continue
        assert request(server.url.rstrip("/") + query["left"])[0] == 200  # the clip is served
        request(server.url + "api/answer", {"session": state["session"], "query_id": query["query_id"],
                                            "label": choose(row["episode_index"].tolist(), row["start"].tolist())})


def test_sides_are_drawn_per_session_and_answers_map_back_to_segment_0(tmp_path):
    pairs = {"episode_index": torch.stack([torch.arange(12), torch.arange(12) + 100], 1), "start": torch.zeros(12, 2, dtype=torch.long)}
    table = QueryTable.from_pairs(TASK, TensorDict(pairs, [12]), K)
    server = LabelServer(AnswerLog(tmp_path / "answers.jsonl"), port=0).start()
    stop = threading.Event()
    thread = threading.Thread(target=_person, args=(server, lambda episodes, _: "left" if episodes[0] < 100 else "right", stop))
    thread.start()  # the person always prefers the episode under 100, wherever it is shown
    try:
        labeler = HumanLabeler(server, FixedRenderer(), timeout_s=30, side_seed=0)
        labels, keep = labeler.label(torch.zeros(12, 2, K), queries=table, session="s0")
    finally:
        stop.set()
        thread.join()
        server.stop()
    _, swapped = show_sides(table, "s0", side_seed=0)
    assert 0 < swapped.sum() < 12 and swapped.tolist() == show_sides(table, "s0", side_seed=0)[1].tolist()
    assert swapped.tolist() != show_sides(table, "s1", side_seed=0)[1].tolist()
    assert labels.tolist() == [1.0] * 12 and keep.all()  # segment 0 (episode < 100) preferred, left or right
    answers = {a.query_id: a for a in read_answers(tmp_path / "answers.jsonl")}
    assert [answers[q].label for q in range(12)] == ["right" if s else "left" for s in swapped.tolist()]
    assert [answers[q].episode_index[0] >= 100 for q in range(12)] == swapped.tolist()  # logged as shown
    assert not show_sides(table, "s0", side_seed=None)[1].any()  # no side_seed: segment 0 on the left


@pytest.fixture(scope="module")
def live_buffer():
    """Two envs' 40 steps (episodes of 20) with recorded states, stored as SAC stores them."""
    env = make_batched_env(TASK, 2, 0, record_state=True, max_episode_steps=20)
    torch.manual_seed(0)
    rollout = env.rollout(40, break_when_any_done=False)
    rollout.set(("next", "env_reward"), rollout.get(("next", "reward")))

    class Trainer:
        collected_frames = 0

    index = EpisodeIndex(2)
    index._trainer = Trainer()
    batch = index(rollout)
    buffer = SafeReplayBuffer(storage=LazyMemmapStorage(200), batch_size=8)
    buffer.extend(batch.reshape(-1).select("observation", "action", "step_count", "episode", MUJOCO_STATE_KEY,
                                           ("next", "reward"), ("next", "env_reward")))
    returns = {}  # (episode, start) -> env return of the segment of K steps
    for e in range(2):
        for t in range(40 - K + 1):
            if batch["episode"][e, t] == batch["episode"][e, t + K - 1]:
                key = (int(batch["episode"][e, t]), int(batch["step_count"][e, t]))
                returns[key] = batch["next", "env_reward"][e, t: t + K].sum().item()
    return buffer, returns


def _hook(buffer, labeler, live):
    reward = PreferenceReward(RewardEnsemble(hidden_dim=8, num_members=2, seed=0))
    return FeedbackHook(buffer, reward, labeler, live=live, update="train", every_frames=80, start_frame=0,
                        queries_per_session=3, budget=6, method="uniform", segment_length=K, num_candidates=6,
                        recent_frames=80, epochs=1, batch_size=4, seed=0)


def test_the_hook_asks_a_person_over_http_with_clips_of_buffer_segments(live_buffer, tmp_path):
    buffer, returns = live_buffer
    live = LiveSegments(StateRenderer(TASK, RenderSettings(width=32, height=32, frame_stride=K)))
    server = LabelServer(AnswerLog(tmp_path / "answers.jsonl"), port=0, render_ahead=3).start()
    stop = threading.Event()

    def oracle(episodes, starts):  # a person who prefers the shown segment of the larger env return
        left, right = (returns[(e, s)] for e, s in zip(episodes, starts))
        return "left" if left > right else "right"

    thread = threading.Thread(target=_person, args=(server, oracle, stop))
    thread.start()
    try:
        hook = _hook(buffer, HumanLabeler(server, live, timeout_s=60, side_seed=0), live)
        chosen = hook.candidates()[:3]
        labels, keep = hook.ask(chosen)
    finally:
        stop.set()
        thread.join()
        server.stop()
    sums = chosen["next", "env_reward"].squeeze(-1).sum(-1)
    assert keep.all() and labels.tolist() == (sums[:, 0] > sums[:, 1]).float().tolist()
    assert len(read_answers(tmp_path / "answers.jsonl")) == 3


@pytest.mark.parametrize("on_timeout", ["skip", "teacher"])
def test_nobody_answers_then_the_timeout_policy_labels_the_session(live_buffer, tmp_path, on_timeout):
    buffer, _ = live_buffer
    live = LiveSegments(StateRenderer(TASK, RenderSettings(width=32, height=32, frame_stride=K)))
    server = LabelServer(AnswerLog(tmp_path / "answers.jsonl"), port=0).start()
    try:
        labeler = HumanLabeler(server, live, timeout_s=0.2, on_timeout=on_timeout, teacher=make_teacher("oracle"), side_seed=0)
        hook = _hook(buffer, labeler, live)
        metrics = hook.session()
    finally:
        server.stop()
    assert metrics["feedback/queries"] == 3 and server.sessions == {}
    assert hook.labelled["observation"].shape == (3, 2, K, 39)
    if on_timeout == "skip":  # kept as unlabelled (weight 0), so the reward fit ignores them
        assert hook.labelled["weight"].tolist() == [0.0] * 3 and hook.labelled["label"].tolist() == [0.5] * 3
    else:  # the oracle's labels of the segments' env returns
        assert hook.labelled["weight"].tolist() == [1.0] * 3 and set(hook.labelled["label"].tolist()) <= {0.0, 1.0}


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["feedback.human.port=70000"], "feedback.human.port must be in [0, 65535] (0: any free port), got 70000"),
        (["feedback.human.timeout_s=0"], "feedback.human.timeout_s must be > 0, got 0"),
        (["feedback.human.on_timeout=wait"], "feedback.human.on_timeout must be one of skip, teacher, got 'wait'"),
        (["feedback.human.on_timeout=teacher", "feedback.human.fallback_teacher=null"],
         "feedback.human.on_timeout=teacher needs feedback.human.fallback_teacher, a simulated teacher"),
        (["feedback.human.width=8"], "feedback.human.width must be in [16, 2048], got 8"),
        (["feedback.human.camera=sky"], "feedback.human.camera 'sky' is not a camera of drawer-open-v3; its cameras: topview"),
    ],
)
def test_bad_human_feedback_settings_are_one_line_before_training(overrides, message, tmp_path, capsys):
    args = ["train", f"run_dir={tmp_path / 'run'}", "+experiment=sac_pebble", "feedback.teacher=human", *overrides]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "run").exists()


def test_a_sac_run_with_a_person_who_never_answers_stores_states_and_falls_back_to_the_teacher(tmp_path, capsys):
    from pipeline.cli import check_command_line
    from pipeline.rl.sac import train_sac

    small = ["learner=sac", "+experiment=sac_pebble", "env.num_envs=2", "env.max_episode_steps=100",
             "collector.frames_per_batch=100", "collector.total_frames=300", "collector.init_random_frames=100",
             "optim.utd_ratio=0.2", "buffer.batch_size=32", "buffer.capacity=1000", "model.hidden_sizes=[16,16]",
             "eval.every_frames=0", "eval.num_episodes=2", "checkpoint.every_frames=100", "progress=false",
             "reward.preference.hidden_dim=8", "feedback.teacher=human", "feedback.budget=4", "feedback.queries_per_session=2",
             "feedback.every_frames=100", "feedback.start_frame=100", "feedback.num_candidates=4", "feedback.recent_frames=200",
             "feedback.epochs=1", "feedback.human.port=0", "feedback.human.timeout_s=0.2", "feedback.human.on_timeout=teacher",
             "feedback.human.width=32", "feedback.human.height=32", f"run_dir={tmp_path / 'run'}"]
    (cfg,) = check_command_line("train", small)
    trainer = train_sac(cfg)
    feedback = trainer._modules["feedback"]
    assert feedback.queries_used == 4 and feedback.labelled["weight"].tolist() == [1.0] * 4  # the oracle's, after 0.2 s
    assert trainer.replay_buffer.storage.get(torch.arange(3))[MUJOCO_STATE_KEY].shape == (3, 162)
    assert "feedback sessions of drawer-open-v3 are labelled at http://127.0.0.1:" in capsys.readouterr().out
    assert (tmp_path / "run" / "answers.jsonl").exists()
