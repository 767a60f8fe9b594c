"""Meta-learning the reward model over tasks: MAML, first-order MAML, Reptile, iterated MAML.

The report (after [HS22]) pre-trains the reward ``r_psi`` so that a few gradient steps on a
new task's preferences adapt it. One :class:`MetaLearner` runs the four variants behind one
``outer_step``; :func:`adapt` is the report's adaptation phase. Every loss is the
Bradley-Terry loss of :class:`~pipeline.rewards.bradley_terry.BradleyTerryLoss` (on an
ensemble, the sum of the members' losses, so every member is meta-learned on its own).

A task batch is ``(support, query)``: the inner steps use the support pairs and the outer
loss the query pairs. The report's formulas use the same ``D_i`` for both; pass the same
TensorDict twice to get them.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from pipeline.rewards import RewardModel
    >>> def pairs(seed):
    ...     g = torch.Generator().manual_seed(seed)
    ...     return TensorDict({"observation": torch.randn(4, 2, 3, 39, generator=g),
    ...                        "action": torch.randn(4, 2, 3, 4, generator=g),
    ...                        "label": torch.tensor([1.0, 0.0, 1.0, 0.0])}, batch_size=[4])
    >>> learner = MetaLearner(RewardModel(hidden_dim=8), "maml", inner_lr=0.1, inner_steps=2)
    >>> metrics = learner.outer_step([(pairs(0), pairs(1)), (pairs(2), pairs(3))])
    >>> sorted(metrics.flatten_keys("/").keys())
    ['post_adaptation/accuracy', 'post_adaptation/loss_preference', 'post_adaptation/preference_nll', 'pre_adaptation/accuracy', 'pre_adaptation/loss_preference', 'pre_adaptation/preference_nll']
"""
from __future__ import annotations

import copy
from collections.abc import Sequence

import higher
import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from pipeline.rewards.bradley_terry import BradleyTerryLoss

__all__ = ["META_ALGORITHMS", "ADAPT_LAYERS", "ADAPT_OPTIMIZERS", "MetaLearner", "adapt", "meta_batch"]

META_ALGORITHMS = ("maml", "fomaml", "reptile", "iterated_maml")
_SECOND_ORDER = ("maml", "iterated_maml")
_METRICS = ("loss_preference", "preference_nll", "accuracy")


def _detached(out: TensorDictBase) -> dict[str, torch.Tensor]:
    return {name: out[name].detach() for name in _METRICS}


def _task_means(rows: list[dict[str, torch.Tensor]]) -> TensorDict:
    # nanmean: a task whose query pairs are all ties has no accuracy and is left out of its mean.
    return TensorDict({name: torch.stack([row[name] for row in rows]).nanmean() for name in _METRICS}, batch_size=[])


