"""Meta-learning: MAML's meta-gradient against hand-written autograd and finite differences, Reptile, adapt."""
import copy

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict
from torch import nn
from torch.func import functional_call

from pipeline.meta import ADAPT_OPTIMIZERS, META_ALGORITHMS, MetaLearner, adapt
from pipeline.rewards import BradleyTerryLoss, RewardEnsemble, RewardModel, evaluate_reward_model


def make_pairs(task: int, split: int = 0, num_pairs: int = 4, k: int = 3, dtype=torch.float64) -> TensorDict:
    """Random segments labelled by task ``task``'s linear reward; ``split`` draws other segments of that task.

    The tasks' reward directions share a common part, the structure meta-learning is for.
    """
    shared = torch.randn(39, generator=torch.Generator().manual_seed(0), dtype=dtype)
    direction = shared + 0.5 * torch.randn(39, generator=torch.Generator().manual_seed(task + 1), dtype=dtype)
    g = torch.Generator().manual_seed(1000 * task + split + 1)
    obs = torch.randn(num_pairs, 2, k, 39, generator=g, dtype=dtype)
    action = torch.randn(num_pairs, 2, k, 4, generator=g, dtype=dtype)
    returns = (obs @ direction).sum(-1)
    return TensorDict(
        {"observation": obs, "action": action, "label": (returns[:, 0] > returns[:, 1]).to(dtype)},
        batch_size=[num_pairs],
    )


def tasks(seeds, dtype=torch.float64, num_pairs=4):
    """One ``(support, query)`` pair per task, from the same task's reward.

    ``BradleyTerryLoss`` casts labels with ``.float()``, so its per-pair losses are float32 even
    for a float64 model; their gradients stay float64 and the ``1 / P`` factor is exact in
    float32 when ``P`` is a power of two, which keeps the 1e-10 comparisons meaningful.
    """
    return [(make_pairs(task, 0, num_pairs, dtype=dtype), make_pairs(task, 1, num_pairs, dtype=dtype)) for task in seeds]


class Toy(nn.Module):
    """Two parameters with curvature: ``r = tanh(a * s_0 + b * a_0)``."""

    def __init__(self, a=0.7, b=-0.4):
        super().__init__()
        self.a = nn.Parameter(torch.tensor(a, dtype=torch.float64))
        self.b = nn.Parameter(torch.tensor(b, dtype=torch.float64))

    def forward(self, obs, action):
        return torch.tanh(self.a * obs[..., :1] + self.b * action[..., :1])


def bt_loss(model, params: dict, pairs) -> torch.Tensor:
    """Bradley-Terry loss written out in float64 (mean over pairs, summed over members), ``params`` swapped in."""
    rewards = functional_call(model, params, (pairs["observation"], pairs["action"]))
    returns = rewards.squeeze(-1).sum(-1)  # [(M,) P, 2]
    logits = returns[..., 0] - returns[..., 1]
    pair_loss = F.binary_cross_entropy_with_logits(logits, pairs["label"].double().expand_as(logits), reduction="none")
    return pair_loss.mean(-1).sum()


def reference_meta_gradient(model, task_batches, inner_lrs, inner_steps, create_graph=True):
    """Mean query loss after hand-written SGD inner steps, and its gradient w.r.t. weights and step sizes."""
    names = [name for name, _ in model.named_parameters()]
    params = [p for _, p in model.named_parameters()]
    outer = 0.0
    for support, query in task_batches:
        fast = params
        for _ in range(inner_steps):
            grads = torch.autograd.grad(bt_loss(model, dict(zip(names, fast)), support), fast, create_graph=create_graph)
            fast = [p - lr * g for p, lr, g in zip(fast, inner_lrs, grads)]
        outer = outer + bt_loss(model, dict(zip(names, fast)), query) / len(task_batches)
    return outer, torch.autograd.grad(outer, params + [lr for lr in inner_lrs if torch.is_tensor(lr)])


# ---------------------------------------------------------------- MAML's meta-gradient


@pytest.mark.parametrize("make_model", [lambda: RewardModel(hidden_dim=8, seed=1), lambda: RewardEnsemble(hidden_dim=8, num_members=2, seed=1)])
def test_maml_meta_gradient_equals_hand_written_autograd(make_model):
    model = make_model().double()
    reference_model = copy.deepcopy(model)
    batches = tasks([0, 1])
    learner = MetaLearner(model, "maml", inner_lr=0.3, inner_steps=2)
    learner.outer_step(batches)
    inner_lrs = [0.3] * len(list(reference_model.parameters()))
    _, expected = reference_meta_gradient(reference_model, batches, inner_lrs, inner_steps=2)
    for p, grad in zip(model.parameters(), expected):
        assert grad.abs().max() > 1e-6
        torch.testing.assert_close(p.grad, grad, rtol=0, atol=1e-10)


