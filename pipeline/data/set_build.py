"""Building a preference set (:mod:`pipeline.data.preference_sets`): one job per goal shard, on processes or Ray.

Resuming. A build that was killed resumes at the unfinished goal shards (and inside one,
at its unfinished shard, as ``collect_episodes`` does). Finished shards are re-validated
on resume (every listed file's size); a damaged one is deleted and collected again: the
data is a function of the recipe, so the rebuilt shard is the same data.
"""
from __future__ import annotations

import logging
import multiprocessing
import os
import shutil
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm.auto import tqdm

from pipeline.data.collect import collect_episodes, collection_bytes, release_env_pool
from pipeline.data.episodes import DatasetError, dataset_bytes, load_episodes
from pipeline.data.preference_sets import MANIFEST, SET_SCHEMA, GoalShard, PreferenceSetRecipe, read_recipe
from pipeline.envs import PROCESS_BYTES
from pipeline.io import write_json_atomic
from pipeline.resources import check_disk, check_memory

__all__ = ["BACKENDS", "BuildSummary", "build_bytes", "collect_goal_shard", "check_backend", "build_preference_set", "preflight"]

BACKENDS: tuple[str, ...] = ("process", "ray")

_log = logging.getLogger(__name__)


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


def preflight(cfg) -> None:
    """``rewardpipe dataset``'s checks before it starts: the build's memory and the set's disk, estimated."""
    shards = cfg.recipe().goal_shards(cfg.root)
    episodes = sum(shard.num_episodes for shard in shards)
    sizes = {"num_envs": cfg.num_envs, "num_workers": cfg.num_workers, "episodes": episodes,
             "max_episode_steps": cfg.max_episode_steps}
    check_memory(build_bytes(shards, cfg.num_workers), sizes)
    check_disk(dataset_bytes(episodes, cfg.max_episode_steps), cfg.root, sizes)
