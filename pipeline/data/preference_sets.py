"""Report 003's preference datasets (after HS22): tasks x goal variations x a mix of behaviour policies.

A set is a folder of independent goal shards, each one :func:`~pipeline.data.collect_episodes`
dataset of one task on one fixed goal variation::

    preference_set.json          the recipe (what determines the data) and a schema tag
    train/<task>/goal_00/ ...    the 10 meta-training tasks      (the report's datasets/mw)
    valid/<task>/goal_00/ ...    the 5 validation tasks (ML10's test tasks), same recipe       (datasets/mw_valid)
    valid_prior/<task>/goal_00/  the validation tasks' prior-policy data   (datasets/mw_valid_policy_v1)

Each goal shard holds, per the report's Data Preparation, 15 episodes of the task's expert,
25 of the same expert acting for another goal variation, 10 of other tasks' experts, plus
2 of uniform random actions, all with Gaussian action noise of std 0.1 (HS22's mix).

The prior policy. The report adapts with "clean data from a distinct policy within the
MetaWorld benchmarks for the same task", next to the noisy data. Read here as: noise-free
episodes of the task's own scripted expert, i.e. another policy than the noisy mix that made
``valid``. A clean scripted expert is deterministic on a fixed goal variation (its episodes
on one goal are bit-for-bit copies, measured), so the default is one episode per goal.

Seeds. Goal shard ``(task, goal)`` is collected with its own seed drawn from ``(seed, task,
goal)``; ``collect_episodes`` uses that seed both for the 50 MT1 goal variations and for the
noise, so ``goal_XX`` is variation ``XX`` of the shard's own MT1 draw: 25 independent random
variations of the task, with independent noise and other-task draws per shard. The seed
does not depend on the split, so ``valid`` and ``valid_prior`` share their goal variations.

Resuming. A build that was killed resumes at the unfinished goal shards (and inside one,
at its unfinished shard, as ``collect_episodes`` does). Finished shards are re-validated
on resume (every listed file's size); a damaged one is deleted and collected again: the
data is a function of the recipe, so the rebuilt shard is the same data.

Discount. The report lists a discount among each step's fields. Episodes only end by
truncation, so it is stored nowhere and computed at load: :func:`load_task_episodes` adds
``("next", "discount") = discount * (1 - terminated)`` with the recipe's ``discount``
(HS22's 0.99), next to ``("next", "reward")``.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing
import os
import shutil
import time
import zlib
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from pipeline.data.collect import collect_episodes, collection_bytes, release_env_pool, shard_plan
from pipeline.data.episodes import DatasetError, load_episodes
from pipeline.envs import MAX_EPISODE_STEPS, NUM_GOALS, PROCESS_BYTES, check_episode_steps, check_task
from pipeline.io import write_json_atomic
from pipeline.preferences.segments import HS22_DISCOUNT

__all__ = [
    "SET_SCHEMA",
    "TRAIN_TASKS",
    "VALID_TASKS",
    "SPLITS",
    "BACKENDS",
    "HS22_POLICY_MIX",
    "HS22_ACTION_NOISE_STD",
    "PRIOR_POLICY_MIX",
    "PreferenceSetRecipe",
    "GoalShard",
    "BuildSummary",
    "goal_shard_path",
    "goal_shard_seed",
    "collect_goal_shard",
    "check_backend",
    "build_preference_set",
    "read_recipe",
    "load_task_episodes",
]

SET_SCHEMA = "rewardpipe.preference_set.v1"
MANIFEST = "preference_set.json"
TRAIN_TASKS: tuple[str, ...] = tuple(
    f"{name}-v3"
    for name in ("basketball", "button-press-topdown", "door-open", "drawer-close", "peg-insert-side",
                 "pick-place", "push", "reach", "sweep", "window-open")
)
VALID_TASKS: tuple[str, ...] = ("door-close-v3", "drawer-open-v3", "lever-pull-v3", "shelf-place-v3", "sweep-into-v3")
SPLITS: tuple[str, ...] = ("train", "valid", "valid_prior")
BACKENDS: tuple[str, ...] = ("process", "ray")
HS22_POLICY_MIX: dict[str, int] = {"expert": 15, "expert_other_goal": 25, "other_task_expert": 10, "random": 2}
HS22_ACTION_NOISE_STD = 0.1
PRIOR_POLICY_MIX: dict[str, int] = {"expert": 1}

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PreferenceSetRecipe:
    """Everything that determines a preference set's data; a resumed build must match it.

    Args:
        train_tasks (tuple of str, optional): the meta-training tasks. Defaults to :data:`TRAIN_TASKS`.
        valid_tasks (tuple of str, optional): the validation tasks, disjoint from the training
            ones. Defaults to :data:`VALID_TASKS`.
        num_goals (int, optional): goal variations per task, in ``[1, 50]``. Defaults to 25.
        policy_mix (dict, optional): episodes per behaviour label per goal variation.
            Defaults to :data:`HS22_POLICY_MIX`.
        action_noise_std (float, optional): Gaussian action noise of ``train`` and ``valid``.
            Defaults to 0.1.
        prior_policy_mix (dict, optional): episodes per goal variation of ``valid_prior``.
            Defaults to :data:`PRIOR_POLICY_MIX` (one clean expert episode).
        prior_action_noise_std (float, optional): action noise of ``valid_prior``. Defaults to 0.
        discount (float, optional): ``gamma`` of the ``discount`` field. Defaults to 0.99 (HS22).
        seed (int, optional): the set's seed. Defaults to 0.
        num_envs (int, optional): episodes stepped as one batch inside a goal shard (also the
            size of its inner shards). Defaults to 5, which divides HS22's counts but the 2
            random episodes.
        max_episode_steps (int, optional): episode length. Defaults to 500.

    Examples:
        >>> recipe = PreferenceSetRecipe()
        >>> recipe.episodes_per_goal("train"), recipe.episodes_per_goal("valid_prior")
        (52, 1)
        >>> [len(recipe.tasks(split)) * recipe.num_goals for split in SPLITS]
        [250, 125, 125]
        >>> PreferenceSetRecipe(valid_tasks=("reach-v3",))
        Traceback (most recent call last):
        ...
        ValueError: valid_tasks must not repeat training tasks, got reach-v3 in both
    """

    train_tasks: tuple[str, ...] = TRAIN_TASKS
    valid_tasks: tuple[str, ...] = VALID_TASKS
    num_goals: int = 25
    policy_mix: Mapping[str, int] = field(default_factory=lambda: dict(HS22_POLICY_MIX))
    action_noise_std: float = HS22_ACTION_NOISE_STD
    prior_policy_mix: Mapping[str, int] = field(default_factory=lambda: dict(PRIOR_POLICY_MIX))
    prior_action_noise_std: float = 0.0
    discount: float = HS22_DISCOUNT
    seed: int = 0
    num_envs: int = 5
    max_episode_steps: int = MAX_EPISODE_STEPS

    def __post_init__(self):
        for name in ("train_tasks", "valid_tasks"):
            tasks = tuple(check_task(task) for task in getattr(self, name))
            if len(set(tasks)) != len(tasks):
                raise ValueError(f"{name} must not repeat a task, got {', '.join(tasks)}")
            object.__setattr__(self, name, tasks)
        both = sorted(set(self.train_tasks) & set(self.valid_tasks))
        if both:
            raise ValueError(f"valid_tasks must not repeat training tasks, got {', '.join(both)} in both")
        if not self.train_tasks and not self.valid_tasks:
            raise ValueError("a preference set needs at least one task in train_tasks or valid_tasks")
        if not 1 <= self.num_goals <= NUM_GOALS:
            raise ValueError(f"num_goals must be in [1, {NUM_GOALS}], got {self.num_goals}")
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")
        check_episode_steps(self.max_episode_steps)
        for name in ("policy_mix", "prior_policy_mix"):
            mix = {str(label): int(count) for label, count in getattr(self, name).items()}
            shard_plan(mix, self.num_envs)  # checks labels and counts
            object.__setattr__(self, name, mix)
        for name in ("action_noise_std", "prior_action_noise_std"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {self.discount}")

    def tasks(self, split: str) -> tuple[str, ...]:
        """The tasks of ``split`` (one of :data:`SPLITS`)."""
        _check_split(split)
        return self.train_tasks if split == "train" else self.valid_tasks

    def _split_mix(self, split: str) -> tuple[dict[str, int], float]:
        _check_split(split)
        if split == "valid_prior":
            return dict(self.prior_policy_mix), float(self.prior_action_noise_std)
        return dict(self.policy_mix), float(self.action_noise_std)

    def episodes_per_goal(self, split: str) -> int:
        return sum(self._split_mix(split)[0].values())

    def goal_shards(self, root: str | os.PathLike) -> list[GoalShard]:
        """Every goal shard of the set, split by split, task by task, goal by goal."""
        shards = []
        for split in SPLITS:
            policy_mix, noise = self._split_mix(split)
            for task in self.tasks(split):
                for goal in range(self.num_goals):
                    shards.append(GoalShard(
                        split, task, goal, str(goal_shard_path(root, split, task, goal)),
                        goal_shard_seed(self.seed, task, goal), policy_mix, noise,
                        self.num_envs, self.max_episode_steps,
                    ))
        return shards

    def to_dict(self) -> dict:
        fields = dataclasses.asdict(self)
        return {name: list(value) if isinstance(value, tuple) else value for name, value in fields.items()}

    @classmethod
    def from_dict(cls, values: Mapping) -> PreferenceSetRecipe:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown recipe fields {unknown}")
        return cls(**{name: tuple(value) if isinstance(value, list) else value for name, value in values.items()})


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")


def goal_shard_path(root: str | os.PathLike, split: str, task: str, goal: int) -> Path:
    """``root/<split>/<task>/goal_XX``."""
    return Path(root) / split / task / f"goal_{goal:02d}"


def goal_shard_seed(seed: int, task: str, goal: int) -> int:
    """The collection seed of goal shard ``(task, goal)``: independent streams, stable across runs.

    The task enters by a CRC of its name, not its position in a task list, so adding a task
    to a recipe leaves the other shards' data as it was.
    """
    return int(np.random.SeedSequence([seed, zlib.crc32(task.encode()), goal]).generate_state(1)[0])


@dataclass(frozen=True)
class GoalShard:
    """One job of a build: a ``collect_episodes`` dataset of one task on one goal variation."""

    split: str
    task: str
    goal: int
    path: str
    seed: int
    policy_mix: Mapping[str, int]
    action_noise_std: float
    num_envs: int
    max_episode_steps: int

    @property
    def num_episodes(self) -> int:
        return sum(self.policy_mix.values())


def build_bytes(shards: Sequence[GoalShard], num_workers: int) -> int:
    """Memory a build holds at its widest (an estimate, checked before it starts): each worker (a process when there
    are several) collecting its widest goal shard on envs it keeps."""
    widest = max(collection_bytes(shard.policy_mix, shard.num_envs, 1, shard.goal, shard.max_episode_steps) for shard in shards)
    return num_workers * (widest + (PROCESS_BYTES if num_workers > 1 else 0))


def _folder_bytes(path: Path) -> int:
    return sum(file.stat().st_size for file in path.rglob("*") if file.is_file())


def _finished(shard: GoalShard) -> bool:
    """Whether the shard is complete and every listed file has its size."""
    try:
        return bool(load_episodes(shard.path).metadata.get("complete"))
    except DatasetError:
        return False


def collect_goal_shard(shard: GoalShard) -> dict:
    """Collect (or resume, or repair) one goal shard; returns a few numbers, never the data.

    A shard whose finished parts fail validation is deleted and collected again. The
    dataset itself stays on disk: what comes back to the caller is a small dict
    (``episodes``, ``seconds``, ``bytes``, ``repaired``), so the caller's memory stays flat.
    """
    root = Path(shard.path)
    repaired = None
    if root.exists():
        try:
            load_episodes(root)
        except DatasetError as error:
            repaired = str(error)
            shutil.rmtree(root)
    start = time.perf_counter()
    dataset = collect_episodes(
        root, shard.task, dict(shard.policy_mix), shard.seed, shard.num_envs, 1, shard.goal,
        shard.action_noise_std, 0.0, shard.max_episode_steps, progress=False,
    )
    return {"episodes": dataset.num_episodes, "seconds": time.perf_counter() - start,
            "bytes": _folder_bytes(root), "repaired": repaired}


def _quiet_worker() -> None:
    """One torch thread per worker (the processes share the cores) and no per-shard log lines."""
    torch.set_num_threads(1)
    logging.getLogger("torchrl").setLevel(logging.WARNING)


def _collect_in_worker(shard: GoalShard) -> dict:
    _quiet_worker()
    return collect_goal_shard(shard)


def _run_inline(shards: Sequence[GoalShard]) -> Iterator[tuple[GoalShard, dict | BaseException]]:
    try:
        for shard in shards:
            try:
                yield shard, collect_goal_shard(shard)
            except Exception as error:  # one bad shard must not stop the others
                yield shard, error
    finally:
        release_env_pool()


def _run_processes(shards: Sequence[GoalShard], num_workers: int) -> Iterator[tuple[GoalShard, dict | BaseException]]:
    # spawn: a forked MuJoCo / torch state is not safe to reuse in the child.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=num_workers, mp_context=context, initializer=_quiet_worker) as pool:
        futures = {pool.submit(collect_goal_shard, shard): shard for shard in shards}
        try:
            for future in as_completed(futures):
                error = future.exception()
                yield futures[future], error if error is not None else future.result()
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _run_ray(shards: Sequence[GoalShard], num_workers: int, address: str | None) -> Iterator[tuple[GoalShard, dict | BaseException]]:
    """The same job as a Ray task, at most ``num_workers`` in flight, on a local or remote cluster."""
    ray = _import_ray()
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    remote_job = ray.remote(num_cpus=1)(_collect_in_worker)
    waiting = list(shards)
    in_flight = {}
    while waiting or in_flight:
        while waiting and len(in_flight) < num_workers:
            shard = waiting.pop(0)
            in_flight[remote_job.remote(shard)] = shard
        (ready,), _ = ray.wait(list(in_flight), num_returns=1)
        shard = in_flight.pop(ready)
        try:
            yield shard, ray.get(ready)
        except ray.exceptions.RayError as error:  # a task's own exception is its cause
            yield shard, getattr(error, "cause", None) or error


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ImportError("backend=ray needs ray: pip install 'rewardpipe[ray]'") from None
    return ray


def check_backend(backend: str, num_workers: int) -> None:
    """Raise a one-line error for an unknown backend, a worker count < 1 or a missing ray."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if num_workers < 1:
        raise ValueError(f"num_workers must be >= 1, got {num_workers}")
    if backend == "ray":
        _import_ray()


