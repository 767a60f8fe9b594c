"""Simulated teachers: B-Pref's scripted labellers of segment pairs.

B-Pref (Lee et al. 2021, "B-Pref: Benchmarking Preference-Based Reinforcement Learning")
models irrational people with one ``ScriptedTeacher`` and five knobs, applied in this order
to the true rewards of the two segments of each pair:

1. skip (``eps_skip``): a query is dropped when ``max(R0, R1) <= eps_skip * scale``
   (neither segment does anything worth judging);
2. equal (``eps_equal``): when ``|R0 - R1| < eps_equal * scale`` the label is 0.5;
3. myopic (``gamma``): the label compares ``sum_t gamma**(k-1-t) r_t``, so later steps
   count more;
4. noisy (``beta``): with finite ``beta`` the label is drawn with
   ``P(segment 0 preferred) = sigmoid(beta * (R0 - R1))`` (Bradley-Terry); ``inf`` is rational;
5. mistake (``eps_mistake``): each label is flipped with probability ``eps_mistake``
   (before the equal rule overrides it, as in B-Pref).

``scale`` is B-Pref's margin: the mean true return of a segment, which B-Pref computes as
the mean episode return times ``k / T`` (see :func:`segment_return_scale`); without one,
:meth:`Teacher.label` uses the mean return of the segments it is given. B-Pref only skips
when the threshold is positive. Skip and equal compare the plain (or ``discount``-ed, HS22)
returns; myopia and noise act on the label only.

Labels are floats in ``{0, 0.5, 1}``; ``1`` means segment 0 is preferred (B-Pref's own
label 0). Where this departs from B-Pref: an exact tie is labelled 0.5 rather than
"segment 0", so that pairs of identical returns (a sparse reward) do not teach a bias.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from pipeline.preferences.segments import segment_return, segment_starts

__all__ = ["Teacher", "TEACHER_PRESETS", "make_teacher", "segment_return_scale"]


@dataclass(frozen=True)
class Teacher:
    """A scripted teacher with all of B-Pref's parameters; the defaults are the oracle.

    Args:
        name (str, optional): stored with the labels it gives. Defaults to ``"oracle"``.
        beta (float, optional): rationality; ``math.inf`` picks the larger return. Defaults to ``inf``.
        gamma (float, optional): myopia, weight ``gamma**(k-1-t)`` on step ``t``. Defaults to 1.
        eps_mistake (float, optional): probability of flipping a label. Defaults to 0.
        eps_skip (float, optional): skip threshold as a fraction of the return scale. Defaults to 0.
        eps_equal (float, optional): tie threshold as a fraction of the return scale. Defaults to 0.
        discount (float, optional): return discount, 1 (the report) or 0.99 (HS22). Defaults to 1.

    Examples:
        >>> rewards = torch.tensor([[[1.0, 1.0], [0.0, 1.0]], [[0.0, 0.0], [1.0, 0.0]]])
        >>> labels, keep = make_teacher("oracle").label(rewards)
        >>> labels, keep
        (tensor([1., 0.]), tensor([True, True]))
    """

    name: str = "oracle"
    beta: float = math.inf
    gamma: float = 1.0
    eps_mistake: float = 0.0
    eps_skip: float = 0.0
    eps_equal: float = 0.0
    discount: float = 1.0

    def __post_init__(self):
        checks = {
            "beta": (self.beta > 0, "> 0 (math.inf for a rational teacher)"),
            "gamma": (0 < self.gamma <= 1, "in (0, 1]"),
            "eps_mistake": (0 <= self.eps_mistake <= 1, "in [0, 1]"),
            "eps_skip": (self.eps_skip >= 0, ">= 0"),
            "eps_equal": (self.eps_equal >= 0, ">= 0"),
            "discount": (0 < self.discount <= 1, "in (0, 1]"),
        }
        for field, (ok, allowed) in checks.items():
            if not ok:
                raise ValueError(f"Teacher {field} must be {allowed}, got {getattr(self, field)}")

    def returns(self, rewards_pair: torch.Tensor) -> torch.Tensor:
        """The true ``[P, 2]`` segment returns that skip and equal compare."""
        return segment_return(_check_rewards_pair(rewards_pair), self.discount)

    def label(
        self,
        rewards_pair: torch.Tensor,
        generator: torch.Generator | None = None,
        return_scale: float | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Label pairs of segments from their true per-step rewards.

        Args:
            rewards_pair (torch.Tensor): ``[P, 2, k]`` true rewards of both segments.
            generator (torch.Generator, optional): for the noisy and mistake draws.
            return_scale (float, optional): B-Pref's margin that ``eps_skip`` and
                ``eps_equal`` multiply. Defaults to the mean return of the given segments.

        Returns:
            ``labels`` (float32 ``[P]`` in ``{0, 0.5, 1}``, 1: segment 0 preferred) and
            ``keep`` (bool ``[P]``, False for skipped queries, whose label is meaningless).
        """
        returns = self.returns(rewards_pair)
        scale = returns.mean().item() if return_scale is None else float(return_scale)
        num_pairs, _, segment_length = rewards_pair.shape

        skip_threshold = self.eps_skip * scale
        keep = torch.ones(num_pairs, dtype=torch.bool, device=rewards_pair.device)
        if skip_threshold > 0:
            keep = returns.max(dim=-1).values > skip_threshold
        equal = (returns[:, 0] - returns[:, 1]).abs() < self.eps_equal * scale

        myopic_weights = self.gamma ** torch.arange(
            segment_length - 1, -1, -1, dtype=rewards_pair.dtype, device=rewards_pair.device
        )
        judged = segment_return(rewards_pair * myopic_weights, self.discount)
        difference = judged[:, 0] - judged[:, 1]
        if math.isinf(self.beta):
            labels = (difference > 0).float() + 0.5 * (difference == 0).float()
        else:
            labels = torch.bernoulli(torch.sigmoid(self.beta * difference).float(), generator=generator)

        flip = torch.rand(num_pairs, generator=generator, device=rewards_pair.device) < self.eps_mistake
        labels = torch.where(flip, 1.0 - labels, labels)
        labels = torch.where(equal, torch.full_like(labels, 0.5), labels)
        return labels, keep


