"""Labelling latency: how long the page waits for a query, and how fast clips render.

Side by side on one preference set and one task's query table:

* render: frames/s of off-screen MuJoCo (EGL) at each ``--sizes``, and seconds to render a
  pair of ``--segment-length``-step segments (replay from reset plus every ``frame_stride``-th
  frame), for frame strides 1 and 2; the replay alone (physics, no frames) for scale;
* serve: HTTP round trips to a running server on 127.0.0.1: ``GET /api/state``,
  ``POST /api/answer`` (appended and fsync'd before the reply), and ``GET /api/clip`` of a
  query rendered ahead (what a person meets) versus one rendered on demand (render_ahead=1
  and a query further down the table).

    MUJOCO_GL=egl python benchmarks/label_latency.py --dataset-root data/preference_sets/seed0 --task drawer-open-v3

Without ``--dataset-root`` a small set (one valid task, 2 goals, 50-step episodes) is built in
a temporary folder first. Medians over ``--repeats``. The last line is one JSON object.
"""
from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
import urllib.request
from pathlib import Path

import torch

from pipeline.data.preference_sets import PreferenceSetRecipe, load_task_episodes
from pipeline.data.set_build import build_preference_set
from pipeline.labelling import AnswerLog, LabelServer, RenderSettings, ReplayRenderer, Session
from pipeline.labelling.server import TOKEN_HEADER
from pipeline.preferences import QueryTable, sample_pairs


def _median_seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=600) as response:
        return response.read()


def _post(url: str, body: dict, token: str) -> bytes:
    """A POST as the page sends it: with the run's token (from ``/api/state``)."""
    headers = {"Content-Type": "application/json", TOKEN_HEADER: token}
    request = urllib.request.Request(url, json.dumps(body).encode(), headers)
    with urllib.request.urlopen(request, timeout=60) as response:
        return response.read()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset-root", default=None)
    parser.add_argument("--task", default="drawer-open-v3")
    parser.add_argument("--segment-length", type=int, default=25)
    parser.add_argument("--sizes", type=int, nargs="+", default=[240, 160])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    scratch = Path(tempfile.mkdtemp(prefix="label-latency-"))
    root = args.dataset_root
    if root is None:
        root = scratch / "set"
        build_preference_set(root, PreferenceSetRecipe(train_tasks=(), valid_tasks=(args.task,), num_goals=2,
                                                       max_episode_steps=50), progress=False)
    k = args.segment_length
    episodes = load_task_episodes(root, "valid", args.task)
    pairs = sample_pairs(episodes, 20, k, torch.Generator().manual_seed(0))
    table = QueryTable.from_pairs(args.task, pairs, k)
    late = int(pairs["start"].max())  # the latest segment start: the most replay before the frames

    rows, record = [], {"task": args.task, "segment_length": k}
    for size in args.sizes:
        for stride in (1, 2):
            renderer = ReplayRenderer(root, "valid", args.task, RenderSettings(size, size, frame_stride=stride))
            renderer.render_segment(0, 0, 1)  # warm-up: env, GL context
            query = [(int(e), int(s)) for e, s in zip(pairs["episode_index"][0], pairs["start"][0])]
            pair_s = _median_seconds(lambda: [renderer.render_segment(e, s, k) for e, s in query], args.repeats)
            frames = 2 * RenderSettings(frame_stride=stride).num_frames(k)
            rows.append((f"render {size}x{size}, stride {stride}", f"{pair_s:.2f} s per pair", f"{frames / pair_s:.1f} frames/s"))
            record[f"render_{size}_stride{stride}_pair_s"] = pair_s
            record[f"render_{size}_stride{stride}_fps"] = frames / pair_s
            if stride == 1 and size == args.sizes[0]:
                replay_env = renderer._env(renderer.goal[0])
                actions = renderer.actions[0].numpy()

                def replay_only():
                    replay_env.reset(seed=renderer._reset_seed(renderer.goal[0], renderer.episode[0]))
                    for step in range(late + k - 1):
                        replay_env.step(actions[step])

                replay_s = _median_seconds(replay_only, args.repeats)
                rows.append((f"replay only, {late + k - 1} steps", f"{replay_s:.3f} s", f"{(late + k - 1) / replay_s:.0f} steps/s"))
                record["replay_steps_per_s"] = (late + k - 1) / replay_s
            renderer.close()

    size = args.sizes[0]
    renderer = ReplayRenderer(root, "valid", args.task, RenderSettings(size, size))
    server = LabelServer(AnswerLog(scratch / "answers.jsonl"), port=0, render_ahead=1).start()
    server.publish(Session("bench", table, renderer))
    state = json.loads(_get(server.url + "api/state"))
    _get(server.url + state["query"]["left"].lstrip("/"))  # rendered ahead, then waited for
    state_s = _median_seconds(lambda: _get(server.url + "api/state"), 20)
    cached_s = _median_seconds(lambda: _get(server.url + state["query"]["left"].lstrip("/")), 20)
    cold = [f"{server.url}api/clip?session=bench&query_id={query_id}&side=left" for query_id in range(10, 10 + args.repeats)]
    cold_s = statistics.median([_median_seconds(lambda url=url: _get(url), 1) for url in cold])
    answers = iter(range(len(table)))
    answer_s = _median_seconds(lambda: _post(server.url + "api/answer", {"session": "bench", "query_id": next(answers), "label": "left"}, state["token"]), 8)
    server.stop()
    rows += [("GET /api/state", f"{state_s * 1e3:.1f} ms", ""),
             ("POST /api/answer (fsync'd)", f"{answer_s * 1e3:.1f} ms", ""),
             (f"GET clip, rendered ahead ({size}px, {k} frames)", f"{cached_s * 1e3:.1f} ms", ""),
             ("GET clip, rendered on demand (renders the pair)", f"{cold_s:.2f} s", "")]
    record.update(state_ms=state_s * 1e3, answer_ms=answer_s * 1e3, clip_ahead_ms=cached_s * 1e3, clip_on_demand_s=cold_s)
    width = max(len(row[0]) for row in rows)
    print(f"{'measure':<{width}}  {'time':>16}  rate")
    for name, value, rate in rows:
        print(f"{name:<{width}}  {value:>16}  {rate}")
    print(json.dumps(record))


if __name__ == "__main__":
    main()