def read_recipe(root: str | os.PathLike) -> PreferenceSetRecipe:
    """The recipe of the set at ``root``; a missing or damaged manifest is a one-line :class:`DatasetError`."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise DatasetError(f"no preference set at {root}: {MANIFEST} is missing (build it with `rewardpipe dataset root={root}`)")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DatasetError(f"corrupt preference set manifest {path}: {error}") from None
    if not isinstance(manifest, dict) or manifest.get("schema") != SET_SCHEMA:
        found = manifest.get("schema") if isinstance(manifest, dict) else None
        raise DatasetError(f"{path} has schema {found!r}; this rewardpipe reads {SET_SCHEMA!r}")
    try:
        return PreferenceSetRecipe.from_dict(manifest.get("recipe", {}))
    except (TypeError, ValueError) as error:
        raise DatasetError(f"bad recipe in {path}: {error}") from None


def _open_set(root: Path, recipe: PreferenceSetRecipe) -> None:
    """Write the manifest of a new set, or check that an existing one has the same recipe."""
    if (root / MANIFEST).exists():
        on_disk = read_recipe(root).to_dict()
        asked = recipe.to_dict()
        differing = [f"{key}: {on_disk[key]!r} on disk, {value!r} asked" for key, value in asked.items() if on_disk[key] != value]
        if differing:
            raise DatasetError(f"preference set {root} was built with another recipe ({'; '.join(differing)}); pick another root= or delete it")
        return
    write_json_atomic(root / MANIFEST, {"schema": SET_SCHEMA, "recipe": recipe.to_dict()})


@dataclass
class BuildSummary:
    """What a build did: shards collected (or resumed), repaired, and their cost."""

    root: Path
    shards_total: int
    shards_built: int = 0
    episodes_built: int = 0
    seconds: float = 0.0
    bytes_built: int = 0
    repaired: list[str] = field(default_factory=list)


def build_preference_set(
    root: str | os.PathLike,
    recipe: PreferenceSetRecipe | None = None,
    num_workers: int = 1,
    backend: str = "process",
    ray_address: str | None = None,
    progress: bool = True,
) -> BuildSummary:
    """Build (or resume) the preference set of ``recipe`` at ``root``, one job per goal shard.

    Args:
        root (path): the set's folder; an unfinished set with the same recipe is resumed.
        recipe (PreferenceSetRecipe, optional): Defaults to report 003's full recipe.
        num_workers (int, optional): goal shards collected at once. With ``backend="process"``,
            1 runs them in this process and more in a spawn-context process pool. Defaults to 1.
        backend (str, optional): ``"process"`` (one machine) or ``"ray"`` (the same job as
            ``ray.remote`` tasks; an initialised Ray is used as it is). Defaults to ``"process"``.
        ray_address (str, optional): ``ray.init`` address when Ray is not initialised yet
            (``None``: start a local instance, ``"auto"``: join a running cluster).
        progress (bool, optional): a progress bar of episodes. Defaults to True.

    Raises:
        DatasetError: one line, for a set of another recipe (before any work) or for the
            shards that failed (after the others have finished).
    """
    recipe = PreferenceSetRecipe() if recipe is None else recipe
    check_backend(backend, num_workers)
    root = Path(root)
    _open_set(root, recipe)
    shards = recipe.goal_shards(root)
    todo = [shard for shard in shards if not _finished(shard)]
    summary = BuildSummary(root, shards_total=len(shards))
    total = sum(shard.num_episodes for shard in shards)
    bar = tqdm(total=total, initial=total - sum(shard.num_episodes for shard in todo),
               desc="dataset", unit="episode", disable=not progress)
    if backend == "ray":
        results = _run_ray(todo, num_workers, ray_address)
    elif num_workers == 1:
        results = _run_inline(todo)
    else:
        results = _run_processes(todo, num_workers)
    failures = []
    start = time.perf_counter()
    for shard, result in results:
        if isinstance(result, BaseException):
            failures.append((shard, result))
            continue
        summary.shards_built += 1
        summary.episodes_built += result["episodes"]
        summary.bytes_built += result["bytes"]
        if result["repaired"] is not None:
            summary.repaired.append(shard.path)
            _log.warning("rebuilt %s: %s", shard.path, result["repaired"])
        bar.update(shard.num_episodes)
    bar.close()
    summary.seconds = time.perf_counter() - start
    if failures:
        shard, error = failures[0]
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise DatasetError(f"{len(failures)} of {len(todo)} goal shards failed ({summary.shards_built} done); "
                           f"first: {shard.path}: {type(error).__name__}: {message}; run again to retry them")
    return summary


def load_task_episodes(root: str | os.PathLike, split: str, task: str) -> TensorDict:
    """One task's episodes of one split, all its goal shards in one ``[E, T]`` TensorDict.

    Episodes are ordered by goal variation, then as stored in each shard; ``goal_index``
    and ``policy`` (an index into ``pipeline.experts.POLICY_LABELS``) say which is which.
    ``("next", "discount")`` is added (see the module docstring).

    Raises:
        DatasetError: one line naming the set, the task or the goal shard that is missing,
            unfinished, truncated or corrupt. Other tasks' shards are not read.
    """
    recipe = read_recipe(root)
    check_task(task)
    tasks = recipe.tasks(split)
    if task not in tasks:
        raise DatasetError(f"preference set {root} has no {split} task {task!r}; its {split} tasks: {', '.join(tasks) or 'none'}")
    shards = []
    for goal in range(recipe.num_goals):
        path = goal_shard_path(root, split, task, goal)
        dataset = load_episodes(path)
        if not dataset.metadata.get("complete"):
            raise DatasetError(f"unfinished goal shard {path} ({dataset.num_episodes} of {recipe.episodes_per_goal(split)} "
                               f"episodes); run `rewardpipe dataset root={root}` again to finish it")
        shards.extend(dataset.shards)
    episodes = torch.cat(shards, dim=0)
    terminated = episodes["next", "terminated"].float()
    episodes["next", "discount"] = recipe.discount * (1.0 - terminated)
    return episodes
