"""The learned reward: the report's MLP, and an ensemble of them evaluated in one call.

One member is ``r(s, a) = tanh(W3 leaky(W2 leaky(W1 [s; a])))`` with 43 -> 256 -> 256 -> 1
units (the report's network; PEBBLE uses the same widths). ``output="linear"`` drops the tanh, to test
whether a bounded reward fit to hard labels saturates where the task is nearly solved (README,
"Prior-policy data": on door-close it did not help). PEBBLE keeps an ensemble so that
the members' disagreement can pick queries; here the members' weights are stacked into
``[M, in, out]`` tensors and every layer is one ``torch.baddbmm``. That keeps the ensemble an
ordinary module with ordinary parameters, which ``higher`` patches for MAML's inner loop
(``torch.func.stack_module_state`` + ``vmap`` would keep the weights outside the module,
where ``higher`` does not look).

Member ``m`` of ``RewardEnsemble(seed=s)`` starts exactly as ``RewardModel(seed=s + m)``, so
members are independent draws and any one of them can be rebuilt or exported alone.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.nn import functional

from pipeline.envs import ACTION_DIM, OBS_DIM
from pipeline.io import load_safetensors, save_safetensors

__all__ = [
    "REWARD_SCHEMA",
    "REWARD_OUTPUTS",
    "RewardArchitecture",
    "RewardModel",
    "EnsembleLinear",
    "RewardEnsemble",
    "RewardMeanStd",
    "reward_module",
]

REWARD_SCHEMA = "rewardpipe.reward_ensemble.v1"
#: the last layer's activation: ``tanh`` (the report's, PEBBLE's: rewards in (-1, 1)) or ``linear`` (unbounded)
REWARD_OUTPUTS = ("tanh", "linear")


@dataclass(frozen=True)
class RewardArchitecture:
    """What a checkpoint must match: input sizes, hidden width, number of members and output activation."""

    obs_dim: int = OBS_DIM
    action_dim: int = ACTION_DIM
    hidden_dim: int = 256
    num_members: int = 3
    output: str = "tanh"  # checkpoints written before this field load as tanh, which they are

    def __post_init__(self):
        for name in ("obs_dim", "action_dim", "hidden_dim", "num_members"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if self.output not in REWARD_OUTPUTS:
            raise ValueError(f"output must be one of {', '.join(REWARD_OUTPUTS)}, got {self.output!r}")

    @property
    def input_dim(self) -> int:
        return self.obs_dim + self.action_dim

    def check_inputs(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[s; a]`` flattened to ``[N, obs_dim + action_dim]``, or a one-line ``ValueError``."""
        if obs.shape[-1] + action.shape[-1] != self.input_dim or obs.shape[-1] != self.obs_dim:
            raise ValueError(
                f"reward model takes observation ({self.obs_dim}) + action ({self.action_dim}) = "
                f"{self.input_dim} features, got observation {obs.shape[-1]} + action {action.shape[-1]}"
            )
        if obs.shape[:-1] != action.shape[:-1]:
            raise ValueError(
                f"observation and action must share batch dims, got {tuple(obs.shape)} and {tuple(action.shape)}"
            )
        return torch.cat([obs, action], dim=-1).reshape(-1, self.input_dim)


def _init_linear(weight: torch.Tensor, bias: torch.Tensor, generator: torch.Generator) -> None:
    # nn.Linear's default law, U(-1/sqrt(fan_in), 1/sqrt(fan_in)), drawn from our generator.
    bound = 1.0 / math.sqrt(weight.shape[-1])
    with torch.no_grad():
        weight.uniform_(-bound, bound, generator=generator)
        bias.uniform_(-bound, bound, generator=generator)


