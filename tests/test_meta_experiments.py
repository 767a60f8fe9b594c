"""scripts/meta_experiments.sh refuses a bad query-selection method, cell or algorithm name before any pre-training starts."""
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "meta_experiments.sh"


@pytest.mark.parametrize("setting, message", [
    ({"METHOD": "random"}, "METHOD=random: the query selection must be one of uniform, disagreement, entropy"),
    ({"CELLS": "scratch-adm selected"}, "CELLS has scratch-adm: each must be one of scratch, scratch-adam, report, selected"),
    ({"ALGORITHMS": "maml metasgd"}, "ALGORITHMS has metasgd: each must be one of iterated_maml,maml,meta_sgd,reptile"),
])
def test_a_bad_setting_is_refused_in_one_line_before_any_work(tmp_path, setting, message):
    run = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=120,
                         env={"PATH": "/usr/bin:/bin", "PYTHON": sys.executable, "OUT": str(tmp_path / "meta"), **setting})
    assert run.returncode != 0
    assert run.stderr.strip() == message
    assert not (tmp_path / "meta").exists()


def test_mirror_pretrain_seed_and_reference_reach_their_commands(tmp_path):
    calls, out = tmp_path / "calls", tmp_path / "meta"
    python = tmp_path / "python"  # stands in for the pipeline: records each command, does nothing
    python.write_text(f'#!/bin/sh\necho "$@" >> {calls}\n')
    python.chmod(0o755)
    run = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=60,
                         env={"PATH": "/usr/bin:/bin", "PYTHON": str(python), "OUT": str(out), "MIRROR": "true",
                              "ALGORITHMS": "maml", "CELLS": "selected", "TASKS": "door-close-v3", "SEEDS": "0",
                              "PRETRAIN_SEED": "2", "REFERENCE": "maml-10steps",
                              "INIT_RECIPE": "optimizer=sgd lr=0.01 steps=10"})
    assert run.returncode == 0, run.stderr
    pretrain, adapt = [[line for line in calls.read_text().splitlines() if f"pipeline.cli {job}" in line]
                       for job in ("pretrain", "adapt")]
    assert len(pretrain) == 1 and pretrain[0].endswith(f"mirror_tasks=true out={out}/pretrain/maml_mirrored")
    assert " seed=2 " in pretrain[0] and " seed=0 " in adapt[0]  # the pre-training seed apart from adaptation's
    assert len(adapt) == 1 and f"init={out}/pretrain/maml_mirrored/reward_ensemble.safetensors" in adapt[0]
    assert f"out={out}/adapt/${{task}}/maml_mirrored-selected/" in adapt[0]
    plots = [line for line in calls.read_text().splitlines() if "pipeline.cli plot-adapt" in line]
    assert len(plots) == 2 and all(" reference=maml-10steps " in line for line in plots)
    bad = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=60,
                         env={"PATH": "/usr/bin:/bin", "PYTHON": str(python), "OUT": str(out), "MIRROR": "yes"})
    assert bad.returncode == 2 and bad.stderr.strip() == "MIRROR=yes: must be true or false"
