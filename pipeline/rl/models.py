"""Actor and critic of the on-policy agents: CleanRL's MLPs as TorchRL modules.

CleanRL's ``ppo_continuous_action`` uses two separate 64-64 tanh MLPs with orthogonal
initialisation (gain sqrt(2) in hidden layers, 0.01 on the action mean, 1 on the value)
and a Gaussian policy whose log-std is one learned vector that does not depend on the
state. The same networks are built here as a :class:`~torchrl.modules.ProbabilisticActor`
(``observation`` -> ``loc``, ``scale`` -> ``action``, ``action_log_prob``) and a
:class:`~torchrl.modules.ValueOperator` (``observation`` -> ``state_value``), both
optionally behind one shared :class:`RunningNorm` (CleanRL's observation normalisation).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, InteractionType, TensorDictModule, interaction_type
from torch import nn
from torchrl.data import TensorSpec
from torchrl.modules import IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator

__all__ = ["ACTIVATIONS", "DISTRIBUTIONS", "GaussianActor", "RunningNorm", "check_model_config", "gaussian_log_prob", "make_actor", "make_critic"]

LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


def gaussian_log_prob(value: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """Log-density of a diagonal Gaussian, summed over the last dim: ``torch.distributions.Normal``'s formula."""
    return (-((value - loc) ** 2) / (2 * scale**2) - scale.log() - LOG_SQRT_2PI).sum(-1)

#: activation name in the config -> module class.
ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
#: ``normal``: CleanRL's Gaussian, actions clipped by the env; ``tanh_normal``: squashed into the bounds.
DISTRIBUTIONS = ("normal", "tanh_normal")


def check_model_config(cfg) -> None:
    """One-line errors for a ``model`` section's widths and activation (PPO's and SAC's networks)."""
    if not cfg.hidden_sizes or min(cfg.hidden_sizes) < 1:
        raise ValueError(f"model.hidden_sizes must be non-empty positive widths, got {list(cfg.hidden_sizes)}")
    if cfg.activation not in ACTIVATIONS:
        raise ValueError(f"model.activation must be one of {', '.join(ACTIVATIONS)}, got {cfg.activation!r}")