def _check_rewards_pair(rewards_pair: torch.Tensor) -> torch.Tensor:
    if rewards_pair.dim() != 3 or rewards_pair.shape[1] != 2 or not rewards_pair.is_floating_point():
        raise ValueError(
            f"rewards_pair must be a float tensor of shape [P, 2, k], got {rewards_pair.dtype} "
            f"{tuple(rewards_pair.shape)} (squeeze the trailing 1 of ('next', 'reward'))"
        )
    return rewards_pair


# B-Pref's README settings: one irrationality each, the rest as the oracle.
TEACHER_PRESETS: dict[str, Teacher] = {
    "oracle": Teacher("oracle"),
    "noisy": Teacher("noisy", beta=1.0),
    "mistake": Teacher("mistake", eps_mistake=0.1),
    "skip": Teacher("skip", eps_skip=0.1),
    "myopic": Teacher("myopic", gamma=0.9),
    "equal": Teacher("equal", eps_equal=0.1),
}


def make_teacher(name: str, **overrides) -> Teacher:
    """A preset teacher by name, with fields overridden (e.g. ``discount=0.99``).

    Examples:
        >>> make_teacher("mistake", eps_mistake=0.2)
        Teacher(name='mistake', beta=inf, gamma=1.0, eps_mistake=0.2, eps_skip=0.0, eps_equal=0.0, discount=1.0)
        >>> make_teacher("lazy")
        Traceback (most recent call last):
        ...
        ValueError: unknown teacher 'lazy'; presets: oracle, noisy, mistake, skip, myopic, equal
    """
    if name not in TEACHER_PRESETS:
        raise ValueError(f"unknown teacher {name!r}; presets: {', '.join(TEACHER_PRESETS)}")
    return dataclasses.replace(TEACHER_PRESETS[name], **overrides)


def segment_return_scale(
    episodes: TensorDictBase, segment_length: int, discount: float = 1.0
) -> float:
    """B-Pref's threshold scale: the mean return of the episodes' back-to-back segments.

    With ``discount=1`` and ``k`` dividing ``T`` this is B-Pref's
    ``mean(episode return) * k / T``.
    """
    if episodes.batch_dims != 2:
        raise ValueError(f"episodes must be a TensorDict of batch shape [E, T], got {tuple(episodes.batch_size)}")
    starts = segment_starts(episodes.batch_size[1], segment_length)
    steps = starts.unsqueeze(-1) + torch.arange(segment_length)  # [S, k]
    rewards = episodes["next", "reward"].squeeze(-1)[:, steps]  # [E, S, k]
    return segment_return(rewards, discount).mean().item()
