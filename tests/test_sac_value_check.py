"""scripts/sac_value_check.py: the returns a critic is compared with."""
import torch

from tests.scripts import load_script


def test_returns_to_go_are_discounted_within_each_episode_whatever_the_row_order():
    returns_to_go = load_script("sac_value_check").returns_to_go
    # two episodes written batch after batch, interleaved: 0, 1, 0, 1, 0
    reward, episode = torch.tensor([1.0, 10.0, 2.0, 20.0, 4.0]), torch.tensor([0, 1, 0, 1, 0])
    expected = torch.tensor([1 + 0.5 * 2 + 0.25 * 4, 10 + 0.5 * 20, 2 + 0.5 * 4, 20.0, 4.0], dtype=torch.float64)
    torch.testing.assert_close(returns_to_go(reward, episode, 0.5), expected)