class RewardModel(nn.Module):
    """One reward network, ``[*B, obs_dim] x [*B, action_dim] -> [*B, 1]`` (in ``(-1, 1)`` with the tanh output).

    Args:
        obs_dim (int, optional): Defaults to 39.
        action_dim (int, optional): Defaults to 4.
        hidden_dim (int, optional): width of both hidden layers. Defaults to 256.
        seed (int, optional): seeds the initial weights. Defaults to 0.
        output (str, optional): one of :data:`REWARD_OUTPUTS`. Defaults to ``"tanh"``.
    """

    def __init__(self, obs_dim: int = OBS_DIM, action_dim: int = ACTION_DIM, hidden_dim: int = 256, seed: int = 0,
                 output: str = "tanh"):
        super().__init__()
        self.architecture = RewardArchitecture(obs_dim, action_dim, hidden_dim, num_members=1, output=output)
        self.net = nn.Sequential(
            nn.Linear(self.architecture.input_dim, hidden_dim),
            nn.LeakyReLU(),
            nn.Linear(hidden_dim, hidden_dim),
            nn.LeakyReLU(),
            nn.Linear(hidden_dim, 1),
            nn.Tanh() if output == "tanh" else nn.Identity(),
        )
        generator = torch.Generator().manual_seed(seed)
        for layer in self.linears:
            _init_linear(layer.weight, layer.bias, generator)

    @property
    def linears(self) -> list[nn.Linear]:
        return [layer for layer in self.net if isinstance(layer, nn.Linear)]

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        inputs = self.architecture.check_inputs(obs, action)
        return self.net(inputs).reshape(*obs.shape[:-1], 1)


class EnsembleLinear(nn.Module):
    """``M`` independent linear layers as one: ``[M, N, in] -> [M, N, out]`` with ``baddbmm``."""

    def __init__(self, num_members: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(num_members, 1, out_features))

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, inputs, self.weight)


