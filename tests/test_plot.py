"""rewardpipe plot (pipeline.plot): finding and grouping runs, mean ± std on a frame grid, the window table, files, errors."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from pipeline.cli import main
from pipeline.plot import compare_runs, group_runs, load_runs, mean_curve, read_scalars

GROUP_BY = ["reward.kind", "reward.planner.kind"]
WINDOWS = [[40000, 50000], [140000, 154000]]


def make_run(root: Path, name: str, *, kind="env", planner="retrieval", seed=1, metrics=None) -> Path:
    """A run dir as rewardpipe train writes it: config.yaml and CSVLogger's ``frames,value`` rows (no header)."""
    path = root / name
    scalars = path / "logs" / "scalars"
    scalars.mkdir(parents=True)
    cfg = {"seed": seed, "env": {"task": "reach-v3"}, "reward": {"kind": kind, "planner": {"kind": planner}}}
    OmegaConf.save(OmegaConf.create(cfg), path / "config.yaml")
    for metric, rows in (metrics or {"eval/success_rate": [(2048, 0.0), (4096, 0.5)]}).items():
        (scalars / metric).parent.mkdir(parents=True, exist_ok=True)
        (scalars / f"{metric}.csv").write_text("".join(f"{frames},{float(value)}\n" for frames, value in rows))
    return path


@pytest.fixture
def comparison_runs(tmp_path):
    """Two variants: env (seeds 1, 2; seed 2 stops before the late window) and subgoal (seed 1, early only)."""
    root = tmp_path / "runs"
    make_run(root, "env-s1", seed=1, metrics={
        "eval/success_rate": [(0, 0.0), (40960, 0.25), (49152, 0.75), (143360, 1.0)],
        "train/episode_return": [(0, 10.0), (40960, 20.0), (143360, 40.0)],
    })
    make_run(root, "env-s2", seed=2, metrics={
        "eval/success_rate": [(0, 0.0), (40960, 0.5), (49152, 1.0), (61440, 1.0)],
        "train/episode_return": [(0, 30.0), (40960, 40.0), (61440, 50.0)],
    })
    make_run(root, "subgoal-s1", kind="subgoal", seed=1, metrics={
        "eval/success_rate": [(0, 0.0), (20480, 0.5)],
        "train/episode_return": [(0, 5.0), (20480, 6.0)],
    })
    return root


def test_read_scalars_of_a_real_train_log(tmp_path):
    path = tmp_path / "success_rate.csv"
    path.write_text("2048,162.35906982421875\n4096,144.79226684570312\n")  # as CSVLogger writes them
    frames, values = read_scalars(path)
    assert frames.tolist() == [2048, 4096] and values.tolist() == [162.35906982421875, 144.79226684570312]


def test_runs_glob_finds_run_dirs_and_groups_them_by_config_keys(tmp_path):
    root = tmp_path / "runs" / "train"
    for name, kind, planner, seed in [("a/s1", "env", "retrieval", 1), ("a/s2", "env", "retrieval", 2),
                                      ("b/s1", "subgoal", "retrieval", 1), ("b/s2", "subgoal", "retrieval", 2),
                                      ("b/s3", "subgoal", "retrieval", 3), ("c/s1", "subgoal", "mean_path", 1)]:
        make_run(root, name, kind=kind, planner=planner, seed=seed)
    (root / "a" / "not-a-run" / "logs").mkdir(parents=True)  # logs/ but no config.yaml
    runs = load_runs(runs_glob=f"{root}/**", group_by=GROUP_BY, metrics=["eval/success_rate"])
    groups = group_runs(runs)
    assert list(groups) == [("env", "retrieval"), ("subgoal", "mean_path"), ("subgoal", "retrieval")]
    assert {variant: [run.seed for run in group] for variant, group in groups.items()} == {
        ("env", "retrieval"): [1, 2], ("subgoal", "mean_path"): [1], ("subgoal", "retrieval"): [1, 2, 3],
    }
    assert groups[("subgoal", "mean_path")][0].path == root / "c" / "s1"
    explicit = load_runs([str(root / "a" / "s1"), str(root / "c" / "s1")], group_by=["reward.kind"], metrics=["eval/success_rate"])
    assert [(run.variant, run.seed) for run in explicit] == [(("env",), 1), (("subgoal",), 1)]


def test_mean_and_std_of_two_seeds_on_their_common_frames():
    first = (np.array([0.0, 10.0, 20.0, 30.0]), np.array([0.0, 1.0, 2.0, 3.0]))
    second = (np.array([10.0, 20.0, 40.0]), np.array([3.0, 5.0, 9.0]))  # at 30: 7, halfway from 5 to 9
    frames, mean, std = mean_curve([first, second])
    assert frames.tolist() == [10.0, 20.0, 30.0]  # 0 and 40 are logged by only one seed
    assert mean.tolist() == [2.0, 3.5, 5.0]
    assert std.tolist() == [1.0, 1.5, 2.0]


