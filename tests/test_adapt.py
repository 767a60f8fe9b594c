"""Query selection on a hand-set ensemble, and rewardpipe adapt: files, counts, seeding, prior modes, errors before work."""
import json
import shutil

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from pipeline.cli import main
from pipeline.config import AdaptConfig
from pipeline.data import PreferenceSetRecipe, build_preference_set
from pipeline.io import save_safetensors
from pipeline.meta.adaptation import adapt_reward_model
from pipeline.meta.pretrain import INNER_LRS, INNER_LRS_SCHEMA
from pipeline.preferences import QueryTable
from pipeline.preferences.query_selection import query_scores, select_queries
from pipeline.rewards import RewardEnsemble

STEPS, K = 20, 5
TASK = "drawer-open-v3"


class _HandSet(nn.Module):
    """Per member m, the reward of every step is ``obs[..., m]``: a pair's logit is set by its observations."""

    def __init__(self, num_members):
        super().__init__()
        self.num_members = num_members

    def forward(self, obs, action):
        return obs[..., : self.num_members].movedim(-1, 0).unsqueeze(-1)


def _candidates(logits):
    """Pairs of 1-step segments whose member logits are ``logits`` ``[M, P]`` (segment 1 has reward 0)."""
    num_members, num_pairs = logits.shape
    obs = torch.zeros(num_pairs, 2, 1, 39)
    obs[:, 0, 0, :num_members] = logits.T
    return TensorDict({"observation": obs, "action": torch.zeros(num_pairs, 2, 1, 4)}, batch_size=[num_pairs])


def test_disagreement_and_entropy_pick_the_known_pairs():
    # members agree on pairs 0 and 3, disagree most on pair 2, then 1; the mean P is 0.5 for pairs 0, 2, 1
    logits = torch.tensor([[0.0, 1.0, 3.0, 4.0],
                           [0.0, -1.0, -3.0, 4.0]])
    candidates = _candidates(logits)
    prob = torch.sigmoid(logits)
    assert torch.allclose(query_scores(_HandSet(2), candidates, "disagreement"), prob.std(0, correction=0))
    assert select_queries(_HandSet(2), candidates, 2, "disagreement").tolist() == [2, 1]
    # entropy: pairs 0, 1, 2 all have mean P = 0.5 (ties keep their order), pair 3 is near certain
    assert torch.allclose(query_scores(_HandSet(2), candidates, "entropy")[:3], torch.full((3,), torch.log(torch.tensor(2.0))))
    assert select_queries(_HandSet(2), candidates, 3, "entropy").tolist() == [0, 1, 2]
    assert select_queries(_HandSet(2), candidates, 4, "entropy")[-1].item() == 3
    single = _candidates(torch.tensor([[2.0, 0.5, -0.1]]))  # one member: entropy prefers P closest to 0.5
    assert select_queries(_HandSet(1), single, 3, "entropy").tolist() == [2, 1, 0]


def test_uniform_is_seeded_and_without_replacement():
    candidates = _candidates(torch.zeros(2, 10))
    first = select_queries(_HandSet(2), candidates, 10, "uniform", torch.Generator().manual_seed(3))
    again = select_queries(_HandSet(2), candidates, 10, "uniform", torch.Generator().manual_seed(3))
    assert sorted(first.tolist()) == list(range(10)) and torch.equal(first, again)


@pytest.mark.parametrize("k, method, message", [(5, "disagreement", r"k=5 queries asked of 4 candidate pairs; k must be in \[1, 4\]"),
                                                (2, "margin", "method must be one of uniform, disagreement, entropy, got 'margin'")])
def test_bad_selections_are_one_line_errors(k, method, message):
    with pytest.raises(ValueError, match=message):
        select_queries(_HandSet(2), _candidates(torch.zeros(2, 4)), k, method)


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("set") / "meta"
    recipe = PreferenceSetRecipe(train_tasks=("reach-v3",), valid_tasks=(TASK,), num_goals=1,
                                 policy_mix={"expert": 2, "expert_other_goal": 2, "random": 2},
                                 prior_policy_mix={"expert": 2}, num_envs=2, max_episode_steps=STEPS)
    build_preference_set(root, recipe, progress=False)
    return root


