"""Segments of recorded episodes, and pairs of segments for a teacher to compare.

Preferences are asked about short segments rather than whole episodes or single steps
(the report, after [WFT12]): a segment is ``k`` consecutive steps of one episode and is
named by ``(episode index, start step)``, so a pair of segments is four integers and the
tensors are gathered from the episodes only when needed. Episodes are a TensorDict of
batch shape ``[E, T]`` with TorchRL keys (``observation``, ``action``, ``("next", "reward")``,
...), all from one task: pairs are only ever drawn within a task.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> episodes = TensorDict(
    ...     {"observation": torch.zeros(4, 100, 39), "action": torch.zeros(4, 100, 4),
    ...      "next": {"reward": torch.ones(4, 100, 1)}},
    ...     batch_size=[4, 100],
    ... )
    >>> pairs = sample_pairs(episodes, num_pairs=8, segment_length=25, generator=torch.Generator().manual_seed(0))
    >>> pairs["episode_index"].shape, pairs["start"].shape
    (torch.Size([8, 2]), torch.Size([8, 2]))
    >>> segments = gather_segments(episodes, pairs, segment_length=25)
    >>> segments["observation"].shape, segment_return(segments["next", "reward"].squeeze(-1))[0]
    (torch.Size([8, 2, 25, 39]), tensor([25., 25.]))
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

__all__ = [
    "DEFAULT_SEGMENT_LENGTH",
    "HS22_DISCOUNT",
    "SEGMENT_KEYS",
    "segment_starts",
    "sample_pairs",
    "gather_segments",
    "segment_return",
]

DEFAULT_SEGMENT_LENGTH = 25  # the report's k; 50 is the other length it uses
HS22_DISCOUNT = 0.99  # HS22 compares discounted segment returns; the report sums them
SEGMENT_KEYS: tuple[NestedKey, ...] = ("observation", "action", ("next", "reward"))


def _episode_shape(episodes: TensorDictBase) -> tuple[int, int]:
    if not isinstance(episodes, TensorDictBase) or episodes.batch_dims != 2:
        shape = tuple(episodes.batch_size) if isinstance(episodes, TensorDictBase) else type(episodes).__name__
        raise ValueError(f"episodes must be a TensorDict of batch shape [E, T], got {shape}")
    num_episodes, num_steps = episodes.batch_size
    return num_episodes, num_steps


def _check_segment_length(segment_length: int, num_steps: int) -> None:
    if not 1 <= segment_length <= num_steps:
        raise ValueError(
            f"segment_length must be in [1, {num_steps}] (the episode length), got {segment_length}"
        )


def segment_starts(num_steps: int, segment_length: int = DEFAULT_SEGMENT_LENGTH, stride: int | None = None) -> torch.Tensor:
    """Start steps of the segments an episode of ``num_steps`` steps is cut into.

    ``stride=None`` (the report's cut) gives back-to-back segments, ``0, k, 2k, ...``;
    ``stride=1`` allows every start, as PEBBLE / B-Pref sample them. Steps past the
    last whole segment are not used.

    Examples:
        >>> segment_starts(10, 3)
        tensor([0, 3, 6])
        >>> segment_starts(10, 3, stride=4)
        tensor([0, 4])
    """
    _check_segment_length(segment_length, num_steps)
    stride = segment_length if stride is None else stride
    if stride < 1:
        raise ValueError(f"stride must be >= 1 or None (back-to-back segments), got {stride}")
    return torch.arange(0, num_steps - segment_length + 1, stride)


def sample_pairs(
    episodes: TensorDictBase,
    num_pairs: int,
    segment_length: int = DEFAULT_SEGMENT_LENGTH,
    generator: torch.Generator | None = None,
    stride: int | None = None,
) -> TensorDict:
    """Draw ``num_pairs`` pairs of distinct segments uniformly from one task's episodes.

    Each side is uniform over the ``E * len(segment_starts(T, k, stride))`` segments and
    the two sides of a pair are never the same segment (a pair with itself tells nothing).

    Args:
        episodes (TensorDictBase): one task's episodes, batch shape ``[E, T]``; only its
            shape is read.
        num_pairs (int): how many pairs, ``>= 1``.
        segment_length (int, optional): ``k``, in ``[1, T]``. Defaults to 25.
        generator (torch.Generator, optional): source of randomness. Defaults to torch's global one.
        stride (int, optional): spacing of the allowed starts, see :func:`segment_starts`.
            Defaults to ``None`` (back-to-back segments).

    Returns:
        A TensorDict of batch ``[P]`` with ``episode_index`` and ``start`` (int64, ``[P, 2]``).
    """
    num_episodes, num_steps = _episode_shape(episodes)
    if num_pairs < 1:
        raise ValueError(f"num_pairs must be >= 1, got {num_pairs}")
    starts = segment_starts(num_steps, segment_length, stride)
    num_segments = num_episodes * len(starts)
    if num_segments < 2:
        raise ValueError(
            f"a pair needs 2 distinct segments; {num_episodes} episode(s) of {num_steps} steps "
            f"hold {num_segments} segment of length {segment_length}"
        )
    first = torch.randint(num_segments, (num_pairs,), generator=generator)
    # Shifting by 1..N-1 (mod N) makes the second side uniform over the other segments.
    second = (first + 1 + torch.randint(num_segments - 1, (num_pairs,), generator=generator)) % num_segments
    flat = torch.stack([first, second], dim=-1)
    return TensorDict(
        {"episode_index": flat // len(starts), "start": starts[flat % len(starts)]},
        batch_size=[num_pairs],
    )


def gather_segments(
    episodes: TensorDictBase,
    pairs: TensorDictBase,
    segment_length: int = DEFAULT_SEGMENT_LENGTH,
    keys: Sequence[NestedKey] = SEGMENT_KEYS,
) -> TensorDict:
    """The segments' tensors, ``[P, 2, k, ...]``, in one indexing call.

    Args:
        episodes (TensorDictBase): the task's episodes, batch shape ``[E, T]``.
        pairs (TensorDictBase): batch ``[P]`` with ``episode_index`` and ``start`` ``[P, 2]``
            (from :func:`sample_pairs` or a stored query table).
        segment_length (int, optional): ``k``. Defaults to 25.
        keys (sequence of NestedKey, optional): entries of ``episodes`` to gather.
            Defaults to :data:`SEGMENT_KEYS` (observation, action, next reward).

    Returns:
        A TensorDict of batch ``[P]``: the entries of ``pairs`` and the gathered ones,
        each ``[P, 2, k, *feature_shape]``.
    """
    num_episodes, num_steps = _episode_shape(episodes)
    _check_segment_length(segment_length, num_steps)
    episode_index, start = pairs["episode_index"], pairs["start"]
    if episode_index.shape != (*pairs.batch_size, 2) or start.shape != episode_index.shape:
        raise ValueError(
            f"pairs must hold episode_index and start of shape [P, 2], got "
            f"{tuple(episode_index.shape)} and {tuple(start.shape)}"
        )
    if episode_index.numel() and not (0 <= episode_index.min() and episode_index.max() < num_episodes):
        raise ValueError(
            f"episode_index must be in [0, {num_episodes}), got values in "
            f"[{episode_index.min().item()}, {episode_index.max().item()}]"
        )
    if start.numel() and not (0 <= start.min() and start.max() <= num_steps - segment_length):
        raise ValueError(
            f"start must be in [0, {num_steps - segment_length}] for segments of length {segment_length} "
            f"in episodes of {num_steps} steps, got values in [{start.min().item()}, {start.max().item()}]"
        )
    steps = start.unsqueeze(-1) + torch.arange(segment_length)  # [P, 2, k]
    gathered = episodes.select(*keys)[episode_index.unsqueeze(-1).expand_as(steps), steps]
    gathered.batch_size = pairs.batch_size
    return pairs.copy().update(gathered)


def segment_return(rewards: torch.Tensor, discount: float = 1.0) -> torch.Tensor:
    """``sum_t discount**t * r_t`` over the last dim: the report's sum (1.0) or HS22's (0.99).

    Examples:
        >>> segment_return(torch.tensor([1.0, 1.0, 1.0]), discount=0.5)
        tensor(1.7500)
    """
    if not 0.0 < discount <= 1.0:
        raise ValueError(f"discount must be in (0, 1], got {discount}")
    weights = discount ** torch.arange(rewards.shape[-1], dtype=rewards.dtype, device=rewards.device)
    return (rewards * weights).sum(-1)
