"""PinnedAction against pytorch/rl's transform checklist (STYLE.md), and SAC's env.gripper_effort."""
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Compose, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from pipeline.cli import ConfigError
from pipeline.envs import ACTION_DIM, GRIPPER_ACTION, OBS_DIM, make_batched_env, make_env
from pipeline.rl.sac import make_sac_env, train_sac
from tests.scripts import BENCHMARKS, load_script
from tests.test_sac import small_config
from transforms import PinnedAction


@pytest.mark.parametrize("batch", [[], [2], [2, 3]])
def test_no_env_inverse_inserts_the_pinned_entry(batch):
    free = torch.randn(*batch, 3)
    full = PinnedAction(1, 0.5).inv(TensorDict(action=free, batch_size=batch))["action"]
    assert full.shape == (*batch, 4)
    torch.testing.assert_close(full[..., [0, 2, 3]], free)
    assert (full[..., 1] == 0.5).all()
    last = PinnedAction(3, -1.0).inv(TensorDict(action=free, batch_size=batch))["action"]
    torch.testing.assert_close(last[..., :3], free)  # the last entry: appended
    assert (last[..., 3] == -1.0).all()


def test_spec_drops_the_entry_and_keeps_the_other_bounds():
    spec = Bounded(low=torch.tensor([-1.0, -2.0, -3.0, -4.0]), high=torch.tensor([1.0, 2.0, 3.0, 4.0]), shape=(4,))
    free = PinnedAction(1, 0.0).transform_action_spec(Composite(action=spec))["action"]
    assert free.shape == (3,) and free.space.low.tolist() == [-1.0, -3.0, -4.0] and free.space.high.tolist() == [1.0, 3.0, 4.0]


@pytest.mark.parametrize("transform, spec, message", [
    (PinnedAction(4, 0.0), Bounded(-1.0, 1.0, shape=(4,)), r"index must be in \[0, 4\) of the action, got 4"),
    (PinnedAction(3, 1.5), Bounded(-1.0, 1.0, shape=(4,)), r"value 1.5 is outside the action's bounds at entry 3"),
    (PinnedAction(0, 0.0), Unbounded(shape=(4,)), "needs a bounded action spec, got UnboundedContinuous"),
])
def test_bad_arguments_are_one_line_errors(transform, spec, message):
    with pytest.raises(ValueError, match=message):
        transform.transform_action_spec(spec)
    with pytest.raises(ValueError, match="index must be >= 0"):
        PinnedAction(-1, 0.0)


@pytest.mark.parametrize("effort, opening", [(-1.0, 1.0), (1.0, 0.297)])
def test_single_env_policy_sees_three_entries_and_the_fingers_follow_the_pin(effort, opening):
    env = TransformedEnv(make_env("drawer-open-v3", seed=0), PinnedAction(GRIPPER_ACTION, effort))
    check_env_specs(env)
    assert env.action_spec.shape == (ACTION_DIM - 1,)
    rollout = env.rollout(30)
    assert rollout["action"].shape == (30, ACTION_DIM - 1)
    # observation entry 3 is the fingers' distance apart, 0.3 shut to 1 open
    assert rollout["next", "observation"][-1, 3].item() == pytest.approx(opening, abs=0.01)


def test_on_batched_and_serial_envs_and_in_compose():
    batched = make_batched_env("drawer-open-v3", num_envs=2, seed=0)
    batched.append_transform(Compose(PinnedAction(GRIPPER_ACTION, -1.0)))
    check_env_specs(batched)
    assert batched.rollout(3)["action"].shape == (2, 3, 3)
    serial = SerialEnv(2, lambda: TransformedEnv(make_env("reach-v3"), PinnedAction(GRIPPER_ACTION, -1.0)))
    check_env_specs(serial)
    assert serial.rollout(2)["observation"].shape == (2, 2, OBS_DIM)


def test_repr_names_the_entry_and_value():
    assert repr(PinnedAction(3, -1)) == "PinnedAction(index=3, value=-1.0)"


def test_sac_trains_with_the_gripper_pinned_on_three_action_entries(tmp_path):
    cfg = small_config(tmp_path / "run", "env.gripper_effort=-1")
    for env in (make_sac_env(cfg, 2, 0), make_sac_env(cfg, 2, 1, evaluation=True)):
        assert env.action_spec_unbatched.shape == (ACTION_DIM - 1,)
        env.close()
    trainer = train_sac(cfg)
    assert trainer.collected_frames == 300
    stored = trainer.replay_buffer[:]
    assert stored["action"].shape[-1] == ACTION_DIM - 1
    assert (stored["next", "observation"][..., 3] > 0.95).all()  # fingers open in every stored step
    unpinned = small_config(tmp_path / "free")
    assert make_sac_env(unpinned, 2, 0).action_spec_unbatched.shape == (ACTION_DIM,)


@pytest.mark.parametrize("overrides, message", [
    (["env.gripper_effort=1.5"], r"env.gripper_effort must be null or in \[-1, 1\]"),
    (["env.gripper_effort=-1", "buffer.expert_episodes=2"], "it needs reward.kind=env and buffer.expert_episodes=0"),
    (["env.gripper_effort=-1", "reward.kind=preference", "feedback.budget=10"], "it needs reward.kind=env"),
])
def test_sac_config_refuses_a_pin_it_cannot_run(overrides, message, tmp_path):
    with pytest.raises(ConfigError, match=message):
        small_config(tmp_path, *overrides)


def test_the_plain_sac_pins_the_gripper_as_rewardpipe_does(tmp_path):
    """benchmarks/plain_sac.py --gripper-effort: three action entries in its ring, the fingers open in every step."""
    plain = load_script("plain_sac", BENCHMARKS)
    env = plain.make_env("drawer-open-v3", 0, -1.0)
    env.reset(seed=0)
    assert env.action_space.shape == (ACTION_DIM - 1,) and env.action(np.zeros(3, np.float32)).tolist() == [0, 0, 0, -1]
    run_dir = tmp_path / "plain"
    plain.train(plain.make_parser().parse_args([
        "--task", "reach-v3", "--num-envs", "2", "--frames-per-batch", "200", "--total-frames", "400",
        "--init-random-frames", "200", "--hidden", "16", "16", "--batch-size", "32", "--eval-every", "400",
        "--eval-episodes", "1", "--checkpoint-every", "400", "--gripper-effort", "-1", "--run-dir", str(run_dir)]))
    buffer = torch.load(run_dir / "checkpoint.pt", weights_only=True)["buffer"]
    assert buffer["action"].shape[-1] == ACTION_DIM - 1 and (buffer["next_obs"][:400, 3] > 0.95).all()
    with pytest.raises(ValueError, match="--gripper-effort must be in"):
        plain.train(plain.make_parser().parse_args(["--gripper-effort", "-1", "--expert-episodes", "1",
                                                    "--run-dir", str(tmp_path / "bad")]))
