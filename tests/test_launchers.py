"""Sweeps through Hydra's launchers: joblib and a local Ray instance give the runs a serial sweep gives."""
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from multiprocessing import get_context
from pathlib import Path

import pytest
import torch

from pipeline import launchers
from pipeline.cli import main

# one PPO batch of 256 frames on 2 envs of 100-step episodes, 16-16 networks, no evaluation
TINY = [
    "env.task=reach-v3", "env.num_envs=2", "env.max_episode_steps=100", "collector.frames_per_batch=256",
    "collector.total_frames=256", "optim.num_minibatches=4", "optim.num_epochs=1", "model.hidden_sizes=[16,16]",
    "eval.every_frames=0", "progress=false",
]
SEEDS = (1, 2)


def seed_sweep(root: Path, *launcher: str) -> Path:
    """A 2-seed sweep of :data:`TINY` run from ``root``; relative run dirs (``runs/s<seed>``), so config.yaml is the same everywhere."""
    root.mkdir(parents=True)
    result = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "train", "-m", *TINY, f"seed={','.join(map(str, SEEDS))}",
         "run_dir=runs/s${seed}", "hydra.sweep.dir=sweep", *launcher],
        capture_output=True, text=True, cwd=root, timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert sorted(p.name for p in (root / "sweep").iterdir()) == ["0", "1", "multirun.yaml"]  # each job's Hydra output
    return root / "runs"


def files(run_dir: Path) -> list[str]:
    return sorted(str(path.relative_to(run_dir)) for path in run_dir.rglob("*") if path.is_file())


def first_loss(run_dir: Path) -> str:
    return (run_dir / "logs" / "scalars" / "train" / "loss_objective.csv").read_text().splitlines()[0]


def assert_same_runs(runs: Path, serial: Path) -> None:
    assert sorted(p.name for p in runs.iterdir()) == sorted(p.name for p in serial.iterdir()) == [f"s{s}" for s in SEEDS]
    for seed in SEEDS:
        run, reference = runs / f"s{seed}", serial / f"s{seed}"
        assert files(run) == files(reference)
        assert (run / "config.yaml").read_text() == (reference / "config.yaml").read_text()
        assert first_loss(run) == first_loss(reference)
    assert first_loss(serial / "s1") != first_loss(serial / "s2")  # the seeds differ, so the comparison means something


@pytest.fixture(scope="module")
def serial(tmp_path_factory) -> Path:
    """The reference: the same sweep through Hydra's basic launcher, one run after another in one process."""
    return seed_sweep(tmp_path_factory.mktemp("serial") / "sweep")


def test_a_joblib_sweep_gives_the_serial_runs(serial, tmp_path):
    runs = seed_sweep(tmp_path / "joblib", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert_same_runs(runs, serial)


def _processes_mentioning(text: str) -> list[int]:
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if text.encode() in cmdline.read_bytes():
                found.append(int(cmdline.parent.name))
        except OSError:  # ended meanwhile
            pass
    return found


def test_a_local_ray_sweep_gives_the_serial_runs_and_leaves_no_ray_running(serial, tmp_path):
    pytest.importorskip("ray", reason="the ray extra is not installed: pip install -e '.[ray]'")
    pytest.importorskip("hydra_plugins.hydra_ray_launcher", reason="hydra-ray-launcher (the ray extra) is not installed")
    # Ray's session (its sockets) in a short folder of its own: socket paths must stay under 108 characters
    ray_dir = tempfile.mkdtemp(prefix="rp-ray-", dir="/tmp")
    try:
        runs = seed_sweep(tmp_path / "ray", "hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2",
                          "+hydra.launcher.ray.init.include_dashboard=false", f"+hydra.launcher.ray.init._temp_dir={ray_dir}")
        deadline = time.monotonic() + 30  # the instance the command started ends with it
        while _processes_mentioning(ray_dir) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert not _processes_mentioning(ray_dir), "the sweep left its Ray instance running"
        assert any(Path(ray_dir).glob("session_*")), f"Ray did not start its instance in {ray_dir}"
    finally:
        for pid in _processes_mentioning(ray_dir):  # only that instance's processes, should the check fail
            os.kill(pid, signal.SIGKILL)
        shutil.rmtree(ray_dir, ignore_errors=True)
    assert_same_runs(runs, serial)


@pytest.mark.parametrize(
    "override, message",
    [
        ("hydra/launcher=jobib", "rewardpipe train: error: unknown launcher 'jobib' in 'hydra/launcher=jobib'; launchers: basic, joblib"),
        ("hydra.launcher.njobs=2", "rewardpipe train: error: bad override: Key 'njobs' not in 'JobLibLauncherConf'"),
    ],
)
def test_a_bad_launcher_override_is_one_line_before_any_job(override, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["train", "-m", "seed=1,2", "hydra/launcher=joblib", override]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(message)
    assert not (tmp_path / "runs").exists()


def test_a_worker_takes_one_torch_thread_and_the_launching_process_keeps_its_own(monkeypatch):
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        monkeypatch.setattr(launchers, "_launching_pid", os.getpid())  # what main marks
        launchers.prepare_job_process()
        assert torch.get_num_threads() == 2  # a serial job: the command's own setting decides
        monkeypatch.setattr(launchers, "_launching_pid", os.getpid() + 1)  # as seen from a worker
        launchers.prepare_job_process()
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)


def _exit_0_on_sigterm(ready) -> None:
    """A worker: exit code 0 only if SIGTERM reached it (by default SIGTERM ends it with -15)."""
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(0))
    ready.set()
    time.sleep(60)
    sys.exit(1)


def test_under_joblib_the_launching_process_outlives_a_signal_relays_sigterm_and_stops_on_a_second():
    context = get_context("fork")
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    ready = context.Event()
    worker = context.Process(target=_exit_0_on_sigterm, args=(ready,))
    worker.start()
    try:
        assert ready.wait(60)
        with launchers.signals_to_workers(launchers.JOBLIB):
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C: the terminal sends it to the workers too, so it is not relayed
            worker.join(1)
            assert worker.exitcode is None
        with launchers.signals_to_workers(launchers.JOBLIB):
            os.kill(os.getpid(), signal.SIGTERM)
            worker.join(30)
            assert worker.exitcode == 0
            with pytest.raises(KeyboardInterrupt):
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(5)  # the handler runs between bytecodes, at the latest here
    finally:
        if worker.is_alive():
            worker.kill()
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
