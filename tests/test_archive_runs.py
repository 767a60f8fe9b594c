"""scripts/archive_runs.sh keeps a run's evidence (config, scalars, results) and leaves its checkpoints behind."""
import subprocess
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "archive_runs.sh"


def _write(path: Path, text: str = "x") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _archive(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SCRIPT), *args], cwd=cwd, env={"PATH": "/usr/bin:/bin", "ARCHIVE": "kept"},
                          capture_output=True, text=True)


def test_the_archive_mirrors_configs_scalars_and_results_without_checkpoints(tmp_path):
    run = tmp_path / "runs" / "sac" / "seed1"
    _write(run / "config.yaml", "seed: 1")
    _write(run / "logs" / "scalars" / "train" / "episode_success.csv", "step,value\n2000,0.5\n")
    _write(run / "checkpoints" / "last" / "config.yaml")
    _write(run / ".hydra" / "config.yaml")
    _write(run / "buffer.memmap")
    adapt = tmp_path / "runs" / "adapt" / "drawer-open-v3" / "maml" / "K10"
    _write(adapt / "result.json", "{}")
    _write(adapt / "reward_ensemble.safetensors")
    pretrain = tmp_path / "runs" / "pretrain" / "maml"
    _write(pretrain / "valid.csv")
    _write(pretrain / "reward_ensemble.safetensors", "weights")
    _write(pretrain / "inner_lrs.safetensors", "step sizes")
    _write(pretrain / "inits" / "step-000100" / "reward_ensemble.safetensors")

    done = _archive(tmp_path, "runs/sac", "runs/adapt", "runs/pretrain")
    assert done.returncode == 0, done.stderr
    kept = sorted(str(path.relative_to(tmp_path / "kept")) for path in (tmp_path / "kept").rglob("*") if path.is_file())
    assert kept == ["adapt/drawer-open-v3/maml/K10/result.json", "pretrain/maml/valid.csv", "sac/seed1/config.yaml",
                    "sac/seed1/logs/scalars/train/episode_success.csv"]
    assert (tmp_path / "kept" / "sac/seed1/logs/scalars/train/episode_success.csv").read_text() == "step,value\n2000,0.5\n"

    assert _archive(tmp_path, "--inits", "runs/pretrain").returncode == 0
    assert (tmp_path / "kept" / "pretrain/maml/reward_ensemble.safetensors").read_text() == "weights"
    assert (tmp_path / "kept" / "pretrain/maml/inner_lrs.safetensors").read_text() == "step sizes"
    assert not (tmp_path / "kept" / "pretrain/maml/inits").exists()


def test_a_folder_outside_runs_or_missing_is_refused_in_one_line(tmp_path):
    (tmp_path / "elsewhere").mkdir()
    for args, message in ((["elsewhere"], "elsewhere is not under runs/"), (["runs/none"], "no folder runs/none"), ([], "usage")):
        done = _archive(tmp_path, *args)
        assert done.returncode == 2 and message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "kept").exists()
