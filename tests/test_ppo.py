"""PPO (pipeline.rl): GAE on truncation, the normalisers, short runs, seeding, resume, config errors."""
from __future__ import annotations

import math
import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from PIL import Image
from tensordict import TensorDict
from torch import nn
from torchrl.envs.utils import ExplorationType, RandomPolicy, set_exploration_type
from torchrl.data import Bounded
from torchrl.modules import ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from pipeline.cli import check_command_line, main
from pipeline.rl import make_ppo_env, make_ppo_trainer, train_ppo
from pipeline.rl.hooks import CSVLoggerWithGif
from pipeline.rl.models import GaussianActor, RunningNorm, make_actor, make_critic
from pipeline.rl.ppo_loss import LeanClipPPOLoss, make_ppo_loss
from pipeline.rl.ppo import estimate_advantages

# Two envs of 100-step episodes, 256 frames per batch in 4 minibatches of 64, 2 epochs, 16-16 nets.
SMALL = [
    "env.task=reach-v3", "env.num_envs=2", "env.max_episode_steps=100", "collector.frames_per_batch=256",
    "collector.total_frames=512", "optim.num_minibatches=4", "optim.num_epochs=2", "model.hidden_sizes=[16,16]",
    "eval.every_frames=256", "eval.num_episodes=2", "checkpoint.every_frames=200", "progress=false", "num_threads=1",
]


def small_config(run_dir: Path, *overrides: str):
    (cfg,) = check_command_line("train", [*SMALL, f"run_dir={run_dir}", *overrides])
    return cfg


def read_csv(run_dir: Path, metric: str) -> list[tuple[int, float]]:
    rows = (Path(run_dir) / "logs" / "scalars" / f"{metric}.csv").read_text().splitlines()
    return [(int(frames), float(value)) for frames, value in (row.split(",") for row in rows)]


# ---------------------------------------------------------------- GAE
def identity_critic() -> ValueOperator:
    """V(s) = s for a one-dimensional observation."""
    linear = nn.Linear(1, 1)
    nn.init.ones_(linear.weight)
    nn.init.zeros_(linear.bias)
    return ValueOperator(linear, in_keys=["observation"])


def trajectory(terminated_at_end: bool) -> TensorDict:
    """One env, four steps of reward 1; the first episode ends at step 2, the next one starts at step 3."""
    column = lambda values, dtype=torch.float32: torch.tensor(values, dtype=dtype).view(1, 4, 1)  # noqa: E731
    done = column([False, False, True, False], torch.bool)
    terminated = done if terminated_at_end else torch.zeros_like(done)
    return TensorDict(
        observation=column([1.0, 2.0, 3.0, 10.0]),
        next=TensorDict(
            observation=column([2.0, 3.0, 4.0, 11.0]),  # 4.0: the final state of the first episode
            reward=column([1.0, 1.0, 1.0, 1.0]),
            done=done,
            terminated=terminated,
            truncated=done & ~terminated,
            batch_size=[1, 4],
        ),
        batch_size=[1, 4],
    )


@pytest.mark.parametrize(
    "terminated_at_end, expected_advantage",
    [
        # truncated: delta_2 = 1 + 0.5 * V(4) - V(3) = 0; delta_1 = 1 + 0.5 * 3 - 2 = 0.5; delta_0 = 1 + 0.5 * 2 - 1 = 1
        # A_2 = 0, A_1 = 0.5 + 0.25 * 0 = 0.5, A_0 = 1 + 0.25 * 0.5 = 1.125; A_3 = 1 + 0.5 * 11 - 10 = -3.5 (own episode)
        (False, [1.125, 0.5, 0.0, -3.5]),
        # terminated: delta_2 = 1 - V(3) = -2, A_1 = 0.5 + 0.25 * -2 = 0, A_0 = 1 + 0.25 * 0 = 1
        (True, [1.0, 0.0, -2.0, -3.5]),
    ],
)
def test_gae_bootstraps_on_truncation_against_hand_computed_values(terminated_at_end, expected_advantage):
    batch = estimate_advantages(
        trajectory(terminated_at_end), identity_critic(), GAE(gamma=0.5, lmbda=0.5, value_network=None)
    )
    advantage = batch["advantage"].flatten().tolist()
    assert advantage == pytest.approx(expected_advantage)
    assert batch["value_target"].flatten().tolist() == pytest.approx([a + v for a, v in zip(expected_advantage, [1, 2, 3, 10])])
    assert batch["state_value"].flatten().tolist() == pytest.approx([1.0, 2.0, 3.0, 10.0])  # kept for the value clip


