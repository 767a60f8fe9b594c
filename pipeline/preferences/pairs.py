"""Labelled pairs of one task's episodes, as every reward job draws them: a held-out split of the episodes,
then pairs among a subset of them, labelled by a teacher and stored as a query table.

train-reward, pretrain and adapt draw with these, so one seed gives the same split and pairs in each.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from pipeline.preferences.queries import QueryTable
from pipeline.preferences.segments import gather_segments, sample_pairs
from pipeline.preferences.teachers import Teacher, segment_return_scale

__all__ = ["split_episodes", "label_pairs"]


def split_episodes(num_episodes: int, heldout_fraction: float, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Sorted training and held-out episode indices, ``round(fraction * E)`` (at least 1) held out.

    Examples:
        >>> train, heldout = split_episodes(10, 0.2, torch.Generator().manual_seed(0))
        >>> len(train), len(heldout), sorted(train.tolist() + heldout.tolist()) == list(range(10))
        (8, 2, True)
    """
    num_heldout = max(1, round(heldout_fraction * num_episodes))
    if num_heldout >= num_episodes:
        raise ValueError(f"heldout_episode_fraction={heldout_fraction} leaves no training episode out of {num_episodes}")
    order = torch.randperm(num_episodes, generator=generator)
    return order[num_heldout:].sort().values, order[:num_heldout].sort().values


def label_pairs(
    episodes: TensorDictBase,
    episode_index: torch.Tensor,
    num_pairs: int,
    segment_length: int,
    teacher: Teacher,
    task: str,
    generator: torch.Generator,
) -> QueryTable:
    """Draw pairs among ``episodes[episode_index]``, label them with ``teacher``, drop skipped ones.

    The table names episodes by their index in ``episodes`` (the whole task), so it can be
    gathered from the same loaded task later. B-Pref's threshold scale is the mean segment
    return of the episodes the pairs are drawn from.
    """
    shape_only = TensorDict({}, batch_size=[len(episode_index), episodes.batch_size[1]])
    pairs = sample_pairs(shape_only, num_pairs, segment_length, generator)
    pairs["episode_index"] = episode_index[pairs["episode_index"]]
    rewards = gather_segments(episodes, pairs, segment_length, keys=[("next", "reward")])["next", "reward"].squeeze(-1)
    scale = segment_return_scale(episodes.select(("next", "reward"))[episode_index], segment_length, teacher.discount)
    labels, keep = teacher.label(rewards, generator, return_scale=scale)
    if not keep.any():
        raise ValueError(f"teacher {teacher.name!r} skipped all {num_pairs} pairs; ask for more pairs or another teacher")
    return QueryTable.from_pairs(task, pairs[keep], segment_length, labels[keep], teacher=teacher.name)
