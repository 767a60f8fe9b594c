"""``rewardpipe``: one entry point, a sub-command per job, Hydra configs in ``configs/``.

Usage::

    rewardpipe collect task=drawer-open-v3 policy_mix.expert=10
    rewardpipe collect -m seed=0,1,2          # Hydra multirun: a sweep over seeds
    rewardpipe train -m seed=1,2,3 hydra/launcher=joblib   # the sweep's jobs side by side on this machine's cores
    rewardpipe dataset num_workers=2          # report 003's preference set, resumable
    rewardpipe train learner=sac env.task=drawer-open-v3   # SAC (PPO is the default learner)
    rewardpipe train +experiment=sac_pebble seed=1       # SAC with online feedback (PEBBLE from scratch)
    rewardpipe train-reward task=drawer-open-v3 num_train_pairs=500
    rewardpipe pretrain algorithm=reptile inner_steps=5 outer_lr=0.1   # meta-learned reward, resumable
    rewardpipe plot runs_glob='runs/train/**' out=figures/window-open   # curves and a table per variant
    rewardpipe plot-adapt runs_glob='runs/adapt/**' out=figures/adapt  # accuracy against K per init, queries saved
    rewardpipe label queries=runs/adapt/<run>/queries_adapt.safetensors   # a person labels them in the browser

Every combination of overrides is composed and checked before the first job starts, so a
key that does not exist, a value of the wrong type or range, or an unknown task is one
line on stderr and exit code 2, with no traceback and no work done. Hydra's launchers
(``hydra/launcher=joblib | ray | ray_cluster``) run a sweep's jobs in other processes; what each
job's process needs is in :mod:`pipeline.launchers`.
"""
from __future__ import annotations

import difflib
import functools
import itertools
import sys
from collections.abc import Callable, Sequence
from importlib.resources import files
from pathlib import Path

from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import DictConfig

from pipeline.config import register_schemas, to_config
from pipeline.config.help import command_summary, config_files, documented_yaml, key_comments
from pipeline.launchers import mark_launching_process, prepare_job_process, signals_to_workers

__all__ = ["main", "COMMANDS"]

CONFIG_MODULE = "configs"
HYDRA_FLAGS = {"-m", "--multirun"}
HELP_FLAGS = {"-h", "--help"}
#: Exit code of a job stopped by SIGINT/SIGTERM before its end (sysexits' EX_TEMPFAIL, "try again"): it saved a
#: checkpoint and the same command resumes it, but a script that goes on under ``set -e`` must not take it as done.
STOPPED = 75


class ConfigError(ValueError):
    """A bad command line: reported in one line before any work starts."""


def config_name(command: str) -> str:
    """The config (``configs/<name>.yaml``) and schema key of ``command``: Hydra names cannot hold a dash."""
    return command.replace("-", "_")


def _run_collect(cfg) -> None:
    from pipeline.data import collect_episodes

    dataset = collect_episodes(
        cfg.out, cfg.task, dict(cfg.policy_mix), cfg.seed, cfg.num_envs, cfg.num_workers,
        cfg.goal_index, cfg.action_noise_std, cfg.epsilon, cfg.max_episode_steps, cfg.progress,
    )
    # shard by shard, so that the summary of a large dataset does not load it whole
    successes = sum(shard["next", "success"].amax(dim=(1, 2)).sum().item() for shard in dataset.shards)
    success = successes / dataset.num_episodes
    print(f"wrote {dataset.num_episodes} episodes of {cfg.task} to {dataset.root} (success rate {success:.2f})")


def _run_train(cfg) -> None:
    from pipeline.config import TrainSACConfig
    from pipeline.rl import train_ppo, train_sac

    sac = isinstance(cfg, TrainSACConfig)
    trainer = (train_sac if sac else train_ppo)(cfg)
    frames, total = trainer.collected_frames, cfg.collector.total_frames
    stopped = frames < total
    state = "stopped (the same command resumes)" if stopped else "trained"
    tasks = ", ".join(cfg.env.run_tasks)
    print(f"{'SAC' if sac else 'PPO'} on {tasks}: {state} at {frames} of {total} frames; "
          f"logs, checkpoints, config in {cfg.run_dir}")
    _exit_if_stopped(stopped)


def _run_dataset(cfg) -> None:
    from pipeline.data.set_build import build_preference_set

    summary = build_preference_set(cfg.root, cfg.recipe(), cfg.num_workers, cfg.backend, cfg.ray_address, cfg.progress)
    print(f"preference set {summary.root}: collected {summary.shards_built} of {summary.shards_total} goal shards "
          f"({len(summary.repaired)} rebuilt after damage), {summary.episodes_built} episodes, "
          f"{summary.bytes_built / 2**20:.1f} MiB in {summary.seconds:.0f} s")


