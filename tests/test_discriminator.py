"""The discriminator ensemble: architectures, batching over members, training semantics."""

from __future__ import annotations

import dataclasses
import io
import itertools

import numpy as np
import pytest
import torch
from torch import nn

from vigor import runtime
from vigor.discriminator import members as discriminator_members
from vigor.discriminator.config import DiscriminatorConfig
from vigor.discriminator.dropout import DropoutMasks, MemberSubsetMasks
from vigor.discriminator.members import forward_members
from vigor.discriminator.nets import EnsembleDiscriminator
from vigor.discriminator.training import DiscriminatorEnsemble, interleave_order
from vigor.errors import UserError
from vigor.optim import Adam

torch.set_num_threads(1)

T, F_ = 30, 4


def _config(**changes) -> DiscriminatorConfig:
    return dataclasses.replace(DiscriminatorConfig(), **changes)


def _generators(n: int, seed: int = 0) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(seed + e) for e in range(n)]


def _easy_data(E: int, Ne: int = 30, Nl: int = 36, shift: float = 1.0, seed: int = 0):
    """Experts around 0, learners shifted by ``shift`` in every feature: separable."""
    g = torch.Generator().manual_seed(seed)
    expert = torch.randn(Ne, T, F_, generator=g, dtype=torch.float64)
    learner = torch.randn(E, Nl, T, F_, generator=g, dtype=torch.float64) + shift
    return expert, learner


def _cpu(config: DiscriminatorConfig, seed: int = 0, num_features: int = F_) -> DiscriminatorEnsemble:
    return DiscriminatorEnsemble(config, num_features, T, seed, device="cpu")