def test_meta_world_episodes_end_by_truncation_only():
    (cfg,) = check_command_line("train", ["env.task=reach-v3", "env.max_episode_steps=5"])
    env = make_ppo_env(cfg, num_envs=2, seed=0)
    rollout = env.rollout(5, RandomPolicy(env.action_spec), break_when_any_done=False)
    assert rollout["next", "truncated"][:, -1].all() and rollout["next", "done"][:, -1].all()
    assert not rollout["next", "terminated"].any()
    assert not rollout["next", "done"][:, :-1].any()


# ---------------------------------------------------------------- normalisers
def test_running_norm_matches_gymnasium_running_mean_std_and_has_no_nan_on_constant_columns():
    reference = gym.wrappers.utils.RunningMeanStd(shape=(3,))
    norm = RunningNorm(3, clip=10.0)
    generator = torch.Generator().manual_seed(0)
    for _ in range(5):
        x = torch.randn(7, 3, generator=generator, dtype=torch.float64) * torch.tensor([1.0, 1e-6, 0.0]) + 0.6
        reference.update(x.numpy())
        norm.update(x.float())
    np.testing.assert_allclose(norm.mean.numpy(), reference.mean, rtol=1e-6)
    np.testing.assert_allclose(norm.var.numpy(), reference.var, rtol=1e-5, atol=1e-12)
    out = norm(torch.full((2, 3), 0.6))
    assert torch.isfinite(out).all() and out.abs().max() <= 10.0


