"""A tiny preference set and query table shared by the labelling tests (rendered at 32x32, one frame a clip)."""
import json
import urllib.error
import urllib.parse
import urllib.request

import torch

from pipeline.data.preference_sets import PreferenceSetRecipe, load_task_episodes
from pipeline.data.set_build import build_preference_set
from pipeline.labelling.server import TOKEN_HEADER
from pipeline.preferences import QueryTable, sample_pairs

TASK, STEPS, K = "drawer-open-v3", 12, 4
RENDER = dict(width=32, height=32, frame_stride=4)  # a 4-step segment is one frame


def build_set(root):
    recipe = PreferenceSetRecipe(train_tasks=("reach-v3",), valid_tasks=(TASK,), num_goals=1,
                                 policy_mix={"expert": 2, "random": 2}, prior_policy_mix={"expert": 1}, num_envs=2,
                                 max_episode_steps=STEPS)
    build_preference_set(root, recipe, progress=False)
    return root


def query_table(root, num_queries=4, seed=0) -> QueryTable:
    episodes = load_task_episodes(root, "valid", TASK)
    pairs = sample_pairs(episodes, num_queries, K, torch.Generator().manual_seed(seed))
    return QueryTable.from_pairs(TASK, pairs, K, first_query_id=10)


def adapt_overrides(root) -> list[str]:
    """``rewardpipe adapt`` overrides of a tiny run on the set at ``root`` (4 queries of 20 candidates)."""
    return [f"dataset_root={root}", f"task={TASK}", f"segment_length={K}", "num_candidates=20", "num_queries=4",
            "hidden_dim=8", "num_heldout_pairs=10", "heldout_episode_fraction=0.25", "steps=3"]


def request(url, body=None, content_type="application/json", headers=None):
    """``(status, body)`` of a GET (``body=None``) or a POST of ``body`` (bytes, or JSON-encoded).

    A POST carries the server's token as the page does (read from ``/api/state``); ``headers``
    add or replace headers, and one given as None is not sent.
    """
    data = body if body is None or isinstance(body, bytes) else json.dumps(body).encode()
    sent = {"Content-Type": content_type}
    if body is not None:
        sent[TOKEN_HEADER] = json.loads(request(urllib.parse.urljoin(url, "/api/state"))[1])["token"]
    sent = {key: value for key, value in {**sent, **(headers or {})}.items() if value is not None}
    req = urllib.request.Request(url, data=data, headers=sent)
    try:
        with urllib.request.urlopen(req, timeout=60) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as error:
        return error.code, error.read()
