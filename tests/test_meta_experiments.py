"""scripts/meta_experiments.sh refuses a bad query-selection method before any pre-training starts."""
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "meta_experiments.sh"


def test_an_unknown_query_selection_method_is_refused_in_one_line_before_any_work(tmp_path):
    run = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, timeout=120,
                         env={"PATH": "/usr/bin:/bin", "PYTHON": sys.executable, "METHOD": "random",
                              "OUT": str(tmp_path / "meta")})
    assert run.returncode != 0
    assert run.stderr.strip() == "METHOD=random: the query selection must be one of uniform, disagreement, entropy"
    assert not (tmp_path / "meta").exists()
