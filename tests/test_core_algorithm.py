"""Fixed-input unit tests of every PLAS loss, bound and update."""

import copy
import math

import pytest
import torch
from conftest import cvae_trainer, policy_trainer

from plas.algo import make_cvae_trainer, make_policy_trainer
from plas.algo.fast.cvae import FastCVAETrainer
from plas.algo.fast.policy import FastPolicyTrainer
from plas.algo.networks import CVAE, LatentActor, Perturbation
from plas.algo.plas import CVAETrainer, PolicyTrainer, critic_target, cvae_loss, polyak_update
from plas.config import CVAEConfig, PerturbationConfig, PolicyConfig
from plas.data.batch import Batch

S, A = 5, 2


def batch(n=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return Batch(torch.randn(n, S, generator=g), torch.rand(n, A, generator=g) * 2 - 1,
                 torch.randn(n, 1, generator=g), torch.randn(n, S, generator=g),
                 (torch.rand(n, 1, generator=g) > 0.2).float())


def trainer(epsilon=0.0, mla=2.0, lmbda=0.75, seed=0, impl="fast"):
    torch.manual_seed(seed)
    cvae = CVAE(S, A, 2 * A, [16, 16], 1.0)
    return policy_trainer(cvae, S, A, hidden=[16, 16], perturbation_hidden=[16, 16], max_latent_action=mla,
                          epsilon=epsilon, actor_lr=1e-3, critic_lr=1e-3, discount=0.99, tau=0.005,
                          lmbda=lmbda, impl=impl)


IMPLS = pytest.mark.parametrize("impl", ["fast", "reference"])


def test_cvae_loss_value_by_hand():
    recon = torch.tensor([[0.5, -0.5]])
    action = torch.tensor([[0.0, 0.0]])
    mean = torch.tensor([[1.0, 0.0]])
    std = torch.tensor([[1.0, 2.0]])
    loss, mse, kl = cvae_loss(recon, action, mean, std, kl_weight=0.5)
    assert mse.item() == pytest.approx(0.25)
    # KL per dim: -0.5 * (1 + log(std^2) - mean^2 - std^2), averaged over the two dims
    kl_dims = [-0.5 * (1 + 0 - 1 - 1), -0.5 * (1 + math.log(4) - 0 - 4)]
    assert kl.item() == pytest.approx(sum(kl_dims) / 2)
    assert loss.item() == pytest.approx(0.25 + 0.5 * sum(kl_dims) / 2)


def test_cvae_kl_is_zero_at_prior_and_log_std_is_clamped():
    loss, mse, kl = cvae_loss(torch.zeros(3, 2), torch.zeros(3, 2), torch.zeros(3, 4), torch.ones(3, 4), 0.5)
    assert kl.item() == pytest.approx(0.0) and loss.item() == pytest.approx(0.0)
    cvae = CVAE(S, A, 4, [8, 8], 1.0)
    with torch.no_grad():
        cvae.log_std.bias.fill_(100.0)
    _, std = cvae.encode(torch.randn(4, S), torch.randn(4, A))
    assert torch.allclose(std, torch.full_like(std, math.exp(15.0)))


def test_decoder_output_is_inside_action_box():
    cvae = CVAE(S, A, 4, [8, 8], max_action=0.7)
    with torch.no_grad():
        for p in cvae.decoder.parameters():
            p.mul_(100.0)  # push the pre-tanh values far out
    a = cvae.decode(torch.randn(256, S) * 10, torch.randn(256, 4) * 10)
    assert a.abs().max().item() <= 0.7 + 1e-6
    assert a.abs().max().item() > 0.69  # saturated: the bound, not a small output, keeps it inside


def test_latent_action_bounded_by_max_latent_action():
    actor = LatentActor(S, 4, [8, 8], max_latent_action=0.5)
    with torch.no_grad():
        for p in actor.parameters():
            p.mul_(100.0)
    z = actor(torch.randn(512, S) * 10)
    assert z.abs().max().item() <= 0.5 + 1e-6
    assert z.abs().max().item() > 0.49


def test_perturbation_within_epsilon_and_clipped_to_box():
    pert = Perturbation(S, A, [8, 8], epsilon=0.05, max_action=1.0)
    with torch.no_grad():
        for p in pert.parameters():
            p.mul_(100.0)
    state = torch.randn(512, S) * 10
    decoded = torch.rand(512, A) * 2 - 1
    decoded[:10] = 0.99  # near the edge: the perturbed action must be clipped
    final = pert(state, decoded)
    assert (final - decoded).abs().max().item() <= 0.05 + 1e-6
    assert final.abs().max().item() <= 1.0
    assert (final[:10] == 1.0).any()


def test_lmbda_mixed_target():
    r = torch.tensor([[1.0], [2.0]])
    nd = torch.tensor([[1.0], [0.0]])
    q1 = torch.tensor([[10.0], [3.0]])
    q2 = torch.tensor([[20.0], [5.0]])
    y = critic_target(r, nd, q1, q2, discount=0.9, lmbda=0.75)
    assert y[0].item() == pytest.approx(1.0 + 0.9 * (0.75 * 10 + 0.25 * 20))
    assert y[1].item() == pytest.approx(2.0)  # terminal: no bootstrap
    assert critic_target(r, nd, q1, q2, 0.9, 1.0)[0].item() == pytest.approx(1.0 + 0.9 * 10)


def test_polyak_update():
    src, tgt = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = [p.clone() for p in tgt.parameters()]
    polyak_update(tgt, src, tau=0.1)
    for b, s, t in zip(before, src.parameters(), tgt.parameters(), strict=True):
        assert torch.allclose(t, 0.9 * b + 0.1 * s)


@IMPLS
def test_targets_are_exact_copies_at_start_and_share_frozen_decoder(impl):
    t = trainer(epsilon=0.1, impl=impl)
    for a, b in zip(t.policy.parameters(), t.policy_target.parameters(), strict=True):
        assert torch.equal(a, b) and a is not b
    for a, b in zip(t.critic.parameters(), t.critic_target.parameters(), strict=True):
        assert torch.equal(a, b)
    assert t.policy_target.cvae is t.policy.cvae is t.cvae
    assert not any(p.requires_grad for p in t.cvae.parameters())
    assert not any(p.requires_grad for p in t.policy_target.parameters())
    # the decoder is not part of the policy's parameters (nor of its checkpoint)
    assert set(t.policy.state_dict()) == {k for k, _ in t.policy.named_parameters()}
    assert not any(k.startswith(("cvae", "decode")) for k in t.policy.state_dict())


@IMPLS
@pytest.mark.parametrize("epsilon", [0.0, 0.1])
def test_actor_gradient_flows_through_frozen_decoder(epsilon, impl):
    t = trainer(epsilon=epsilon, impl=impl)
    decoder_before = copy.deepcopy(t.cvae.state_dict())
    b = batch()
    loss = t.actor_loss(b)
    t.actor_optim.zero_grad()
    loss.backward(inputs=t.actor_params)
    grads = [p.grad for p in t.policy.actor.parameters()]
    assert all(g is not None and g.abs().sum() > 0 for g in grads)
    assert all(p.grad is None for p in t.cvae.parameters())
    for _ in range(5):
        t.update(batch(seed=_))
    for k, v in t.cvae.state_dict().items():
        assert torch.equal(v, decoder_before[k]), k


@IMPLS
def test_actor_loss_is_minus_q1_of_policy_action(impl):
    t = trainer(impl=impl)
    b = batch()
    with torch.no_grad():
        expected = -t.critic.q1(b.state, t.policy(b.state)).mean()
    assert t.actor_loss(b).item() == pytest.approx(expected.item())


@IMPLS
def test_critic_loss_matches_formula(impl):
    t = trainer(lmbda=0.75, impl=impl)
    b = batch()
    with torch.no_grad():
        na = t.policy_target(b.next_state)
        tq1, tq2 = t.critic_target(b.next_state, na)
        y = b.reward + b.not_done * 0.99 * (0.75 * torch.min(tq1, tq2) + 0.25 * torch.max(tq1, tq2))
        q1, q2 = t.critic(b.state, b.action)
        expected = ((q1 - y) ** 2).mean() + ((q2 - y) ** 2).mean()
    loss, _ = t.critic_loss(b)
    assert loss.item() == pytest.approx(expected.item(), rel=1e-6)


@IMPLS
def test_update_changes_actor_critic_and_moves_targets_by_tau(impl):
    t = trainer(epsilon=0.05, impl=impl)
    actor0 = [p.clone() for p in t.policy.parameters()]
    target0 = [p.clone() for p in t.policy_target.parameters()]
    out = t.update(batch())
    assert set(out) == {"train/critic_loss", "train/actor_loss", "train/q1_mean"}
    assert all(torch.is_tensor(v) and v.ndim == 0 for v in out.values())
    for p0, p, tp0, tp in zip(actor0, t.policy.parameters(), target0, t.policy_target.parameters(),
                              strict=True):
        assert not torch.equal(p0, p)
        assert torch.allclose(tp, 0.995 * tp0 + 0.005 * p, atol=1e-7)


def test_cvae_trainer_reduces_loss_on_fixed_data():
    torch.manual_seed(0)
    cvae = CVAE(S, A, 2 * A, [32, 32], 1.0)
    tr = cvae_trainer(cvae, lr=1e-3, kl_weight=0.5)
    b = batch(n=64)
    first = tr.update(b)["train/cvae_loss"].item()
    for _ in range(200):
        last = tr.update(b)["train/cvae_loss"].item()
    assert last < 0.6 * first


@IMPLS
def test_state_dict_round_trip(impl):
    t1, t2 = trainer(epsilon=0.1, seed=0, impl=impl), trainer(epsilon=0.1, seed=1, impl=impl)
    t2.cvae.load_state_dict(t1.cvae.state_dict())
    t1.update(batch())
    t2.load_state_dict(t1.state_dict())
    b = batch(seed=3)
    assert t1.actor_loss(b).item() == pytest.approx(t2.actor_loss(b).item())
    assert t1.update(b)["train/critic_loss"].item() == pytest.approx(t2.update(b)["train/critic_loss"].item())


def test_impl_setting_selects_the_implementation():
    """`impl: reference` builds the readable trainers of plas.algo.plas, `impl: fast` their fast siblings."""
    cvae = CVAE(S, A, 2 * A, [8], 1.0)
    assert type(make_cvae_trainer(cvae, CVAEConfig(impl="reference"))) is CVAETrainer
    assert type(make_cvae_trainer(cvae, CVAEConfig(impl="fast"))) is FastCVAETrainer
    for impl, cls in (("reference", PolicyTrainer), ("fast", FastPolicyTrainer)):
        t = make_policy_trainer(cvae, S, A, PolicyConfig(hidden=[8], impl=impl),
                                PerturbationConfig(hidden=[8]))
        assert type(t) is cls
