"""The labelling server over HTTP: clips, answers, refused requests (nothing written), resume, the online
labeler, replayed clips, and the person's two commands (rewardpipe label, then rewardpipe adapt labels=...)."""
import io
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
import torch
from PIL import Image

from pipeline.cli import main
from pipeline.config import LabelConfig
from pipeline.labelling import AnswerLog, HumanLabeler, LabelServer, RenderSettings, ReplayRenderer, Session, read_answers, show_sides
from pipeline.labelling.clips import check_stop
from pipeline.labelling.serve import serve_table
from pipeline.labelling.server import TOKEN_HEADER
from pipeline.preferences import QueryTable, make_teacher
from tests.labelling_data import K, RENDER, TASK, adapt_overrides, build_set, query_table, request


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    return build_set(tmp_path_factory.mktemp("labelling") / "set")


@pytest.fixture(scope="module")
def renderer(dataset_root):
    renderer = ReplayRenderer(dataset_root, "valid", TASK, RenderSettings(**RENDER))
    yield renderer
    renderer.close()


def _serve(path, table, renderer, name="batch"):
    server = LabelServer(AnswerLog(path), port=0, render_ahead=1).start()
    server.publish(Session(name, table, renderer))
    return server


@pytest.fixture
def served(dataset_root, renderer, tmp_path):
    table = query_table(dataset_root)
    server = _serve(tmp_path / "answers.jsonl", table, renderer)
    yield server, table
    server.stop()


def _answer(server, query_id, label, session="batch"):
    return request(server.url + "api/answer", {"session": session, "query_id": query_id, "label": label})


def test_state_clips_and_answers(served):
    server, table = served
    status, body = request(server.url + "api/state")
    state = json.loads(body)
    assert status == 200 and (state["task"], state["session"], state["answered"], state["total"]) == (TASK, "batch", 0, 4)
    assert state["query"]["query_id"] == 10 and state["query"]["frames"] == 1
    status, clip = request(server.url + state["query"]["left"].lstrip("/"))
    assert status == 200 and Image.open(io.BytesIO(clip)).size == (32, 32)
    status, body = _answer(server, 10, "left")
    assert status == 200 and json.loads(body)["query"]["query_id"] == 11 and json.loads(body)["answered"] == 1
    answer, = read_answers(server.log.path)
    assert (answer.query_id, answer.value, list(answer.episode_index)) == (10, 1.0, table.rows["episode_index"][0].tolist())
    status, page = request(server.url)
    assert status == 200 and b'id="btn-left"' in page


@pytest.mark.parametrize("path, body, content_type, status, reason", [
    ("api/answer", {"session": "batch", "query_id": 99, "label": "left"}, "application/json", 404, "unknown query id 99 in session 'batch'"),
    ("api/answer", {"session": "other", "query_id": 10, "label": "left"}, "application/json", 404, "unknown session 'other'; open sessions: batch"),
    ("api/answer", {"session": "batch", "query_id": 10, "label": "up"}, "application/json", 400, "label must be one of left, right, equal, skip, got 'up'"),
    ("api/answer", {"session": "batch", "query_id": "10", "label": "left"}, "application/json", 400, "session must be a string and query_id an integer"),
    ("api/answer", {"session": "batch", "query_id": 10}, "application/json", 400, "an answer is a JSON object with exactly session, query_id, label; got ['query_id', 'session']"),
    ("api/answer", [1, 2], "application/json", 400, "an answer is a JSON object with exactly session, query_id, label; got list"),
    ("api/answer", b'{"session": "batch", ', "application/json", 400, "the body is not JSON"),
    ("api/answer", b"x" * 5000, "application/json", 413, "an answer is at most 1024 bytes, got 5000"),
    ("api/answer", {"session": "batch", "query_id": 10, "label": "left"}, "text/plain", 415, "an answer is sent as application/json, got text/plain"),
    ("api/clip?session=batch&query_id=10&side=up", None, "application/json", 400, "side must be left or right"),
    ("api/clip?session=batch&query_id=7&side=left", None, "application/json", 404, "unknown query id 7 in session 'batch'"),
    ("static/%2e%2e/server.py", None, "application/json", 403, "'../server.py' is outside the static folder"),
    ("static/nothing.js", None, "application/json", 404, "no static file 'nothing.js'"),
])
def test_bad_requests_are_refused_with_a_reason_and_nothing_written(served, path, body, content_type, status, reason):
    server, _ = served
    got, response = request(server.url + path, body, content_type)
    assert got == status and json.loads(response)["error"].startswith(reason)
    assert server.log.path.read_bytes() == b""


ANSWER = {"session": "batch", "query_id": 10, "label": "left"}


