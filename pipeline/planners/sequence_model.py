"""A learned planner: an MLP over the last ``H`` states, trainable on many tasks' state sequences."""
from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn
from torchrl.modules import MLP

from pipeline.planners.base import (
    Planner,
    check_demos,
    check_positive_int,
    demo_statistics,
    successor_indices,
    window_indices,
)
from pipeline.io import load_safetensors, save_safetensors

__all__ = ["SequenceModel", "SEQUENCE_MODEL_SCHEMA"]

SEQUENCE_MODEL_SCHEMA = "rewardpipe.sequence_model.v1"


class SequenceModel(Planner):
    """An MLP that reads a window of ``H`` states and predicts the next ``k`` as offsets.

    States are standardised with the statistics of the first :meth:`fit`'s demonstrations;
    the network outputs ``k`` offsets from the current (normalised) state. The last layer
    starts at zero, so an untrained model predicts "stay where you are" rather than noise,
    and training only has to learn the motion. Later :meth:`fit` calls (fine-tuning on
    another task) keep the statistics, so the inputs keep the scale the weights learnt.

    Args:
        state_dim (int): ``D``.
        horizon (int, optional): ``k``. Defaults to 1.
        history_length (int, optional): ``H``. Defaults to 4.
        hidden_sizes (Sequence[int], optional): widths of the hidden layers. Defaults to ``(256, 256)``.
        seed (int, optional): seed of the weight initialisation. Defaults to 0.

    Examples:
        >>> line = torch.linspace(0, 1, 11).reshape(1, 11, 1)  # one demo moving by 0.1 a step
        >>> model = SequenceModel(1, horizon=1, history_length=2, hidden_sizes=(16,))
        >>> losses = model.fit(line, epochs=300, lr=1e-2, seed=0)
        >>> losses[-1] < 0.01 * losses[0]
        True
        >>> round(model(torch.tensor([[[0.4], [0.5]]])).item(), 1)
        0.6
    """

    def __init__(
        self,
        state_dim: int,
        horizon: int = 1,
        history_length: int = 4,
        hidden_sizes: Sequence[int] = (256, 256),
        seed: int = 0,
    ):
        check_positive_int("state_dim", state_dim)
        super().__init__(torch.zeros(state_dim), torch.ones(state_dim), horizon, history_length)
        self.hidden_sizes = tuple(hidden_sizes)
        for width in self.hidden_sizes:
            check_positive_int("hidden_sizes entries", width)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.net = MLP(
                in_features=history_length * state_dim,
                out_features=horizon * state_dim,
                num_cells=list(self.hidden_sizes),
                activation_class=nn.ReLU,
            )
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)
        self.register_buffer("fitted", torch.tensor(False))

    def hyperparameters(self) -> dict:
        """What :meth:`load` needs to rebuild the network before reading its weights."""
        return {
            "state_dim": self.state_dim,
            "horizon": self.horizon,
            "history_length": self.history_length,
            "hidden_sizes": list(self.hidden_sizes),
        }

    def _predict_normalized(self, history: torch.Tensor) -> torch.Tensor:
        offsets = self.net(history.flatten(1)).reshape(-1, self.horizon, self.state_dim)
        return history[:, -1:] + offsets

    def _predict(self, history: torch.Tensor, step: torch.Tensor | None) -> torch.Tensor:
        if not self.fitted:
            raise RuntimeError("SequenceModel is not fitted: call fit(demos) or SequenceModel.load(path) first")
        return self._predict_normalized(self.normalize(history)) * self.state_std + self.state_mean

    def _training_pairs(self, demos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised ``(history, next k states)`` pairs at every time that has a successor."""
        states = self.normalize(demos)
        length = demos.shape[1]
        times = torch.arange(length - 1)
        histories = states[:, window_indices(length, self.history_length)[:-1]]
        targets = states[:, successor_indices(times, self.horizon, length)]
        return histories.flatten(0, 1), targets.flatten(0, 1)

    def fit(
        self,
        demos: torch.Tensor | Sequence[torch.Tensor],
        epochs: int = 100,
        lr: float = 1e-3,
        seed: int = 0,
        batch_size: int = 256,
    ) -> list[float]:
        """Train on state sequences with the mean squared error in normalised space.

        Args:
            demos (torch.Tensor or Sequence[torch.Tensor]): ``[N, T, D]`` states, or several such
                tensors (e.g. one per task) whose ``N`` and ``T`` may differ.
            epochs (int, optional): passes over all pairs. Defaults to 100.
            lr (float, optional): Adam learning rate. Defaults to 1e-3.
            seed (int, optional): seed of the minibatch order. Defaults to 0.
            batch_size (int, optional): pairs per update. Defaults to 256.

        Returns:
            The mean training loss of each epoch.
        """
        demo_list = [demos] if isinstance(demos, torch.Tensor) else list(demos)
        if not demo_list:
            raise ValueError("demos are empty (an empty sequence); give at least one [N, T, D] tensor")
        demo_list = [check_demos(d, self.horizon) for d in demo_list]
        for d in demo_list:
            if d.shape[-1] != self.state_dim:
                raise ValueError(f"demos have state dimension {d.shape[-1]}, the model expects {self.state_dim}")
        check_positive_int("epochs", epochs)
        check_positive_int("batch_size", batch_size)
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr}")
        if not self.fitted:
            mean, std = demo_statistics(torch.cat([d.reshape(-1, self.state_dim) for d in demo_list]))
            self.state_mean.copy_(mean)
            self.state_std.copy_(std)
            self.fitted.fill_(True)

        pairs = [self._training_pairs(d.to(self.state_mean.device)) for d in demo_list]
        histories = torch.cat([h for h, _ in pairs])
        targets = torch.cat([t for _, t in pairs])
        generator = torch.Generator().manual_seed(seed)
        optimizer = torch.optim.Adam(self.net.parameters(), lr=lr)
        losses = []
        self.train()
        for _ in range(epochs):
            total = 0.0
            for batch in torch.randperm(len(histories), generator=generator).split(batch_size):
                loss = nn.functional.mse_loss(self._predict_normalized(histories[batch]), targets[batch])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                total += loss.item() * len(batch)
            losses.append(total / len(histories))
        self.eval()
        return losses

    def save(self, path: str | Path) -> Path:
        """Write weights, statistics and :meth:`hyperparameters` to one safetensors file, atomically."""
        path = Path(path)
        if path.suffix != ".safetensors":
            raise ValueError(f"path must end in .safetensors, got {str(path)!r}")
        metadata = {"schema": SEQUENCE_MODEL_SCHEMA, "hyperparameters": json.dumps(self.hyperparameters())}
        return save_safetensors(path, self.state_dict(), metadata)

    @classmethod
    def load(cls, path: str | Path) -> SequenceModel:
        """Read a model written by :meth:`save`; no code is executed (safetensors only)."""
        try:
            state, metadata = load_safetensors(path, SEQUENCE_MODEL_SCHEMA)
            model = cls(**json.loads(metadata["hyperparameters"]))
            model.load_state_dict(state)
        except (json.JSONDecodeError, TypeError, ValueError, RuntimeError, KeyError) as error:
            reason = " ".join(str(error).split()) or type(error).__name__
            raise ValueError(f"cannot load a SequenceModel from {str(path)!r}: {reason}") from None
        return model.eval()

    def extra_repr(self) -> str:
        return f"horizon={self.horizon}, history_length={self.history_length}, fitted={bool(self.fitted)}"
