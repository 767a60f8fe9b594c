"""Adapt a (meta-learned) reward ensemble to one new task from K queries: the report's second phase.

The job reads top to bottom: the ensemble (a ``reward_ensemble.safetensors`` of ``rewardpipe
pretrain`` or ``train-reward``, or ``init: scratch``), the task's ``valid`` episodes split
into adaptation and held-out episodes, a pool of ``num_candidates`` teacher-labelled pairs of
the adaptation episodes, the ``num_queries`` of them chosen by
:func:`~pipeline.preferences.query_selection.select_queries`, the optional prior-policy pairs, then
:func:`~pipeline.meta.adapt` (``steps`` full-batch steps at ``lr``: the report's plain SGD for a
fixed number of epochs, or ``optimizer: adam``, the strong recipe for fresh weights; ``learned_lr``: SGD at a
Meta-SGD init's learned per-parameter step sizes) and the held-out scores before and after. Files in ``out``::

    reward_ensemble.safetensors   the adapted ensemble (RewardEnsemble.save)
    queries_adapt.safetensors     the K chosen queries with the teacher's labels (QueryTable); with
                                  ``labels`` (a person's answers.jsonl) the answered ones, labelled by "person"
    queries_prior.safetensors     the prior-policy pairs (prior: mixed or reweighted only)
    queries_heldout.safetensors   oracle-labelled pairs of the held-out episodes (QueryTable)
    result.json                   task, method, K, prior, pair counts, seed, held-out metrics before/after

The whole pool is labelled before the choice: a simulated teacher answers for free, and
B-Pref's skip/equal thresholds are then those of the pool, whatever is chosen. Only the K
chosen labels reach the model.

Prior-policy pairs (``prior``), HS22's data augmented as in the report:

* ``none``: the K queries only;
* ``mixed``: ``num_prior_pairs`` more teacher-labelled pairs drawn among the adaptation
  episodes together with the task's ``valid_prior`` episodes (so prior segments meet the
  task's own), K + ``num_prior_pairs`` pairs in all (fewer where the teacher skips some);
* ``reweighted``: the same, with the prior episodes' rewards scaled by ``prior_reward_scale``
  (the report: 1.5) before labelling, which biases the labels towards prior segments.

``prior_sampling_weight`` (the report's future work) draws each prior episode that many times
as often as an adaptation episode. In ``queries_prior.safetensors`` an ``episode_index`` below
the task's number of ``valid`` episodes names a ``valid`` episode; ``E + i`` names the
``valid_prior`` episode ``i``. Held-out pairs never come from prior episodes.

One seeded data stream draws the split, the pool with the teacher's answers, the held-out
pairs and the prior pairs, in that order, so that with one seed every method, K and prior
mode has the same pool and held-out pairs; a second stream draws the ``uniform`` choice;
``init: scratch`` weights are seeded by ``seed`` too.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase

from pipeline.data.preference_sets import check_preference_data, load_task_episodes
from pipeline.io import write_json_atomic
from pipeline.labelling.answers import apply_answers, read_answers
from pipeline.meta.algorithms import adapt
from pipeline.meta.pretrain import load_inner_lrs
from pipeline.preferences import HS22_DISCOUNT, QueryTable, gather_segments, label_pairs, make_teacher, split_episodes
from pipeline.preferences.query_selection import select_queries
from pipeline.rewards.bradley_terry import evaluate_reward_model
from pipeline.devices import resolve_device
from pipeline.rewards.model import RewardArchitecture, RewardEnsemble
from pipeline.runs import seeded_generator

if TYPE_CHECKING:
    from pipeline.config import AdaptConfig

__all__ = ["AdaptRun", "adapt_reward_model", "initial_ensemble", "preflight"]

MODEL, RESULT = "reward_ensemble.safetensors", "result.json"
ADAPT_QUERIES, PRIOR_QUERIES, HELDOUT_QUERIES = (
    "queries_adapt.safetensors", "queries_prior.safetensors", "queries_heldout.safetensors")
_METRICS = ("loss_preference", "preference_nll", "accuracy")
_DATA_STREAM, _CHOICE_STREAM = 0, 1


@dataclass
class AdaptRun:
    """A finished adaptation: the adapted ensemble, the chosen and prior queries, and ``result.json``'s content."""

    model: RewardEnsemble
    queries: QueryTable
    prior_queries: QueryTable | None
    result: dict


