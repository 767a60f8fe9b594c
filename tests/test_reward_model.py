"""Reward ensemble, Bradley-Terry loss and the from-scratch training loop."""
import math

import higher
import pytest
import torch
from tensordict import TensorDict

from pipeline.preferences import QueryTable, gather_segments, make_teacher, sample_pairs
from pipeline.rewards import (
    BradleyTerryLoss,
    RewardEnsemble,
    RewardModel,
    evaluate_reward_model,
    reward_module,
    train_reward_model,
)

# ---------------------------------------------------------------- model


@pytest.mark.parametrize("batch_shape", [[], [5], [2, 3]])
def test_ensemble_output_shape_and_range(batch_shape):
    ensemble = RewardEnsemble(hidden_dim=16, num_members=3)
    rewards = ensemble(torch.randn(*batch_shape, 39) * 10, torch.randn(*batch_shape, 4))
    assert rewards.shape == (3, *batch_shape, 1)
    assert (rewards.abs() < 1).all()
    assert RewardModel(hidden_dim=16)(torch.randn(*batch_shape, 39), torch.randn(*batch_shape, 4)).shape == (*batch_shape, 1)


def test_default_architecture_is_the_reports():
    model = RewardModel()
    assert [tuple(layer.weight.shape) for layer in model.linears] == [(256, 43), (256, 256), (1, 256)]
    assert isinstance(model.net[1], torch.nn.LeakyReLU) and isinstance(model.net[-1], torch.nn.Tanh)
    ensemble = RewardEnsemble()
    assert ensemble.num_members == 3
    assert [tuple(layer.weight.shape) for layer in ensemble.linears] == [(3, 43, 256), (3, 256, 256), (3, 256, 1)]


def test_member_m_is_reward_model_seeded_seed_plus_m():
    ensemble = RewardEnsemble(hidden_dim=16, num_members=3, seed=10)
    obs, action = torch.randn(7, 39), torch.randn(7, 4)
    rewards = ensemble(obs, action)
    for index in range(3):
        expected = RewardModel(hidden_dim=16, seed=10 + index)(obs, action)
        assert torch.allclose(rewards[index], expected, atol=1e-6)
        assert torch.allclose(ensemble.member(index)(obs, action), expected, atol=1e-6)
    assert not torch.allclose(rewards[0], rewards[1]) and not torch.allclose(rewards[1], rewards[2])
    assert not torch.equal(ensemble.linears[0].weight[0], RewardEnsemble(hidden_dim=16, seed=11).linears[0].weight[0])


def test_mean_std_and_tensordict_module():
    ensemble = RewardEnsemble(hidden_dim=16, num_members=3)
    obs, action = torch.randn(4, 6, 39), torch.randn(4, 6, 4)
    rewards = ensemble(obs, action)
    assert torch.allclose(ensemble.mean(obs, action), rewards.mean(0))
    spread = ((rewards - rewards.mean(0)) ** 2).mean(0).sqrt()
    assert torch.allclose(ensemble.std(obs, action), spread, atol=1e-6)
    td = reward_module(ensemble)(TensorDict({"observation": obs, "action": action}, [4, 6]))
    assert torch.allclose(td["learned_reward"], rewards.mean(0)) and torch.allclose(td["learned_reward_std"], spread, atol=1e-6)
    renamed = reward_module(ensemble, in_keys=(("next", "observation"), "action"), out_keys=("r", "r_std"))
    assert renamed(TensorDict({"next": {"observation": obs}, "action": action}, [4, 6]))["r"].shape == (4, 6, 1)


def test_input_size_errors_are_one_line():
    ensemble = RewardEnsemble(hidden_dim=8)
    with pytest.raises(ValueError, match=r"^reward model takes observation \(39\) \+ action \(4\) = 43 features, got observation 39 \+ action 3$"):
        ensemble(torch.zeros(2, 39), torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"got observation 40 \+ action 3"):
        ensemble(torch.zeros(2, 40), torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"observation and action must share batch dims, got \(2, 39\) and \(3, 4\)"):
        ensemble(torch.zeros(2, 39), torch.zeros(3, 4))
    with pytest.raises(ValueError, match=r"num_members must be an int >= 1, got 0"):
        RewardEnsemble(num_members=0)
    with pytest.raises(ValueError, match=r"member index must be in \[0, 3\), got 3"):
        ensemble.member(3)


