"""Where the networks run: ``device`` of every command that trains or adapts a network.

Environments and their collection stay on the CPU (MuJoCo); policies, critics, losses,
sampled minibatches, reward models and meta-learning steps go to the device. ``auto``
takes the first GPU when one is present, so the same command uses a GPU where a user has one.
"""
from __future__ import annotations

import re

import torch

__all__ = ["DEVICE_CHOICES", "check_device", "resolve_device"]

DEVICE_CHOICES = "auto, cpu, cuda, cuda:N"
_PATTERN = re.compile(r"auto|cpu|cuda(:\d+)?")


def check_device(name: str, key: str = "device") -> None:
    """One-line ``ValueError`` for a device that is not one of :data:`DEVICE_CHOICES` or not on this machine."""
    if not isinstance(name, str) or not _PATTERN.fullmatch(name):
        raise ValueError(f"{key}={name!r} is not a device; expected one of {DEVICE_CHOICES}")
    if name.startswith("cuda"):
        count = torch.cuda.device_count()
        index = int(name.split(":")[1]) if ":" in name else 0
        if index >= count:
            raise ValueError(f"{key}={name!r}: this machine has {count} CUDA device(s); use device=auto or cpu")


def resolve_device(name: str) -> torch.device:
    """The ``torch.device`` of a checked ``name``: ``auto`` is ``cuda`` when a GPU is present, else ``cpu``.

    Examples:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    check_device(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)