class RunningNorm(nn.Module):
    """Standardises inputs by the running mean and variance of all that :meth:`update` saw, then clips.

    This is gymnasium's ``NormalizeObservation`` (CleanRL wraps its envs in it) as the
    first layer of the networks: the statistics are buffers of the policy, so
    checkpoints carry them and evaluation envs need no copy of them. They change only
    through :meth:`update`, which the trainer calls once per batch after the batch's
    optimisation steps, so the log-probabilities of a batch's actions are recomputed
    under the statistics that produced them. The update is the float64 parallel
    (Chan et al.) one of gymnasium's ``RunningMeanStd``: no negative variance from
    round-off on near-constant coordinates (``E[x^2] - E[x]^2`` in float32, as in
    TorchRL's ``VecNormV2``, gives NaN on some of Meta-World's). The forward pass reads
    float32 copies of the mean and scale, refreshed whenever the statistics change (an
    update, a loaded state dict): it runs at every step and twice per minibatch, and
    float64 arithmetic on float32 observations costs it ~3x (~14 us a call).

    Args:
        shape (int or tuple of int): the shape of one input (its trailing dimensions).
        clip (float, optional): outputs are clipped to ``[-clip, clip]``. Defaults to ``None`` (no clip).
        epsilon (float, optional): added to the variance. Defaults to ``1e-8``.

    Examples:
        >>> import torch
        >>> norm = RunningNorm(2, clip=10.0)
        >>> norm.update(torch.tensor([[1.0, 5.0], [3.0, 5.0]]))
        >>> norm.mean, norm.var  # gymnasium's prior (count 1e-4 at mean 0, variance 1) barely shows
        (tensor([1.9999, 4.9998], dtype=torch.float64), tensor([1.0002, 0.0013], dtype=torch.float64))
        >>> norm(torch.tensor([3.0, 5.0]))
        tensor([1.0000, 0.0069])
    """

    def __init__(self, shape: int | tuple[int, ...], clip: float | None = None, epsilon: float = 1e-8):
        super().__init__()
        self.shape = torch.Size([shape] if isinstance(shape, int) else shape)
        self.clip, self.epsilon = clip, epsilon
        # gymnasium's RunningMeanStd starts from count 1e-4, mean 0, variance 1.
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(self.shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(self.shape, dtype=torch.float64))
        self.register_buffer("_forward_mean", torch.zeros(self.shape), persistent=False)  # float32 copies
        self.register_buffer("_forward_scale", torch.ones(self.shape), persistent=False)
        self._refresh_forward()

    @torch.no_grad()
    def _refresh_forward(self) -> None:
        self._forward_mean.copy_(self.mean)
        self._forward_scale.copy_(self.scale)

    def _load_from_state_dict(self, *args, **kwargs) -> None:
        super()._load_from_state_dict(*args, **kwargs)
        self._refresh_forward()  # the loaded statistics, also in the float32 copies

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Add the samples ``x`` (shape ``[..., *shape]``) to the statistics, in place."""
        x = x.detach().to(torch.float64).reshape(-1, *self.shape)
        batch_mean, batch_var, batch_count = x.mean(0), x.var(0, correction=0), x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + batch_count
        m2 = self.var * self.count + batch_var * batch_count
        m2 += delta.square() * self.count * batch_count / total
        self.mean.add_(delta * batch_count / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        self._refresh_forward()

    @torch.no_grad()
    def update_in_steps(self, x: torch.Tensor) -> torch.Tensor:
        """Add ``x`` (``[T, N, *shape]``) one step ``t`` at a time; return the scale after each step (``[T, *shape]``).

        The same statistics as ``T`` calls of :meth:`update`, to float64 round-off, from prefix
        sums over steps taken about the current mean (so no cancellation), in one pass.
        """
        x = x.detach().to(torch.float64)
        steps, per_step = x.shape[0], x.shape[1]
        shifted = x - self.mean
        counts = self.count + per_step * torch.arange(1, steps + 1, dtype=torch.float64)  # [T]
        count = counts.reshape(steps, *[1] * len(self.shape))
        mean_shift = shifted.sum(1).cumsum(0) / count  # the mean after step t, less the current mean
        var = (self.count * self.var + shifted.square().sum(1).cumsum(0)) / count - mean_shift.square()
        self.count.copy_(counts[-1])
        self.mean.add_(mean_shift[-1])
        self.var.copy_(var[-1])
        self._refresh_forward()
        return (var + self.epsilon).sqrt()

    @property
    def scale(self) -> torch.Tensor:
        """``sqrt(var + epsilon)``, float64."""
        return (self.var + self.epsilon).sqrt()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = ((x - self._forward_mean) / self._forward_scale).to(x.dtype)
        return out if self.clip is None else out.clamp(-self.clip, self.clip)


def _mlp(in_features: int, out_features: int, hidden_sizes: Sequence[int], activation: str, out_gain: float) -> nn.Sequential:
    """CleanRL's ``layer_init`` MLP: orthogonal weights, zero biases, a chosen gain on the last layer."""
    sizes = [in_features, *hidden_sizes]
    layers: list[nn.Module] = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        layers += [_init(nn.Linear(fan_in, fan_out), math.sqrt(2)), ACTIVATIONS[activation]()]
    layers.append(_init(nn.Linear(sizes[-1], out_features), out_gain))
    return nn.Sequential(*layers)