def test_checkpoint_round_trip_and_wrong_architecture(tmp_path):
    ensemble = RewardEnsemble(obs_dim=5, action_dim=2, hidden_dim=8, num_members=2, seed=3)
    path = ensemble.save(tmp_path / "models" / "reward.safetensors")
    assert sorted(p.name for p in path.parent.iterdir()) == ["reward.safetensors"]
    obs, action = torch.randn(3, 5), torch.randn(3, 2)

    restored = RewardEnsemble.from_checkpoint(path)
    assert restored.architecture == ensemble.architecture
    assert torch.equal(restored(obs, action), ensemble(obs, action))
    fresh = RewardEnsemble(obs_dim=5, action_dim=2, hidden_dim=8, num_members=2, seed=99)
    assert torch.equal(fresh.load(path)(obs, action), ensemble(obs, action))

    other = RewardEnsemble(obs_dim=5, action_dim=2, hidden_dim=8, num_members=3)
    with pytest.raises(ValueError, match=r"holds RewardArchitecture\(obs_dim=5, action_dim=2, hidden_dim=8, num_members=2, output='tanh'\), this model is "
                       r"RewardArchitecture\(.*num_members=3, output='tanh'\)") as info:
        other.load(path)
    assert "\n" not in str(info.value)


def test_linear_output_is_the_tanh_models_preactivation():
    obs, action = torch.randn(6, 39) * 10, torch.randn(6, 4)
    linear = RewardEnsemble(hidden_dim=16, num_members=2, seed=4, output="linear")
    tanh = RewardEnsemble(hidden_dim=16, num_members=2, seed=4)
    assert torch.allclose(torch.tanh(linear(obs, action)), tanh(obs, action), atol=1e-6)
    assert (linear(obs, action).abs() > 1).any()  # unbounded: large inputs leave (-1, 1)
    member = RewardModel(hidden_dim=16, seed=5, output="linear")
    assert isinstance(member.net[-1], torch.nn.Identity)
    assert torch.allclose(linear.member(1)(obs, action), member(obs, action), atol=1e-6)
    with pytest.raises(ValueError, match=r"^output must be one of tanh, linear, got 'relu'$"):
        RewardEnsemble(output="relu")


def test_output_travels_with_the_checkpoint_and_old_checkpoints_load_as_tanh(tmp_path):
    import dataclasses
    import json

    from pipeline.io import save_safetensors
    from pipeline.rewards.model import REWARD_SCHEMA

    linear = RewardEnsemble(hidden_dim=8, num_members=2, output="linear")
    restored = RewardEnsemble.from_checkpoint(linear.save(tmp_path / "linear.safetensors"))
    assert restored.architecture.output == "linear"
    with pytest.raises(ValueError, match=r"output='linear'\), this model is .*output='tanh'\)"):
        RewardEnsemble(hidden_dim=8, num_members=2).load(tmp_path / "linear.safetensors")
    tanh = RewardEnsemble(hidden_dim=8, num_members=2, seed=1)
    fields = dataclasses.asdict(tanh.architecture)
    del fields["output"]  # what checkpoints written before the field hold
    old = save_safetensors(tmp_path / "old.safetensors", tanh.state_dict(), {"schema": REWARD_SCHEMA, "architecture": json.dumps(fields)})
    obs, action = torch.randn(3, 39), torch.randn(3, 4)
    assert torch.equal(RewardEnsemble.from_checkpoint(old)(obs, action), tanh(obs, action))


def test_checkpoint_of_another_kind_is_refused(tmp_path):
    pairs = TensorDict({"episode_index": torch.tensor([[0, 1]]), "start": torch.tensor([[0, 0]])}, [1])
    path = QueryTable.from_pairs("reach-v3", pairs, 4).save(tmp_path / "q.safetensors")
    with pytest.raises(ValueError, match=r"has schema 'rewardpipe.queries.v1', expected 'rewardpipe.reward_ensemble.v1'"):
        RewardEnsemble.from_checkpoint(path)


