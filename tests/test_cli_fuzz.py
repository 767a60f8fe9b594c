"""The command line under random bad numbers: for every command's schema, seeded out-of-range and wrong-typed
values of its numeric keys each give exit 2 and one stderr line naming the key, before any env is built."""
import random

import metaworld
import pytest
from hydra import compose, initialize_config_module
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.nodes import AnyNode, FloatNode, IntegerNode

import pipeline.cli as cli
from pipeline.cli import COMMANDS, CONFIG_MODULE, config_name, main
from pipeline.config import register_schemas

CASES_PER_SCHEMA = 12
#: every command, and ``train``'s second schema (SAC's, chosen by the learner group)
SCHEMAS = [(command, []) for command in COMMANDS] + [("train", ["learner=sac"])]
WRONG_TYPE = {int: ["abc", "1.5", "true", "[1]", "{a: 1}", "''"], float: ["abc", "true", "[1.0]", "{a: 1}", "''"]}


def out_of_range(kind: type, rng: random.Random) -> str:
    """A value no key of its type takes: a negative or int64-overflowing integer, a non-finite float."""
    if kind is int:
        return str(rng.choice([-1 - rng.randrange(10**6), -(2**63) - rng.randrange(10), 2**63 + rng.randrange(10**6)]))
    return rng.choice(["nan", "inf", "-inf", "1e999", "-1e999"])


def numeric_keys(cfg: DictConfig, prefix: str = "") -> list[tuple[str, type, int]]:
    """``(dotted key, int | float, list depth)`` of every numeric leaf, (nested) lists of numbers included."""
    keys = []
    for name in cfg.keys():
        node, key, depth = cfg._get_node(name), f"{prefix}{name}", 0
        if isinstance(node, DictConfig):
            keys.extend(numeric_keys(node, f"{key}."))
            continue
        while isinstance(node, ListConfig) and not node._is_none() and len(node):
            node, depth = node._get_node(0), depth + 1
        value = node._value() if isinstance(node, AnyNode) else None  # nested list items are untyped
        if isinstance(node, (IntegerNode, FloatNode)) or isinstance(value, (int, float)) and not isinstance(value, bool):
            keys.append((key, int if isinstance(node, IntegerNode) or isinstance(value, int) else float, depth))
    return keys


def cases(command: str, group: list[str]) -> list[list[str]]:
    register_schemas()
    with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
        cfg = compose(config_name=config_name(command), overrides=group)
    OmegaConf.set_struct(cfg, False)
    cfg.pop("hydra", None)
    keys = numeric_keys(cfg)
    rng = random.Random(f"{command} {group}")
    chosen = []
    for _ in range(min(CASES_PER_SCHEMA, 2 * len(keys))):
        key, kind, depth = rng.choice(keys)
        value = rng.choice(WRONG_TYPE[kind]) if rng.random() < 0.5 else out_of_range(kind, rng)
        chosen.append([*group, f"{key}={'[' * depth}{value}{']' * depth}"])
    return chosen


@pytest.mark.parametrize("command, group", SCHEMAS, ids=[" ".join([c, *g]) for c, g in SCHEMAS])
def test_bad_numbers_are_one_line_errors_before_any_work(command, group, tmp_path, monkeypatch, capsys):
    def no_work(*args, **kwargs):
        raise AssertionError("the command got past its checks")

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, "_run_with_hydra", no_work)
    monkeypatch.setattr(metaworld, "ALL_V3_ENVIRONMENTS", None)  # building an env fails the test
    for args in cases(command, group):
        assert main([command, *args]) == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, (args, err)
        key = args[-1].split("=", 1)[0]
        assert err.startswith(f"rewardpipe {command}: error: ") and key in err, (args, err)
    assert list(tmp_path.iterdir()) == []  # nothing written