def initial_ensemble(cfg: AdaptConfig) -> RewardEnsemble:
    """The ensemble to adapt: ``cfg.init``'s checkpoint, or fresh weights seeded by ``cfg.seed`` for ``"scratch"``."""
    if cfg.init == "scratch":
        return RewardEnsemble(hidden_dim=cfg.hidden_dim, num_members=cfg.ensemble_size, seed=cfg.seed)
    return RewardEnsemble.from_checkpoint(cfg.init)


def _prior_pool(cfg: AdaptConfig, episodes: TensorDictBase, adapt_index: torch.Tensor) -> tuple[TensorDictBase, torch.Tensor]:
    """The task's episodes followed by its (rescaled) prior episodes, and the indices to draw prior pairs among."""
    prior = load_task_episodes(cfg.dataset_root, "valid_prior", cfg.task)
    if cfg.prior == "reweighted":
        prior["next", "reward"] = prior["next", "reward"] * cfg.prior_reward_scale
    pool = torch.cat([episodes, prior.select(*episodes.keys(include_nested=True, leaves_only=True))], dim=0)
    prior_index = torch.arange(len(episodes), len(pool)).repeat(cfg.prior_sampling_weight)
    return pool, torch.cat([adapt_index, prior_index])


def _metrics(model: RewardEnsemble, pairs: TensorDictBase) -> dict[str, float]:
    means = evaluate_reward_model(model, pairs, batch_size=1024)
    return {name: means[name].item() for name in _METRICS}