def _run_train_reward(cfg) -> None:
    from pipeline.rewards.train import train_reward_from_scratch

    run = train_reward_from_scratch(cfg)
    last = run.history[-1]
    stopped = last["epoch"] < cfg.epochs
    state = f" (stopped before {cfg.epochs}: the same command resumes)" if stopped else ""
    print(f"trained a reward ensemble on {cfg.num_train_pairs} pairs of {cfg.task} for {last['epoch']} epochs{state}: "
          f"held-out accuracy {last['val/accuracy']:.3f}; checkpoint, queries and log.csv in {cfg.out}")
    _exit_if_stopped(stopped)


def _run_pretrain(cfg) -> None:
    from pipeline.meta.pretrain import pretrain_reward_model

    run = pretrain_reward_model(cfg)
    last = run.history[-1]
    valid = f", valid post-adaptation accuracy {run.valid_history[-1]['val/post_adaptation/accuracy']:.3f}" if run.valid_history else ""
    stopped = last["step"] < cfg.outer_steps
    state = f" (stopped before {cfg.outer_steps}: the same command resumes)" if stopped else ""
    print(f"meta-trained a reward ensemble with {cfg.algorithm} for {last['step']} outer steps{state}: query accuracy "
          f"{last['train/pre_adaptation/accuracy']:.3f} pre, {last['train/post_adaptation/accuracy']:.3f} post adaptation"
          f"{valid}; checkpoint, queries, log.csv and valid.csv in {cfg.out}")
    _exit_if_stopped(stopped)


def _exit_if_stopped(stopped: bool) -> None:
    """A job that a signal stopped before its end exits :data:`STOPPED`, not 0, once it has said where it is."""
    if stopped:
        raise SystemExit(STOPPED)


def _run_adapt(cfg) -> None:
    from pipeline.meta.adaptation import adapt_reward_model

    result = adapt_reward_model(cfg).result
    print(f"adapted {cfg.init} to {cfg.task} on {result['num_queries']} {cfg.method} queries and "
          f"{result['num_prior_pairs']} prior pairs ({cfg.prior}) for {cfg.steps} {'Adam' if cfg.optimizer == 'adam' else 'SGD'} "
          f"steps: held-out accuracy "
          f"{result['pre_adaptation/accuracy']:.3f} before, {result['post_adaptation/accuracy']:.3f} after; "
          f"ensemble, queries and result.json in {cfg.out}")


def _run_label(cfg) -> None:
    from pipeline.labelling.serve import serve_table

    answers = serve_table(cfg)
    print(f"{answers.count} of {answers.total} queries answered ({answers.skipped} skipped) in {answers.path}; "
          f"adapt on them: rewardpipe adapt ... labels={answers.path}")


def _run_plot(cfg) -> None:
    from pipeline.plot import compare_runs, group_runs, load_runs

    runs = load_runs(cfg.runs, cfg.runs_glob, group_by=cfg.group_by, metrics=cfg.metrics)
    comparison = compare_runs(runs, cfg.group_by, cfg.metrics, cfg.windows, cfg.out, cfg.title, cfg.baseline)
    print(comparison.markdown)
    print(f"compared {len(runs)} run(s) in {len(group_runs(runs))} variant(s): figures and table.csv in {cfg.out}")


def _run_plot_adapt(cfg) -> None:
    from pipeline.meta.report import load_adapt_results, report_adaptation, targets_met

    results = load_adapt_results(cfg.runs_glob, cfg.metric)
    files, table, saved, targets = report_adaptation(results, cfg.out, cfg.metric, cfg.reference)
    for row in saved:
        needed = ("does not reach it within its Ks" if row["init_K_needed"] is None else
                  f"reaches it at K{'<=' if row['at_most'] else '='}{row['init_K_needed']:g}")
        print(f"{row['task']} prior {row['prior']} {row['method']}: {cfg.reference} has {row[f'{cfg.reference}_accuracy']:.3f} "
              f"at K={row[f'{cfg.reference}_K']}, {row['init']} {needed}")
    for target, by_task in targets_met(targets).items():
        met = [task for task, row in by_task.items() if row["met"]]
        margins = ", ".join(f"{task} {row['init']} {row['margin']:+.3f}" for task, row in by_task.items())
        print(f"target '{target}' against {cfg.reference}: met on {len(met)} of {len(by_task)} task(s) "
              f"(best init's margin: {margins})")
    print(f"{len(results)} adapt run(s), {len(table)} points: {len([f for f in files if f.suffix in ('.png', '.pdf')])} figure files, table.csv, "
          f"queries_saved.csv, targets.csv, differences.csv and table.md in {cfg.out}")


