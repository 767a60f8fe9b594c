"""scripts/adapt_recipes.py: adaptation recipes ranked per init by their mean over the same (task, K, seed) cells."""
import json

import pytest

from tests.scripts import load_script


@pytest.fixture(scope="module")
def script():
    return load_script("adapt_recipes")


def _result(init, optimizer, lr, steps, task, k, seed, accuracy):
    return {"init": init, "optimizer": optimizer, "lr": lr, "steps": steps, "weight_decay": 0.0, "task": task,
            "num_queries": k, "seed": seed, "method": "disagreement", "prior": "none", "post_adaptation/accuracy": accuracy,
            "path": f"runs/adapt/{task}/{init}/K{k}-seed{seed}"}  # load_adapt_results adds each result's folder


def _grid(init, recipes):
    """Every recipe ``(optimizer, lr, steps) -> accuracy at K=10, at K=25`` on two tasks and two seeds."""
    return [_result(init, *recipe, task, k, seed, accuracy + 0.01 * seed)
            for recipe, by_k in recipes.items() for task in ("reach-v3", "push-v3") for seed in (0, 1)
            for k, accuracy in zip((10, 25), by_k)]


def test_recipes_are_ranked_per_init_by_their_mean(script):
    results = _grid("scratch", {("sgd", 0.01, 75): (0.6, 0.7), ("adam", 0.001, 300): (0.8, 0.9)})
    rows = script.recipe_rows(results, "post_adaptation/accuracy")
    assert [(row["optimizer"], row["cells"]) for row in rows] == [("adam", 8), ("sgd", 8)]
    assert rows[0]["mean"] == pytest.approx(0.855) and rows[0]["K10"] == pytest.approx(0.805)
    assert rows[1]["K25"] == pytest.approx(0.705) and rows[1]["std"] == pytest.approx(0.0502, abs=1e-3)


def test_the_query_selection_method_is_part_of_a_recipe(script):
    fitted_alike = _grid("maml", {("sgd", 0.01, 10): (0.6, 0.7)})
    uniform = [{**result, "method": "uniform", "post_adaptation/accuracy": result["post_adaptation/accuracy"] + 0.1}
               for result in fitted_alike]
    rows = script.recipe_rows(fitted_alike + uniform, "post_adaptation/accuracy")
    assert [(row["method"], row["cells"]) for row in rows] == [("uniform", 8), ("disagreement", 8)]
    assert rows[0]["mean"] == pytest.approx(rows[1]["mean"] + 0.1)


def test_a_recipe_missing_cells_is_refused(script):
    results = _grid("scratch", {("sgd", 0.01, 75): (0.6, 0.7), ("adam", 0.001, 300): (0.8, 0.9)})
    results = [r for r in results if not (r["optimizer"] == "adam" and r["task"] == "push-v3")]
    with pytest.raises(ValueError, match=r"init scratch recipe .*'adam'.* lacks 4 \(task, K, seed\) cells"):
        script.recipe_rows(results, "post_adaptation/accuracy")


def test_main_writes_the_table_and_the_best_recipe_per_init(script, tmp_path, capsys):
    for i, result in enumerate(_grid("scratch", {("sgd", 0.01, 75): (0.6, 0.7), ("adam", 0.003, 100): (0.7, 0.5)})):
        (tmp_path / "runs" / str(i)).mkdir(parents=True)
        (tmp_path / "runs" / str(i) / "result.json").write_text(json.dumps(result))
    script.main(["--runs", str(tmp_path / "runs" / "**"), "--out", str(tmp_path / "recipes.csv")])
    best = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert best["scratch"]["optimizer"] == "sgd" and best["scratch"]["mean"] == pytest.approx(0.655)
    assert (tmp_path / "recipes.csv").read_text().splitlines()[0].startswith("init,optimizer,lr,steps,weight_decay,adapt_layers,learned_lr,method,mean")
    with pytest.raises(SystemExit, match="matches no folder"):
        script.main(["--runs", str(tmp_path / "none" / "**"), "--out", str(tmp_path / "x.csv")])