def test_higher_inner_step_reaches_the_initial_weights():
    ensemble = RewardEnsemble(obs_dim=3, action_dim=1, hidden_dim=8, num_members=2)
    loss_fn = BradleyTerryLoss(ensemble)
    batch = random_pairs(num_pairs=6, obs_dim=3, action_dim=1)
    inner = torch.optim.SGD(ensemble.parameters(), lr=0.5)
    with higher.innerloop_ctx(ensemble, inner, copy_initial_weights=False) as (fmodel, diffopt):
        adapted_loss = BradleyTerryLoss(fmodel)
        diffopt.step(adapted_loss(batch)["loss_preference"])
        assert not torch.allclose(fmodel(batch["observation"], batch["action"]), ensemble(batch["observation"], batch["action"]))
        adapted_loss(batch)["loss_preference"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in ensemble.parameters())
    assert loss_fn(batch)["loss_preference"].requires_grad


# ---------------------------------------------------------------- Bradley-Terry loss


def random_pairs(num_pairs, obs_dim=39, action_dim=4, segment_length=3, seed=0):
    generator = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(num_pairs, 2, segment_length, obs_dim, generator=generator),
            "action": torch.randn(num_pairs, 2, segment_length, action_dim, generator=generator),
            "label": torch.randint(2, (num_pairs,), generator=generator).float(),
        },
        batch_size=[num_pairs],
    )


def feature_reward_ensemble(scales):
    """Member m computes r = tanh(scales[m] * obs[0]) for obs[0] >= 0 (LeakyReLU is the identity there)."""
    ensemble = RewardEnsemble(obs_dim=2, action_dim=1, hidden_dim=2, num_members=len(scales))
    with torch.no_grad():
        for layer in ensemble.linears:
            layer.weight.zero_()
            layer.bias.zero_()
        first, second, out = ensemble.linears
        first.weight[:, 0, 0] = 1.0
        second.weight[:, 0, 0] = 1.0
        out.weight[:, 0, 0] = torch.tensor(scales)
    return ensemble


def bce(logit, label):
    p = 1 / (1 + math.exp(-logit))
    return -(label * math.log(p) + (1 - label) * math.log(1 - p))


# obs[0] of each step, [pair][segment][step]; labels include a tie
FEATURES = [[[0.5, 1.0], [0.1, 0.2]], [[0.0, 0.3], [1.0, 1.0]], [[0.2, 0.2], [0.4, 0.0]]]
LABELS = [1.0, 1.0, 0.5]
SCALES = [1.0, 2.0]


def feature_batch(labels=LABELS):
    x0 = torch.tensor(FEATURES).unsqueeze(-1)  # [P, 2, k, 1]
    return TensorDict(
        {"observation": torch.cat([x0, torch.ones_like(x0)], -1), "action": torch.zeros_like(x0), "label": torch.tensor(labels)},
        batch_size=[3],
    )


def closed_form_logits(scale):
    return [
        sum(math.tanh(scale * x) for x in pair[0]) - sum(math.tanh(scale * x) for x in pair[1]) for pair in FEATURES
    ]


def test_loss_matches_the_closed_form_with_a_soft_label():
    out = BradleyTerryLoss(feature_reward_ensemble(SCALES))(feature_batch())
    member_losses = [sum(bce(z, y) for z, y in zip(closed_form_logits(c), LABELS)) / 3 for c in SCALES]
    assert out["loss_preference"].item() == pytest.approx(sum(member_losses), abs=1e-6)
    assert out["preference_nll"].item() == pytest.approx(sum(member_losses) / 2, abs=1e-6)
    # The 0.5 label: -0.5 log p - 0.5 log(1 - p) = softplus(z) - z / 2, minimal (log 2) at z = 0.
    z = closed_form_logits(1.0)[2]
    assert bce(z, 0.5) == pytest.approx(math.log(1 + math.exp(z)) - z / 2)
    assert out["loss_preference"].requires_grad and not out["accuracy"].requires_grad
    assert not out["preference_nll"].requires_grad


def test_logits_are_summed_segment_rewards():
    loss = BradleyTerryLoss(feature_reward_ensemble(SCALES))
    expected = torch.tensor([closed_form_logits(c) for c in SCALES])
    assert torch.allclose(loss.logits(feature_batch()), expected, atol=1e-6)