class MetaLearner(nn.Module):
    """One meta-update of a reward model's parameters per :meth:`outer_step`, by one of four algorithms.

    * ``"maml"`` [FAL17]: ``inner_steps`` SGD steps of step size ``inner_lr`` on the support
      pairs, unrolled by ``higher`` with ``copy_initial_weights=False`` and
      ``track_higher_grads=True``, so the query loss is differentiated through the inner steps
      (second order); the outer optimiser is Adam with step size ``outer_lr``.
    * ``"fomaml"``: the same inner loop with ``track_higher_grads=False``; the meta-gradient is
      the query loss's gradient at the adapted weights (first order).
    * ``"reptile"`` [NAS18]: ``inner_steps`` steps of ``inner_optimizer`` (SGD or Adam, the
      report's choice) from the current weights on a copy, then
      ``psi <- psi + outer_lr * mean_i(psi_i - psi)``. The report writes a sum over tasks;
      the mean keeps ``outer_lr`` (Nichol et al.'s epsilon, typically 0.1 to 1) independent
      of the number of tasks per batch. The query pairs only give the metrics.
    * ``"iterated_maml"``: the report's "iterated MAML" (iMAML in its figures; not
      Rajeswaran et al.'s implicit MAML). Its update, ``psi <- psi - beta grad_psi sum_i
      L(psi_i)`` with ``psi_i`` after ``inner_steps`` inner steps, is exactly ``"maml"``'s
      computation with several inner steps: this implementation runs the same code, and the
      name only records the report's variant in configs and logs. The report also allows Adam
      inner steps here; differentiating through Adam is not implemented, so SGD it is.

    The maml-family losses are averaged over tasks (the report sums them; Adam's steps do not
    depend on the gradient's scale, up to its eps). After :meth:`outer_step`, each parameter's
    ``.grad`` holds the meta-gradient that was applied (for Reptile ``psi - mean_i psi_i``, stepped by SGD with
    step size ``outer_lr``, which is the update above). The learner is an ``nn.Module`` so that
    its ``state_dict`` carries the reward model and any learned step sizes together.

    Args:
        reward_model (nn.Module): a :class:`~pipeline.rewards.model.RewardEnsemble` or
            :class:`~pipeline.rewards.model.RewardModel`; meta-learned in place.
        algorithm (str, optional): one of :data:`META_ALGORITHMS`. Defaults to ``"maml"``.
        inner_lr (float, optional): ``alpha``, the inner SGD step size (Reptile: the inner
            optimiser's). Defaults to 0.01.
        inner_steps (int, optional): inner steps per task, the report's ``eta``. Defaults to 1.
        outer_lr (float, optional): Adam's step size (Reptile: epsilon). Defaults to 1e-3.
        inner_optimizer (str, optional): ``"sgd"`` or ``"adam"``, Reptile's inner optimiser;
            the MAML family always takes the formulas' SGD steps. Defaults to ``"sgd"``.
        learn_inner_lr (bool, optional): learn one inner step size per parameter entry
            (Meta-SGD, as HS22 allow), ``inner_lrs``, initialised to ``inner_lr`` and
            updated by the outer Adam; second-order algorithms only. Defaults to False.
    """

    def __init__(
        self,
        reward_model: nn.Module,
        algorithm: str = "maml",
        inner_lr: float = 0.01,
        inner_steps: int = 1,
        outer_lr: float = 1e-3,
        inner_optimizer: str = "sgd",
        learn_inner_lr: bool = False,
    ):
        super().__init__()
        if algorithm not in META_ALGORITHMS:
            raise ValueError(f"algorithm must be one of {META_ALGORITHMS}, got {algorithm!r}")
        if not isinstance(inner_steps, int) or inner_steps < 1:
            raise ValueError(f"inner_steps must be an int >= 1, got {inner_steps!r}")
        for name, value in (("inner_lr", inner_lr), ("outer_lr", outer_lr)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if inner_optimizer not in ("sgd", "adam"):
            raise ValueError(f"inner_optimizer must be 'sgd' or 'adam', got {inner_optimizer!r}")
        if inner_optimizer == "adam" and algorithm != "reptile":
            raise ValueError(f"inner_optimizer='adam' is for reptile; {algorithm} takes SGD inner steps")
        if learn_inner_lr and algorithm not in _SECOND_ORDER:
            raise ValueError(f"learn_inner_lr needs a second-order algorithm {_SECOND_ORDER}, got {algorithm!r}")
        self.reward_model = reward_model
        self.algorithm = algorithm
        self.inner_lr = inner_lr
        self.inner_steps = inner_steps
        self.inner_optimizer = inner_optimizer
        self.inner_lrs = nn.ParameterList(
            [nn.Parameter(torch.full_like(p, inner_lr)) for p in reward_model.parameters()] if learn_inner_lr else []
        )
        params = list(reward_model.parameters())
        if algorithm == "reptile":
            self.outer_optimizer = torch.optim.SGD(params, lr=outer_lr)
        else:
            self.outer_optimizer = torch.optim.Adam(params + list(self.inner_lrs), lr=outer_lr)

    def forward(self, meta_batch: TensorDictBase) -> TensorDict:
        """The meta-loss of a meta-batch (see :func:`meta_batch`), for an optimiser to step on.

        Returns:
            A TensorDict with ``loss_meta``, whose gradient w.r.t. the reward model's
            parameters (and learned step sizes) is the algorithm's meta-gradient, and
            ``pre_adaptation`` (query pairs at the current weights) and ``post_adaptation``
            (query pairs after the inner steps), each the means over tasks of
            ``loss_preference``, ``preference_nll`` and ``accuracy``. For the MAML family
            ``loss_meta`` is the mean post-adaptation query loss; for Reptile it is
            ``0.5 * ||psi - mean_i psi_i||^2``, whose gradient ``psi - mean_i psi_i`` stepped
            by SGD at ``outer_lr`` is Reptile's update. One optimiser step on it is one meta-update,
            so TorchRL's ``DefaultOptimizationStepper`` runs it with :attr:`outer_optimizer`.
        """
        support, query = meta_batch["support"], meta_batch["query"]
        if support.batch_size[0] == 0:
            raise ValueError("the meta-batch has no task; an outer step needs at least one (support, query) pair")
        tasks = [(support[i], query[i]) for i in range(support.batch_size[0])]
        loss, pre, post = self._reptile(tasks) if self.algorithm == "reptile" else self._maml(tasks)
        return TensorDict({"loss_meta": loss, "pre_adaptation": _task_means(pre), "post_adaptation": _task_means(post)},
                          batch_size=[])

    def outer_step(self, task_batches: Sequence[tuple[TensorDictBase, TensorDictBase]]) -> TensorDict:
        """One meta-update from a batch of tasks, each a ``(support, query)`` pair of TensorDicts.

        Returns:
            :meth:`forward`'s ``pre_adaptation`` and ``post_adaptation`` metrics.
        """
        if len(task_batches) == 0:
            raise ValueError("task_batches is empty; outer_step needs at least one (support, query) pair")
        self.outer_optimizer.zero_grad()
        out = self(meta_batch(task_batches))
        out["loss_meta"].backward()
        self.outer_optimizer.step()
        return out.exclude("loss_meta")

    def _maml(self, task_batches) -> tuple[torch.Tensor, list, list]:
        params = list(self.reward_model.parameters())
        second_order = self.algorithm in _SECOND_ORDER
        # One group per parameter so that learned step sizes can override each group's lr.
        inner_opt = torch.optim.SGD([{"params": [p]} for p in params], lr=self.inner_lr)
        override = {"lr": list(self.inner_lrs)} if len(self.inner_lrs) else None
        outer_loss, pre, post = 0.0, [], []
        for support, query in task_batches:
            with higher.innerloop_ctx(
                self.reward_model,
                inner_opt,
                copy_initial_weights=False,
                override=override,
                track_higher_grads=second_order,
            ) as (fmodel, diffopt):
                loss_fn = BradleyTerryLoss(fmodel)
                with torch.no_grad():
                    pre.append(_detached(loss_fn(query)))
                for _ in range(self.inner_steps):
                    diffopt.step(loss_fn(support)["loss_preference"])
                if not second_order:
                    # The fast weights were detached after each step: psi + (psi_i - psi).detach() has
                    # the adapted values and passes the query loss's gradient there straight to psi.
                    fmodel.update_params([p + (fast - p).detach() for p, fast in zip(params, fmodel.parameters())])
                out = loss_fn(query)
                post.append(_detached(out))
                outer_loss = outer_loss + out["loss_preference"] / len(task_batches)
        return outer_loss, pre, post

    def _reptile(self, task_batches) -> tuple[torch.Tensor, list, list]:
        params = list(self.reward_model.parameters())
        pre_loss = BradleyTerryLoss(self.reward_model)
        mean_adapted = [torch.zeros_like(p) for p in params]
        pre, post = [], []
        for support, query in task_batches:
            with torch.no_grad():
                pre.append(_detached(pre_loss(query)))
            task_model = copy.deepcopy(self.reward_model)
            optimizer_cls = torch.optim.SGD if self.inner_optimizer == "sgd" else torch.optim.Adam
            optimizer = optimizer_cls(task_model.parameters(), lr=self.inner_lr)
            loss_fn = BradleyTerryLoss(task_model)
            for _ in range(self.inner_steps):
                optimizer.zero_grad()
                loss_fn(support)["loss_preference"].backward()
                optimizer.step()
            with torch.no_grad():
                post.append(_detached(loss_fn(query)))
                for total, adapted in zip(mean_adapted, task_model.parameters()):
                    total.add_(adapted, alpha=1.0 / len(task_batches))
        loss = sum(0.5 * (p - adapted).pow(2).sum() for p, adapted in zip(params, mean_adapted))
        return loss, pre, post


def meta_batch(task_batches: Sequence[tuple[TensorDictBase, TensorDictBase]]) -> TensorDict:
    """``(support, query)`` pairs of tasks as one TensorDict: ``support`` ``[T, S]`` and ``query`` ``[T, Q]``, batch ``[]``.

    The empty batch size makes one meta-batch count as one frame in TorchRL's ``Trainer``,
    whose frame count is then the number of outer steps.
    """
    if len(task_batches) == 0:
        raise ValueError("task_batches is empty; a meta-batch needs at least one (support, query) pair")
    return TensorDict({"support": torch.stack([support for support, _ in task_batches]),
                       "query": torch.stack([query for _, query in task_batches])}, batch_size=[])


ADAPT_OPTIMIZERS = ("sgd", "adam")
ADAPT_LAYERS = ("all", "last")  # adapt every layer, or only the last (the features stay the meta-init's)


def adapt(
    reward_model: nn.Module,
    pairs: TensorDictBase,
    steps: int,
    lr: float | Sequence[torch.Tensor],
    optimizer: str = "sgd",
    weight_decay: float = 0.0,
    layers: str = "all",
) -> nn.Module:
    """A copy of ``reward_model`` after ``steps`` full-batch steps on ``pairs``: the report's adaptation.

    ``psi <- psi - lr * grad L_pref(psi, D_new)``, repeated (``sgd``, the report's); the meta-init
    is not touched. ``adam`` takes Adam steps instead: the recipe a user would train fresh
    weights with, so that a from-scratch baseline is not held back by plain SGD.

    Args:
        reward_model (nn.Module): the meta-learned reward model.
        pairs (TensorDictBase): the new task's labelled pairs, the keys
            :class:`~pipeline.rewards.bradley_terry.BradleyTerryLoss` reads.
        steps (int): steps, ``>= 1``.
        lr (float or sequence of Tensors): one step size, or (``sgd`` only) one tensor per
            parameter (a :class:`MetaLearner`'s learned ``inner_lrs``).
        optimizer (str): one of :data:`ADAPT_OPTIMIZERS`.
        weight_decay (float): L2 coefficient on the weights, ``>= 0``.
        layers (str): one of :data:`ADAPT_LAYERS`: ``last`` steps only the parameters of the last module that
            has any (the output layer), the rest stay as the init has them.
    """
    if optimizer not in ADAPT_OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {', '.join(ADAPT_OPTIMIZERS)}, got {optimizer!r}")
    if not weight_decay >= 0:
        raise ValueError(f"weight_decay must be >= 0, got {weight_decay}")
    if layers not in ADAPT_LAYERS:
        raise ValueError(f"layers must be one of {', '.join(ADAPT_LAYERS)}, got {layers!r}")
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    if len(pairs) == 0:
        raise ValueError("pairs is empty")
    adapted = copy.deepcopy(reward_model)
    params = list(adapted.parameters())
    lrs = [lr] * len(params) if isinstance(lr, (int, float)) else [step.detach() for step in lr]
    if len(lrs) != len(params):
        raise ValueError(f"lr must be a number or {len(params)} tensors (one per parameter), got {len(lrs)}")
    frozen = []
    if layers == "last":  # the last module holding parameters is the output layer
        head = [m for m in adapted.modules() if next(m.parameters(recurse=False), None) is not None][-1]
        stepped = {id(p) for p in head.parameters(recurse=False)}
        frozen = [p for p in params if id(p) not in stepped]
        params, lrs = map(list, zip(*[(p, step) for p, step in zip(params, lrs) if id(p) in stepped]))
    if isinstance(lr, (int, float)) and not lr > 0:
        raise ValueError(f"lr must be > 0, got {lr}")
    for p in frozen:
        p.requires_grad_(False)
    loss_fn = BradleyTerryLoss(adapted)
    if optimizer == "adam":
        if not isinstance(lr, (int, float)):
            raise ValueError("optimizer adam takes one lr, not per-parameter step sizes")
        adam = torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)
        for _ in range(steps):
            adam.zero_grad()
            loss_fn(pairs)["loss_preference"].backward()
            adam.step()
    else:
        for _ in range(steps):
            grads = torch.autograd.grad(loss_fn(pairs)["loss_preference"], params)
            with torch.no_grad():
                for p, grad, step in zip(params, grads, lrs):
                    p.sub_(step * (grad + weight_decay * p) if weight_decay else step * grad)
    for p in frozen:
        p.requires_grad_(True)
    return adapted
