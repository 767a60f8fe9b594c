"""Simulated teachers: each B-Pref irrationality on constructed segments."""
import math

import pytest
import torch
from tensordict import TensorDict

from pipeline.preferences import TEACHER_PRESETS, Teacher, make_teacher, segment_return_scale


def pairs_with_returns(returns_0, returns_1, segment_length=4):
    """[P, 2, k] rewards whose segment returns are the given ones (spread evenly over the steps)."""
    returns = torch.stack([torch.as_tensor(returns_0, dtype=torch.float32), torch.as_tensor(returns_1, dtype=torch.float32)], -1)
    return (returns / segment_length).unsqueeze(-1).expand(-1, -1, segment_length).clone()


def within_binomial(count, n, p, sigmas=4.0):
    return abs(count - n * p) <= sigmas * math.sqrt(n * p * (1 - p))


def test_presets_have_b_prefs_values():
    assert TEACHER_PRESETS["oracle"] == Teacher("oracle", beta=math.inf, gamma=1.0, eps_mistake=0, eps_skip=0, eps_equal=0)
    assert make_teacher("noisy").beta == 1.0
    assert make_teacher("mistake").eps_mistake == 0.1
    assert make_teacher("skip").eps_skip == 0.1
    assert make_teacher("myopic").gamma == 0.9
    assert make_teacher("equal").eps_equal == 0.1
    assert make_teacher("oracle", discount=0.99).discount == 0.99


def test_oracle_prefers_the_larger_return_and_ties_are_half():
    rewards = pairs_with_returns([3.0, 1.0, 2.0, -1.0], [1.0, 3.0, 2.0, -2.0])
    labels, keep = make_teacher("oracle").label(rewards)
    assert labels.tolist() == [1.0, 0.0, 0.5, 1.0]
    assert labels.dtype == torch.float32 and keep.all()


def test_discounted_oracle_follows_hs22s_return():
    # Undiscounted the returns tie (1 vs 1); with 0.5 discount, early reward wins: 1 vs 0.125.
    rewards = torch.tensor([[[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]])
    assert make_teacher("oracle").label(rewards)[0].tolist() == [0.5]
    assert make_teacher("oracle", discount=0.5).label(rewards)[0].tolist() == [1.0]


def test_mistake_rate_within_binomial_bound():
    n = 20000
    rewards = pairs_with_returns(torch.ones(n) * 2, torch.ones(n))  # the oracle always says 1
    labels, keep = make_teacher("mistake").label(rewards, torch.Generator().manual_seed(0))
    flips = int((labels == 0).sum())
    assert keep.all() and set(labels.unique().tolist()) <= {0.0, 1.0}
    assert within_binomial(flips, n, 0.1)
    assert not within_binomial(flips, n, 0.08) and not within_binomial(flips, n, 0.12)


def test_noisy_teacher_matches_the_bradley_terry_probability():
    n = 8000
    for difference in (-2.0, -0.5, 0.5, 2.0):
        rewards = pairs_with_returns(torch.full((n,), 1.0 + difference), torch.ones(n))
        labels, _ = make_teacher("noisy").label(rewards, torch.Generator().manual_seed(1))
        p = 1 / (1 + math.exp(-difference))  # sigmoid(beta * (R0 - R1)), beta = 1
        assert within_binomial(int(labels.sum()), n, p), (difference, labels.mean().item(), p)
    rational = make_teacher("noisy", beta=50.0).label(pairs_with_returns(torch.full((n,), 1.5), torch.ones(n)), torch.Generator().manual_seed(2))[0]
    assert rational.mean() > 0.999


def test_noisy_and_mistake_draws_are_reproducible():
    rewards = pairs_with_returns(torch.rand(100, generator=torch.Generator().manual_seed(0)), torch.full((100,), 0.5))
    teacher = Teacher("both", beta=1.0, eps_mistake=0.3)
    first = teacher.label(rewards, torch.Generator().manual_seed(5))[0]
    assert torch.equal(first, teacher.label(rewards, torch.Generator().manual_seed(5))[0])
    assert not torch.equal(first, teacher.label(rewards, torch.Generator().manual_seed(6))[0])


def test_myopic_teacher_flips_a_constructed_case():
    # Segment 0: reward 1 at the first step; segment 1: 0.9 at the last step.
    # Oracle: 1 > 0.9. Myopic (gamma = 0.9, k = 3): 0.9**2 * 1 = 0.81 < 0.9.
    rewards = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 0.0, 0.9]]])
    assert make_teacher("oracle").label(rewards)[0].tolist() == [1.0]
    assert make_teacher("myopic").label(rewards)[0].tolist() == [0.0]
    # Reward late in segment 0 is not discounted: 0.95 at the last step beats 0.9 * 1 at the second.
    late = torch.tensor([[[0.0, 0.0, 0.95], [0.0, 1.0, 0.0]]])
    assert make_teacher("oracle").label(late)[0].tolist() == [0.0]
    assert make_teacher("myopic").label(late)[0].tolist() == [1.0]