def test_learned_inner_lrs_get_the_hand_written_meta_gradient():
    model = RewardModel(hidden_dim=8, seed=2).double()
    reference_model = copy.deepcopy(model)
    batches = tasks([3, 4])
    learner = MetaLearner(model, "maml", inner_lr=0.2, inner_steps=2, learn_inner_lr=True)
    assert [lr.shape for lr in learner.inner_lrs] == [p.shape for p in model.parameters()]
    assert all((lr == 0.2).all() for lr in learner.inner_lrs)
    learner.outer_step(batches)
    inner_lrs = [torch.full_like(p, 0.2, requires_grad=True) for p in reference_model.parameters()]
    _, expected = reference_meta_gradient(reference_model, batches, inner_lrs, inner_steps=2)
    got = [p.grad for p in model.parameters()] + [lr.grad for lr in learner.inner_lrs]
    for value, grad in zip(got, expected):
        torch.testing.assert_close(value, grad, rtol=0, atol=1e-10)
    # The outer Adam moved the step sizes off their initial value.
    assert all(not (lr == 0.2).all() for lr in learner.inner_lrs)


def test_maml_meta_gradient_matches_finite_differences_on_two_parameters():
    model = Toy()
    batches = tasks([5, 6])
    learner = MetaLearner(copy.deepcopy(model), "maml", inner_lr=0.5, inner_steps=1)
    learner.outer_step(batches)
    got = torch.stack([learner.reward_model.a.grad, learner.reward_model.b.grad])

    def objective(a, b):
        with torch.enable_grad():
            outer, _ = reference_meta_gradient(Toy(a, b), batches, [0.5, 0.5], inner_steps=1, create_graph=False)
        return outer.item()

    eps = 1e-5
    a, b = model.a.item(), model.b.item()
    numeric = torch.tensor(
        [
            (objective(a + eps, b) - objective(a - eps, b)) / (2 * eps),
            (objective(a, b + eps) - objective(a, b - eps)) / (2 * eps),
        ],
        dtype=torch.float64,
    )
    assert numeric.abs().min() > 1e-3
    torch.testing.assert_close(got, numeric, rtol=0, atol=1e-8)


def test_first_order_maml_is_the_query_gradient_at_adapted_weights_and_differs_from_second_order():
    batches = tasks([7, 8])
    first = MetaLearner(Toy(), "fomaml", inner_lr=0.5, inner_steps=2)
    second = MetaLearner(Toy(), "maml", inner_lr=0.5, inner_steps=2)
    first.outer_step(batches)
    second.outer_step(batches)
    fo = torch.stack([first.reward_model.a.grad, first.reward_model.b.grad])
    so = torch.stack([second.reward_model.a.grad, second.reward_model.b.grad])
    assert (fo - so).abs().max() > 1e-3

    expected = torch.zeros(2, dtype=torch.float64)
    for support, query in batches:
        adapted = adapt(Toy(), support, steps=2, lr=0.5)
        grads = torch.autograd.grad(bt_loss(adapted, dict(adapted.named_parameters()), query), list(adapted.parameters()))
        expected += torch.stack(grads) / len(batches)
    torch.testing.assert_close(fo, expected, rtol=0, atol=1e-12)


def test_iterated_maml_is_maml_with_several_inner_steps():
    batches = tasks([9, 10])
    runs = {}
    for algorithm in ("maml", "iterated_maml"):
        learner = MetaLearner(RewardModel(hidden_dim=8, seed=4).double(), algorithm, inner_lr=0.1, inner_steps=3)
        metrics = learner.outer_step(batches)
        runs[algorithm] = (learner.reward_model.state_dict(), metrics)
    for name, value in runs["maml"][0].items():
        assert torch.equal(value, runs["iterated_maml"][0][name])
    assert (runs["maml"][1] == runs["iterated_maml"][1]).all()


def test_outer_step_is_one_adam_step_on_the_meta_gradient():
    model = Toy()
    batches = tasks([11])
    learner = MetaLearner(model, "maml", inner_lr=0.5, outer_lr=0.01)
    before = torch.stack([model.a.detach().clone(), model.b.detach().clone()])
    learner.outer_step(batches)
    after = torch.stack([model.a.detach(), model.b.detach()])
    # Adam's first step is lr * g / (|g| + eps): about lr against the sign of the gradient.
    grad = torch.stack([model.a.grad, model.b.grad])
    torch.testing.assert_close(after - before, -0.01 * grad / (grad.abs() + 1e-8), rtol=0, atol=1e-15)


# ---------------------------------------------------------------- Reptile


