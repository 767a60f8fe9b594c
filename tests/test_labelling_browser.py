"""End to end in headless Chromium: `rewardpipe label` serves an adapt run's queries, a person answers them with
clicks and keys, the answers file holds exactly those answers, and `rewardpipe adapt labels=...` adapts on them."""
import json
import os
import shutil
import subprocess
import sys

import pytest

from pipeline.cli import main
from pipeline.labelling import read_answers, show_sides
from pipeline.preferences import QueryTable
from tests.labelling_data import RENDER, TASK, adapt_overrides, build_set

CHROMIUM = "/usr/bin/chromium"
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (scripts/test.sh installs it)")
pytestmark = pytest.mark.skipif(not os.access(CHROMIUM, os.X_OK) and shutil.which("chromium") is None,
                                reason=f"no Chromium at {CHROMIUM} (scripts/test.sh installs Debian's chromium)")


def test_a_person_labels_in_the_browser_and_adapts_from_the_answers(tmp_path, monkeypatch):
    root = build_set(tmp_path / "set")
    monkeypatch.chdir(tmp_path)
    common = adapt_overrides(root)
    assert main(["adapt", *common, "out=oracle"]) == 0
    queries = tmp_path / "oracle" / "queries_adapt.safetensors"
    chosen = QueryTable.load(queries).rows["query_id"].tolist()

    overrides = [f"{key}={value}" for key, value in RENDER.items()]
    label = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "label", f"queries={queries}", f"dataset_root={root}",
                              "port=0", *overrides], stdout=subprocess.PIPE, text=True, cwd=tmp_path,
                             env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    try:
        first = label.stdout.readline()
        assert first.startswith(f"labelling 4 of 4 queries of {TASK} at http://127.0.0.1:"), first
        url = first.split(" at ")[1].split(" ")[0]
        with sync_api.sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM if os.access(CHROMIUM, os.X_OK) else shutil.which("chromium"),
                                                 args=["--headless", "--no-sandbox", "--disable-gpu"])
            page = browser.new_page()
            page.goto(url)
            expect = sync_api.expect
            expect(page.locator("#task")).to_have_text(TASK)
            for number, act in enumerate([lambda: page.click("#btn-left"), lambda: page.keyboard.press("ArrowRight"),
                                          lambda: page.keyboard.press("s"), lambda: page.click("#btn-equal")]):
                expect(page.locator("#progress")).to_have_text(f"query {number + 1} of 4 ({number} answered)")
                expect(page.locator("#btn-left")).to_be_enabled(timeout=30_000)  # the clips are in
                if number == 0:
                    page.keyboard.press("r")  # replay: plays again, answers nothing
                    page.click("#btn-replay")
                act()
            expect(page.locator("#status")).to_have_text("Done: every query is answered. Thank you!")
            expect(page.locator("#progress")).to_have_text("all 4 answered")
            browser.close()
        assert label.wait(60) == 0
        assert "4 of 4 queries answered (1 skipped)" in label.stdout.read()
    finally:
        label.kill()
    answers = read_answers(tmp_path / "oracle" / "answers.jsonl")
    assert [(a.session, a.query_id, a.label) for a in answers] == \
        [("queries_adapt", query_id, label) for query_id, label in zip(chosen, ["left", "right", "skip", "equal"])]

    assert main(["adapt", *common, "out=person", f"labels={tmp_path / 'oracle' / 'answers.jsonl'}"]) == 0
    result = json.loads((tmp_path / "person" / "result.json").read_text())
    assert result["num_adapt_pairs"] == 3
    _, swapped = show_sides(QueryTable.load(queries), "queries_adapt", side_seed=0)  # the config's default sides
    shown_as = [1.0, 0.0, None, 0.5]  # left, right, skip, equal of the pairs as the page showed them
    expected = [1.0 - value if swap else value for value, swap in zip(shown_as, swapped.tolist()) if value is not None]
    assert QueryTable.load(tmp_path / "person" / "queries_adapt.safetensors").rows["label"].tolist() == expected