def test_skip_teacher_drops_queries_whose_best_return_is_below_the_threshold():
    # threshold = eps_skip * scale = 0.1 * 10 = 1: kept iff max(R0, R1) > 1
    rewards = pairs_with_returns([0.5, 1.0, 0.2, 3.0], [0.9, 0.3, 1.5, 0.0])
    labels, keep = make_teacher("skip").label(rewards, return_scale=10.0)
    assert keep.tolist() == [False, False, True, True]
    assert labels[keep].tolist() == [0.0, 1.0]
    # B-Pref skips nothing when the threshold is not positive.
    assert make_teacher("skip").label(rewards, return_scale=-10.0)[1].all()


def test_skip_threshold_defaults_to_the_mean_segment_return():
    # Returns (0.5, 0.5) and (6, 1): mean 2. Best returns 0.5 and 6 are both above 0.2 * 2 = 0.4;
    # with eps_skip = 0.3 the threshold is 0.6 and the first pair is skipped.
    rewards = pairs_with_returns([0.5, 6.0], [0.5, 1.0])
    assert make_teacher("skip", eps_skip=0.2).label(rewards)[1].tolist() == [True, True]
    assert make_teacher("skip", eps_skip=0.3).label(rewards)[1].tolist() == [False, True]


def test_equal_teacher_labels_close_returns_half():
    # threshold = eps_equal * scale = 0.1 * 10 = 1: |R0 - R1| < 1 -> 0.5
    rewards = pairs_with_returns([5.0, 5.0, 5.0, 2.0], [4.5, 4.0, 6.5, 2.99])
    labels, keep = make_teacher("equal").label(rewards, return_scale=10.0)
    assert labels.tolist() == [0.5, 1.0, 0.0, 0.5] and keep.all()


def test_equal_overrides_mistakes():
    rewards = pairs_with_returns(torch.full((500,), 1.0), torch.full((500,), 1.05))
    labels, _ = Teacher("sloppy", eps_mistake=0.5, eps_equal=0.1).label(rewards, torch.Generator().manual_seed(0), return_scale=1.0)
    assert (labels == 0.5).all()


def test_segment_return_scale_is_b_prefs_margin():
    # B-Pref: mean episode return * k / T. Episode returns 10 and 30, T = 8, k = 2 -> 20 * 2 / 8 = 5.
    rewards = torch.stack([torch.full((8,), 10 / 8), torch.full((8,), 30 / 8)]).unsqueeze(-1)
    episodes = TensorDict({"next": {"reward": rewards}}, batch_size=[2, 8])
    assert segment_return_scale(episodes, 2) == pytest.approx(5.0)
    assert segment_return_scale(episodes, 2, discount=0.5) == pytest.approx(20 / 8 * 1.5)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"beta": 0.0}, r"Teacher beta must be > 0 \(math.inf for a rational teacher\), got 0.0"),
        ({"gamma": 1.2}, r"Teacher gamma must be in \(0, 1\], got 1.2"),
        ({"eps_mistake": -0.1}, r"Teacher eps_mistake must be in \[0, 1\], got -0.1"),
        ({"eps_skip": -1.0}, r"Teacher eps_skip must be >= 0, got -1.0"),
        ({"eps_equal": -1.0}, r"Teacher eps_equal must be >= 0, got -1.0"),
        ({"discount": 0.0}, r"Teacher discount must be in \(0, 1\], got 0.0"),
    ],
)
def test_bad_teacher_parameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Teacher("bad", **kwargs)


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"unknown teacher 'lazy'; presets: oracle, noisy, mistake, skip, myopic, equal"):
        make_teacher("lazy")
    with pytest.raises(ValueError, match=r"rewards_pair must be a float tensor of shape \[P, 2, k\], got torch.float32 \(3, 2, 4, 1\)"):
        make_teacher("oracle").label(torch.zeros(3, 2, 4, 1))
    with pytest.raises(ValueError, match=r"shape \[P, 2, k\], got torch.int64 \(3, 2, 4\)"):
        make_teacher("oracle").label(torch.zeros(3, 2, 4, dtype=torch.int64))