def _config(dataset_root, out, **overrides):
    values = dict(dataset_root=str(dataset_root), task=TASK, init="scratch", ensemble_size=3, hidden_dim=8,
                  segment_length=K, discounted_labels=False, teacher="oracle", heldout_episode_fraction=0.34,
                  num_candidates=30, num_queries=6, method="disagreement", prior="none", num_prior_pairs=4,
                  prior_reward_scale=1.5, prior_sampling_weight=1, num_heldout_pairs=20, steps=5, lr=0.05, seed=0,
                  out=str(out))
    values.update(overrides)
    return AdaptConfig(**values)


def test_run_writes_ensemble_queries_and_result(dataset_root, tmp_path):
    out = tmp_path / "run"
    run = adapt_reward_model(_config(dataset_root, out))
    result = json.loads((out / "result.json").read_text())
    assert result == run.result
    assert {key: result[key] for key in ("task", "method", "num_queries", "prior", "num_prior_pairs", "num_adapt_pairs", "seed")} == \
        dict(task=TASK, method="disagreement", num_queries=6, prior="none", num_prior_pairs=0, num_adapt_pairs=6, seed=0)
    for phase in ("pre_adaptation", "post_adaptation"):
        assert 0.0 <= result[f"{phase}/accuracy"] <= 1.0
    queries, heldout = QueryTable.load(out / "queries_adapt.safetensors"), QueryTable.load(out / "queries_heldout.safetensors")
    assert len(queries) == 6 and queries.tasks == (TASK,) and (queries.rows == run.queries.rows).all()
    assert heldout.teachers == ("oracle",) and len(heldout) == 20
    assert not set(queries.rows["episode_index"].flatten().tolist()) & set(heldout.rows["episode_index"].flatten().tolist())
    assert not (out / "queries_prior.safetensors").exists()
    saved = RewardEnsemble.from_checkpoint(out / "reward_ensemble.safetensors")
    for name, tensor in run.model.state_dict().items():
        assert torch.equal(saved.state_dict()[name], tensor), name
    assert not torch.equal(saved.state_dict()["net.0.weight"], RewardEnsemble(hidden_dim=8, num_members=3).state_dict()["net.0.weight"])


def test_the_run_takes_its_cores_from_num_threads(dataset_root, tmp_path):
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        adapt_reward_model(_config(dataset_root, tmp_path / "run", num_threads=1))
        assert torch.get_num_threads() == 1  # one core per run: an adapt sweep beside another job does not take both
    finally:
        torch.set_num_threads(before)


def test_same_seed_same_result_other_seed_other_queries(dataset_root, tmp_path):
    first = adapt_reward_model(_config(dataset_root, tmp_path / "a", method="uniform"))
    again = adapt_reward_model(_config(dataset_root, tmp_path / "b", method="uniform"))
    other = adapt_reward_model(_config(dataset_root, tmp_path / "c", method="uniform", seed=1))
    assert first.result == again.result and (first.queries.rows == again.queries.rows).all()
    assert not torch.equal(first.queries.rows["start"], other.queries.rows["start"])


