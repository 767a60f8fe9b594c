"""collector.backend=ray (pipeline/rl/collection.py): the local rows and seeds, tiny PPO and SAC runs on a local
Ray instance (one for the module: starting Ray takes seconds), PPO's resume, and the config errors."""
from __future__ import annotations

import importlib.util
import math
import re
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from pipeline.cli import ConfigError, check_command_line
from pipeline.envs import make_batched_env
from pipeline.rl import make_ppo_trainer, make_sac_trainer
from pipeline.rl.collection import collector_env, joined
from pipeline.runs import write_run_config
from tests.test_ppo import SMALL as PPO_SMALL
from tests.test_sac import SMALL as SAC_SMALL

requires_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                                  reason="ray is not installed (pip install 'rewardpipe[ray]')")
RAY = ["collector.backend=ray", "collector.num_collectors=2"]


def config(small: list[str], run_dir: Path, *overrides: str):
    """``small`` with ``overrides`` in place of its entries of the same keys."""
    keys = {override.split("=", 1)[0] for override in overrides}
    (cfg,) = check_command_line("train", [*(o for o in small if o.split("=", 1)[0] not in keys), f"run_dir={run_dir}", *overrides])
    return cfg


@pytest.fixture(scope="module")
def ray_instance():
    """One local Ray instance of 2 CPUs for the module's runs (the collectors find it initialised and leave it up)."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def read_csv(run_dir: Path, metric: str) -> list[tuple[int, float]]:
    rows = (Path(run_dir) / "logs" / "scalars" / f"{metric}.csv").read_text().splitlines()
    return [(int(frames), float(value)) for frames, value in (row.split(",") for row in rows)]


def mean_action(actor, batch: TensorDict) -> torch.Tensor:
    """The learner's mean action on ``batch``'s observations (normalised by the learner's statistics)."""
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return actor(batch.select("observation").clone())["loc"]


def record(trainer, batches: list, locs: list | None = None) -> None:
    """Keep every batch as the learner's hooks get it (after the postproc) and, for PPO, the learner's mean actions then."""
    trainer.register_op("batch_process", lambda batch: batches.append(batch.clone()))
    if locs is not None:
        trainer.register_op("batch_process", lambda batch: locs.append(mean_action(trainer.loss_module.actor_network, batch)))


# ---------------------------------------------------------------- rows and seeds
def test_collectors_step_the_local_rows_with_their_seeds():
    make = lambda n, seed: make_batched_env("reach-v3", n, seed, max_episode_steps=10)  # noqa: E731 (episodes end: resets)
    policy = lambda td: td.set("action", torch.tanh(3 * td["observation"][..., :4]))  # noqa: E731 (a row's own state)
    local = make(2, 3).rollout(25, policy, break_when_any_done=False)
    parts = [collector_env(make, 3, index, 1).rollout(25, policy, break_when_any_done=False) for index in (0, 1)]
    ours = joined(torch.stack(parts))  # [collectors, 1, T] -> [envs, T]
    assert ours.batch_size == local.batch_size == torch.Size([2, 25])
    for key in ("observation", ("next", "observation"), ("next", "reward"), ("next", "goal_index")):
        assert torch.equal(ours[key], local[key]), key

    draws = []  # each worker's torch generator: seeded from (seed, collector), so reproducible and its own
    for index in (0, 1, 0):
        collector_env(make, 3, index, 1).close()
        draws.append(torch.rand(4))
    assert torch.equal(draws[0], draws[2]) and not torch.equal(draws[0], draws[1])


# ---------------------------------------------------------------- tiny runs
@requires_ray
def test_ppo_on_two_collectors_trains_on_policy_and_resumes(ray_instance, tmp_path):
    batches, locs = [], []
    trainer = make_ppo_trainer(config(PPO_SMALL, tmp_path, *RAY, "eval.every_frames=0"))  # 2 batches of 256
    record(trainer, batches, locs)
    trainer.train()
    resumed = make_ppo_trainer(config(PPO_SMALL, tmp_path, *RAY, "eval.every_frames=0", "collector.total_frames=768"))
    assert resumed.collected_frames == 512
    record(resumed, batches, locs)
    resumed.train()

    assert resumed.collected_frames == 768
    assert [batch.batch_size for batch in batches] == [torch.Size([2, 128])] * 3  # 256 frames, the local [env, time]
    # the workers acted with the learner's weights and observation statistics: after an update (batch 2), after a resume (3)
    for batch, loc in zip(batches, locs):
        torch.testing.assert_close(batch["loc"], loc)
    losses = read_csv(tmp_path, "train/loss_objective")
    assert [frames for frames, _ in losses] == [256, 512, 768] and all(math.isfinite(value) for _, value in losses)


@requires_ray
def test_sac_on_two_collectors_trains(ray_instance, tmp_path):
    batches = []
    trainer = make_sac_trainer(config(SAC_SMALL, tmp_path, *RAY, "eval.every_frames=0"))
    record(trainer, batches)
    trainer.train()

    assert trainer.collected_frames == 300 and len(trainer.replay_buffer) == 300
    assert [batch.batch_size for batch in batches] == [torch.Size([2, 50])] * 3  # 100 frames a batch
    assert not torch.equal(batches[0]["action"][0], batches[0]["action"][1])  # random frames: each worker its own draws
    for metric in ("train/loss_actor", "train/loss_qvalue"):
        losses = read_csv(tmp_path, metric)
        assert len(losses) == 3 and all(math.isfinite(value) for _, value in losses)


# ---------------------------------------------------------------- config errors
@pytest.mark.parametrize("overrides, message", [
    (["collector.backend=spark"], "collector.backend must be one of local, ray, got 'spark'"),
    (["collector.backend=ray", "collector.num_collectors=0"], "collector.num_collectors=0 must be >= 1 and divide env.num_envs=2"),
    (["collector.backend=ray", "collector.num_collectors=3"], "collector.num_collectors=3 must be >= 1 and divide env.num_envs=2"),
    (["collector.num_collectors=2"], "collector.num_collectors=2 needs collector.backend=ray"),
])
@pytest.mark.parametrize("small", [PPO_SMALL, SAC_SMALL], ids=["ppo", "sac"])
def test_bad_collection_settings_are_one_line_errors(small, overrides, message, tmp_path):
    with pytest.raises(ConfigError, match=re.escape(message)):
        config(small, tmp_path, *overrides)


@requires_ray
def test_ray_needs_one_process_per_collector_and_one_task(tmp_path):
    with pytest.raises(ConfigError, match=re.escape("env.num_workers=2 must be 1 with collector.backend=ray")):
        config(PPO_SMALL, tmp_path, *RAY, "env.num_workers=2")
    with pytest.raises(ConfigError, match=re.escape("env.tasks (a multi-task run) collects with collector.backend=local only")):
        config(PPO_SMALL, tmp_path, *RAY, "env.tasks=[reach-v3,push-v3]")


def test_a_run_saved_before_the_backend_keys_resumes_with_the_local_backend_only(tmp_path):
    write_run_config(config(PPO_SMALL, tmp_path))
    saved = OmegaConf.load(tmp_path / "config.yaml")
    for key in ("backend", "num_collectors", "ray_address"):
        saved.collector.pop(key)
    (tmp_path / "config.yaml").write_text(OmegaConf.to_yaml(saved))
    config(PPO_SMALL, tmp_path)  # the same run
    with pytest.raises(ConfigError, match=re.escape("holds a run with other settings (collector.backend: 'local' on disk, 'ray' asked; "
                                                  "collector.num_collectors: 1 on disk, 2 asked)")):
        config(PPO_SMALL, tmp_path, *RAY)


def test_ray_not_installed_is_a_one_line_error(monkeypatch, tmp_path):
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *args, **kw: None if name == "ray" else find_spec(name, *args, **kw))
    message = "collector.backend=ray needs ray, which is not installed: pip install 'rewardpipe[ray]'"
    with pytest.raises(ConfigError, match=re.escape(message)):
        config(SAC_SMALL, tmp_path, *RAY)