class RewardEnsemble(nn.Module):
    """``M`` reward networks, ``[*B, obs_dim] x [*B, action_dim] -> [M, *B, 1]``.

    Args:
        obs_dim (int, optional): Defaults to 39.
        action_dim (int, optional): Defaults to 4.
        hidden_dim (int, optional): Defaults to 256.
        num_members (int, optional): ``M``. Defaults to 3 (PEBBLE's).
        seed (int, optional): member ``m`` is initialised as ``RewardModel(seed=seed + m)``. Defaults to 0.
        output (str, optional): one of :data:`REWARD_OUTPUTS`. Defaults to ``"tanh"``.

    Examples:
        >>> ensemble = RewardEnsemble(hidden_dim=8, num_members=2)
        >>> ensemble(torch.zeros(5, 25, 39), torch.zeros(5, 25, 4)).shape
        torch.Size([2, 5, 25, 1])
        >>> ensemble(torch.zeros(5, 38), torch.zeros(5, 4))
        Traceback (most recent call last):
        ...
        ValueError: reward model takes observation (39) + action (4) = 43 features, got observation 38 + action 4
    """

    def __init__(
        self,
        obs_dim: int = OBS_DIM,
        action_dim: int = ACTION_DIM,
        hidden_dim: int = 256,
        num_members: int = 3,
        seed: int = 0,
        output: str = "tanh",
    ):
        super().__init__()
        self.architecture = RewardArchitecture(obs_dim, action_dim, hidden_dim, num_members, output)
        widths = (self.architecture.input_dim, hidden_dim, hidden_dim, 1)
        self.net = nn.Sequential(
            EnsembleLinear(num_members, widths[0], widths[1]),
            nn.LeakyReLU(),
            EnsembleLinear(num_members, widths[1], widths[2]),
            nn.LeakyReLU(),
            EnsembleLinear(num_members, widths[2], widths[3]),
            nn.Tanh() if output == "tanh" else nn.Identity(),
        )
        members = [RewardModel(obs_dim, action_dim, hidden_dim, seed=seed + index, output=output)
                   for index in range(num_members)]
        with torch.no_grad():
            for depth, layer in enumerate(self.linears):
                layer.weight.copy_(torch.stack([member.linears[depth].weight.T for member in members]))
                layer.bias.copy_(torch.stack([member.linears[depth].bias[None] for member in members]))

    @property
    def linears(self) -> list[EnsembleLinear]:
        return [layer for layer in self.net if isinstance(layer, EnsembleLinear)]

    @property
    def num_members(self) -> int:
        return self.architecture.num_members

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        # The same ops as ``self.net(inputs)``, called directly: the reward is computed at every
        # env step, where six module dispatches cost about a third of a forward (benchmarks/sac_speed.py).
        inputs = self.architecture.check_inputs(obs, action).expand(self.num_members, -1, -1)
        first, _, second, _, third, _ = self.net
        hidden = functional.leaky_relu(torch.baddbmm(first.bias, inputs, first.weight))
        hidden = functional.leaky_relu(torch.baddbmm(second.bias, hidden, second.weight))
        outputs = torch.baddbmm(third.bias, hidden, third.weight)
        if self.architecture.output == "tanh":
            outputs = torch.tanh(outputs)
        return outputs.reshape(self.num_members, *obs.shape[:-1], 1)

    def mean(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Mean reward over members, ``[*B, 1]``."""
        return self(obs, action).mean(0)

    def std(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Spread over members, ``[*B, 1]`` (population std, as PEBBLE's ``np.std``)."""
        return self(obs, action).std(0, correction=0)

    def member(self, index: int) -> RewardModel:
        """A standalone copy of member ``index``."""
        if not 0 <= index < self.num_members:
            raise ValueError(f"member index must be in [0, {self.num_members}), got {index}")
        arch = self.architecture
        model = RewardModel(arch.obs_dim, arch.action_dim, arch.hidden_dim, output=arch.output)
        with torch.no_grad():
            for single, batched in zip(model.linears, self.linears):
                single.weight.copy_(batched.weight[index].T)
                single.bias.copy_(batched.bias[index, 0])
        return model

    def save(self, path: str | os.PathLike) -> Path:
        """Write weights and architecture to one safetensors file, atomically."""
        metadata = {"schema": REWARD_SCHEMA, "architecture": json.dumps(dataclasses.asdict(self.architecture))}
        return save_safetensors(path, self.state_dict(), metadata)

    def load(self, path: str | os.PathLike) -> RewardEnsemble:
        """Load weights saved by :meth:`save` into this ensemble; another architecture is a one-line ``ValueError``."""
        state, architecture = _read_checkpoint(path)
        if architecture != self.architecture:
            raise ValueError(f"{path} holds {architecture}, this model is {self.architecture}")
        self.load_state_dict(state)
        return self

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike) -> RewardEnsemble:
        """A new ensemble with the architecture and weights stored in ``path``."""
        _, architecture = _read_checkpoint(path)
        return cls(**dataclasses.asdict(architecture)).load(path)


def _read_checkpoint(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], RewardArchitecture]:
    state, metadata = load_safetensors(path, REWARD_SCHEMA)
    try:
        architecture = RewardArchitecture(**json.loads(metadata["architecture"]))
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path} has no valid architecture in its metadata ({err})") from None
    return state, architecture


class RewardMeanStd(nn.Module):
    """Mean and std over an ensemble's members from one forward pass, for a ``TensorDictModule``."""

    def __init__(self, ensemble: RewardEnsemble):
        super().__init__()
        self.ensemble = ensemble

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rewards = self.ensemble(obs, action)
        return rewards.mean(0), rewards.std(0, correction=0)


def reward_module(
    ensemble: RewardEnsemble,
    in_keys: tuple = ("observation", "action"),
    out_keys: tuple = ("learned_reward", "learned_reward_std"),
) -> TensorDictModule:
    """The ensemble as a ``TensorDictModule`` writing its mean and std reward, ``[*B, 1]`` each.

    Examples:
        >>> from tensordict import TensorDict
        >>> module = reward_module(RewardEnsemble(hidden_dim=8))
        >>> td = module(TensorDict({"observation": torch.zeros(3, 39), "action": torch.zeros(3, 4)}, [3]))
        >>> td["learned_reward"].shape, td["learned_reward_std"].shape
        (torch.Size([3, 1]), torch.Size([3, 1]))
    """
    return TensorDictModule(RewardMeanStd(ensemble), in_keys=list(in_keys), out_keys=list(out_keys))