def test_prior_modes_add_pairs_and_reweighting_changes_labels(dataset_root, tmp_path):
    none = adapt_reward_model(_config(dataset_root, tmp_path / "none", num_prior_pairs=40))
    mixed = adapt_reward_model(_config(dataset_root, tmp_path / "mixed", prior="mixed", num_prior_pairs=40))
    reweighted = adapt_reward_model(_config(dataset_root, tmp_path / "reweighted", prior="reweighted", num_prior_pairs=40,
                                            prior_reward_scale=50.0))
    assert none.result["num_adapt_pairs"] == 6 and none.prior_queries is None
    for run in (mixed, reweighted):
        assert run.result["num_prior_pairs"] == 40 and run.result["num_adapt_pairs"] == 6 + 40
        assert (run.queries.rows == none.queries.rows).all()  # the K chosen queries do not depend on the prior
        assert run.result["pre_adaptation/accuracy"] == none.result["pre_adaptation/accuracy"]  # same held-out pairs
        assert torch.equal(QueryTable.load(tmp_path / "mixed" / "queries_heldout.safetensors").rows["start"],
                           QueryTable.load(tmp_path / "none" / "queries_heldout.safetensors").rows["start"])
    assert len(QueryTable.load(tmp_path / "mixed" / "queries_prior.safetensors")) == 40
    # same pairs (the same draws), but scaled prior rewards win the prior-vs-task comparisons more often
    assert torch.equal(mixed.prior_queries.rows["start"], reweighted.prior_queries.rows["start"])
    num_valid = 6  # episodes of the valid split; prior episodes are numbered from here
    prior_side = mixed.prior_queries.rows["episode_index"] >= num_valid
    across = prior_side[:, 0] != prior_side[:, 1]
    assert across.any()
    wins = {name: (run.prior_queries.rows["label"][across] == prior_side[across, 0].float()).float().mean()
            for name, run in (("mixed", mixed), ("reweighted", reweighted))}
    assert wins["reweighted"] > wins["mixed"]


def test_prior_sampling_weight_oversamples_prior_episodes(dataset_root, tmp_path):
    def prior_share(weight):
        run = adapt_reward_model(_config(dataset_root, tmp_path / f"w{weight}", prior="mixed", num_prior_pairs=200,
                                         prior_sampling_weight=weight))
        return (run.prior_queries.rows["episode_index"] >= 6).float().mean().item()

    # 4 adaptation episodes and 2 prior ones: a third of the sides at weight 1, two thirds at weight 4
    assert prior_share(1) == pytest.approx(1 / 3, abs=0.08) and prior_share(4) == pytest.approx(2 / 3, abs=0.08)


def test_a_pretrained_checkpoint_is_adapted(dataset_root, tmp_path):
    checkpoint = RewardEnsemble(hidden_dim=8, num_members=2, seed=7).save(tmp_path / "init.safetensors")
    run = adapt_reward_model(_config(dataset_root, tmp_path / "run", init=str(checkpoint), ensemble_size=2))
    assert run.result["init"] == str(checkpoint) and run.model.architecture.num_members == 2


def _meta_sgd_init(path, step_size):
    """A checkpoint with a Meta-SGD run's inner_lrs.safetensors beside it: every parameter entry's step ``step_size``
    but the first layer's weights', which get 0 (so only a run at these step sizes leaves them as they were)."""
    model = RewardEnsemble(hidden_dim=8, num_members=3, seed=7)
    checkpoint = model.save(path / "reward_ensemble.safetensors")
    steps = {name: torch.full_like(p, 0.0 if name == "net.0.weight" else step_size) for name, p in model.named_parameters()}
    save_safetensors(path / INNER_LRS, steps, {"schema": INNER_LRS_SCHEMA})
    return model, checkpoint


def test_learned_lr_adapts_at_the_meta_sgd_step_sizes(dataset_root, tmp_path):
    model, checkpoint = _meta_sgd_init(tmp_path, 0.05)
    learned = adapt_reward_model(_config(dataset_root, tmp_path / "learned", init=str(checkpoint), learned_lr=True, lr=9.0))
    plain = adapt_reward_model(_config(dataset_root, tmp_path / "plain", init=str(checkpoint), lr=0.05))
    after, before, one_lr = learned.model.state_dict(), model.state_dict(), plain.model.state_dict()
    assert torch.equal(after["net.0.weight"], before["net.0.weight"])  # its step size is 0: lr=9.0 is not used
    assert not torch.equal(one_lr["net.0.weight"], before["net.0.weight"])
    for name in after:
        if name != "net.0.weight":
            assert not torch.equal(after[name], before[name]), name
    assert learned.result["learned_lr"] is True and plain.result["learned_lr"] is False