@pytest.mark.parametrize("path, body, headers, status, reason", [
    ("api/answer", ANSWER, {"Host": "evil.example:{port}"}, 403, "Host evil.example:{port} is not 127.0.0.1:{port} or localhost:{port}"),
    ("api/state", None, {"Host": "evil.example"}, 403, "Host evil.example is not 127.0.0.1:{port} or localhost:{port}"),
    ("api/answer", ANSWER, {"Origin": "http://evil.example"}, 403, "Origin 'http://evil.example' is not http://127.0.0.1:{port}"),
    ("api/answer", ANSWER, {"Origin": "null"}, 403, "Origin 'null' is not http://127.0.0.1:{port}"),
    ("api/answer", ANSWER, {TOKEN_HEADER: None}, 403, f"a POST needs this run's {TOKEN_HEADER} header"),
    ("api/answer", ANSWER, {TOKEN_HEADER: "guessed"}, 403, f"wrong {TOKEN_HEADER}: the page is of an earlier run"),
    ("static/app%00.js", None, {}, 400, "a file name holds no NUL byte, got 'app\\x00.js'"),
    ("static/" + "a" * 300, None, {}, 404, "no static file 'aaa"),
    ("api/clip?session=batch&query_id=%C2%B2&side=left", None, {}, 400, "side must be left or right and query_id an integer, got 'left' and '²'"),
    ("api/clip?session=batch&query_id=" + "9" * 5000 + "&side=left", None, {}, 400, "side must be left or right and query_id an integer"),
    ("api/answer", ANSWER, {"Content-Length": "²"}, 400, "Content-Length must be a number of bytes, got '²'"),
])
def test_other_hosts_origins_tokens_and_odd_requests_are_refused_in_one_line(served, path, body, headers, status, reason):
    server, _ = served
    port = server.url.rstrip("/").rsplit(":", 1)[1]
    headers = {key: value and value.format(port=port) for key, value in headers.items()}
    got, response = request(server.url + path, body, headers=headers)
    assert got == status and response.count(b"\n") == 0 and json.loads(response)["error"].startswith(reason.format(port=port))
    assert server.log.path.read_bytes() == b""


def test_the_page_on_localhost_answers_with_the_token_of_its_state(served):
    server, _ = served
    port = server.url.rstrip("/").rsplit(":", 1)[1]
    status, body = request(server.url + "api/state", headers={"Host": f"localhost:{port}"})
    assert status == 200 and json.loads(body)["token"] == server.token and len(server.token) >= 32
    page = {"Host": f"LocalHost:{port}", "Origin": f"http://localhost:{port}"}
    assert request(server.url + "api/answer", ANSWER, headers=page)[0] == 200
    assert len(read_answers(server.log.path)) == 1


@pytest.mark.parametrize("method, path, body", [("state", "api/state", None), ("answer", "api/answer", ANSWER)])
def test_a_failing_handler_is_a_500_in_one_line_and_the_server_goes_on(served, monkeypatch, method, path, body):
    server, _ = served
    token = server.token

    def broken(*args):
        raise RuntimeError("a bug\nwith a second line")

    monkeypatch.setattr(server, method, broken)
    status, response = request(server.url + path, body, headers={TOKEN_HEADER: token})
    assert status == 500 and response == b'{"error": "internal error: RuntimeError: a bug"}'
    assert server.log.path.read_bytes() == b""
    monkeypatch.undo()
    assert request(server.url + "api/answer", ANSWER)[0] == 200


class EndlessRenderer:
    """A clip that renders until the server stops it."""

    settings = RenderSettings(**RENDER)

    def render_segment(self, episode_index, start, length, stop=None):
        while True:
            check_stop(stop)
            time.sleep(0.01)


def test_stop_does_not_wait_for_a_render_and_answers_a_clip_asked_for(dataset_root, tmp_path):
    server = LabelServer(AnswerLog(tmp_path / "answers.jsonl"), port=0, render_ahead=1).start()
    server.publish(Session("batch", query_table(dataset_root), EndlessRenderer()))  # query 10 renders, endlessly
    answered = []
    asking = threading.Thread(target=lambda: answered.append(request(server.url + "api/clip?session=batch&query_id=11&side=left")))
    asking.start()
    while ("batch", 11) not in server._clips:  # queued behind query 10
        time.sleep(0.01)
    started = time.monotonic()
    server.stop()
    assert time.monotonic() - started < 1.0
    asking.join(10)
    assert answered == [(503, b'{"error": "query 11 is not rendered: its session was withdrawn or the server is stopping"}')]


