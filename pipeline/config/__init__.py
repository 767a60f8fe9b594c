"""Schemas of the Hydra configs: types from the dataclasses, ranges in ``__post_init__``.

The values and their comments live in ``configs/<command>.yaml``; each YAML names its schema in
its defaults list, so Hydra refuses unknown keys and wrong types. :func:`to_config` turns the
composed config into the dataclass, which checks ranges and cross-section rules (asking each
rule's owner: a transform, a hook, a builder); with ``preflight=True`` it also runs the
``preflight(cfg)`` of the schema's ``job`` module, the checks that read disk (datasets' metadata,
checkpoints, run dirs) or estimate memory, once per job, before the job starts (``rewardpipe``
does so for every sweep combination). The schemas import no job module for it (their range checks ask owners, e.g. set_build.check_backend).
"""
from __future__ import annotations

import importlib

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from pipeline.config.checks import check_numbers
from pipeline.config.data import CollectConfig, DatasetConfig
from pipeline.config.plots import PlotAdaptConfig, PlotConfig
from pipeline.config.preferences import AdaptConfig, LabelConfig, PretrainConfig, TrainRewardConfig
from pipeline.config.training import TrainPPOConfig, TrainSACConfig

__all__ = ["CollectConfig", "TrainPPOConfig", "TrainSACConfig", "DatasetConfig", "TrainRewardConfig", "PretrainConfig",
           "AdaptConfig", "PlotConfig", "PlotAdaptConfig", "LabelConfig", "SCHEMAS", "schema_of", "to_config",
           "register_schemas"]

SCHEMAS = {
    "collect": CollectConfig, "train": TrainPPOConfig, "train_sac": TrainSACConfig, "dataset": DatasetConfig,
    "train_reward": TrainRewardConfig, "plot": PlotConfig, "pretrain": PretrainConfig, "adapt": AdaptConfig,
    "label": LabelConfig, "plot_adapt": PlotAdaptConfig,
}


def register_schemas() -> None:
    """Store each schema as ``<command>_schema`` for the YAMLs' defaults lists."""
    store = ConfigStore.instance()
    for command, schema in SCHEMAS.items():
        store.store(name=f"{command}_schema", node=schema)


def to_config(command: str, cfg: DictConfig, preflight: bool = False):
    """The composed config of ``command`` as its checked dataclass (``hydra`` key dropped); ``preflight``: and its job's disk checks."""
    cfg = cfg.copy()
    OmegaConf.set_struct(cfg, False)
    cfg.pop("hydra", None)
    merged = OmegaConf.merge(OmegaConf.structured(schema_of(command, cfg)), cfg)
    check_numbers(OmegaConf.to_container(merged, resolve=True, throw_on_missing=False))
    checked = OmegaConf.to_object(merged)
    if preflight:
        importlib.import_module(checked.job).preflight(checked)
    return checked


def schema_of(command: str, cfg: DictConfig) -> type:
    """The schema of a composed config: ``train`` holds PPO's, or SAC's when it says ``algorithm: sac``."""
    if command == "train" and cfg.get("algorithm") == "sac":
        return TrainSACConfig
    return SCHEMAS[command]