def _init(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class GaussianActor(ProbabilisticActor):
    """CleanRL's Gaussian policy as a :class:`~torchrl.modules.ProbabilisticActor`, stepped without a distribution object.

    The collector calls the policy at every env step; building TorchRL's
    ``IndependentNormal`` there, sampling and scoring through it cost about as much as the
    64-64 MLP itself (~0.3 ms a step on a CPU, ``benchmarks/ppo_speed.py``). This forward
    draws the same ``torch.normal(loc, scale)`` and writes the same ``loc``, ``scale``,
    action and log-probability as ProbabilisticActor's (``tests/test_ppo.py``), the mean
    when the exploration type is not random; losses still read ``get_dist``.
    """

    def forward(self, tensordict: TensorDictBase, tensordict_out: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict_out is not None or kwargs:
            return super().forward(tensordict, tensordict_out, **kwargs)
        sampler = self.module[-1]
        loc, scale = self.module[0].module(tensordict.get("observation"))
        if (interaction_type() or sampler.default_interaction_type) is InteractionType.RANDOM:
            with torch.no_grad():
                action = torch.normal(loc, scale)
        else:
            action = loc
        log_prob = gaussian_log_prob(action, loc, scale)
        return tensordict.update({"loc": loc, "scale": scale, "action": action, sampler.log_prob_key: log_prob})


def make_actor(
    observation_dim: int,
    action_spec: TensorSpec,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    distribution: str = "normal",
    init_log_std: float = 0.0,
    obs_norm: RunningNorm | None = None,
) -> ProbabilisticActor:
    """A Gaussian policy with a state-independent log-std, as in CleanRL.

    Args:
        observation_dim (int): size of ``observation``.
        action_spec (TensorSpec): the env's unbatched, bounded action spec (``tanh_normal`` squashes into its bounds).
        hidden_sizes (sequence of int, optional): hidden layer widths. Defaults to ``(64, 64)``.
        activation (str, optional): one of :data:`ACTIVATIONS`. Defaults to ``"tanh"``.
        distribution (str, optional): one of :data:`DISTRIBUTIONS`. Defaults to ``"normal"``.
        init_log_std (float, optional): initial log-std of every action dimension. Defaults to ``0.0``.
        obs_norm (RunningNorm, optional): the observation normalisation in front of the MLP. Defaults to ``None``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> actor = make_actor(39, Bounded(-1.0, 1.0, shape=(4,)))
        >>> td = actor(TensorDict(observation=torch.zeros(2, 39), batch_size=[2]))
        >>> td["action"].shape, td["action_log_prob"].shape, td["scale"][0]
        (torch.Size([2, 4]), torch.Size([2]), tensor([1., 1., 1., 1.], grad_fn=<SelectBackward0>))
    """
    action_dim = action_spec.shape[-1]
    net = nn.Sequential(
        obs_norm or nn.Identity(),
        _mlp(observation_dim, action_dim, hidden_sizes, activation, out_gain=0.01),
        AddStateIndependentNormalScale(action_dim, init_value=init_log_std),
    )
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])
    if distribution == "normal":
        distribution_class, distribution_kwargs = IndependentNormal, {}
    else:
        distribution_class = TanhNormal
        distribution_kwargs = {"low": action_spec.space.low, "high": action_spec.space.high}
    return (GaussianActor if distribution == "normal" else ProbabilisticActor)(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=distribution_class,
        distribution_kwargs=distribution_kwargs,
        return_log_prob=True,
    )


def make_critic(
    observation_dim: int,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    obs_norm: RunningNorm | None = None,
) -> ValueOperator:
    """A state-value MLP (``observation`` -> ``state_value``), separate from the actor as in CleanRL.

    Pass the actor's ``obs_norm`` to share its statistics.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> critic = make_critic(39)
        >>> critic(TensorDict(observation=torch.zeros(3, 39), batch_size=[3]))["state_value"].shape
        torch.Size([3, 1])
    """
    net = nn.Sequential(obs_norm or nn.Identity(), _mlp(observation_dim, 1, hidden_sizes, activation, out_gain=1.0))
    return ValueOperator(net, in_keys=["observation"])
