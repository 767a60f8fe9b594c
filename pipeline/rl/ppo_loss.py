"""TorchRL's ClipPPOLoss with a forward on plain tensors: the same losses, a fraction of the bookkeeping.

A PPO run takes 320 minibatch steps of 64 frames per batch (CleanRL's sizes). On such
small minibatches TorchRL's forward costs more in TensorDict work (a clone, a
distribution object, several ``get``/``set`` and a ``named_apply`` over its outputs, four
diagnostics nobody plots) than in the networks' arithmetic (``benchmarks/ppo_speed.py``).
:class:`LeanClipPPOLoss` keeps all of :class:`~torchrl.objectives.ClipPPOLoss` that other
parts read (parameters, ``tensor_keys``, the clip bounds, the coefficients) and replaces
only ``forward``: the clipped surrogate, the clipped value loss, the entropy bonus when
it is on, and the diagnostics that training logs (``clip_fraction``, ``kl_approx``,
``explained_variance``). Its losses equal ClipPPOLoss's (tests/test_ppo.py).
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import IndependentNormal
from torchrl.objectives import ClipPPOLoss

from pipeline.rl.models import LOG_SQRT_2PI, gaussian_log_prob

__all__ = ["LeanClipPPOLoss", "make_ppo_loss"]

_EPS = torch.finfo(torch.float).resolution  # TorchRL's floor of the advantage std


class LeanClipPPOLoss(ClipPPOLoss):
    """:class:`~torchrl.objectives.ClipPPOLoss` (``l2`` value loss, no delayed actor) whose forward works on tensors.

    It reads ``observation``, the action, its sample log-probability, ``advantage``,
    ``value_target`` and (with ``clip_value``) the old ``state_value``, and returns
    ``loss_objective``, ``loss_critic``, ``loss_entropy`` and ``entropy`` (with the entropy
    bonus), ``clip_fraction``, ``kl_approx`` and ``explained_variance``. The actor must be
    a ``ProbabilisticActor`` whose module maps ``observation`` to ``loc`` and ``scale`` of an
    ``IndependentNormal``, the critic a ``ValueOperator`` (:func:`~pipeline.rl.models.make_actor`
    with ``distribution="normal"``, :func:`~pipeline.rl.models.make_critic`).
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if (self.actor_network[-1].distribution_class is not IndependentNormal or self.loss_critic_type != "l2"
                or self.delay_actor or self.functional or self.normalize_advantage_exclude_dims
                or self.advantage_norm is not None or self.max_importance_ratio is not None):
            raise ValueError("LeanClipPPOLoss computes ClipPPOLoss for an IndependentNormal actor, the l2 value loss, "
                             "no delayed actor, not functional, a whole-minibatch advantage standardisation")

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        observation, action = tensordict.get("observation"), tensordict.get(keys.action)
        previous_log_prob, advantage = tensordict.get(keys.sample_log_prob), tensordict.get(keys.advantage)
        if self.normalize_advantage and advantage.numel() > 1:
            advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(_EPS)

        loc, scale = self.actor_network.module[0].module(observation)  # observation -> (loc, scale)
        log_prob = gaussian_log_prob(action, loc, scale)
        log_weight = (log_prob - previous_log_prob).unsqueeze(-1)
        clipped_log_weight = log_weight.clamp(*self._clip_bounds)
        gain = torch.minimum(log_weight.exp() * advantage, clipped_log_weight.exp() * advantage)
        out = {
            "loss_objective": -gain.mean(),
            "clip_fraction": (clipped_log_weight != log_weight).to(log_weight.dtype).mean().detach(),
            "kl_approx": (previous_log_prob - log_prob).mean().detach(),
        }
        if self.entropy_bonus:
            entropy = (0.5 + LOG_SQRT_2PI + scale.log()).sum(-1)  # the Gaussian's, summed over action dims
            out["entropy"] = entropy.detach().mean()
            out["loss_entropy"] = -self.entropy_coeff * entropy.mean()

        target = tensordict.get(keys.value_target)
        value = self.critic_network.module(observation)
        loss_value = (target - value) ** 2
        if self.clip_value is not None:
            old_value = tensordict.get(keys.value)
            clipped_value = old_value + (value - old_value).clamp(-self.clip_value, self.clip_value)
            loss_value = torch.maximum(loss_value, (target - clipped_value) ** 2)
        out["loss_critic"] = self.critic_coeff * loss_value.mean()
        with torch.no_grad():
            residual = torch.var(target - value, correction=0, dim=0)
            eps = torch.finfo(target.dtype).eps  # TorchRL's
            out["explained_variance"] = 1.0 - residual / (torch.var(target, correction=0, dim=0) + eps)
        return TensorDict(out)


def make_ppo_loss(actor, critic, distribution: str, **kwargs) -> ClipPPOLoss:
    """:class:`LeanClipPPOLoss` for CleanRL's Gaussian actor, TorchRL's ClipPPOLoss for a squashed one."""
    loss_class = LeanClipPPOLoss if distribution == "normal" else ClipPPOLoss
    return loss_class(actor, critic, loss_critic_type="l2", functional=False, **kwargs)
