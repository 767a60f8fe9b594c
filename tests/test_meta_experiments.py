"""scripts/meta_experiments.sh refuses a bad query-selection method, cell or algorithm name before any pre-training starts."""
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "meta_experiments.sh"


@pytest.mark.parametrize("setting, message", [
    ({"METHOD": "random"}, "METHOD=random: the query selection must be one of uniform, disagreement, entropy"),
    ({"CELLS": "scratch-adm selected"}, "CELLS has scratch-adm: each must be one of scratch, scratch-adam, report, selected"),
    ({"ALGORITHMS": "maml metasgd"}, "ALGORITHMS has metasgd: each must be one of iterated_maml,maml,maml_mirrored,meta_sgd,reptile"),
])
def test_a_bad_setting_is_refused_in_one_line_before_any_work(tmp_path, setting, message):
    run = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=120,
                         env={"PATH": "/usr/bin:/bin", "PYTHON": sys.executable, "OUT": str(tmp_path / "meta"), **setting})
    assert run.returncode != 0
    assert run.stderr.strip() == message
    assert not (tmp_path / "meta").exists()
