"""Files that are written atomically and read back without executing code.

Every writer goes through a temporary file in the destination folder, ``fsync`` and
``os.replace``, so a reader sees the old file or the new one, never a part of one.
Tensors go to safetensors with a ``schema`` tag in the metadata, checked on load.
Folders that tensordict or torchrl load (dataset shards, checkpoints, the replay buffer)
pass :func:`refuse_pickles` first.
"""
from __future__ import annotations

import csv
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
import yaml
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException
from safetensors import SafetensorError, safe_open
from safetensors.torch import save as safetensors_bytes

__all__ = ["UnsafeFileError", "refuse_pickles", "read_config_yaml", "write_bytes_atomic", "write_json_atomic", "write_csv_atomic",
           "save_safetensors", "load_safetensors"]

_UMASK = os.umask(0o022)  # read once (setting it is the only way), then put back: new files get 0o666 less it
os.umask(_UMASK)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``.

    The file gets the permissions a plain ``open`` would give it (``0o666`` less the umask),
    not ``mkstemp``'s owner-only ``0o600``: figures, videos and checkpoints are for sharing.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(handle, 0o666 & ~_UMASK)
        with os.fdopen(handle, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temp, path)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise
    return path


def write_json_atomic(path: str | os.PathLike, payload: dict) -> Path:
    """Write ``payload`` as indented JSON, atomically."""
    return write_bytes_atomic(path, json.dumps(payload, indent=2).encode())


def write_csv_atomic(path: str | os.PathLike, rows: Sequence[Mapping], columns: Sequence[str] | None = None) -> Path:
    """Write ``rows`` as CSV with a header (``columns``, else the first row's keys; no rows, no columns: empty), atomically.

    ``None`` values are written as empty cells.
    """
    text = io.StringIO()
    columns = list(columns if columns is not None else rows[0] if rows else [])
    if columns:
        writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows({key: "" if value is None else value for key, value in row.items()} for row in rows)
    return write_bytes_atomic(path, text.getvalue().encode())


def save_safetensors(path: str | os.PathLike, tensors: Mapping[str, torch.Tensor], metadata: Mapping[str, str]) -> Path:
    """Write ``tensors`` and string ``metadata`` (which should hold a ``schema`` tag) atomically."""
    data = safetensors_bytes({name: tensor.detach().contiguous().cpu() for name, tensor in tensors.items()}, dict(metadata))
    return write_bytes_atomic(path, data)


def load_safetensors(path: str | os.PathLike, schema: str) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Read a file written by :func:`save_safetensors` whose metadata ``schema`` must be ``schema``."""
    try:
        with safe_open(str(path), framework="pt") as file:
            metadata = file.metadata() or {}
            tensors = {name: file.get_tensor(name) for name in file.keys()}
    except (SafetensorError, OSError) as err:
        raise ValueError(f"{path} is not a readable safetensors file: {str(err).splitlines()[0]}") from None
    if metadata.get("schema") != schema:
        raise ValueError(f"{path} has schema {metadata.get('schema')!r}, expected {schema!r}")
    return tensors, metadata


def read_config_yaml(path: str | os.PathLike) -> DictConfig:
    """A run's ``config.yaml``, or a one-line ``ValueError`` (YAML's safe loader: no tag builds an object)."""
    try:
        cfg = OmegaConf.load(path)
    except OSError as error:
        raise ValueError(f"{path} cannot be read: {error.strerror or error}") from None
    except (ValueError, yaml.YAMLError, OmegaConfBaseException) as error:
        raise ValueError(f"{path} is corrupt: {str(error).strip().splitlines()[0]}") from None
    if not isinstance(cfg, DictConfig):
        raise ValueError(f"{path} is corrupt: it holds a {type(cfg).__name__}, not a mapping of config keys")
    return cfg


class UnsafeFileError(ValueError):
    """A file that could run code when loaded: refused, in one line, before anything is read."""


def refuse_pickles(path: str | os.PathLike) -> None:
    """Raise :class:`UnsafeFileError` naming the first pickle or archive in the folder (or file) ``path``.

    tensordict 0.15 unpickles a memmap's non-tensor entries (``other.pickle``, ``pickle.pkl``)
    unless ``allow_pickle=False``, and torchrl's checkpoint and replay-buffer loaders do not pass
    it (or pass ``True``); a zip archive (a ``.torchrl`` checkpoint, a ``.tdz`` tensordict) is
    extracted and loaded the same way. rewardpipe writes these folders as memmaps and JSON only,
    so either is refused outright. Symlinked folders are followed, as the loaders follow them.
    """
    path = Path(path)
    files = sorted(Path(folder) / name for folder, _, names in os.walk(path, followlinks=True) for name in names)
    for file in files if path.is_dir() else [path]:
        if file.suffix in (".pickle", ".pkl"):
            raise UnsafeFileError(f"refusing to load {path}: {file} is a pickle, which can run code when loaded")
        if file.suffix != ".memmap" and zipfile.is_zipfile(file):
            raise UnsafeFileError(f"refusing to load {path}: {file} is a zip archive, whose members (pickles among them) "
                                  "would be loaded unchecked")