def test_accuracy_ignores_ties():
    # Logits of both members: pair 0 positive, pair 1 negative, pair 2 positive.
    for scale in SCALES:
        logits = closed_form_logits(scale)
        assert logits[0] > 0 and logits[1] < 0 and logits[2] > 0
    loss = BradleyTerryLoss(feature_reward_ensemble(SCALES))
    assert loss(feature_batch([1.0, 1.0, 0.5]))["accuracy"].item() == 0.5  # right on 0, wrong on 1
    assert loss(feature_batch([1.0, 0.0, 0.5]))["accuracy"].item() == 1.0
    assert loss(feature_batch([0.0, 1.0, 0.0]))["accuracy"].item() == 0.0
    assert loss(feature_batch([0.5, 1.0, 1.0]))["accuracy"].item() == 0.5
    assert math.isnan(loss(feature_batch([0.5, 0.5, 0.5]))["accuracy"].item())


def test_weights_mask_pairs_and_bootstrap_members():
    loss = BradleyTerryLoss(feature_reward_ensemble(SCALES))
    masked = feature_batch()
    masked["weight"] = torch.tensor([1.0, 0.0, 1.0])
    subset = feature_batch()[torch.tensor([0, 2])]
    assert loss(masked)["loss_preference"].item() == pytest.approx(loss(subset)["loss_preference"].item(), abs=1e-6)

    per_member = feature_batch()
    per_member["weight"] = torch.tensor([[2.0, 0.0], [0.0, 1.0], [1.0, 1.0]])  # [P, M] counts
    z0, z1 = closed_form_logits(SCALES[0]), closed_form_logits(SCALES[1])
    member_0 = (2 * bce(z0[0], 1.0) + bce(z0[2], 0.5)) / 3
    member_1 = (bce(z1[1], 1.0) + bce(z1[2], 0.5)) / 2
    assert loss(per_member)["loss_preference"].item() == pytest.approx(member_0 + member_1, abs=1e-6)


def test_single_model_counts_as_one_member():
    batch = random_pairs(5)
    model = RewardModel(hidden_dim=8, seed=4)
    ensemble = RewardEnsemble(hidden_dim=8, num_members=1, seed=4)
    assert torch.allclose(BradleyTerryLoss(model)(batch)["loss_preference"], BradleyTerryLoss(ensemble)(batch)["loss_preference"])


def test_set_keys_remaps_and_refuses_unknown_names():
    loss = BradleyTerryLoss(RewardEnsemble(hidden_dim=8))
    batch = random_pairs(4)
    renamed = TensorDict({"obs": batch["observation"], "act": batch["action"], ("teacher", "label"): batch["label"]}, [4])
    loss.set_keys(observation="obs", action="act", label=("teacher", "label"))
    assert loss.in_keys == ["obs", "act", ("teacher", "label")]
    assert torch.equal(loss(renamed)["loss_preference"], BradleyTerryLoss(loss.reward_model)(batch)["loss_preference"])
    with pytest.raises(ValueError, match="reward is not an accepted tensordict key"):
        loss.set_keys(reward="r")


def test_loss_input_errors():
    loss = BradleyTerryLoss(RewardEnsemble(hidden_dim=8, num_members=2))
    batch = random_pairs(4)
    bad_label = batch.clone()
    bad_label["label"] = torch.tensor([0.0, 1.0, 2.0, 0.5])
    with pytest.raises(ValueError, match=r"label must be of shape \(4,\) with values in \[0, 1\], got shape \(4,\), values in \[0.0, 2.0\]"):
        loss(bad_label)
    bad_weight = batch.clone()
    bad_weight["weight"] = torch.ones(4, 3)
    with pytest.raises(ValueError, match=r"weight must have shape \[4\] or \[4, 2\] \(pairs, members\), got \(4, 3\)"):
        loss(bad_weight)
    flat = TensorDict({"observation": torch.zeros(4, 3, 39), "action": torch.zeros(4, 3, 4), "label": torch.ones(4)}, [4])
    with pytest.raises(ValueError, match=r"observation must have shape \[P, 2, k, obs_dim\], got \(4, 3, 39\)"):
        loss(flat)


# ---------------------------------------------------------------- training