def test_reptile_moves_by_outer_lr_times_mean_difference():
    batches = tasks([12, 13])
    learner = MetaLearner(Toy(), "reptile", inner_lr=0.5, inner_steps=2, outer_lr=0.25)
    adapted = [adapt(Toy(), support, steps=2, lr=0.5) for support, _ in batches]
    psi = torch.tensor([0.7, -0.4], dtype=torch.float64)
    tilde = [torch.stack([m.a.detach(), m.b.detach()]) for m in adapted]
    expected = psi + 0.25 * ((tilde[0] - psi) + (tilde[1] - psi)) / 2
    learner.outer_step(batches)
    got = torch.stack([learner.reward_model.a.detach(), learner.reward_model.b.detach()])
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-14)
    assert (tilde[0] - tilde[1]).abs().max() > 1e-3


def test_reptile_with_adam_inner_steps_uses_torch_adam_from_the_current_weights():
    support, query = tasks([14])[0]
    learner = MetaLearner(Toy(), "reptile", inner_lr=0.1, inner_steps=3, outer_lr=1.0, inner_optimizer="adam")
    reference = Toy()
    optimizer = torch.optim.Adam(reference.parameters(), lr=0.1)
    for _ in range(3):
        optimizer.zero_grad()
        BradleyTerryLoss(reference)(support)["loss_preference"].backward()
        optimizer.step()
    metrics = learner.outer_step([(support, query)])
    # outer_lr = 1 with one task: Reptile lands on the task-adapted weights.
    for name, value in reference.state_dict().items():
        torch.testing.assert_close(learner.reward_model.state_dict()[name], value, rtol=0, atol=1e-14)
    torch.testing.assert_close(
        metrics["post_adaptation", "loss_preference"], evaluate_reward_model(reference, query)["loss_preference"].double()
    )


# ---------------------------------------------------------------- metrics, adapt, training, errors


def test_metrics_are_query_losses_before_and_after_adaptation():
    model = RewardEnsemble(hidden_dim=8, num_members=2, seed=5).double()
    batches = tasks([15, 16], num_pairs=16)
    expected_pre = [evaluate_reward_model(model, query) for _, query in batches]
    expected_post = [evaluate_reward_model(adapt(model, support, 2, 0.1), query) for support, query in batches]
    metrics = MetaLearner(model, "maml", inner_lr=0.1, inner_steps=2).outer_step(batches)
    for phase, expected in (("pre_adaptation", expected_pre), ("post_adaptation", expected_post)):
        for name in ("loss_preference", "preference_nll", "accuracy"):
            mean = sum(e[name].item() for e in expected) / len(expected)
            assert metrics[phase, name].item() == pytest.approx(mean, abs=1e-6)
    assert metrics["post_adaptation", "loss_preference"] < metrics["pre_adaptation", "loss_preference"]


def test_adapt_leaves_the_meta_init_and_lowers_the_support_loss():
    model = RewardEnsemble(hidden_dim=8, num_members=2, seed=6)
    before = copy.deepcopy(model.state_dict())
    pairs = make_pairs(17, num_pairs=16, dtype=torch.float32)
    adapted = adapt(model, pairs, steps=5, lr=0.05)
    assert adapted is not model
    assert all(torch.equal(value, model.state_dict()[name]) for name, value in before.items())
    start = evaluate_reward_model(model, pairs)["loss_preference"]
    end = evaluate_reward_model(adapted, pairs)["loss_preference"]
    assert end < start - 1e-3
    # Per-parameter step sizes of lr everywhere are the same as the scalar lr.
    per_parameter = adapt(model, pairs, steps=5, lr=[torch.full_like(p, 0.05) for p in model.parameters()])
    for name, value in adapted.state_dict().items():
        torch.testing.assert_close(per_parameter.state_dict()[name], value)


def test_adam_adaptation_and_weight_decay():
    model = RewardEnsemble(hidden_dim=8, num_members=2, seed=6)
    pairs = make_pairs(17, num_pairs=16, dtype=torch.float32)
    start = evaluate_reward_model(model, pairs)["loss_preference"]
    adam = adapt(model, pairs, steps=50, lr=0.01, optimizer="adam")
    assert evaluate_reward_model(adam, pairs)["loss_preference"] < start - 0.1
    # Adam's first step moves every parameter with a gradient by about lr, whatever the gradient's size
    one_step = adapt(model, pairs, steps=1, lr=0.01, optimizer="adam")
    moved = torch.cat([(a - b).detach().abs().flatten() for a, b in zip(one_step.parameters(), model.parameters())])
    assert moved.max().item() == pytest.approx(0.01, rel=1e-3)

    def norm(module):
        return torch.cat([p.flatten() for p in module.parameters()]).norm()

    for optimizer in ADAPT_OPTIMIZERS:  # decay pulls the weights towards 0
        plain = adapt(model, pairs, steps=10, lr=0.01, optimizer=optimizer)
        decayed = adapt(model, pairs, steps=10, lr=0.01, optimizer=optimizer, weight_decay=1.0)
        assert norm(decayed) < norm(plain) - 1e-3, optimizer
    for kwargs, message in (({"optimizer": "rmsprop"}, "optimizer must be one of sgd, adam, got 'rmsprop'"),
                            ({"weight_decay": -1.0}, "weight_decay must be >= 0, got -1.0")):
        with pytest.raises(ValueError, match=message):
            adapt(model, pairs, steps=1, lr=0.01, **kwargs)