def test_window_table_and_figures(comparison_runs, tmp_path):
    metrics = ["eval/success_rate", "train/episode_return"]
    runs = load_runs(runs_glob=f"{comparison_runs}/*", group_by=GROUP_BY, metrics=metrics)
    result = compare_runs(runs, GROUP_BY, metrics, WINDOWS, tmp_path / "figures", title="reach-v3")
    cells = {(row["reward.kind"], row["metric"], row["window_start"]): (row["mean"], row["std"], row["window_seeds"])
             for row in result.rows}
    # env early: seed 1 (0.25 + 0.75) / 2 = 0.5, seed 2 (0.5 + 1.0) / 2 = 0.75; late: seed 1 alone
    assert cells[("env", "eval/success_rate", 40000)] == (0.625, 0.125, 2)
    assert cells[("env", "eval/success_rate", 140000)] == (1.0, 0.0, 1)
    assert cells[("env", "train/episode_return", 40000)] == (30.0, 10.0, 2)
    assert cells[("subgoal", "eval/success_rate", 40000)] == (None, None, 0)
    assert result.markdown.splitlines() == [
        "| reward.kind / reward.planner.kind | seeds | eval/success_rate [40000, 50000] | eval/success_rate [140000, 154000] "
        "| train/episode_return [40000, 50000] | train/episode_return [140000, 154000] |",
        "|---|---|---|---|---|---|",
        "| env / retrieval | 2 | 0.62 ± 0.12 | 1.00 ± 0.00 (1/2 seeds) | 30.00 ± 10.00 | 40.00 ± 0.00 (1/2 seeds) |",
        "| subgoal / retrieval | 1 | n/a | n/a | n/a | n/a |",
    ]
    table = (tmp_path / "figures" / "table.csv").read_text().splitlines()
    assert table[0] == "reward.kind,reward.planner.kind,seeds,metric,window_start,window_end,window_seeds,mean,std"
    assert table[1:3] == ["env,retrieval,2,eval/success_rate,40000,50000,2,0.625,0.125",
                          "env,retrieval,2,eval/success_rate,140000,154000,1,1.0,0.0"]
    assert "subgoal,retrieval,1,eval/success_rate,40000,50000,0,," in table
    for name in ("eval_success_rate", "train_episode_return"):
        assert (tmp_path / "figures" / f"{name}.png").read_bytes().startswith(b"\x89PNG")
        assert (tmp_path / "figures" / f"{name}.pdf").read_bytes().startswith(b"%PDF")
    assert sorted(path.name for path in result.files) == sorted(path.name for path in (tmp_path / "figures").iterdir())
    pdf = (tmp_path / "figures" / "eval_success_rate.pdf").read_bytes()
    compare_runs(runs, GROUP_BY, metrics, WINDOWS, tmp_path / "again", title="reach-v3")
    assert (tmp_path / "again" / "eval_success_rate.pdf").read_bytes() == pdf  # same runs, same bytes


def test_legend_names_each_variant_and_its_seeds(comparison_runs):
    from pipeline.plot import _figure

    runs = load_runs(runs_glob=f"{comparison_runs}/*", group_by=GROUP_BY, metrics=["eval/success_rate"])
    axes = _figure(group_runs(runs), "eval/success_rate", GROUP_BY, "reach-v3").axes[0]
    assert [text.get_text() for text in axes.get_legend().get_texts()] == ["env / retrieval (2 seeds)", "subgoal / retrieval (1 seed)"]
    assert axes.get_legend().get_title().get_text() == "reward.kind / reward.planner.kind"
    assert axes.get_title() == "reach-v3" and axes.get_xlabel() == "frames" and axes.get_ylabel() == "eval/success_rate"
    env = axes.get_lines()[0]
    assert env.get_xdata().tolist() == [0.0, 40960.0, 49152.0, 61440.0]  # seed 2 ends at 61440, seed 1 runs on
    seed_1_at_61440 = 0.75 + 0.25 * (61440 - 49152) / (143360 - 49152)
    assert env.get_ydata().tolist() == pytest.approx([0.0, 0.375, 0.875, (seed_1_at_61440 + 1.0) / 2])


def _error(root: Path, **kwargs) -> str:
    with pytest.raises(ValueError) as error:
        load_runs(**{"group_by": GROUP_BY, "metrics": ["eval/success_rate"], **kwargs})
    message = str(error.value)
    assert "\n" not in message
    return message


