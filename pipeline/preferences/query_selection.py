"""Which candidate pairs to ask the teacher about: uniform, ensemble disagreement, entropy.

HS22 pick the adaptation queries by the disagreement of the reward ensemble [Dan+15], the
step the report left out for lack of time; ``rewardpipe adapt`` and SAC's online feedback
(PEBBLE's loop, :mod:`pipeline.rl.feedback`) choose with the same functions. All three scores
are computed in one forward pass of the candidates, from ``P[sigma0 > sigma1] = sigmoid(logit)``
per member:

* ``"uniform"``: ``k`` candidates without replacement, from ``generator``;
* ``"disagreement"``: the ``k`` largest standard deviations over members of ``P`` (PEBBLE's
  ensemble disagreement);
* ``"entropy"``: the ``k`` largest binary entropies of the members' mean ``P``.

Ties keep the candidates' order (a stable sort), so a selection is reproducible.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from pipeline.rewards import RewardEnsemble
    >>> g = torch.Generator().manual_seed(0)
    >>> candidates = TensorDict({"observation": torch.randn(6, 2, 3, 39, generator=g),
    ...                          "action": torch.randn(6, 2, 3, 4, generator=g)}, batch_size=[6])
    >>> select_queries(RewardEnsemble(hidden_dim=8, num_members=3), candidates, 2, "disagreement").shape
    torch.Size([2])
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn

from pipeline.rewards.bradley_terry import BradleyTerryLoss

__all__ = ["QUERY_METHODS", "query_scores", "select_queries"]

QUERY_METHODS = ("uniform", "disagreement", "entropy")


def query_scores(ensemble: nn.Module, candidate_pairs: TensorDictBase, method: str) -> torch.Tensor:
    """``[P]``: how informative each candidate is by ``method`` (``"disagreement"`` or ``"entropy"``), higher first."""
    with torch.no_grad():
        prob = torch.sigmoid(BradleyTerryLoss(ensemble).logits(candidate_pairs))  # [M, P]
    if method == "disagreement":
        return prob.std(0, correction=0)  # population std: one member gives 0, not NaN
    if method == "entropy":
        mean = prob.mean(0)
        return -(torch.xlogy(mean, mean) + torch.xlogy(1 - mean, 1 - mean))
    raise ValueError(f"method must be 'disagreement' or 'entropy' to score queries, got {method!r}")


def select_queries(
    ensemble: nn.Module,
    candidate_pairs: TensorDictBase,
    k: int,
    method: str,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Indices (int64 ``[k]``) of the ``k`` candidates to label, most informative first.

    Args:
        ensemble (nn.Module): a :class:`~pipeline.rewards.model.RewardEnsemble` (or a single
            model: one member, zero disagreement).
        candidate_pairs (TensorDictBase): batch ``[P]`` with ``observation`` ``[P, 2, k, obs_dim]``
            and ``action``; unused by ``"uniform"`` except for ``P``.
        k (int): how many, in ``[1, P]``.
        method (str): one of :data:`QUERY_METHODS`.
        generator (torch.Generator, optional): the draw of ``"uniform"``. Defaults to torch's global one.
    """
    if method not in QUERY_METHODS:
        raise ValueError(f"method must be one of {', '.join(QUERY_METHODS)}, got {method!r}")
    num_candidates = len(candidate_pairs)
    if not 1 <= k <= num_candidates:
        raise ValueError(f"k={k} queries asked of {num_candidates} candidate pairs; k must be in [1, {num_candidates}]")
    if method == "uniform":
        return torch.randperm(num_candidates, generator=generator)[:k]
    scores = query_scores(ensemble, candidate_pairs, method)
    return torch.sort(scores, descending=True, stable=True).indices[:k]