#: sub-command -> the job it runs on its checked config.
COMMANDS: dict[str, Callable] = {
    "collect": _run_collect,
    "train": _run_train,
    "dataset": _run_dataset,
    "train-reward": _run_train_reward,
    "pretrain": _run_pretrain,
    "adapt": _run_adapt,
    "label": _run_label,
    "plot": _run_plot,
    "plot-adapt": _run_plot_adapt,
}


def _sweep_combinations(overrides: Sequence[str], multirun: bool) -> list[list[str]]:
    """Expand Hydra sweep overrides (``seed=0,1,2``, ``range(3)``) into plain override lists."""
    choices = []
    for override in OverridesParser.create().parse_overrides(list(overrides)):
        if override.is_hydra_override():
            continue
        key = override.get_key_element()
        if override.is_sweep_override() and not multirun:
            raise ConfigError(f"{override.input_line!r} is a sweep: add -m to sweep, or quote a value that holds commas: {key}=\'...\'")
        values = list(override.sweep_string_iterator()) if override.is_sweep_override() else [override.get_value_element_as_str()]
        choices.append([f"{key}={value}" for value in values])
    return [list(combination) for combination in itertools.product(*choices)]


def _known_keys(cfg: DictConfig, prefix: str = "") -> list[str]:
    keys = []
    for key, value in cfg.items():
        path = f"{prefix}{key}"
        keys.append(path)
        if isinstance(value, DictConfig):
            keys.extend(_known_keys(value, f"{path}."))
    return keys


def _config_groups() -> set[str]:
    """The config groups (folders of ``configs/``), e.g. ``learner``, ``experiment``."""
    return {entry.name for entry in files(CONFIG_MODULE).iterdir() if entry.is_dir() and not entry.name.startswith("_")}


def _group_overrides(overrides: Sequence[str]) -> list[str]:
    """The overrides that choose configs (``learner=sac``, ``+experiment=...``): they decide which keys exist."""
    groups = _config_groups()
    return [
        override.input_line for override in OverridesParser.create().parse_overrides(list(overrides))
        if not override.is_hydra_override() and not override.is_sweep_override()
        and (override.is_add() or override.is_force_add() or override.key_or_group in groups)
    ]


def _check_keys_exist(command: str, overrides: Sequence[str], base: DictConfig) -> None:
    known = [key for key in _known_keys(base) if not key.startswith("hydra")]
    groups = _config_groups()
    for override in OverridesParser.create().parse_overrides(list(overrides)):
        if override.is_hydra_override() or override.is_add() or override.is_force_add():
            continue
        if override.key_or_group in groups:
            continue
        key = override.key_or_group
        if key not in known:
            close = difflib.get_close_matches(key, known, n=3)
            hint = f"did you mean {', '.join(close)}?" if close else f"known keys: {', '.join(k for k in known if '.' not in k)}"
            raise ConfigError(f"unknown config key {key!r} for 'rewardpipe {command}'; {hint}")


def _first_line(error: BaseException) -> str:
    cause = error.__cause__ or error
    message = [line.strip() for line in str(cause).strip().splitlines()]
    if not message:
        return type(cause).__name__
    # Hydra's composition errors say where on the first line and what on the second
    return f"{message[0]} {message[1]}" if message[0].endswith(":") and len(message) > 1 else message[0]


def check_command_line(command: str, overrides: Sequence[str]) -> list:
    """Compose and check the config of every sweep combination; raise :class:`ConfigError`."""
    register_schemas()
    checked = []
    with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
        plain = [o for o in overrides if o not in HYDRA_FLAGS]
        try:
            base = compose(config_name=config_name(command), overrides=_group_overrides(plain))
            _check_keys_exist(command, plain, base)
            combinations = _sweep_combinations(plain, multirun=len(plain) < len(overrides))
        except ConfigError:
            raise
        except Exception as error:
            raise ConfigError(f"bad override: {_first_line(error)}") from None
        for combination in combinations:
            try:
                cfg = compose(config_name=config_name(command), overrides=combination)
            except Exception as error:
                raise ConfigError(f"bad value in {' '.join(combination) or 'the defaults'}: {_first_line(error)}") from None
            try:
                checked.append(to_config(config_name(command), cfg, preflight=True))
            except Exception as error:
                raise ConfigError(_first_line(error)) from None
    return checked