def test_errors(tmp_path):
    root = tmp_path / "runs"
    good = make_run(root, "good")
    assert _error(root, runs_glob=f"{root}/nothing/**") == (
        f"no run directory (a folder holding config.yaml and logs/) matches runs_glob='{root}/nothing/**'")
    assert _error(root).startswith("no run given")
    assert _error(root, paths=[str(root)]) == f"{root} is not a run directory: it needs config.yaml and logs/ (written by rewardpipe train)"
    assert _error(root, paths=[str(good)], group_by=["reward.kind", "reward.planer.kind"]) == (
        f"run {good} has no config key 'reward.planer.kind' to group by (in {good / 'config.yaml'})")
    assert _error(root, paths=[str(good)], metrics=["eval/sucess_rate"]) == (
        f"run {good} has no metric 'eval/sucess_rate' ({good}/logs/scalars/eval/sucess_rate.csv is missing); did you mean eval/success_rate?")
    corrupt = make_run(root, "corrupt")
    (corrupt / "config.yaml").write_text("seed: 1\nreward: [kind: env\n")
    assert _error(root, paths=[str(corrupt)]).startswith(f"{corrupt / 'config.yaml'} is corrupt: ")
    (corrupt / "config.yaml").write_text("- 1\n- 2\n")
    assert _error(root, paths=[str(corrupt)]) == f"{corrupt / 'config.yaml'} is corrupt: it holds a ListConfig, not a mapping of config keys"
    twin = make_run(root, "twin")  # also seed 1 of env / retrieval
    assert _error(root, paths=[str(good), str(twin)]) == (
        f"runs {good} and {twin} are both seed 1 of variant env / retrieval; add the config key that tells them apart to group_by")
    empty = make_run(root, "empty", metrics={"eval/success_rate": []})
    assert _error(root, paths=[str(empty)]) == (
        f"run {empty} has logged no row of 'eval/success_rate' yet ({empty}/logs/scalars/eval/success_rate.csv is empty)")
    broken = make_run(root, "broken", metrics={"eval/success_rate": [(2048, 0.5)]})
    (broken / "logs" / "scalars" / "eval" / "success_rate.csv").write_text("2048,0.5\n4096,\n")
    assert _error(root, paths=[str(broken)]).startswith(f"{broken}/logs/scalars/eval/success_rate.csv is not a CSV of frames,value rows: ")
    runs = load_runs([str(good)], group_by=GROUP_BY, metrics=["eval/success_rate"])
    with pytest.raises(ValueError, match=r"^windows must be \[start, end\] frame pairs with 0 <= start < end, got \[50000, 40000\]$"):
        compare_runs(runs, GROUP_BY, ["eval/success_rate"], [[50000, 40000]], tmp_path / "figures")
    assert not (tmp_path / "figures").exists()


def test_plot_command(comparison_runs, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "figures" / "reach"
    assert main(["plot", f"runs_glob='{comparison_runs}/*'", f"out={out}", "metrics=[eval/success_rate]", "title=reach-v3"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert "| env / retrieval | 2 | 0.62 ± 0.12 | 1.00 ± 0.00 (1/2 seeds) |" in printed
    assert printed[-1] == f"compared 3 run(s) in 2 variant(s): figures and table.csv in {out}"
    assert {path.name for path in out.iterdir()} == {"eval_success_rate.png", "eval_success_rate.pdf", "table.csv", "hydra"}


@pytest.mark.parametrize(
    "override, message",
    [
        ("group_by=[reward.kind,seed_name]", "has no config key 'seed_name' to group by"),
        ("metrics=[eval/return]", "has no metric 'eval/return'"),
        ("windows=[[10,5]]", "windows must be [start, end] frame pairs with 0 <= start < end, got [10, 5]"),
        ("metrics=[]", "metrics must name at least one entry, got []"),
        ("baseline=vanila", "baseline='vanila' is none of the variants: env / retrieval"),
    ],
)
def test_plot_command_errors_are_one_line_before_work(override, message, comparison_runs, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "figures"
    assert main(["plot", f"runs=[{comparison_runs / 'env-s1'},{comparison_runs / 'env-s2'}]", f"out={out}", override]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rewardpipe plot: error: ") and message in err, err
    assert not out.exists()


def test_a_baseline_variant_gets_welch_p_values_against_its_seeds(tmp_path):
    from scipy.stats import ttest_ind

    root, early = tmp_path / "runs", {"vanilla": [0.0, 0.25, 0.0], "shaped": [0.5, 0.75, 1.0]}
    for kind, values in early.items():
        for seed, value in enumerate(values, 1):
            make_run(root, f"{kind}-s{seed}", kind=kind, seed=seed, metrics={"eval/success_rate": [(40000, value), (50000, value)]})
    runs = load_runs(runs_glob=f"{root}/*", group_by=["reward.kind"], metrics=["eval/success_rate"])
    comparison = compare_runs(runs, ["reward.kind"], ["eval/success_rate"], [[40000, 50000]], tmp_path / "out", baseline="vanilla")
    by_kind = {row["reward.kind"]: row for row in comparison.rows}
    assert by_kind["vanilla"]["p_welch"] is None
    expected = ttest_ind(early["shaped"], early["vanilla"], equal_var=False).pvalue
    assert by_kind["shaped"]["p_welch"] == pytest.approx(expected) and expected < 0.05
    assert f"| shaped | 3 | 0.75 ± 0.20 (p={expected:.3f}) |" in comparison.markdown
    assert "p_welch" in (tmp_path / "out" / "table.csv").read_text().splitlines()[0]
