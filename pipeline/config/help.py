"""``rewardpipe <command> --help``: the composed config, every key beside the comment that documents it.

The comments in ``configs/*.yaml`` are the keys' documentation; a user who asks for help should read them
next to the values the command line would run with (``learner=sac`` and ``+experiment=...`` change both),
without opening the files that Hydra composed. The files are the command's defaults list, in Hydra's
order, so a comment in an experiment file (which sets its own values) wins over the base file's.
"""
from __future__ import annotations

import re
from collections.abc import Sequence
from importlib.resources import files
from pathlib import Path

from hydra.core.global_hydra import GlobalHydra
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

__all__ = ["command_summary", "config_files", "key_comments", "documented_yaml"]

_KEY_LINE = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z_][\w-]*):(?P<value>[^#]*?)(?:\s+#\s?(?P<comment>.*))?$")
_COMMENT_LINE = re.compile(r"^ *#\s?(?P<comment>.*)$")


def command_summary(config_module: str, config_name: str) -> str:
    """What the command does: the first line of its YAML, ``# rewardpipe <command>: <summary>``."""
    first = Path(str(files(config_module) / f"{config_name}.yaml")).read_text().splitlines()[0]
    return first.lstrip("# ").split(": ", 1)[-1]


def config_files(config_module: str, config_name: str, overrides: Sequence[str]) -> list[Path]:
    """The YAML files of ``configs/`` that compose ``config_name`` with ``overrides``, in Hydra's merge order.

    Call inside ``initialize_config_module``; schemas (``*_schema``) and Hydra's own configs are left out.
    """
    loader = GlobalHydra.instance().config_loader()
    defaults = loader.compute_defaults_list(config_name, list(overrides), RunMode.RUN).defaults
    root = files(config_module)
    paths = [Path(str(root / f"{entry.config_path}.yaml")) for entry in defaults
             if entry.config_path and not entry.config_path.startswith("hydra/")]
    return [path for path in paths if path.is_file()]


def _keyed_lines(lines: Sequence[str]):
    """``(line, match, dotted key)`` for each YAML line; ``match`` and key are None on lines that set no key."""
    parents: list[tuple[int, str]] = []  # (indent, key) of the open mappings above the current line
    for line in lines:
        match = _KEY_LINE.match(line)
        if not match:
            yield line, None, None
            continue
        indent = len(match["indent"])
        while parents and parents[-1][0] >= indent:
            parents.pop()
        key = ".".join([*(name for _, name in parents), match["key"]])
        if not match["value"].strip():
            parents.append((indent, match["key"]))
        yield line, match, key


def key_comments(paths: Sequence[Path]) -> dict[str, str]:
    """``dotted.key -> comment`` from ``key: value  # comment`` lines (and the comment lines aligned under them).

    An ``# @package _global_`` file (an experiment, a learner) keys from the root, as Hydra merges it; later
    files win, so an experiment's note on the value it sets replaces the base file's.
    """
    comments: dict[str, str] = {}
    for path in paths:
        last_key, comment_column = None, None
        for line, match, key in _keyed_lines(path.read_text().splitlines()):
            continuation = None if match else _COMMENT_LINE.match(line)
            if continuation and last_key and line.index("#") == comment_column:
                comments[last_key] += " " + continuation["comment"].strip()
                continue
            last_key = None
            if match and match["comment"] and key != "defaults":
                comments[key] = match["comment"].strip()
                last_key, comment_column = key, line.index("#", len(match["indent"]) + len(match["key"]) + 1)
    return comments


def documented_yaml(cfg: DictConfig, comments: dict[str, str]) -> str:
    """``cfg`` as YAML (interpolations kept, ``hydra`` left out), each key followed by its comment."""
    cfg = cfg.copy()
    OmegaConf.set_struct(cfg, False)
    cfg.pop("hydra", None)
    yaml = OmegaConf.to_yaml(cfg, resolve=False).splitlines()
    return "\n".join(f"{line}  # {comments[key]}" if key in comments else line for line, _, key in _keyed_lines(yaml))
