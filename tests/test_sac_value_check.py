"""scripts/sac_value_check.py: the returns a critic is compared with."""
import torch
from tensordict import TensorDict

from tests.scripts import load_script


def test_returns_to_go_are_discounted_within_each_episode_whatever_the_row_order():
    returns_to_go = load_script("sac_value_check").returns_to_go
    # two episodes written batch after batch, interleaved: 0, 1, 0, 1, 0
    reward, episode = torch.tensor([1.0, 10.0, 2.0, 20.0, 4.0]), torch.tensor([0, 1, 0, 1, 0])
    expected = torch.tensor([1 + 0.5 * 2 + 0.25 * 4, 10 + 0.5 * 20, 2 + 0.5 * 4, 20.0, 4.0], dtype=torch.float64)
    torch.testing.assert_close(returns_to_go(reward, episode, 0.5), expected)


def test_a_full_ring_buffer_is_read_oldest_frame_first():
    time_order = load_script("sac_value_check").time_order
    ring = TensorDict(frame=torch.tensor([5, 6, 2, 3, 4]), batch_size=[5])  # 7 frames written into 5 rows
    ordered, oldest = time_order(ring, collected_frames=7)
    assert ordered["frame"].tolist() == [2, 3, 4, 5, 6] and oldest == 2
    unwrapped, oldest = time_order(ring[:3], collected_frames=3)
    assert unwrapped["frame"].tolist() == [5, 6, 2] and oldest == 0


def test_episode_ends_read_each_episodes_middle_and_last_step_and_return():
    episode_ends = load_script("sac_value_check").episode_ends
    observation = torch.zeros(5, 39)
    observation[:, 0] = torch.arange(5.0)  # hand x = row
    observation[:, 3] = torch.arange(5.0) / 4  # the gripper's opening = row / 4
    observation[:, 4] = 10 + torch.arange(5.0)  # object x = 10 + row
    stored = TensorDict(
        episode=torch.tensor([7, 8, 7, 8, 7]), step_count=torch.tensor([0, 0, 1, 1, 2]), observation=observation,
        next=TensorDict(reward=torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0]).view(-1, 1), batch_size=[5]), batch_size=[5])
    first, second = episode_ends(stored, oldest=100, at_step=1)
    assert (first["episode"], first["first_frame"], first["steps"], first["return"]) == (7, 100, 3, 9.0)
    assert (first["hand_x_mid"], first["hand_x_end"], first["object_x_end"]) == (2.0, 4.0, 14.0)
    assert (first["gripper_mid"], first["gripper_end"], second["gripper_end"]) == (0.5, 1.0, 0.75)
    assert (second["episode"], second["first_frame"], second["return"], second["hand_x_mid"]) == (8, 101, 6.0, 3.0)