# `rewardpipe label` whose clip renders again and again until the server stops it
ENDLESS_RENDER = """
import sys
from pipeline.cli import main
from pipeline.labelling.clips import ReplayRenderer

render = ReplayRenderer.render_segment

def endless(self, episode_index, start, length, stop=None):
    render(self, episode_index, start, length, stop)
    print("rendering", flush=True)
    while True:
        render(self, episode_index, start, length, stop)

ReplayRenderer.render_segment = endless
sys.exit(main(sys.argv[1:]))
"""


def test_sigterm_stops_the_label_command_within_a_second_while_a_clip_renders(dataset_root, tmp_path):
    query_table(dataset_root).save(tmp_path / "q.safetensors")
    args = ["label", f"queries={tmp_path / 'q.safetensors'}", f"dataset_root={dataset_root}", "port=0",
            *(f"{key}={value}" for key, value in RENDER.items())]
    label = subprocess.Popen([sys.executable, "-c", ENDLESS_RENDER, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    deadline = threading.Timer(30, label.kill)  # a server that does not stop fails the test, not hangs it
    deadline.start()
    try:
        lines = [label.stdout.readline()]
        while lines[-1] not in ("rendering\n", ""):
            lines.append(label.stdout.readline())
        assert lines[-1] == "rendering\n", lines + [label.stderr.read()]
        port = int(re.search(r"at http://127\.0\.0\.1:(\d+)/", "".join(lines)).group(1))
        sent = time.monotonic()
        label.send_signal(signal.SIGTERM)
        summary = label.stdout.readline()  # printed once the server has stopped
        stopped_s = time.monotonic() - sent
        assert summary.startswith("0 of 4 queries answered (0 skipped)") and stopped_s < 1.0
        with pytest.raises(ConnectionRefusedError):
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
        assert label.wait(10) == 0  # after the interpreter's teardown of torch and MuJoCo (~1 s here)
    finally:
        deadline.cancel()
        label.kill()
    assert label.stderr.read() == ""


def test_a_second_answer_to_a_query_is_refused(served):
    server, _ = served
    assert _answer(server, 10, "equal")[0] == 200
    before = server.log.path.read_bytes()
    status, body = _answer(server, 10, "left")
    assert status == 409 and json.loads(body)["error"] == "query 10 of session 'batch' is already answered"
    assert server.log.path.read_bytes() == before


def test_a_restarted_server_resumes_at_the_first_unanswered_query(dataset_root, renderer, tmp_path):
    table, path = query_table(dataset_root), tmp_path / "answers.jsonl"
    server = _serve(path, table, renderer)
    for query_id, label in ((10, "left"), (11, "skip")):
        assert _answer(server, query_id, label)[0] == 200
    server.stop()
    server = _serve(path, table, renderer)
    try:
        state = json.loads(request(server.url + "api/state")[1])
        assert state["answered"] == 2 and state["query"]["query_id"] == 12
        assert _answer(server, 11, "left")[0] == 409
    finally:
        server.stop()
    assert [a.query_id for a in read_answers(path)] == [10, 11]


def test_the_human_labeler_waits_then_skips_or_falls_back_to_a_teacher(dataset_root, renderer, tmp_path):
    table = query_table(dataset_root)
    rewards = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]]).unsqueeze(-1).expand(4, 2, K).contiguous()
    server = LabelServer(AnswerLog(tmp_path / "answers.jsonl"), port=0).start()
    try:
        def person():  # answers the first two queries of the session, then walks away
            for query_id, label in ((10, "right"), (11, "equal")):
                while _answer(server, query_id, label, "round-0000")[0] == 404:  # until the session is published
                    time.sleep(0.01)

        for on_timeout, expected_labels, expected_keep in (
            ("skip", [0.0, 0.5, 0.5, 0.5], [True, True, False, False]),
            ("teacher", [0.0, 0.5, 1.0, 0.0], [True, True, True, True]),
        ):
            labeler = HumanLabeler(server, renderer, timeout_s=1.0, on_timeout=on_timeout, teacher=make_teacher("oracle"))
            thread = threading.Thread(target=person)
            thread.start()
            labels, keep = labeler.label(rewards, queries=table, session="round-0000")  # the second call finds the answers given
            thread.join()
            assert labels.tolist() == expected_labels and keep.tolist() == expected_keep
            assert server.sessions == {}  # withdrawn after the call
    finally:
        server.stop()
    with pytest.raises(ValueError, match="on_timeout must be one of skip, teacher, got 'wait'"):
        HumanLabeler(server, renderer, 1.0, on_timeout="wait")


