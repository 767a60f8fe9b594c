"""Bradley-Terry preference loss, and the PEBBLE-style reward-model training loop.

The report's loss: with ``z = sum_t r(s^0_t, a^0_t) - sum_t r(s^1_t, a^1_t)``,
``P[segment 0 preferred] = sigmoid(z)`` (Bradley-Terry) and the loss is the binary
cross-entropy against the label ``y`` (1: segment 0 preferred, 0.5: equally preferable,
which B-Pref's soft-label training also uses). Every ensemble member gets its own loss and
the losses are summed, so each member's gradient is exactly that of its own loss (PEBBLE's
``loss += curr_loss``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import nn
from torchrl.objectives import LossModule
from tqdm.auto import tqdm

__all__ = ["BradleyTerryLoss", "evaluate_reward_model", "fit_epoch", "train_reward_model"]


class BradleyTerryLoss(LossModule):
    """Bradley-Terry cross-entropy on pairs of segments, one term per ensemble member.

    Args:
        reward_model (nn.Module): ``forward(obs, action)`` returning ``[M, *B, 1]`` (a
            :class:`~pipeline.rewards.model.RewardEnsemble`) or ``[*B, 1]`` (one member,
            e.g. a :class:`~pipeline.rewards.model.RewardModel`).

    The input is a TensorDict of batch ``[P]`` with ``observation`` ``[P, 2, k, obs_dim]``,
    ``action`` ``[P, 2, k, action_dim]``, ``label`` ``[P]`` in ``[0, 1]`` and optionally
    ``weight``: ``[P]`` (e.g. a teacher's keep mask, 0 drops a pair) or ``[P, M]`` (a
    bootstrap count per member). The output holds ``loss_preference`` (summed over members),
    and detached ``preference_nll`` (mean per-pair loss of a member, comparable across
    ensemble sizes: log 2 for a model that cannot tell) and ``accuracy`` (the predicted
    preference is the label's, over members and pairs with a strict label; nan if none).

    Examples:
        >>> from pipeline.rewards.model import RewardEnsemble
        >>> loss = BradleyTerryLoss(RewardEnsemble(hidden_dim=8, num_members=2))
        >>> batch = TensorDict(
        ...     {"observation": torch.zeros(4, 2, 5, 39), "action": torch.zeros(4, 2, 5, 4),
        ...      "label": torch.tensor([1.0, 0.0, 0.5, 1.0])},
        ...     batch_size=[4],
        ... )
        >>> out = loss(batch)
        >>> round(out["loss_preference"].item(), 4), round(out["preference_nll"].item(), 4)
        (1.3863, 0.6931)
        >>> loss.set_keys(label="teacher_label")
        >>> loss.tensor_keys.label
        'teacher_label'
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads; remap them with ``set_keys``.

        Attributes:
            observation (NestedKey): segment observations. Defaults to ``"observation"``.
            action (NestedKey): segment actions. Defaults to ``"action"``.
            label (NestedKey): preference for segment 0. Defaults to ``"label"``.
            weight (NestedKey): optional per-pair (or per-pair-and-member) weight. Defaults to ``"weight"``.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        label: NestedKey = "label"
        weight: NestedKey = "weight"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_preference", "preference_nll", "accuracy"]

    def __init__(self, reward_model: nn.Module):
        super().__init__()
        self.reward_model = reward_model

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator: nothing to forward

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return [keys.observation, keys.action, keys.label]

    def logits(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``[M, P]``: summed reward of segment 0 minus that of segment 1, per member."""
        obs = tensordict.get(self.tensor_keys.observation)
        action = tensordict.get(self.tensor_keys.action)
        if obs.dim() != 4 or obs.shape[1] != 2:
            raise ValueError(f"observation must have shape [P, 2, k, obs_dim], got {tuple(obs.shape)}")
        rewards = self.reward_model(obs, action)
        if rewards.dim() == 4:  # a single model: one member
            rewards = rewards.unsqueeze(0)
        returns = rewards.squeeze(-1).sum(-1)  # [M, P, 2]
        return returns[..., 0] - returns[..., 1]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        label = tensordict.get(self.tensor_keys.label)
        if label.shape != tensordict.batch_size or not ((label >= 0) & (label <= 1)).all():
            raise ValueError(
                f"label must be of shape {tuple(tensordict.batch_size)} with values in [0, 1], "
                f"got shape {tuple(label.shape)}, values in [{label.min().item()}, {label.max().item()}]"
            )
        logits = self.logits(tensordict)
        label = label.to(logits.dtype)  # the model's precision (float64 in the gradient tests)
        num_members, num_pairs = logits.shape
        weight = tensordict.get(self.tensor_keys.weight, None)
        if weight is None:
            weight = torch.ones_like(logits)
        elif weight.shape == (num_pairs,):
            weight = weight.to(logits.dtype).expand(num_members, num_pairs)
        elif weight.shape == (num_pairs, num_members):
            weight = weight.to(logits.dtype).T
        else:
            raise ValueError(
                f"weight must have shape [{num_pairs}] or [{num_pairs}, {num_members}] (pairs, members), "
                f"got {tuple(weight.shape)}"
            )

        pair_loss = F.binary_cross_entropy_with_logits(logits, label.expand_as(logits), reduction="none")
        member_loss = (weight * pair_loss).sum(-1) / weight.sum(-1).clamp_min(torch.finfo(weight.dtype).tiny)

        with torch.no_grad():
            strict = weight * (label != 0.5)
            correct = (logits > 0) == (label > 0.5)
            accuracy = (strict * correct).sum() / strict.sum()
        return TensorDict(
            {
                "loss_preference": member_loss.sum(),
                "preference_nll": member_loss.detach().mean(),
                "accuracy": accuracy,
            },
            batch_size=[],
        )


class _MetricMeans:
    """Means of per-batch loss outputs over pairs; accuracy weighted by each batch's strict pairs."""

    def __init__(self, label_key: NestedKey):
        self.label_key = label_key
        self.sums = {"loss_preference": 0.0, "preference_nll": 0.0, "accuracy": 0.0}
        self.pairs = self.strict = 0

    def add(self, out: TensorDictBase, batch: TensorDictBase) -> None:
        strict = int((batch.get(self.label_key) != 0.5).sum())
        self.sums["loss_preference"] += out["loss_preference"].item() * len(batch)
        self.sums["preference_nll"] += out["preference_nll"].item() * len(batch)
        if strict:
            self.sums["accuracy"] += out["accuracy"].item() * strict
        self.pairs += len(batch)
        self.strict += strict

    def result(self) -> TensorDict:
        """The means; NaN where there was nothing to average (no pair, or for accuracy no strict pair)."""
        means = {name: value / self.pairs if self.pairs else float("nan") for name, value in self.sums.items()}
        means["accuracy"] = self.sums["accuracy"] / self.strict if self.strict else float("nan")
        return TensorDict({name: torch.tensor(value) for name, value in means.items()}, batch_size=[])


def evaluate_reward_model(reward_model: nn.Module, pairs: TensorDictBase, batch_size: int = 256) -> TensorDict:
    """The loss outputs over all of ``pairs``, computed in chunks of ``batch_size`` without gradients."""
    loss_fn = BradleyTerryLoss(reward_model)
    means = _MetricMeans(loss_fn.tensor_keys.label)
    with torch.no_grad():
        for chunk in pairs.split(batch_size):
            means.add(loss_fn(chunk), chunk)
    return means.result()


def fit_epoch(
    loss_fn: BradleyTerryLoss,
    optimizer: torch.optim.Optimizer,
    pairs: TensorDictBase,
    batch_size: int,
    generator: torch.Generator,
) -> TensorDict:
    """One pass of optimiser steps over ``pairs`` in shuffled minibatches; the steps' mean metrics."""
    means = _MetricMeans(loss_fn.tensor_keys.label)
    for index in torch.randperm(len(pairs), generator=generator).split(batch_size):
        batch = pairs[index]
        out = loss_fn(batch)
        optimizer.zero_grad()
        out["loss_preference"].backward()
        optimizer.step()
        means.add(out, batch)
    return means.result()


def train_reward_model(
    model: nn.Module,
    train_pairs: TensorDictBase,
    val_pairs: TensorDictBase | None,
    epochs: int,
    batch_size: int = 128,
    lr: float = 3e-4,
    seed: int = 0,
    progress: bool = True,
    bootstrap: bool = False,
) -> TensorDict:
    """Train a reward model from scratch on labelled pairs: the PEBBLE-style baseline.

    Adam on the summed Bradley-Terry loss, shuffled minibatches each epoch.

    Args:
        model (nn.Module): a :class:`~pipeline.rewards.model.RewardEnsemble` (or one member).
        train_pairs (TensorDictBase): batch ``[P]``, the keys :class:`BradleyTerryLoss` reads.
        val_pairs (TensorDictBase or None): held-out pairs evaluated after each epoch.
        epochs (int): passes over ``train_pairs``.
        batch_size (int, optional): pairs per step. Defaults to 128 (PEBBLE's).
        lr (float, optional): Adam's step size. Defaults to 3e-4 (PEBBLE's).
        seed (int, optional): seeds shuffling and the bootstrap. Defaults to 0.
        progress (bool, optional): show a tqdm bar. Defaults to True.
        bootstrap (bool, optional): each member trains on its own resample (with
            replacement) of ``train_pairs``, drawn once, as a per-member ``weight``. Defaults to False.

    Returns:
        A TensorDict of batch ``[epochs]`` with ``train`` (means over the epoch's steps) and,
        with ``val_pairs``, ``val`` (after the epoch): each ``loss_preference``,
        ``preference_nll`` and ``accuracy``; ``flatten_keys("/")`` gives ``train/accuracy``, ...
    """
    for name, value in (("epochs", epochs), ("batch_size", batch_size)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if not lr > 0:
        raise ValueError(f"lr must be > 0, got {lr}")
    if len(train_pairs) == 0:
        raise ValueError("train_pairs is empty")
    loss_fn = BradleyTerryLoss(model)
    for name, pairs in (("train_pairs", train_pairs), ("val_pairs", val_pairs)):
        missing = [] if pairs is None else [key for key in loss_fn.in_keys if key not in pairs.keys(True)]
        if missing:
            raise ValueError(f"{name} lacks {missing}; the loss reads {loss_fn.in_keys}")
    generator = torch.Generator().manual_seed(seed)
    train_pairs = train_pairs.copy()
    if bootstrap:
        num_members = getattr(model, "num_members", None)
        if num_members is None:
            raise ValueError(f"bootstrap needs an ensemble with num_members, got {type(model).__name__}")
        num_pairs = len(train_pairs)
        draws = torch.randint(num_pairs, (num_pairs, num_members), generator=generator)
        counts = torch.zeros(num_pairs, num_members).scatter_add_(0, draws, torch.ones(num_pairs, num_members))
        weight = train_pairs.get(loss_fn.tensor_keys.weight, None)
        if weight is not None:
            counts = counts * weight.float().reshape(num_pairs, -1)
        train_pairs.set(loss_fn.tensor_keys.weight, counts)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)

    history = []
    bar = tqdm(range(epochs), desc="reward model", disable=not progress)
    for _ in bar:
        epoch = TensorDict({"train": fit_epoch(loss_fn, optimizer, train_pairs, batch_size, generator)}, batch_size=[])
        if val_pairs is not None:
            epoch["val"] = evaluate_reward_model(model, val_pairs, batch_size)
            bar.set_postfix(val_accuracy=f"{epoch['val', 'accuracy'].item():.3f}")
        history.append(epoch)
    return torch.stack(history)
