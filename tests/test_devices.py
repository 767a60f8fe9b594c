"""The ``device`` setting: checked names, ``auto``, minibatches moved to the loss's device, runs across devices."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from pipeline.cli import check_command_line, main
from pipeline.devices import check_device, resolve_device
from pipeline.rl import train_ppo, train_sac
from pipeline.rl.hooks import ReplayBufferHook
from tests.test_ppo import SMALL as PPO_SMALL
from tests.test_ppo import read_csv
from tests.test_sac import SMALL as SAC_SMALL

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


@pytest.mark.parametrize("name", ["gpu", "cuda:", "cuda:x", "CPU", "mps", ""])
def test_a_name_that_is_not_a_device_is_one_line(name):
    with pytest.raises(ValueError, match=rf"device='{name}' is not a device; expected one of auto, cpu, cuda, cuda:N"):
        check_device(name)


def test_a_gpu_this_machine_lacks_is_refused():
    count = torch.cuda.device_count()
    with pytest.raises(ValueError, match=rf"device='cuda:{count}': this machine has {count} CUDA device\(s\)"):
        check_device(f"cuda:{count}")


@pytest.mark.skipif(torch.cuda.is_available(), reason="auto takes the GPU here")
def test_auto_is_the_cpu_without_a_gpu():
    assert resolve_device("auto") == torch.device("cpu")


def test_sampled_minibatches_go_to_the_loss_device():
    buffer = ReplayBuffer(storage=LazyTensorStorage(8), batch_size=4)
    hook = ReplayBufferHook(buffer, keys=["observation"], device="meta")  # the meta device stands in for a GPU
    hook.extend(TensorDict(observation=torch.randn(2, 4, 3), reward=torch.ones(2, 4, 1), batch_size=[2, 4]))
    sample = hook.sample(None)
    assert buffer.storage.device == torch.device("cpu") and list(sample.keys()) == ["observation"]
    assert sample["observation"].device == torch.device("meta")
    on_cpu = ReplayBufferHook(buffer, device="cpu").sample(None)
    assert on_cpu["observation"].device == torch.device("cpu")


def test_a_bad_device_is_one_line_before_training(tmp_path, capsys):
    assert main(["train", f"run_dir={tmp_path / 'run'}", "device=gpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "device='gpu' is not a device" in err[0], err
    assert not (tmp_path / "run").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="auto takes the GPU here")
def test_auto_and_cpu_train_the_same_run_on_a_machine_without_a_gpu(tmp_path):
    losses = []
    for device in ("cpu", "auto"):
        (cfg,) = check_command_line("train", [*PPO_SMALL, f"run_dir={tmp_path / device}", f"device={device}",
                                              "collector.total_frames=256", "eval.every_frames=0"])
        train_ppo(cfg)
        losses.append(read_csv(tmp_path / device, "train/loss_objective"))
    assert losses[0] == losses[1]


def _train_then_resume_elsewhere(train, small: list[str], run_dir: Path, frames: tuple[int, int], metric: str):
    """Train on the GPU, then go on from its checkpoint on the CPU: the run resumes, losses stay finite."""
    for device, total in (("cuda", frames[0]), ("cpu", frames[1])):
        (cfg,) = check_command_line("train", [*small, f"run_dir={run_dir}", f"device={device}",
                                              f"collector.total_frames={total}"])
        trainer = train(cfg)
        assert trainer.collected_frames == total
    rows = read_csv(run_dir, metric)
    assert rows[-1][0] == frames[1] and all(math.isfinite(value) for _, value in rows)


@cuda
def test_ppo_trains_on_the_gpu_and_resumes_on_the_cpu(tmp_path):
    _train_then_resume_elsewhere(train_ppo, PPO_SMALL, tmp_path / "run", (256, 512), "train/loss_objective")


@cuda
def test_sac_trains_on_the_gpu_and_resumes_on_the_cpu(tmp_path):
    _train_then_resume_elsewhere(train_sac, SAC_SMALL, tmp_path / "run", (200, 300), "train/loss_qvalue")