def test_replayed_clips_match_the_stored_episode_or_refuse(dataset_root, tmp_path):
    renderer = ReplayRenderer(dataset_root, "valid", TASK, RenderSettings(width=32, height=24, frame_stride=2))
    frames = renderer.render_segment(3, 4, K)
    assert frames.shape == (2, 24, 32, 3) and frames.dtype.name == "uint8" and frames.std() > 0
    renderer.observations = renderer.observations.clone()
    renderer.observations[3, 5, 4] += 0.01  # the object's stored position, one step in
    with pytest.raises(ValueError, match=r"replay of drawer-open-v3 episode 3 departs from the stored observations by 0.01 > tolerance 0.0001 at step 5"):
        renderer.render_segment(3, 4, K)
    with pytest.raises(ValueError, match=r"segment \(episode 4, start 0, length 4\) is outside 4 episodes of 12 steps"):
        renderer.render_segment(4, 0, K)
    renderer.close()


def _label_config(dataset_root, queries, **overrides):
    values = dict(queries=str(queries), dataset_root=str(dataset_root), split="valid", answers=None, session=None,
                  side_seed=0, host="127.0.0.1", port=0, camera="corner", fps=10.0, render_ahead=2, tolerance=1e-4, exit_when_done=True,
                  **RENDER)
    return LabelConfig(**{**values, **overrides})


def test_a_person_labels_adapts_queries_then_adapt_uses_them(dataset_root, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    common = adapt_overrides(dataset_root)
    assert main(["adapt", *common, "out=oracle"]) == 0
    queries = tmp_path / "oracle" / "queries_adapt.safetensors"
    chosen = QueryTable.load(queries).rows["query_id"].tolist()
    urls, summary = queue.Queue(), []
    thread = threading.Thread(target=lambda: summary.append(serve_table(_label_config(dataset_root, queries), urls.put)))
    thread.start()  # `rewardpipe label`'s job; its command line is checked in test_label_command_line_errors
    url = urls.get(timeout=60)
    for query_id, label in zip(chosen, ["left", "right", "skip", "equal"]):
        assert request(url + "api/answer", {"session": "queries_adapt", "query_id": query_id, "label": label})[0] == 200
    thread.join(60)
    assert (summary[0].count, summary[0].total, summary[0].skipped) == (4, 4, 1)
    answers = tmp_path / "oracle" / "answers.jsonl"
    assert main(["adapt", *common, "out=person", f"labels={answers}"]) == 0
    result = json.loads((tmp_path / "person" / "result.json").read_text())
    assert result["num_adapt_pairs"] == 3 and result["labels"] == str(answers)
    person = QueryTable.load(tmp_path / "person" / "queries_adapt.safetensors")
    assert person.rows["query_id"].tolist() == [chosen[0], chosen[1], chosen[3]]
    _, swapped = show_sides(QueryTable.load(queries), "queries_adapt", side_seed=0)  # as the page showed them
    assert swapped.tolist() != [False] * 4  # seed 0 shows some segment 0 on the right
    shown_as = [1.0, 0.0, None, 0.5]  # left, right, skip, equal of the pairs as shown
    expected = [1.0 - value if swap else value for value, swap in zip(shown_as, swapped.tolist()) if value is not None]
    assert person.rows["label"].tolist() == expected and person.teachers[-1] == "person"
    with pytest.raises(SystemExit, match="2"):  # answers to the queries another seed chose
        main(["adapt", *common, "out=other", "seed=1", f"labels={answers}"])
    assert re.search(r"answers none of the 4 chosen queries|the answers are to another query table", capsys.readouterr().err)


@pytest.mark.parametrize("override, message", [
    ("port=70000", "port must be in [0, 65535] (0: any free port), got 70000"),
    ("split=test", "split must be one of train, valid, valid_prior, got 'test'"),
    ("frame_stride=0", "frame_stride must be in [1, 500], got 0"),
    ("queries=null", "queries must name a query table to label"),
    ("camera=sky", "camera 'sky' is not a camera of drawer-open-v3; its cameras: topview, corner, corner2, corner3"),
])
def test_label_command_line_errors(override, message, dataset_root, tmp_path, capsys):
    table = query_table(dataset_root)
    table.save(tmp_path / "q.safetensors")
    assert main(["label", f"queries={tmp_path / 'q.safetensors'}", f"dataset_root={dataset_root}", override]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"rewardpipe label: error: {message}")


def test_a_busy_port_is_a_one_line_error(tmp_path):
    server = LabelServer(AnswerLog(tmp_path / "first.jsonl"), port=0).start()
    port = int(server.url.rstrip("/").rsplit(":", 1)[1])
    try:
        with pytest.raises(ValueError, match=rf"^cannot serve the labelling page on 127\.0\.0\.1:{port}: .*choose another port"):
            LabelServer(AnswerLog(tmp_path / "second.jsonl"), port=port)
    finally:
        server.stop()
