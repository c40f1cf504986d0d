"""Behaviour test of the paper's claim: the latent policy stays in the data's support.

One-step task: behaviour actions uniform on [-0.9, -0.5] U [0.1, 0.5] per dimension, reward = sum of the
action (increasing), every step terminal. The best in-support action is 0.5 per dimension; an unconstrained
actor trained on the same critic objective goes to the box edge, 1.

The CVAE uses kl_weight 0.1 here, not the paper's 0.5: with 0.5 a CVAE blurs a mode only 0.4 wide towards its
centre (encoding the position inside the mode costs more KL than it saves MSE), so the decoder cannot reach
0.5 at all. What is tested is the latent constraint, given a decoder that can represent the support.
"""

import torch
from conftest import cvae_trainer, policy_trainer

from plas.algo.networks import CVAE, mlp
from plas.algo.plas import make_adam
from plas.data.batch import TensorBuffer

S, A, N = 1, 1, 4000


def bimodal_buffer(seed=0):
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(N, A, generator=g) * 0.4
    left = torch.rand(N, A, generator=g) < 0.5
    actions = torch.where(left, -0.9 + u, 0.1 + u)
    states = torch.randn(N, S, generator=g) * 0.1
    rewards = actions.sum(dim=1)
    return TensorBuffer.from_arrays(states, actions, rewards, states, torch.ones(N), device="cpu", seed=seed)


def in_support(a, margin):
    return ((a >= -0.9 - margin) & (a <= -0.5 + margin)) | ((a >= 0.1 - margin) & (a <= 0.5 + margin))


def test_latent_policy_stays_in_support_near_its_best_edge():
    torch.manual_seed(0)
    buf = bimodal_buffer()
    cvae = CVAE(S, A, 2 * A, [64, 64], max_action=1.0)
    cvae_phase = cvae_trainer(cvae, lr=3e-3, kl_weight=0.1)
    for _ in range(2000):
        cvae_phase.update(buf.sample(256))
    t = policy_trainer(cvae, S, A, hidden=[64, 64], perturbation_hidden=[64, 64], max_latent_action=2.0,
                      epsilon=0.0, actor_lr=3e-3, critic_lr=3e-3, discount=0.99, tau=0.05, lmbda=0.75)
    for _ in range(500):
        t.update(buf.sample(256))
    with torch.no_grad():
        actions = t.policy(torch.randn(500, S) * 0.1)
    assert in_support(actions, margin=0.05).all(), actions[~in_support(actions, 0.05).all(1)][:5]
    assert (actions > 0.4).all(), "the policy should pick the upper mode's best edge (about 0.5)"
    assert actions.mean().item() > 0.42

    # Contrast: an unconstrained deterministic actor on the same critic leaves the support for the box edge.
    torch.manual_seed(0)
    actor = mlp(S, [64, 64], A)
    optim = make_adam(actor.parameters(), 1e-3)
    for _ in range(300):
        b = buf.sample(256)
        loss = -t.critic.q1(b.state, torch.tanh(actor(b.state))).mean()
        optim.zero_grad()
        loss.backward(inputs=list(actor.parameters()))
        optim.step()
    with torch.no_grad():
        free = torch.tanh(actor(torch.randn(500, S) * 0.1))
    assert free.mean().item() > 0.8
    assert not in_support(free, margin=0.1).all()