def adapt_reward_model(cfg: AdaptConfig) -> AdaptRun:
    """Run ``rewardpipe adapt``: see the module docstring for what is written.

    Raises:
        ValueError: one line, for a damaged checkpoint or shard, or a teacher that skips so
            many candidates that fewer than ``num_queries`` are left.
    """
    out, device = Path(cfg.out), resolve_device(cfg.device)
    torch.set_num_threads(cfg.num_threads)
    model = initial_ensemble(cfg).to(device)
    data, choice = seeded_generator(cfg.seed, _DATA_STREAM), seeded_generator(cfg.seed, _CHOICE_STREAM)
    discount = HS22_DISCOUNT if cfg.discounted_labels else 1.0
    teacher, oracle = make_teacher(cfg.teacher, discount=discount), make_teacher("oracle", discount=discount)
    k = cfg.segment_length

    # --- the candidate pool and the K chosen queries ---
    episodes = load_task_episodes(cfg.dataset_root, "valid", cfg.task)
    adapt_index, heldout_index = split_episodes(len(episodes), cfg.heldout_episode_fraction, data)
    pool = label_pairs(episodes, adapt_index, cfg.num_candidates, k, teacher, cfg.task, data)
    if len(pool) < cfg.num_queries:
        raise ValueError(f"teacher {cfg.teacher!r} kept {len(pool)} of {cfg.num_candidates} candidate pairs, fewer than "
                         f"num_queries={cfg.num_queries}; ask for more num_candidates")
    candidates = gather_segments(episodes, pool.rows, k).to(device)
    chosen = select_queries(model, candidates, cfg.num_queries, cfg.method, choice).cpu()  # indexes the CPU tables too
    queries = dataclasses.replace(pool, rows=pool.rows[chosen])
    adapt_pairs = candidates[chosen]
    if cfg.labels is not None:  # a person's answers to these queries (rewardpipe label) instead of the teacher's labels
        queries, keep = apply_answers(queries, read_answers(cfg.labels))
        if not keep.any():
            raise ValueError(f"{cfg.labels} answers none of the {len(queries)} chosen queries (or skips them all); label "
                             f"the queries_adapt.safetensors of a run with this seed, init, method and num_queries")
        adapt_pairs["label"] = queries.rows["label"]
        queries, adapt_pairs = dataclasses.replace(queries, rows=queries.rows[keep]), adapt_pairs[keep]

    # --- held-out pairs, drawn before the prior ones: every method, K and prior mode is scored on the same pairs ---
    heldout = label_pairs(episodes, heldout_index, cfg.num_heldout_pairs, k, oracle, cfg.task, data)
    heldout_pairs = gather_segments(episodes, heldout.rows, k).to(device)

    # --- prior-policy pairs ---
    prior_queries = None
    if cfg.prior != "none":
        prior_episodes, prior_index = _prior_pool(cfg, episodes, adapt_index)
        prior_queries = label_pairs(prior_episodes, prior_index, cfg.num_prior_pairs, k, teacher, cfg.task, data)
        adapt_pairs = torch.cat([adapt_pairs, gather_segments(prior_episodes, prior_queries.rows, k).to(device)])

    # --- adaptation, held-out scores before and after ---
    lr = [step.to(device) for step in load_inner_lrs(cfg.init, model)] if cfg.learned_lr else cfg.lr
    adapted = adapt(model, adapt_pairs, cfg.steps, lr, cfg.optimizer, cfg.weight_decay, cfg.adapt_layers)
    result = {
        "task": cfg.task, "init": cfg.init, "method": cfg.method, "num_queries": cfg.num_queries, "prior": cfg.prior,
        "num_prior_pairs": 0 if prior_queries is None else len(prior_queries), "num_adapt_pairs": len(adapt_pairs),
        "steps": cfg.steps, "lr": cfg.lr, "optimizer": cfg.optimizer, "weight_decay": cfg.weight_decay,
        "learned_lr": cfg.learned_lr, "adapt_layers": cfg.adapt_layers, "seed": cfg.seed,
        "labels": cfg.labels,
        **{f"pre_adaptation/{name}": value for name, value in _metrics(model, heldout_pairs).items()},
        **{f"post_adaptation/{name}": value for name, value in _metrics(adapted, heldout_pairs).items()},
    }

    out.mkdir(parents=True, exist_ok=True)
    adapted.save(out / MODEL)
    queries.save(out / ADAPT_QUERIES)
    if prior_queries is not None:
        prior_queries.save(out / PRIOR_QUERIES)
    heldout.save(out / HELDOUT_QUERIES)
    write_json_atomic(out / RESULT, result)
    return AdaptRun(adapted, queries, prior_queries, result)


def preflight(cfg: AdaptConfig) -> None:
    """``rewardpipe adapt``'s checks before it starts: the answers file, the task's data (and prior data), complete,
    and an init of the asked architecture."""
    if cfg.labels is not None:
        if not Path(cfg.labels).is_file():
            raise ValueError(f"labels={cfg.labels} is not a file; give the answers.jsonl of `rewardpipe label`")
        read_answers(cfg.labels)  # a damaged line is reported now, not after the pool is drawn
    splits = ("valid", "valid_prior") if cfg.prior != "none" else ("valid",)
    check_preference_data(cfg.dataset_root, splits, [cfg.task], cfg.segment_length)
    if cfg.init != "scratch":
        init = RewardEnsemble.from_checkpoint(cfg.init)
        saved = init.architecture
        asked = RewardArchitecture(hidden_dim=cfg.hidden_dim, num_members=cfg.ensemble_size)
        if saved != asked:
            raise ValueError(f"{cfg.init} holds a checkpoint of {saved}, this run asks for {asked}; "
                             f"set hidden_dim and ensemble_size to match it")
        if cfg.learned_lr:
            load_inner_lrs(cfg.init, init)