def test_running_norm_forward_follows_updates_and_loaded_statistics():
    x = torch.randn(50, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 4 + 2
    trained, loaded = RunningNorm(3), RunningNorm(3)
    trained.update(x.float())
    expected = ((x - trained.mean) / trained.scale).float()
    torch.testing.assert_close(trained(x.float()), expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(loaded(x.float()), x.float())  # the prior: mean 0, variance 1
    loaded.load_state_dict(trained.state_dict())  # what a resumed run does
    torch.testing.assert_close(loaded(x.float()), expected, rtol=1e-5, atol=1e-5)
    assert set(trained.state_dict()) == {"count", "mean", "var"}  # the float32 copies are not checkpointed
    unpickled = pickle.loads(pickle.dumps(trained))  # as a policy sent to collector processes
    torch.testing.assert_close(unpickled(x.float()), expected, rtol=1e-5, atol=1e-5)


def test_running_norm_in_steps_is_one_update_per_step():
    x = torch.randn(6, 4, 3, generator=torch.Generator().manual_seed(0)) * 3 + 100  # far from the prior mean 0
    stepped, at_once = RunningNorm(3), RunningNorm(3)
    scales = []
    for t in range(6):
        stepped.update(x[t])
        scales.append(stepped.scale.clone())
    torch.testing.assert_close(at_once.update_in_steps(x), torch.stack(scales), rtol=1e-12, atol=0)
    for name in ("count", "mean", "var"):
        torch.testing.assert_close(getattr(at_once, name), getattr(stepped, name), rtol=1e-12, atol=0)


# ---------------------------------------------------------------- short runs
@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("ppo") / "run"
    trainer = train_ppo(small_config(run_dir))
    assert trainer.collected_frames == 512
    return run_dir


def test_short_training_writes_the_logs_checkpoints_and_config(short_run):
    for metric in ("train/episode_return", "train/episode_success", "eval/success_rate", "eval/return"):
        rows = read_csv(short_run, metric)
        assert [frames for frames, _ in rows] == [256, 512], metric  # 100-step episodes end in every batch
        assert all(math.isfinite(value) for _, value in rows)
    assert all(0.0 <= value <= 1.0 for _, value in read_csv(short_run, "train/episode_success"))
    for metric in ("train/loss_objective", "train/loss_critic", "train/clip_fraction", "train/grad_norm", "time/fps"):
        rows = read_csv(short_run, metric)
        assert [frames for frames, _ in rows] == [256, 512] and all(math.isfinite(v) for _, v in rows), metric
    assert not (short_run / "logs" / "scalars" / "train" / "entropy.csv").exists()  # entropy_coef 0: not computed
    assert [frames for frames, _ in read_csv(short_run, "train/optim_steps")] == [256, 512]
    assert [value for _, value in read_csv(short_run, "train/optim_steps")] == [8, 16]  # 2 epochs x 4 minibatches
    learning_rates = [value for _, value in read_csv(short_run, "train/lr")]
    assert learning_rates == pytest.approx([3e-4, 1.5e-4])  # annealed linearly over the 2 batches
    assert (short_run / "config.yaml").read_text().count("task: reach-v3") == 1
    assert sorted(p.name for p in (short_run / "checkpoints").iterdir()) == ["checkpoint-000000000256", "checkpoint-000000000512"]


def test_same_seed_same_first_losses_other_seed_other_losses(short_run, tmp_path):
    train_ppo(small_config(tmp_path / "same", "collector.total_frames=256", "eval.every_frames=0"))
    train_ppo(small_config(tmp_path / "other", "collector.total_frames=256", "eval.every_frames=0", "seed=2"))
    for metric in ("train/loss_objective", "train/loss_critic", "train/episode_return"):
        first = read_csv(short_run, metric)[0]
        assert read_csv(tmp_path / "same", metric) == [first], metric
        assert read_csv(tmp_path / "other", metric) != [first], metric


def test_resume_after_interruption_continues_from_the_checkpointed_frame_count(tmp_path):
    cfg = small_config(tmp_path / "run", "eval.every_frames=0")
    trainer = make_ppo_trainer(cfg)
    trainer.register_op("post_steps", lambda: trainer.request_stop("test interruption"))
    trainer.train()  # stops after the first batch and checkpoints there
    assert trainer.collected_frames == 256
    actor_weights = {k: v.clone() for k, v in trainer.loss_module.actor_network.state_dict().items()}
    optimizer_steps = trainer.optimizer.state_dict()["state"][0]["step"].item()
    # A run killed after that checkpoint may have logged more; those rows must not survive the resume.
    with (tmp_path / "run" / "logs" / "scalars" / "train" / "loss_objective.csv").open("a") as file:
        file.write("384,123.0\n")

    resumed = make_ppo_trainer(cfg)
    assert resumed.collected_frames == 256
    assert resumed.optimizer.state_dict()["state"][0]["step"].item() == optimizer_steps == 8
    for key, value in resumed.loss_module.actor_network.state_dict().items():
        torch.testing.assert_close(value, actor_weights[key], msg=key)  # includes the observation statistics
    assert [frames for frames, _ in read_csv(tmp_path / "run", "train/loss_objective")] == [256]
    resumed.train()
    assert resumed.collected_frames == 512
    assert [frames for frames, _ in read_csv(tmp_path / "run", "train/loss_objective")] == [256, 512]
    assert [value for _, value in read_csv(tmp_path / "run", "train/optim_steps")] == [8, 16]


def test_a_run_dir_of_other_settings_is_refused_before_training(short_run, capsys):
    assert main(["train", *SMALL, f"run_dir={short_run}", "loss.gamma=0.9"]) == 2  # with the config, before Hydra
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "holds a run with other settings (loss.gamma" in err[0]
    assert read_csv(short_run, "train/lr")[-1][0] == 512  # nothing was trained


def test_the_entropy_term_is_computed_only_with_a_coefficient(tmp_path):
    batch = TensorDict(observation=torch.randn(8, 39), action=torch.rand(8, 4) * 2 - 1, action_log_prob=torch.zeros(8),
                       advantage=torch.randn(8, 1), value_target=torch.randn(8, 1), state_value=torch.randn(8, 1),
                       batch_size=[8])
    without = make_ppo_trainer(small_config(tmp_path / "a", "eval.every_frames=0")).loss_module
    with_bonus = make_ppo_trainer(small_config(tmp_path / "b", "eval.every_frames=0", "loss.entropy_coef=0.01")).loss_module
    assert "loss_entropy" not in without(batch.clone()).keys()
    out = with_bonus(batch.clone())
    # a state-independent Gaussian: entropy = sum over the 4 dims of 0.5 + 0.5 log(2 pi) + log(scale), scale 1 at the start
    assert out["entropy"].item() == pytest.approx(4 * (0.5 + 0.5 * math.log(2 * math.pi)), rel=1e-5)
    assert out["loss_entropy"].item() == pytest.approx(-0.01 * out["entropy"].item(), rel=1e-5)


@pytest.mark.parametrize("exploration", [ExplorationType.RANDOM, ExplorationType.DETERMINISTIC])
def test_gaussian_actor_writes_what_torchrls_probabilistic_actor_writes(exploration):
    actor = make_actor(39, Bounded(-1.0, 1.0, shape=(4,)), [16, 16], init_log_std=-0.5)
    assert isinstance(actor, GaussianActor)
    observation = TensorDict(observation=torch.randn(5, 39), batch_size=[5])
    outputs = []
    for forward in (actor, super(GaussianActor, actor).forward):  # its own forward, then ProbabilisticActor's
        torch.manual_seed(3)
        with torch.no_grad(), set_exploration_type(exploration):
            outputs.append(forward(observation.clone()))
    lean, reference = outputs
    assert set(lean.keys()) == set(reference.keys())
    for key in ("loc", "scale", "action", "action_log_prob"):
        torch.testing.assert_close(lean[key], reference[key], msg=key)
    assert (lean["action"] == lean["loc"]).all() == (exploration is ExplorationType.DETERMINISTIC)


@pytest.mark.parametrize("clip_value, entropy_coef", [(True, 0.0), (False, 0.01)])
def test_lean_loss_gives_torchrls_clip_ppo_losses_and_gradients(clip_value, entropy_coef):
    torch.manual_seed(0)
    actor = make_actor(39, Bounded(-1.0, 1.0, shape=(4,)), [16, 16], init_log_std=-0.5)
    critic = make_critic(39, [16, 16])
    settings = dict(clip_epsilon=0.2, clip_value=clip_value, entropy_bonus=entropy_coef > 0, entropy_coeff=entropy_coef,
                    critic_coeff=0.25, normalize_advantage=True)
    lean = make_ppo_loss(actor, critic, "normal", **settings)
    reference = ClipPPOLoss(actor, critic, loss_critic_type="l2", functional=False, **settings)
    assert isinstance(lean, LeanClipPPOLoss)
    with torch.no_grad():
        batch = actor(TensorDict(observation=torch.randn(64, 39), batch_size=[64]))  # the policy's actions, log-probs
        for parameter in actor.parameters():
            parameter.add_(0.1 * torch.randn_like(parameter))  # a later policy: ratios away from 1, some clipped
    batch.update(TensorDict(advantage=3 * torch.randn(64, 1) + 1, value_target=torch.randn(64, 1),
                            state_value=critic(batch.clone())["state_value"].detach() + 0.3 * torch.randn(64, 1),
                            batch_size=[64]))
    outputs = {}
    for name, loss in (("lean", lean), ("reference", reference)):
        out = loss(batch.clone())
        total = sum(value for key, value in out.items() if key.startswith("loss_"))
        outputs[name] = (out, torch.autograd.grad(total, list(loss.parameters())))
    (lean_out, lean_grads), (ref_out, ref_grads) = outputs["lean"], outputs["reference"]
    assert 0 < ref_out["clip_fraction"].item() < 1
    for key in lean_out.keys():
        assert lean_out[key].squeeze().item() == pytest.approx(ref_out[key].squeeze().item(), rel=1e-5, abs=1e-6), key
    for lean_grad, ref_grad in zip(lean_grads, ref_grads, strict=True):
        torch.testing.assert_close(lean_grad, ref_grad, rtol=1e-4, atol=1e-6)


def test_lean_loss_refuses_what_it_does_not_compute():
    actor = make_actor(39, Bounded(-1.0, 1.0, shape=(4,)), distribution="tanh_normal")
    assert type(make_ppo_loss(actor, make_critic(39), "tanh_normal")) is ClipPPOLoss  # the squashed actor: TorchRL's
    with pytest.raises(ValueError, match="IndependentNormal actor"):
        LeanClipPPOLoss(actor, make_critic(39))


@pytest.mark.parametrize("video_format", ["gif", "pt"])
def test_evaluation_video_is_rendered_off_screen(tmp_path, video_format):
    run_dir = tmp_path / "run"
    train_ppo(small_config(run_dir, "collector.total_frames=256", "eval.video=true", "eval.video_steps=3",
                           f"logger.video_format={video_format}"))
    (video_file,) = (run_dir / "logs" / "videos").rglob(f"*.{video_format}")
    if video_format == "pt":
        video = torch.load(video_file, weights_only=True)
        assert video.dtype == torch.uint8 and video.shape[0] == 1 and video.shape[2] == 3 and video.shape[1] >= 3
    else:
        with Image.open(video_file) as gif:
            assert gif.n_frames >= 3 and min(gif.size) > 0
            assert len(np.unique(np.asarray(gif.convert("RGB")).reshape(-1, 3), axis=0)) > 5  # a scene, not one colour


def test_gif_video_holds_the_frames(tmp_path):
    colours = torch.tensor([[255, 0, 0], [0, 128, 0], [10, 20, 250], [255, 255, 255]], dtype=torch.uint8)
    video = colours[None, :, :, None, None].expand(1, 4, 3, 6, 8)  # [N, T, C, H, W]: one colour per frame
    logger = CSVLoggerWithGif(exp_name="logs", log_dir=str(tmp_path), video_format="gif", video_fps=20)
    logger.log_video("eval/video", video, step=7)
    logger.log_video("eval/video", video[:, :2])
    with Image.open(tmp_path / "logs" / "videos" / "eval" / "video_7.gif") as gif:
        assert gif.n_frames == 4 and gif.size == (8, 6) and gif.info["duration"] == 50
        for t, colour in enumerate(colours.tolist()):
            gif.seek(t)
            assert set(map(tuple, np.asarray(gif.convert("RGB")).reshape(-1, 3).tolist())) == {tuple(colour)}
    with Image.open(tmp_path / "logs" / "videos" / "eval" / "video_0.gif") as gif:  # no step: TorchRL's counter
        assert gif.n_frames == 2
    with pytest.raises(ValueError, match=r"a video is a \[N, T, C, H, W\] tensor with C 1 or 3, got shape \(4, 3, 6, 8\)"):
        logger.log_video("eval/video", video[0])


# ---------------------------------------------------------------- config errors
@pytest.mark.parametrize(
    "override, message",
    [
        ("bad_key=1", "unknown config key 'bad_key'"),
        ("env.task=window-opn-v3", "unknown task 'window-opn-v3'"),
        ("reward.kind=learned", "reward.kind must be one of env, subgoal, got 'learned'"),
        ("optim.num_minibatches=3", "optim.num_minibatches=3 must divide collector.frames_per_batch=2048"),
        ("collector.frames_per_batch=2047", "must be a positive multiple of env.num_envs=4"),
        ("model.distribution=beta", "model.distribution must be one of normal, tanh_normal, got 'beta'"),
        ("loss.gamma=1.5", "loss.gamma must be in [0, 1], got 1.5"),
    ],
)
def test_bad_config_is_one_line_before_training(override, message, tmp_path, capsys):
    assert main(["train", f"run_dir={tmp_path / 'run'}", override]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "run").exists()


def test_a_checkpoint_missing_a_part_of_the_trainer_is_a_one_line_error(tmp_path):
    """E.g. a run written before return scaling moved into the Trainer: the error names the checkpoint, no traceback."""
    run_dir = tmp_path / "run"
    train_ppo(small_config(run_dir, "env.normalize_rewards=false", "collector.total_frames=256", "eval.every_frames=0"))
    (run_dir / "config.yaml").unlink()  # the config check would refuse the other settings first: the checkpoint is under test
    with pytest.raises(ValueError, match=r"cannot resume from .*checkpoint-000000000256: .*return_scaling.*pick another run_dir"):
        make_ppo_trainer(small_config(run_dir, "collector.total_frames=256", "eval.every_frames=0"))
