"""rewardpipe plot-adapt: init names, means over seeds, queries needed on log K, files, the command and its errors."""
import csv
import json
import math

import pytest

from pipeline.cli import main
from pipeline.meta.report import (AdaptPoint, QueryTarget, adapt_points, difference_rows, init_label, load_adapt_results,
                                  queries_needed, report_adaptation, target_rows, targets_met)

METRIC = "post_adaptation/accuracy"
# (init folder, K) -> accuracy per seed 0, 1, 2
ACCURACY = {
    ("scratch", 10): (0.50, 0.54, 0.52), ("scratch", 100): (0.70, 0.74, 0.72),
    ("maml", 10): (0.62, 0.62, 0.62), ("maml", 100): (0.82, 0.82, 0.82),
    ("reptile", 10): (0.75, 0.75, 0.75), ("reptile", 100): (0.80, 0.80, 0.80),
}


@pytest.fixture
def adapt_runs(tmp_path):
    """Adapt results of scratch and two pretrain runs (one with its config.yaml, one without) on one task and prior."""
    inits = {"scratch": "scratch"}
    for name, settings in (("maml", {"algorithm": "maml"}), ("reptile", None)):
        folder = tmp_path / "pretrain" / name
        folder.mkdir(parents=True)
        if settings is not None:
            (folder / "config.yaml").write_text(json.dumps(settings))  # JSON is YAML
        inits[name] = str(folder / "reward_ensemble.safetensors")
    for (init, k), values in ACCURACY.items():
        for seed, accuracy in enumerate(values):
            out = tmp_path / "runs" / "adapt" / "drawer-open-v3" / f"{init}-K{k}-seed{seed}"
            out.mkdir(parents=True)
            (out / "result.json").write_text(json.dumps({
                "task": "drawer-open-v3", "init": inits[init], "method": "disagreement", "num_queries": k, "prior": "none",
                "seed": seed, "pre_adaptation/accuracy": 0.5, METRIC: accuracy}))
    return tmp_path


def test_init_labels_name_the_pretrain_algorithm_or_folder(adapt_runs):
    assert init_label("scratch") == "scratch" and init_label("scratch", "adam") == "scratch-adam"
    assert init_label(str(adapt_runs / "pretrain" / "maml" / "reward_ensemble.safetensors")) == "maml"
    maml = str(adapt_runs / "pretrain" / "maml" / "reward_ensemble.safetensors")
    assert init_label(maml, "sgd", "last") == "maml-last"
    # an SGD recipe is named by how it differs from the report's 75 steps at 0.01; Adam keeps its one name
    assert init_label(maml, steps=10) == "maml-10steps" and init_label(maml, lr=0.1, adapt_layers="last") == "maml-lr0.1-last"
    assert init_label(maml, learned_lr=True, lr=0.5) == "maml-learned-lr" and init_label(maml, weight_decay=0.01) == "maml-wd0.01"
    assert init_label("scratch", "adam", lr=0.003, steps=300) == "scratch-adam"
    assert init_label(str(adapt_runs / "pretrain" / "reptile" / "reward_ensemble.safetensors")) == "reptile"  # folder name
    excluding = adapt_runs / "pretrain" / "maml-no-twins"
    excluding.mkdir()
    (excluding / "config.yaml").write_text("algorithm: maml\nexclude_tasks: [drawer-close-v3, door-open-v3]\n")
    assert init_label(str(excluding / "reward_ensemble.safetensors")) == "maml-without-drawer-close-door-open"
    mirroring = adapt_runs / "pretrain" / "maml_mirrored"
    mirroring.mkdir()
    (mirroring / "config.yaml").write_text("algorithm: maml\nmirror_tasks: true\n")
    assert init_label(str(mirroring / "reward_ensemble.safetensors"), steps=10) == "maml-mirrored-10steps"