def synthetic_task(num_episodes, obs_dim, action_dim, weights, generator, num_steps=40):
    """Random-walk states; the true reward is the linear function weights . s."""
    obs = torch.randn(num_episodes, 1, obs_dim, generator=generator) + (0.1 * torch.randn(num_episodes, num_steps, obs_dim, generator=generator)).cumsum(1)
    return TensorDict(
        {
            "observation": obs,
            "action": torch.randn(num_episodes, num_steps, action_dim, generator=generator),
            "next": {"reward": (obs @ weights).unsqueeze(-1)},
        },
        batch_size=[num_episodes, num_steps],
    )


def oracle_pairs(episodes, num_pairs, generator, segment_length=5):
    pairs = gather_segments(episodes, sample_pairs(episodes, num_pairs, segment_length, generator), segment_length)
    pairs["label"], _ = make_teacher("oracle").label(pairs["next", "reward"].squeeze(-1))
    return pairs


@pytest.fixture(scope="module")
def linear_task():
    generator = torch.Generator().manual_seed(0)
    weights = torch.randn(6, generator=generator) / 6**0.5
    train = oracle_pairs(synthetic_task(16, 6, 2, weights, generator), 400, generator)
    val = oracle_pairs(synthetic_task(8, 6, 2, weights, generator), 300, generator)  # other episodes
    return train, val


def test_training_learns_a_linear_reward(linear_task):
    train, val = linear_task
    model = RewardEnsemble(obs_dim=6, action_dim=2, hidden_dim=32, num_members=2, seed=0)
    before = evaluate_reward_model(model, val)
    history = train_reward_model(model, train, val, epochs=25, batch_size=64, lr=3e-3, seed=0, progress=False)
    assert history.batch_size == (25,)
    assert set(history.flatten_keys("/").keys()) == {
        "train/loss_preference", "train/preference_nll", "train/accuracy",
        "val/loss_preference", "val/preference_nll", "val/accuracy",
    }
    assert history["val", "accuracy"][-1] > 0.85 > before["accuracy"] + 0.2
    assert history["val", "preference_nll"][-1] < history["val", "preference_nll"][0] < math.log(2) + 0.1
    assert torch.allclose(history["val", "accuracy"][-1], evaluate_reward_model(model, val, batch_size=7)["accuracy"])


def test_training_is_reproducible_and_bootstrap_differs(linear_task):
    train, val = linear_task
    runs = []
    for bootstrap in (False, False, True):
        model = RewardEnsemble(obs_dim=6, action_dim=2, hidden_dim=8, num_members=2, seed=0)
        runs.append(train_reward_model(model, train[:100], None, epochs=2, batch_size=32, lr=1e-2, seed=1, progress=False, bootstrap=bootstrap))
    assert torch.equal(runs[0]["train", "preference_nll"], runs[1]["train", "preference_nll"])
    assert not torch.equal(runs[0]["train", "preference_nll"], runs[2]["train", "preference_nll"])
    assert "val" not in runs[0].keys()
    assert "weight" not in train.keys()  # the bootstrap weights do not leak into the caller's pairs


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"epochs": 0}, r"epochs must be >= 1, got 0"),
        ({"batch_size": 0}, r"batch_size must be >= 1, got 0"),
        ({"lr": 0.0}, r"lr must be > 0, got 0.0"),
    ],
)
def test_training_argument_errors(linear_task, kwargs, message):
    train, _ = linear_task
    arguments = {"epochs": 1, "batch_size": 8, "lr": 1e-3, **kwargs}
    with pytest.raises(ValueError, match=message):
        train_reward_model(RewardEnsemble(obs_dim=6, action_dim=2, hidden_dim=8), train, None, progress=False, **arguments)


def test_training_input_errors(linear_task):
    train, _ = linear_task
    with pytest.raises(ValueError, match=r"val_pairs lacks \['label'\]; the loss reads \['observation', 'action', 'label'\]"):
        train_reward_model(RewardEnsemble(obs_dim=6, action_dim=2, hidden_dim=8), train, train.exclude("label"), epochs=1, progress=False)
    with pytest.raises(ValueError, match=r"bootstrap needs an ensemble with num_members, got RewardModel"):
        train_reward_model(RewardModel(6, 2, 8), train, None, epochs=1, progress=False, bootstrap=True)