# ------------------------------------------------------------------------------------------ networks
@pytest.mark.parametrize("architecture", ["cnn", "mlp", "lstm"])
@pytest.mark.parametrize("batch_norm", [False, True])
def test_shapes_and_shared_input_equals_repeated_input(architecture: str, batch_norm: bool) -> None:
    net = EnsembleDiscriminator(3, F_, architecture, batch_norm=batch_norm, generators=_generators(3))
    x = torch.randn(7, T, F_)
    net.train()
    assert net(x).shape == (3, 7, T)
    assert net(x.expand(3, 7, T, F_)).shape == (3, 7, T)
    assert net.trajectory_logits(x).shape == (3, 7)
    net.eval()  # no dropout; BN uses its running statistics
    shared, repeated = net(x), net(x.expand(3, 7, T, F_).contiguous())
    torch.testing.assert_close(shared, repeated, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(net.trajectory_logits(x), shared.sum(-1))


def test_parameter_counts() -> None:
    planar = EnsembleDiscriminator(5, 4, "cnn", layers=2, channels=32, kernel_size=5)
    panda = EnsembleDiscriminator(5, 4, "cnn", layers=3, channels=64, kernel_size=7)
    assert sum(p.numel() for p in planar.parameters()) / 5 == 6145
    assert planar.parameters_per_member() == 6145
    assert panda.parameters_per_member() == 60225
    # documented sizes of the ablations (LSTM: 8C^2 + (F+11)C + 1)
    assert EnsembleDiscriminator(5, 4, "mlp").parameters_per_member() == 1281
    assert EnsembleDiscriminator(5, 4, "lstm").parameters_per_member() == 8 * 32**2 + 15 * 32 + 1


def test_members_differ_at_init_and_do_not_depend_on_the_ensemble_size() -> None:
    net = EnsembleDiscriminator(3, F_, generators=_generators(3))
    for p in net.parameters():
        assert not torch.equal(p[0], p[1]) and not torch.equal(p[1], p[2])
    alone = EnsembleDiscriminator(1, F_, generators=_generators(3)[:1])
    for p, q in zip(net.parameters(), alone.parameters(), strict=True):
        assert torch.equal(p[:1], q)
    # the default initialisation (global RNG) also gives different members
    default = EnsembleDiscriminator(2, F_)
    assert not torch.equal(default.head_weight[0], default.head_weight[1])


def test_cnn_member_equals_a_plain_torch_conv1d_stack() -> None:
    """Padding, kernel orientation, timestamp feature and head against nn.Conv1d."""
    net = EnsembleDiscriminator(3, F_, "cnn", layers=2, channels=8, kernel_size=5, dropout=0.0)
    x = torch.randn(6, T, F_)
    e = 1
    convs = [nn.Conv1d(F_ + 1, 8, 5, padding=2), nn.Conv1d(8, 8, 5, padding=2), nn.Conv1d(8, 1, 5, padding=2)]
    with torch.no_grad():
        for conv, w, b in zip(convs[:2], net.body.weights, net.body.biases, strict=True):
            conv.weight.copy_(w[e])
            conv.bias.copy_(b[e])
        convs[2].weight.copy_(net.head_weight[e].unsqueeze(0))
        convs[2].bias.copy_(net.head_bias[e])
    reference = nn.Sequential(convs[0], nn.LeakyReLU(0.01), convs[1], nn.LeakyReLU(0.01), convs[2])
    inputs = torch.cat([x, torch.linspace(0, 1, T).view(1, T, 1).expand(6, T, 1)], dim=-1).transpose(1, 2)
    ours, theirs = net(x)[e], reference(inputs)[:, 0]
    torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-5)
    # the gradients too (in-place activations, the shifted-sum head and the grouped convolutions)
    weights = torch.randn(6, T)
    (ours * weights).sum().backward()
    (theirs * weights).sum().backward()
    torch.testing.assert_close(net.body.weights[1].grad[e], convs[1].weight.grad, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(net.body.weights[0].grad[e], convs[0].weight.grad, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(net.head_weight.grad[e], convs[2].weight.grad[0], rtol=1e-4, atol=1e-5)
    assert torch.equal(net.head_weight.grad[0], torch.zeros_like(net.head_weight.grad[0]))


def test_lstm_member_equals_torch_lstm() -> None:
    net = EnsembleDiscriminator(2, F_, "lstm", channels=6, dropout=0.0)
    x = torch.randn(4, T, F_)
    e = 1
    lstm = nn.LSTM(6, 6, batch_first=True)
    with torch.no_grad():
        lstm.weight_ih_l0.copy_(net.weight_ih[e])
        lstm.weight_hh_l0.copy_(net.weight_hh[e])
        lstm.bias_ih_l0.copy_(net.bias_ih[e])
        lstm.bias_hh_l0.copy_(net.bias_hh[e])
        inputs = torch.cat([x, torch.linspace(0, 1, T).view(1, T, 1).expand(4, T, 1)], dim=-1)
        encoded = nn.functional.leaky_relu(
            inputs @ net.body.weights[0][e, :, :, 0].T + net.body.biases[0][e], 0.01
        )
        hidden, _ = lstm(encoded)
        expected = hidden @ net.head_weight[e, :, 0] + net.head_bias[e]
    torch.testing.assert_close(net(x)[e], expected, rtol=1e-5, atol=1e-5)


def test_invalid_architecture_options() -> None:
    with pytest.raises(UserError):
        EnsembleDiscriminator(2, F_, "transformer")
    with pytest.raises(UserError):
        EnsembleDiscriminator(2, F_, "cnn", kernel_size=4)
    with pytest.raises(UserError):
        _cpu(_config(loss="hinge"))


# -------------------------------------------------------------------------------------------- optimiser
def test_masked_adam_matches_torch_adam_and_freezes_inactive_members() -> None:
    torch.manual_seed(0)
    net = EnsembleDiscriminator(3, F_, dropout=0.0)
    reference = [p[1].detach().clone().requires_grad_(True) for p in net.parameters()]
    torch_adam = torch.optim.Adam(reference, lr=1e-2)
    adam = Adam(net.parameters(), lr=1e-2, num_members=3)
    x = torch.randn(3, 5, T, F_)
    target = torch.randn(3, 5, T)
    frozen_params, frozen_m, frozen_v = None, None, None
    for step in range(6):
        active = torch.tensor([True, step < 3, True])
        adam.zero_grad()
        loss = ((net(x) - target) ** 2).mean(dim=(1, 2))
        torch.where(active, loss, 0.0).sum().backward()
        adam.step(active)
        if step < 3:  # member 1 alone, with torch's Adam, on the same data
            torch_adam.zero_grad()
            solo = EnsembleDiscriminator(1, F_, dropout=0.0)
            with torch.no_grad():
                for p, q in zip(solo.parameters(), reference, strict=True):
                    p.copy_(q.unsqueeze(0))
            solo_loss = ((solo(x[1:2]) - target[1:2]) ** 2).mean()
            grads = torch.autograd.grad(solo_loss, list(solo.parameters()))
            for q, g in zip(reference, grads, strict=True):
                q.grad = g[0]
            torch_adam.step()
            for p, q in zip(net.parameters(), reference, strict=True):
                torch.testing.assert_close(p[1], q, rtol=1e-6, atol=1e-6)
        if step == 2:
            frozen_params = [p[1].detach().clone() for p in net.parameters()]
            frozen_m, frozen_v = adam.exp_avg.clone(), adam.exp_avg_sq.clone()
            owned = adam.member_of == 1
    assert adam.steps.tolist() == [6, 3, 6]
    for p, frozen in zip(net.parameters(), frozen_params, strict=True):
        assert torch.equal(p[1], frozen)  # bit-for-bit
    assert torch.equal(adam.exp_avg[owned], frozen_m[owned])
    assert torch.equal(adam.exp_avg_sq[owned], frozen_v[owned])
    assert not torch.equal(adam.exp_avg[~owned], frozen_m[~owned])


# ------------------------------------------------------------------------------------------- training
def test_interleaving_and_validation_split() -> None:
    order = interleave_order(36, 30)  # learner first, then expert
    assert sorted(order.tolist()) == list(range(66))
    assert order[0] == 0  # a learner sample leads
    validation = order[-7:]  # ceil(0.1 * 66) = 7
    assert int((validation < 36).sum()) == 4 and int((validation >= 36).sum()) == 3
    # evenly spread: never more than two samples of one class in a row
    runs = [len(list(run)) for _, run in itertools.groupby((order < 36).tolist())]
    assert max(runs) <= 2


def _held_out_experts(ensemble: DiscriminatorEnsemble, expert: torch.Tensor, learner: torch.Tensor) -> set:
    """The experts (by index, expert ``i`` filled with ``i``) in every member's validation slots."""
    _, (x, labels, _) = ensemble._layout(expert, learner)
    held = [set(x[e, labels > 0.5, 0, 0].long().tolist()) for e in range(ensemble.num_members)]
    assert all(h == held[0] for h in held)  # the same experts for every member
    return held[0]


def test_the_held_out_experts_are_a_fixed_random_draw_across_contexts() -> None:
    """The original shuffles its flattened expert array once: the validation slots hold experts of random
    train contexts (in context order they would be the last context's 27, 28, 29), the same ones in every
    fit of a run and after a resume, a different draw for another seed."""
    Ne, Nl = 30, 36  # 6 contexts x 5 demonstrations, context c owning experts 5c .. 5c + 4
    expert = torch.arange(Ne, dtype=torch.float64).view(Ne, 1, 1).expand(Ne, T, F_).contiguous()
    learner = -torch.ones(3, Nl, T, F_, dtype=torch.float64)
    draws = []
    for seed in range(8):
        ensemble = _cpu(_config(num_discriminators=3), seed=seed)
        held = _held_out_experts(ensemble, expert, learner)
        assert len(held) == 3
        assert _held_out_experts(ensemble, expert, learner) == held  # every fit
        assert _held_out_experts(_cpu(_config(num_discriminators=3), seed=seed), expert, learner) == held
        draws.append(frozenset(held))
    assert len(set(draws)) == len(draws)  # eight seeds, eight different draws
    assert sum(len({i // 5 for i in held}) > 1 for held in draws) >= 6  # mostly from several contexts
    assert frozenset({27, 28, 29}) not in draws


@pytest.mark.parametrize("loss", ["stepwise", "trajectory"])
def test_the_losses_are_the_papers_bce_per_step_and_per_trajectory(loss: str) -> None:
    """Eq. 3's stepwise BCE (every step of a trajectory carries its label) and the trajectory BCE of the
    summed logits, with weights normalised per minibatch, against the formulas written out in float64."""
    g = torch.Generator().manual_seed(4)
    logits = torch.randn(2, 3, 4, generator=g, dtype=torch.float64)
    labels = torch.tensor([[1.0, 0.0, 1.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    weights = torch.rand(2, 3, generator=g, dtype=torch.float64) + 0.5
    w = weights / weights.mean(dim=1, keepdim=True)

    def bce(z: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return -(y * torch.log(torch.sigmoid(z)) + (1 - y) * torch.log(1 - torch.sigmoid(z)))

    if loss == "stepwise":
        expected = (bce(logits, labels.unsqueeze(-1)) * w.unsqueeze(-1)).mean(dim=(1, 2))
    else:
        expected = (bce(logits.sum(-1), labels) * w).mean(dim=1)
    ensemble = _cpu(_config(num_discriminators=2, loss=loss))
    torch.testing.assert_close(ensemble._loss(logits, labels, weights), expected, rtol=1e-12, atol=0)


@pytest.mark.parametrize(
    ("architecture", "per_member"),
    [
        # 5 input channels (4 features and the time), 32 channels, kernel 5, 2 layers; the CNN's head has
        # the layers' kernel, the MLP's and the LSTM's one step
        ("cnn", (5 * 32 * 5 + 32) + (32 * 32 * 5 + 32) + (32 * 5 + 1)),  # 6,145
        ("mlp", (5 * 32 + 32) + (32 * 32 + 32) + (32 + 1)),  # 1,281
        ("lstm", (5 * 32 + 32) + (2 * 4 * 32 * 32 + 2 * 4 * 32) + (32 + 1)),  # encoder, LSTM cell, head
    ],
)
def test_the_configured_architecture_is_the_network_built(architecture: str, per_member: int) -> None:
    ensemble = DiscriminatorEnsemble(DiscriminatorConfig(architecture=architecture), 4, 30, 0, device="cpu")
    assert ensemble.network.architecture == architecture
    assert ensemble.network.parameters_per_member() == per_member
    assert sum(p.numel() for p in ensemble.network.parameters()) == 5 * per_member


def test_dropout_masks_apply_in_training_mode_only() -> None:
    """Two training-mode passes draw two masks (so two outputs) and advance the generator; eval mode and
    ``dropout=0`` draw none."""
    x = torch.randn(6, 30, 4, generator=torch.Generator().manual_seed(2))
    network = EnsembleDiscriminator(2, 4, dropout=0.2, generators=_generators(2))
    masks = DropoutMasks(1)
    network.train()
    first, second = network(x, masks), network(x, masks)
    assert not torch.equal(first, second) and masks.get_state() != DropoutMasks(1).get_state()
    network.eval()
    drawn = masks.get_state()
    assert torch.equal(network(x, masks), network(x, masks)) and masks.get_state() == drawn
    undropped = EnsembleDiscriminator(2, 4, dropout=0.0, generators=_generators(2)).train()
    assert torch.equal(undropped(x, masks), undropped(x, masks)) and masks.get_state() == drawn


def test_training_separates_an_easy_problem_with_both_losses() -> None:
    for loss in ("stepwise", "trajectory"):
        ensemble = _cpu(_config(num_discriminators=2, loss=loss, learning_rate=3e-3))
        expert, learner = _easy_data(2)
        for _ in range(3):
            metrics = ensemble.fit(expert, learner)
        assert set(metrics) >= {"loss", "accuracy", "validation_loss", "epochs"}
        assert metrics["accuracy"] == 1.0 and metrics["validation_accuracy"] == 1.0
        reward = ensemble.reward(torch.cat([expert, learner[0]]))
        assert (reward[:30] > 0).all() and (reward[30:] < 0).all()


def test_early_stopping_bookkeeping_with_a_constant_validation_loss() -> None:
    """lr = 1e-300 (a step of 0 in float32; 0 itself is no valid setting): the first warmup+1 epochs never
    count, the next improves on inf, then patience runs out."""
    ensemble = _cpu(_config(num_discriminators=2, learning_rate=1e-300, warmup=10, patience=10))
    before = [p.detach().clone() for p in ensemble.network.parameters()]
    metrics = ensemble.fit(*_easy_data(2))
    assert metrics["epochs"] == 21.0  # 22 executed epochs, the stopping one is not in the history
    assert ensemble.member_metrics["epochs"].tolist() == [21, 21]
    for p, q in zip(ensemble.network.parameters(), before, strict=True):
        assert torch.equal(p, q)
    # without a stop, all max_epochs are recorded
    ensemble = _cpu(_config(num_discriminators=2, max_epochs=15, warmup=10, patience=10))
    assert ensemble.fit(*_easy_data(2))["epochs"] == 15.0


def test_a_member_trains_in_the_ensemble_exactly_as_alone() -> None:
    """Member 1 of a 3-member ensemble vs a 1-member ensemble with member 1's weights, shuffles and data,
    over several warm-started fits with minibatches and early stopping (members stop at different epochs)."""
    config = _config(num_discriminators=3, dropout=0.0, batch_size=16, warmup=2, patience=3, max_epochs=40)
    ensemble = _cpu(config)
    alone = _cpu(dataclasses.replace(config, num_discriminators=1))
    with torch.no_grad():
        for p, q in zip(ensemble.network.parameters(), alone.network.parameters(), strict=True):
            q.copy_(p[1:2])  # in place: the parameters are views of the optimiser's flat buffer
    alone.shuffle_generators[0].set_state(ensemble.shuffle_generators[1].get_state())
    histories = []
    for seed in range(3):
        expert, learner = _easy_data(3, shift=0.3, seed=seed)
        ensemble.fit(expert, learner)
        alone_metrics = alone.fit(expert, learner[1:2])
        histories.append(ensemble.member_metrics["epochs"].tolist())
        assert ensemble.member_metrics["epochs"][1] == alone_metrics["epochs"]
        for p, q in zip(ensemble.network.parameters(), alone.network.parameters(), strict=True):
            torch.testing.assert_close(p[1:2], q, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(ensemble.optimizer.steps[1:2], alone.optimizer.steps)
    assert any(len(set(epochs)) > 1 for epochs in histories), "members should stop at different epochs"


@pytest.mark.parametrize("architecture", ["cnn", "mlp", "lstm"])
@pytest.mark.parametrize("batch_norm", [False, True])
def test_a_subset_of_members_computes_what_the_whole_ensemble_computes(
    architecture: str, batch_norm: bool
) -> None:
    """forward_members (the training pass once some members have stopped) against the whole network in
    training mode: the same logits, gradients, batch-norm statistics and dropout masks for the members,
    zero gradients and untouched statistics for the others."""
    E, B = 5, 9
    members = torch.tensor([1, 3, 4])

    def network() -> EnsembleDiscriminator:
        return EnsembleDiscriminator(E, F_, architecture, batch_norm=batch_norm, generators=_generators(E))

    whole, part = network().train(), network().train()
    x = torch.randn(E, B, T, F_, generator=torch.Generator().manual_seed(1))
    whole_masks, part_masks = DropoutMasks(7), DropoutMasks(7)
    expected = whole(x, whole_masks)[members]
    (expected**2).sum().backward()
    logits = forward_members(part, x[members], part_masks, members)
    (logits**2).sum().backward()
    torch.testing.assert_close(logits, expected, rtol=1e-5, atol=1e-6)
    others = torch.tensor([0, 2])
    for (name, p), q in zip(part.named_parameters(), whole.parameters(), strict=True):
        torch.testing.assert_close(p.grad[members], q.grad[members], rtol=1e-4, atol=1e-6, msg=name)
        assert torch.equal(p.grad[others], torch.zeros_like(p.grad[others])), name
    for (name, b), c, b0 in zip(part.named_buffers(), whole.buffers(), network().buffers(), strict=True):
        torch.testing.assert_close(b[members], c[members], msg=name)
        assert not torch.equal(b[members], b0[members]), name
        assert torch.equal(b[others], b0[others]), name
    # the masks were cut from the whole ensemble's, so both generators drew the same numbers
    assert whole_masks.get_state() == part_masks.get_state()
    assert whole_masks.get_state() != DropoutMasks(7).get_state()  # masks were drawn: dropout ran


def test_subset_masks_are_the_whole_ensembles_masks_of_those_members() -> None:
    E, C, B = 4, 3, 5
    members = torch.tensor([0, 2])
    like = torch.empty(B, E * C, 1, T).to(memory_format=torch.channels_last)
    whole = DropoutMasks(3).mask(like, 0.4)
    part_like = torch.empty(B, 2 * C, 1, T).to(memory_format=torch.channels_last)
    part = MemberSubsetMasks(DropoutMasks(3), E, members).mask(part_like, 0.4)
    assert part.shape == part_like.shape and part.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(part, whole.view(B, E, C, 1, T)[:, members].reshape(B, 2 * C, 1, T))


def test_stopped_members_are_not_computed(monkeypatch: pytest.MonkeyPatch) -> None:
    """Once a member stops, the training passes run the active members alone (and the fit's result is
    the ensemble's: test_a_member_trains_in_the_ensemble_exactly_as_alone)."""
    sizes: list[int] = []

    def recording(network, descriptors, masks, members):
        sizes.append(members.numel())
        assert descriptors.shape[0] == members.numel()
        return forward_members(network, descriptors, masks, members)

    monkeypatch.setattr(discriminator_members, "forward_members", recording)
    config = _config(num_discriminators=3, dropout=0.0, batch_size=16, warmup=2, patience=3, max_epochs=40)
    ensemble = _cpu(config)
    for seed in range(3):
        sizes.clear()
        ensemble.fit(*_easy_data(3, shift=0.3, seed=seed))
        epochs = ensemble.member_metrics["epochs"].tolist()  # a member's stopping epoch is not counted
        executed = min(max(epochs) + 1, config.max_epochs)
        with_a_stopped_member = executed - (min(epochs) + 1)
        assert set(sizes) <= {1, 2}
        assert len(sizes) == 4 * with_a_stopped_member  # 59 training samples: 4 minibatches an epoch
        if with_a_stopped_member:
            break
    assert sizes, "members should stop at different epochs"


def test_determinism_and_state_dict_round_trip() -> None:
    config = _config(num_discriminators=3)
    x = torch.randn(50, T, F_, dtype=torch.float64)
    first, second = _cpu(config, seed=4), _cpu(config, seed=4)
    data = [_easy_data(3, shift=0.5, seed=s) for s in range(3)]
    assert first.fit(*data[0]) == second.fit(*data[0])
    assert torch.equal(first.reward(x), second.reward(x))
    assert not torch.equal(first.reward(x), _cpu(config, seed=5).reward(x))

    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)
    buffer.seek(0)
    resumed = _cpu(config, seed=123)  # a different seed: everything must come from the checkpoint
    resumed.load_state_dict(torch.load(buffer, weights_only=True))
    assert torch.equal(resumed.reward(x), first.reward(x))
    for expert, learner in data[1:]:
        assert resumed.fit(expert, learner) == first.fit(expert, learner)
    assert torch.equal(resumed.reward(x), first.reward(x))
    assert torch.equal(resumed.optimizer.exp_avg_sq, first.optimizer.exp_avg_sq)
    with pytest.raises(UserError):
        _cpu(_config(num_discriminators=2)).load_state_dict(first.state_dict())


def test_batch_norm_statistics_are_trained_and_restored_per_member() -> None:
    ensemble = _cpu(_config(num_discriminators=2, batch_norm=True))
    ensemble.fit(*_easy_data(2))
    running_mean = ensemble.network.body.running_mean_0
    assert not torch.equal(running_mean[0], running_mean[1])
    assert not torch.equal(running_mean, torch.zeros_like(running_mean))


# ------------------------------------------------------------------------------------------------ reward
def test_reward_is_the_member_mean_of_summed_logits_in_eval_mode() -> None:
    # dropout 0.2 is on in training; float32 (``auto`` is bfloat16 on AMX CPUs): the reward must equal
    # the float32 network's stepwise logits (bfloat16 is checked against float32 below)
    ensemble = _cpu(_config(num_discriminators=3, chunk_size=7, reward_precision="float32"))
    ensemble.fit(*_easy_data(3))
    x = torch.randn(40, T, F_, dtype=torch.float64)
    reward = ensemble.reward(x)
    assert reward.dtype == torch.float64 and reward.shape == (40,)
    assert torch.equal(reward, ensemble.reward(x))  # no dropout
    assert torch.equal(reward, ensemble.reward(x.float()))  # float32 input is the same network input
    assert torch.equal(reward, ensemble.reward(x.numpy()))
    logits = ensemble.stepwise_logits(x)
    assert logits.shape == (3, 40, T) and logits.dtype == torch.float64
    # both are float32 network passes summed in another order (the reward's masked tap sum, the stepwise
    # logits' shifted adds), so they agree to float32 rounding, not float64's (which kernel sums in which
    # order depends on the CPU's instruction set)
    float32 = {"rtol": 2e-6, "atol": 1e-5}
    torch.testing.assert_close(reward, logits.sum(-1).mean(0), **float32)
    with torch.no_grad():
        direct = ensemble.network(x.float()).double().sum(-1).mean(0)
    torch.testing.assert_close(reward, direct, **float32)
    ensemble.config.chunk_size = 4096  # chunking is for speed only
    torch.testing.assert_close(ensemble.reward(x), reward, rtol=1e-5, atol=1e-5)
    assert ensemble.reward(x[:0]).shape == (0,)
    with pytest.raises(ValueError):
        ensemble.reward(torch.randn(4, T + 1, F_))


@pytest.mark.parametrize(
    "changes",
    [
        {"architecture": "mlp"},
        {"batch_norm": True},
        {"kernel_size": 3, "layers": 3, "channels": 8},
        {"kernel_size": 7, "num_discriminators": 1},
    ],
)
def test_member_by_member_float32_reward_is_the_batched_forward(changes) -> None:
    """The float32 reward pass runs each member's layers as its own convolutions and the head as one
    step-summed matrix-vector product; it must equal the grouped forward pass of the trained network
    (batch norm statistics and all) summed over steps and averaged over members."""
    ensemble = _cpu(_config(reward_precision="float32", chunk_size=16, **changes))
    ensemble.fit(*_easy_data(ensemble.num_members))
    x = torch.randn(50, T, F_)
    with torch.no_grad():
        direct = ensemble.network(x).double().sum(-1).mean(0)
    torch.testing.assert_close(ensemble.reward(x), direct, rtol=2e-6, atol=1e-5)


def test_dropout_masks_and_their_state_do_not_depend_on_the_device() -> None:
    """A GPU network's masks come from the same CPU generator, copied to its device ("meta" stands in for
    CUDA here: a tensor that is not on the CPU), so a checkpoint's generator state is the same on every
    device and one written with a GPU resumes on a CPU-only machine."""
    on_cpu, elsewhere = DropoutMasks(5), DropoutMasks(5)
    assert on_cpu.get_state() == elsewhere.get_state()
    last = torch.channels_last
    cpu_like = torch.empty(3, 8, 1, 6).to(memory_format=last)
    meta_like = torch.empty(3, 8, 1, 6, device="meta", dtype=torch.bfloat16).to(memory_format=last)
    cpu_mask, meta_mask = on_cpu.mask(cpu_like, 0.2), elsewhere.mask(meta_like, 0.2)
    assert meta_mask.device.type == "meta" and meta_mask.dtype == torch.bfloat16
    assert meta_mask.shape == cpu_like.shape and meta_mask.stride() == cpu_like.stride()
    assert cpu_mask.stride() == cpu_like.stride()
    assert on_cpu.get_state() == elsewhere.get_state()  # the same draws, whatever the device
    with pytest.raises(ValueError, match="dropout-mask generator state"):
        on_cpu.set_state({"torch": torch.zeros(16, dtype=torch.uint8)})  # what a GPU run used to save


def test_exact_cuda_float32_turns_off_tf32_and_the_cudnn_autotuner() -> None:
    """cuDNN's float32 convolutions default to TF32 and an autotuner; a CUDA ensemble turns both off
    (process-wide flags, which exist without a GPU too: restored afterwards)."""
    cudnn = torch.backends.cudnn
    saved = (cudnn.deterministic, cudnn.benchmark)
    new_api = hasattr(cudnn, "fp32_precision")
    precisions = (cudnn.conv.fp32_precision, cudnn.rnn.fp32_precision) if new_api else cudnn.allow_tf32
    try:
        runtime.exact_cuda_float32()
        assert cudnn.deterministic and not cudnn.benchmark
        if new_api:
            assert cudnn.conv.fp32_precision == "ieee" and cudnn.rnn.fp32_precision == "ieee"
        else:
            assert not cudnn.allow_tf32
    finally:
        cudnn.deterministic, cudnn.benchmark = saved
        if new_api:
            cudnn.conv.fp32_precision, cudnn.rnn.fp32_precision = precisions
        else:
            cudnn.allow_tf32 = precisions


def test_numpy_state_of_dropout_masks_survives_weights_only_loading() -> None:
    ensemble = _cpu(_config(num_discriminators=1))
    state = ensemble.dropout_masks.get_state()
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    restored = torch.load(buffer, weights_only=True)
    like = torch.empty(1000)
    first = ensemble.dropout_masks.mask(like, 0.2)
    ensemble.dropout_masks.set_state(restored)
    assert torch.equal(ensemble.dropout_masks.mask(like, 0.2), first)
    values = set(np.unique(first.numpy()).tolist())
    assert values == {0.0, 1.25}
    assert 0.15 < float((first == 0).float().mean()) < 0.25


def _ranks(x: torch.Tensor) -> torch.Tensor:
    return torch.argsort(torch.argsort(x)).double()


def test_bfloat16_reward_of_a_trained_ensemble_agrees_with_float32() -> None:
    """The bfloat16 reward pass (the default on AMX CPUs) must keep the float32 reward's values and, what
    the policy update is sensitive to, the rank order of the samples."""
    ensemble = _cpu(_config(chunk_size=256, reward_precision="float32"))
    for seed in range(3):
        ensemble.fit(*_easy_data(5, shift=0.3, seed=seed))
    expert, learner = _easy_data(5, shift=0.3, seed=10)
    g = torch.Generator().manual_seed(1)
    # expert-like, learner-like and in-between samples: a wide, continuous spread of rewards
    between = 0.3 * torch.rand(1000, 1, 1, generator=g, dtype=torch.float64)
    between = between + torch.randn(1000, T, F_, generator=g, dtype=torch.float64)
    x = torch.cat([expert, learner.reshape(-1, T, F_), between])
    full = ensemble.reward(x)
    ensemble.config.reward_precision = "bfloat16"
    half = ensemble.reward(x)
    assert half.dtype == torch.float64 and half.shape == full.shape
    assert torch.corrcoef(torch.stack([full, half]))[0, 1] > 0.999
    assert torch.corrcoef(torch.stack([_ranks(full), _ranks(half)]))[0, 1] > 0.999  # Spearman
    assert (half - full).abs().max() < 0.05 * full.std()