def test_an_archived_result_keeps_its_init_label_once_runs_is_gone(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # results name their init by a path under runs/, which no longer exists
    archive = tmp_path / "docs" / "results" / "meta-full"
    (archive / "pretrain" / "maml_mirrored").mkdir(parents=True)
    (archive / "pretrain" / "maml_mirrored" / "config.yaml").write_text("algorithm: maml\nmirror_tasks: true\n")
    cell = archive / "adapt" / "drawer-open-v3" / "maml_mirrored-selected" / "uniform-K10-none-seed0"
    cell.mkdir(parents=True)
    (cell / "result.json").write_text(json.dumps({
        "task": "drawer-open-v3", "init": "runs/meta-full/pretrain/maml_mirrored/reward_ensemble.safetensors",
        "method": "uniform", "num_queries": 10, "prior": "none", "seed": 0, "steps": 10, METRIC: 0.7}))
    [result] = load_adapt_results("docs/results/meta-full/adapt/**", METRIC)
    assert result["init_label"] == "maml-mirrored-10steps"
    # an init that was never archived keeps its folder's name; one outside runs/ is only looked for where it is
    assert init_label("runs/meta-full/pretrain/reptile/reward_ensemble.safetensors", archived_near=cell) == "reptile"
    assert init_label("elsewhere/maml_mirrored/reward_ensemble.safetensors", archived_near=cell) == "maml_mirrored"


def test_points_are_means_and_stds_over_seeds(adapt_runs):
    points = adapt_points(load_adapt_results(str(adapt_runs / "runs" / "adapt"), METRIC), METRIC)
    assert [(p.init, p.num_queries, p.seeds) for p in points] == [
        ("maml", 10, 3), ("maml", 100, 3), ("reptile", 10, 3), ("reptile", 100, 3), ("scratch", 10, 3), ("scratch", 100, 3)]
    scratch_10 = points[4]
    assert scratch_10.mean == pytest.approx(0.52) and scratch_10.std == pytest.approx(math.sqrt(0.0008 / 3))


def test_two_recipes_of_an_init_are_told_apart_or_refused(adapt_runs):
    """10 SGD steps beside the report's 75 get a label of their own; two Adam recipes under one label are refused."""
    runs = adapt_runs / "runs" / "adapt" / "drawer-open-v3"
    maml = json.loads((runs / "maml-K10-seed0" / "result.json").read_text())
    for seed in range(3):
        out = runs / f"maml-10steps-K10-seed{seed}"
        out.mkdir()
        (out / "result.json").write_text(json.dumps({**maml, "seed": seed, "steps": 10, METRIC: 0.9}))
    points = {(p.init, p.num_queries): p for p in adapt_points(load_adapt_results(str(runs), METRIC), METRIC)}
    assert points["maml", 10].mean == pytest.approx(0.62) and points["maml-10steps", 10].mean == pytest.approx(0.9)
    for seed, lr in ((0, 0.001), (1, 0.003)):
        out = runs / f"scratch-adam-K10-seed{seed}"
        out.mkdir()
        (out / "result.json").write_text(json.dumps({**maml, "init": "scratch", "seed": seed, "optimizer": "adam", "lr": lr}))
    with pytest.raises(ValueError, match=r"^scratch-adam on drawer-open-v3 at K=10 covers two recipes.*'lr': 0.001.*'lr': 0.003"):
        adapt_points(load_adapt_results(str(runs), METRIC), METRIC)


def test_queries_needed_interpolates_on_log_k():
    needed, at_most = queries_needed([10, 25, 100], [0.5, 0.6, 0.8], 0.7)
    assert not at_most and needed == pytest.approx(math.exp(math.log(25) + 0.5 * (math.log(100) - math.log(25))))  # 50
    assert queries_needed([10, 25, 100], [0.5, 0.6, 0.8], 0.6) == (pytest.approx(25.0), False)
    assert queries_needed([10, 100], [0.75, 0.8], 0.7) == (10.0, True)
    assert queries_needed([10, 100], [0.5, 0.6], 0.7) == (None, False)


def test_report_writes_figures_and_tables_and_queries_saved(adapt_runs):
    results = load_adapt_results(str(adapt_runs / "runs" / "adapt" / "**"), METRIC)
    files, table, saved, targets = report_adaptation(results, adapt_runs / "figures", METRIC)
    assert sorted(path.name for path in files) == ["differences.csv", "drawer-open-v3_none_disagreement.pdf",
                                                  "drawer-open-v3_none_disagreement.png", "queries_saved.csv", "table.csv",
                                                  "table.md", "targets.csv"]
    assert targets == []  # the targets need K = 25 and 200 and prior data, which these runs lack
    assert all(path.stat().st_size > 1000 for path in files if path.suffix in (".png", ".pdf"))
    assert len(table) == 6 and table[0]["K"] == 10 and table[0][f"{METRIC}_mean"] == 0.62
    rows = {(row["init"], row["scratch_K"]): row for row in saved}
    # maml: 0.62 at 10, 0.82 at 100; scratch's 0.72 at K=100 is reached halfway in log K: K = sqrt(10 * 100)
    assert rows["maml", 100]["init_K_needed"] == pytest.approx(31.6) and not rows["maml", 100]["at_most"]
    assert rows["maml", 100]["queries_saved"] == pytest.approx(68.4)
    assert rows["maml", 10]["at_most"] and rows["maml", 10]["init_K_needed"] == 10  # above scratch's 0.52 already
    assert rows["reptile", 100]["at_most"] and rows["reptile", 100]["queries_saved"] == 90
    markdown = (adapt_runs / "figures" / "table.md").read_text().splitlines()
    assert markdown[:4] == ["drawer-open-v3, disagreement queries:", "", "| prior | init | seeds | K=10 | K=100 |", "|---|---|---|---|---|"]
    assert markdown[4:] == ["| none | maml | 3 | 0.620 ± 0.000 | 0.820 ± 0.000 |", "| none | reptile | 3 | 0.750 ± 0.000 | 0.800 ± 0.000 |",
                            "| none | scratch | 3 | 0.520 ± 0.016 | 0.720 ± 0.016 |"]  # numpy's std, ddof = 0
    with open(adapt_runs / "figures" / "queries_saved.csv") as file:
        assert len(list(csv.DictReader(file))) == 4


def _points(task, prior, init, means):
    """A curve of AdaptPoints: {K: per-seed values}."""
    return [AdaptPoint(task, prior, "disagreement", init, k, float(sum(v) / len(v)), 0.0, len(v), tuple(v))
            for k, v in means.items()]


def test_targets_compare_few_queries_with_the_reference_at_many_and_at_every_k():
    points = (_points("door-close-v3", "none", "scratch-adam", {10: (0.6, 0.62), 25: (0.7, 0.72), 100: (0.8, 0.82)})
              + _points("door-close-v3", "none", "scratch", {25: (0.9, 0.9), 100: (0.95, 0.95)})   # never a meta-init
              + _points("door-close-v3", "none", "maml", {10: (0.85, 0.87), 25: (0.83, 0.85), 100: (0.84, 0.86)})
              # above the reference's K=100 at 25 but below it at K=100 itself
              + _points("door-close-v3", "none", "reptile", {10: (0.7, 0.7), 25: (0.9, 0.9), 100: (0.7, 0.7)})
              + _points("door-close-v3", "reweighted", "maml", {10: (0.78, 0.8)}))
    target = QueryTarget("25 reach 100", "none", 25, "none", 100, every_k=True)
    prior = QueryTarget("prior 10 reach 100", "reweighted", 10, "none", 100)
    rows = {(row["target"], row["init"]): row for row in target_rows(points, "scratch-adam", [target, prior])}
    assert sorted(rows) == [("25 reach 100", "maml"), ("25 reach 100", "reptile"), ("prior 10 reach 100", "maml")]
    maml = rows["25 reach 100", "maml"]
    assert (maml["init_mean"], maml["reference_mean"], maml["margin"], maml["lowest_margin_over_k"]) == (0.84, 0.81, 0.03, 0.04)
    assert maml["met"] and maml["seeds"] == 2 and maml["p_welch"] == pytest.approx(0.168, abs=0.001)  # t = 2.12, 2 dof
    reptile = rows["25 reach 100", "reptile"]
    assert reptile["margin"] == 0.09 and reptile["lowest_margin_over_k"] == -0.11 and not reptile["met"]
    assert rows["prior 10 reach 100", "maml"]["margin"] == -0.02 and not rows["prior 10 reach 100", "maml"]["met"]
    assert rows["prior 10 reach 100", "maml"]["lowest_margin_over_k"] is None
    # the best init per task is one that meets the target, though reptile's margin there is larger
    best = targets_met(list(rows.values()))
    assert best["25 reach 100"]["door-close-v3"]["init"] == "maml" and not best["prior 10 reach 100"]["door-close-v3"]["met"]


def test_differences_compare_each_init_with_the_reference_at_every_k_and_prior_both_ran():
    points = (_points("door-close-v3", "none", "maml", {10: (0.6, 0.62), 25: (0.7, 0.72), 100: (0.8, 0.82)})
              + _points("door-close-v3", "none", "maml-mirrored", {10: (0.6, 0.62), 25: (0.8, 0.82)})
              + _points("door-close-v3", "reweighted", "maml-mirrored", {10: (0.9, 0.9)})  # no reference with this prior
              + _points("drawer-open-v3", "none", "maml-mirrored", {10: (0.9, 0.9)}))  # nor on this task
    rows = difference_rows(points, "maml")
    assert [(row["init"], row["K"], row["difference"]) for row in rows] == [("maml-mirrored", 10, 0.0), ("maml-mirrored", 25, 0.1)]
    assert rows[1]["init_mean"] == 0.81 and rows[1]["reference_mean"] == 0.71 and rows[1]["seeds"] == 2
    assert rows[1]["p_welch"] == pytest.approx(0.0194, abs=0.001)  # t = 7.07 on 2 dof


def test_plot_adapt_command(adapt_runs, monkeypatch, capsys):
    monkeypatch.chdir(adapt_runs)
    assert main(["plot-adapt", "runs_glob=runs/adapt/**", "out=figures/adapt"]) == 0
    out = capsys.readouterr().out
    assert "drawer-open-v3 prior none disagreement: scratch has 0.720 at K=100, maml reaches it at K=31.6" in out
    assert "scratch has 0.520 at K=10, reptile reaches it at K<=10" in out
    assert "18 adapt run(s), 6 points: 2 figure files, table.csv, queries_saved.csv, targets.csv, differences.csv and table.md in figures/adapt" in out
    assert (adapt_runs / "figures" / "adapt" / "drawer-open-v3_none_disagreement.png").exists()


@pytest.mark.parametrize("override, message", [
    ("runs_glob=nowhere/**", "no result.json under 'nowhere/**'"),
    ("metric=post_adaptation/f1", "has no post_adaptation/f1; known metrics: pre_adaptation/accuracy, post_adaptation/accuracy"),
    ("reference=fomaml", "reference init 'fomaml' has no run under 'runs/adapt/**'; its inits: maml, reptile, scratch"),
])
def test_bad_command_lines_are_one_line_errors(override, message, adapt_runs, monkeypatch, capsys):
    monkeypatch.chdir(adapt_runs)
    assert main(["plot-adapt", "runs_glob=runs/adapt/**", "out=figures/adapt", override]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert not (adapt_runs / "figures").exists()