def launcher_of(command: str, overrides: Sequence[str]) -> str:
    """The ``_target_`` of the Hydra launcher the command line picks; :class:`ConfigError` for a bad launcher override.

    Hydra's own overrides (``hydra/launcher=joblib``, ``hydra.launcher.n_jobs=2``) are composed here, so a
    wrong one is one line before any job starts, like every other key.
    """
    register_schemas()
    plain = [o for o in overrides if o not in HYDRA_FLAGS]
    parsed = OverridesParser.create().parse_overrides(plain)
    hydra_overrides = [o.input_line for o in parsed if o.is_hydra_override() and not o.is_sweep_override()]
    with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
        launchers = GlobalHydra.instance().config_loader().get_group_options("hydra/launcher")
        for override in parsed:
            if override.key_or_group == "hydra/launcher" and override.value() not in launchers:
                extra = "" if "ray" in launchers else " (ray and ray_cluster need the ray extra: pip install -e '.[ray]')"
                raise ConfigError(f"unknown launcher {override.value()!r} in {override.input_line!r}; launchers: {', '.join(launchers)}{extra}")
        try:
            cfg = compose(config_name=config_name(command), overrides=[*_group_overrides(plain), *hydra_overrides],
                          return_hydra_config=True)
        except Exception as error:
            raise ConfigError(f"bad override: {_first_line(error)}") from None
    return cfg.hydra.launcher._target_


def _job(command: str, cfg: DictConfig) -> None:
    prepare_job_process()
    try:
        COMMANDS[command](to_config(config_name(command), cfg))
    except ValueError as error:  # bad input found while running (e.g. a dataset of other settings)
        print(f"rewardpipe {command}: error: {_first_line(error)}", file=sys.stderr)
        raise SystemExit(2) from None


def _run_with_hydra(command: str, overrides: Sequence[str]) -> None:
    import hydra

    entry = hydra.main(config_path=f"pkg://{CONFIG_MODULE}", config_name=config_name(command), version_base="1.3")(
        functools.partial(_job, command)
    )
    sys.argv = [f"rewardpipe-{command}", *overrides]
    entry()


def _usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [f"usage: rewardpipe {{{','.join(COMMANDS)}}} [key=value ...] [-m] [--help]", "", "commands:"]
    lines += [f"  {command:<{width}}  {command_summary(CONFIG_MODULE, config_name(command))}" for command in COMMANDS]
    lines += ["", "rewardpipe <command> [key=value ...] --help: every key of the command, with the values those overrides give"]
    return "\n".join(lines)


def command_help(command: str, overrides: Sequence[str]) -> str:
    """The command's summary, then its composed config with each key's comment; :class:`ConfigError` for a bad override.

    Only the overrides that set one value are applied (a sweep's keys show their defaults); nothing reads disk.
    """
    register_schemas()
    parsed = OverridesParser.create().parse_overrides([o for o in overrides if o not in HYDRA_FLAGS])
    chosen = [o.input_line for o in parsed if not o.is_hydra_override() and not o.is_sweep_override()]
    with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
        try:
            _check_keys_exist(command, chosen, compose(config_name=config_name(command), overrides=_group_overrides(chosen)))
            cfg = compose(config_name=config_name(command), overrides=chosen)
            paths = config_files(CONFIG_MODULE, config_name(command), chosen)
        except ConfigError:
            raise
        except Exception as error:
            raise ConfigError(f"bad override: {_first_line(error)}") from None
    root = Path(str(files(CONFIG_MODULE)))
    sources = ", ".join(f"{CONFIG_MODULE}/{path.relative_to(root)}" for path in paths)
    return (f"rewardpipe {command}: {command_summary(CONFIG_MODULE, config_name(command))}\n"
            f"usage: rewardpipe {command} [key=value ...] [-m]\n\n"
            f"keys and values{' with ' + ' '.join(chosen) if chosen else ''} (comments from {sources}):\n\n"
            f"{documented_yaml(cfg, key_comments(paths))}")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in HELP_FLAGS:
        print(_usage())
        return 0
    command, overrides = argv[0], argv[1:]
    if command not in COMMANDS:
        close = difflib.get_close_matches(command, list(COMMANDS), n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        print(f"rewardpipe: error: unknown command {command!r}; {hint}commands: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    if HELP_FLAGS & set(overrides):
        try:
            print(command_help(command, [o for o in overrides if o not in HELP_FLAGS]))
        except ConfigError as error:
            print(f"rewardpipe {command}: error: {error}", file=sys.stderr)
            return 2
        return 0
    try:
        check_command_line(command, overrides)
        launcher = launcher_of(command, overrides)
    except ConfigError as error:
        print(f"rewardpipe {command}: error: {error}", file=sys.stderr)
        return 2
    mark_launching_process()
    multirun = any(o in HYDRA_FLAGS for o in overrides)
    with signals_to_workers(launcher if multirun else None):
        _run_with_hydra(command, overrides)
    return 0


if __name__ == "__main__":
    sys.exit(main())