@pytest.mark.parametrize("optimizer", ADAPT_OPTIMIZERS)
def test_adapting_the_last_layer_only_leaves_the_features_as_the_init_has_them(optimizer):
    model = RewardEnsemble(hidden_dim=8, num_members=2, seed=6)
    pairs = make_pairs(17, num_pairs=16, dtype=torch.float32)
    head = adapt(model, pairs, steps=20, lr=0.05, optimizer=optimizer, layers="last")
    last = [name for name, _ in model.named_parameters()][-2:]  # the output layer's weight and bias
    for name, value in head.named_parameters():
        assert torch.equal(value, model.state_dict()[name]) != (name in last), name
        assert value.requires_grad, name  # frozen only while adapting
    start = evaluate_reward_model(model, pairs)["loss_preference"]
    assert evaluate_reward_model(head, pairs)["loss_preference"] < start - 1e-3
    with pytest.raises(ValueError, match="layers must be one of all, last, got 'first'"):
        adapt(model, pairs, steps=1, lr=0.01, layers="first")


@pytest.mark.parametrize("algorithm", META_ALGORITHMS)
def test_meta_training_lowers_the_post_adaptation_loss(algorithm):
    # The report's formulation: each task's pairs are both the support and the query set.
    batches = [(pairs, pairs) for pairs in (make_pairs(task, 0, 16, dtype=torch.float32) for task in (18, 19, 20))]
    outer_lr = 1.0 if algorithm == "reptile" else 0.02
    learner = MetaLearner(RewardModel(hidden_dim=8, seed=7), algorithm, inner_lr=0.1, inner_steps=2, outer_lr=outer_lr)
    history = [learner.outer_step(batches)["post_adaptation", "loss_preference"].item() for _ in range(15)]
    assert history[0] == pytest.approx(0.65, abs=0.01)
    assert history[-1] < history[0] - 0.3


def test_same_seed_same_result():
    def run(seed):
        learner = MetaLearner(RewardEnsemble(hidden_dim=8, num_members=2, seed=seed), "maml", inner_lr=0.05, inner_steps=2)
        metrics = [learner.outer_step(tasks([21, 22], dtype=torch.float32)) for _ in range(3)]
        return learner.reward_model.state_dict(), torch.stack(metrics)

    (first, first_metrics), (again, again_metrics), (other, _) = run(3), run(3), run(4)
    assert all(torch.equal(value, again[name]) for name, value in first.items())
    assert (first_metrics == again_metrics).all()
    assert not all(torch.equal(value, other[name]) for name, value in first.items())


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"algorithm": "imaml"}, "algorithm must be one of"),
        ({"inner_steps": 0}, "inner_steps must be an int >= 1, got 0"),
        ({"inner_lr": 0.0}, "inner_lr must be > 0, got 0.0"),
        ({"outer_lr": -1.0}, "outer_lr must be > 0, got -1.0"),
        ({"inner_optimizer": "rmsprop"}, "inner_optimizer must be 'sgd' or 'adam'"),
        ({"inner_optimizer": "adam"}, "inner_optimizer='adam' is for reptile"),
        ({"algorithm": "fomaml", "learn_inner_lr": True}, "learn_inner_lr needs a second-order algorithm"),
        ({"algorithm": "reptile", "learn_inner_lr": True}, "learn_inner_lr needs a second-order algorithm"),
    ],
)
def test_bad_settings_are_one_line_value_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MetaLearner(Toy(), **kwargs)


def test_bad_inputs_are_one_line_value_errors():
    with pytest.raises(ValueError, match="task_batches is empty"):
        MetaLearner(Toy()).outer_step([])
    pairs = make_pairs(23)
    with pytest.raises(ValueError, match="steps must be an int >= 1, got 0"):
        adapt(Toy(), pairs, steps=0, lr=0.1)
    with pytest.raises(ValueError, match="lr must be > 0, got 0"):
        adapt(Toy(), pairs, steps=1, lr=0)
    with pytest.raises(ValueError, match="lr must be a number or 2 tensors"):
        adapt(Toy(), pairs, steps=1, lr=[torch.tensor(0.1)])
    with pytest.raises(ValueError, match="pairs is empty"):
        adapt(Toy(), pairs[:0], steps=1, lr=0.1)