@pytest.mark.parametrize(
    "override, message",
    [
        ("method=margin", "method must be one of uniform, disagreement, entropy, got 'margin'"),
        ("num_queries=31", "num_queries=31 exceeds the num_candidates=30 candidate pairs"),
        ("task=lever-pull-v3", "preference set {root} has no valid task 'lever-pull-v3'; its valid tasks: drawer-open-v3"),
        ("prior=doubled", "prior must be one of none, mixed, reweighted, got 'doubled'"),
        ("optimizer=lbfgs", "optimizer must be one of sgd, adam, got 'lbfgs'"),
        ("weight_decay=-0.1", "weight_decay must be >= 0, got -0.1"),
        ("init=missing.safetensors", "missing.safetensors is not a readable safetensors file"),
        ("adapt_layers=first", "adapt_layers must be one of all, last, got 'first'"),
        ("learned_lr=true", "learned_lr=true takes SGD steps at a Meta-SGD init's step sizes; got init=scratch optimizer=sgd"),
        ("learned_lr=true init={ckpt}", "{ckpt} has no inner_lrs.safetensors beside it: only a pretrain run with "
                                        "learn_inner_lr=true learns step sizes"),
        ("hidden_dim=16", "{ckpt} holds a checkpoint of RewardArchitecture(obs_dim=39, action_dim=4, hidden_dim=8, "
                          "num_members=3, output='tanh'), this run asks for RewardArchitecture(obs_dim=39, action_dim=4, "
                          "hidden_dim=16"),
    ],
)
def test_bad_command_lines_are_one_line_errors(override, message, dataset_root, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    checkpoint = RewardEnsemble(hidden_dim=8, num_members=3).save(tmp_path / "init.safetensors")
    init = f"init={checkpoint}" if override.startswith("hidden_dim") else "init=scratch"
    args = ["adapt", f"dataset_root={dataset_root}", f"segment_length={K}", "num_candidates=30", "num_queries=6",
            "hidden_dim=8", init, *override.format(ckpt=checkpoint).split()]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"rewardpipe adapt: error: {message.format(root=dataset_root, ckpt=checkpoint)}")
    assert not (tmp_path / "runs").exists()  # no work started


def test_adapt_command(dataset_root, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "cli"
    args = ["adapt", f"dataset_root={dataset_root}", f"segment_length={K}", "num_candidates=30", "num_queries=6",
            "hidden_dim=8", "prior=reweighted", "num_prior_pairs=4", "num_heldout_pairs=20", "heldout_episode_fraction=0.34",
            "steps=3", f"out={out}"]
    assert main(args) == 0
    assert "on 6 disagreement queries and 4 prior pairs (reweighted) for 3 SGD steps: held-out accuracy" in capsys.readouterr().out
    assert json.loads((out / "result.json").read_text())["prior"] == "reweighted"
    # the strong from-scratch recipe: Adam steps, recorded in result.json (plot-adapt labels the run scratch-adam)
    assert main([*args[:-2], "steps=30", "lr=0.003", "optimizer=adam", "weight_decay=0.0001", f"out={out}-adam"]) == 0
    assert "for 30 Adam steps" in capsys.readouterr().out
    adam = json.loads((tmp_path / "cli-adam" / "result.json").read_text())
    assert (adam["optimizer"], adam["weight_decay"], adam["steps"]) == ("adam", 0.0001, 30)


@pytest.mark.parametrize("prior, split", [("none", "valid"), ("mixed", "valid_prior")])
def test_a_task_whose_data_is_not_built_yet_is_a_one_line_error(prior, split, dataset_root, tmp_path, monkeypatch, capsys):
    root = tmp_path / "partial"
    shutil.copytree(dataset_root, root)
    (root / split / TASK / "goal_00" / "metadata.json").unlink()  # as while `rewardpipe dataset` is still building it
    monkeypatch.chdir(tmp_path)
    assert main(["adapt", f"dataset_root={root}", f"segment_length={K}", "num_candidates=30", "num_queries=6",
                 "hidden_dim=8", f"prior={prior}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(
        f"rewardpipe adapt: error: preference set {root} has no complete {split} data for {TASK} yet")
    assert not (tmp_path / "runs").exists()  # no work started
