"""Every fast path gives the plain path's losses and updates on fixed inputs (no timing here)."""

import copy

import pytest
import torch
from conftest import cvae_trainer, policy_trainer

from plas.algo.fast.policy import StackedCritic
from plas.algo.networks import CVAE, Critic, mlp
from plas.data.batch import Batch

S, A = 5, 2


def batch(n=16, seed=0, scale=1.0):
    g = torch.Generator().manual_seed(seed)
    return Batch(torch.randn(n, S, generator=g) * scale, torch.rand(n, A, generator=g) * 2 - 1,
                 torch.randn(n, 1, generator=g), torch.randn(n, S, generator=g) * scale,
                 (torch.rand(n, 1, generator=g) > 0.2).float())


def policy_pair(epsilon, lmbda=0.75, max_action=1.0, precision="fp32", hidden=(16, 16),
                impls=("fast", "fast")):
    """Two trainers built from the same draws: by default both fast; impls=("fast", "reference") for a pair to
    compare."""
    torch.manual_seed(0)
    cvae = CVAE(S, A, 2 * A, list(hidden), max_action)
    if max_action < 1.0:  # saturate the decoder so that decoded + perturbation leaves the box and is clipped
        with torch.no_grad():
            cvae.decoder[-1].weight.mul_(20.0)
    out = []
    for impl in impls:
        torch.manual_seed(1)
        out.append(policy_trainer(cvae, S, A, hidden=list(hidden), perturbation_hidden=list(hidden),
                                  max_latent_action=2.0, epsilon=epsilon, actor_lr=1e-3, critic_lr=1e-3,
                                  discount=0.99, tau=0.005, lmbda=lmbda, precision=precision, impl=impl))
    return out


def assert_same_modules(m1, m2, atol=1e-6):
    for (n, a), b in zip(m1.named_parameters(), m2.parameters(), strict=True):
        assert torch.allclose(a, b, atol=atol, rtol=1e-5), n


def optim_moments(opt):
    return [opt.state[p]["exp_avg"] for g in opt.param_groups for p in g["params"]]


def assert_same_trainer_state(fast, ref, atol=1e-6):
    """Networks, targets and both optimisers' moments, compared in the checkpoint's layout (the critics as the
    reference's two networks; the fast trainer's stacked ones translated)."""
    s1, s2 = fast.state_dict(), ref.state_dict()
    for net in ("policy", "policy_target", "critic", "critic_target"):
        assert list(s1[net]) == list(s2[net]), net
        for name in s1[net]:
            assert torch.allclose(s1[net][name], s2[net][name], atol=atol, rtol=1e-5), (net, name)
    for opt in ("actor_optim", "critic_optim"):
        st1, st2 = s1[opt]["state"], s2[opt]["state"]
        assert list(st1) == list(st2) and st1, opt
        for i in st1:
            assert torch.allclose(st1[i]["exp_avg"], st2[i]["exp_avg"], atol=1e-7), (opt, i)


def test_critic_is_two_separately_initialised_heads_and_the_stacked_one_computes_the_same():
    torch.manual_seed(3)
    critic = Critic(S, A, [8, 8])
    stacked = StackedCritic(critic)
    torch.manual_seed(3)
    q1, q2 = mlp(S + A, [8, 8], 1), mlp(S + A, [8, 8], 1)
    s, a = torch.randn(7, S), torch.randn(7, A)
    sa = torch.cat([s, a], 1)
    for c in (critic, stacked):
        c1, c2 = c(s, a)
        assert torch.allclose(c1, q1(sa), atol=1e-6) and torch.allclose(c2, q2(sa), atol=1e-6)
        assert torch.allclose(c.q1(s, a), q1(sa), atol=1e-6)
        assert not torch.allclose(c1, c2)
    assert all(torch.equal(t, critic.state_dict()[k]) for k, t in stacked.heads_state_dict().items())
    assert set(stacked.heads_state_dict()) == set(critic.state_dict())


def test_fast_and_reference_trainers_start_from_the_same_weights():
    """From one seed, the fast trainer (critics stacked) holds exactly the reference's initial weights."""
    fast, ref = policy_pair(0.1, impls=("fast", "reference"))
    s1, s2 = fast.state_dict(), ref.state_dict()
    for net in ("policy", "policy_target", "critic", "critic_target"):
        assert list(s1[net]) == list(s2[net]) and all(torch.equal(t, s2[net][k]) for k, t in s1[net].items())


@pytest.mark.parametrize("clamped", [False, True])
def test_cvae_fast_step_equals_autograd(clamped):
    torch.manual_seed(0)
    c1 = CVAE(S, A, 4, [16, 16], 1.0)
    if clamped:  # push log_std above its clamp in part of the latent dims: no gradient must pass there
        with torch.no_grad():
            c1.log_std.bias[:2] = 30.0
    c2 = copy.deepcopy(c1)
    initial = [p.clone() for p in c1.parameters()]
    fast, ref = cvae_trainer(c1, 1e-3, 0.5), cvae_trainer(c2, 1e-3, 0.5, impl="reference")
    for i in range(4):
        torch.manual_seed(10 + i)  # the same reparameterisation noise for both
        o1 = fast.update(batch(seed=i))
        torch.manual_seed(10 + i)
        o2 = ref.update(batch(seed=i))
        assert set(o1) == set(o2) == {"train/cvae_loss", "train/recon_loss", "train/kl"}
        for k in o1:
            assert o1[k].shape == () and not o1[k].requires_grad
            assert o1[k].item() == pytest.approx(o2[k].item(), rel=1e-5, abs=1e-6), k
    assert_same_modules(c1, c2)
    for m1, m2 in zip(optim_moments(fast.optim), optim_moments(ref.optim), strict=True):
        assert torch.allclose(m1, m2, atol=1e-7)
    assert all(not torch.equal(p, q) for p, q in zip(c1.parameters(), initial, strict=True)) == (not clamped)
    if clamped:  # the clamped dims of log_std got no gradient, the others moved
        assert torch.equal(c1.log_std.bias[:2], initial[-len(list(c1.decoder.parameters())) - 1][:2])
        assert not torch.equal(c1.log_std.bias[2:], initial[-len(list(c1.decoder.parameters())) - 1][2:])


@pytest.mark.parametrize("epsilon,lmbda,max_action", [(0.0, 0.75, 1.0), (0.0, 1.0, 1.0), (0.1, 0.75, 1.0),
                                                      (0.3, 0.75, 0.4)])
def test_policy_fast_step_equals_autograd(epsilon, lmbda, max_action):
    fast, ref = policy_pair(epsilon, lmbda, max_action, impls=("fast", "reference"))
    before = [p.clone() for p in fast.policy.parameters()]
    for i in range(4):
        b = batch(seed=i, scale=3.0)  # large states saturate some tanh / clamp
        o1, o2 = fast.update(b), ref.update(b)
        for k in o2:
            assert o1[k].shape == () and o1[k].item() == pytest.approx(o2[k].item(), rel=1e-5, abs=1e-6), k
    assert_same_trainer_state(fast, ref)
    assert all(not torch.equal(p0, p) for p0, p in zip(before, fast.policy.parameters(), strict=True))
    assert all(p.grad is None for p in fast.cvae.parameters())


def test_perturbation_clamp_is_exercised():
    """The (0.3, max_action 0.4) case above only tests the clip's gradient if the clip is active."""
    fast, _ = policy_pair(0.3, max_action=0.4)
    with torch.no_grad():
        a = fast.policy(batch(seed=0, scale=3.0).state)
    assert (a.abs() == 0.4).any()


def test_fast_and_autograd_paths_can_alternate():
    fast, ref = policy_pair(0.1, impls=("fast", "reference"))
    b = batch(seed=5)
    fast.reference_update(b)  # sets .grad to autograd's tensors; the fast path must re-attach its buffers
    ref.update(b)
    fast.update(batch(seed=6))
    ref.update(batch(seed=6))
    assert_same_modules(fast.policy, ref.policy)


def test_load_state_dict_refreshes_bf16_copies():
    t1, t2 = policy_pair(0.1, precision="bf16")
    for i in range(3):
        t1.update(batch(seed=i))
    t2.load_state_dict(t1.state_dict())
    b = batch(seed=9)
    assert t1.update(b)["train/critic_loss"].item() == pytest.approx(t2.update(b)["train/critic_loss"].item())


@pytest.mark.parametrize("phase", ["cvae", "policy"])
def test_bf16_step_is_close_to_fp32(phase):
    if phase == "cvae":
        torch.manual_seed(0)
        c1 = CVAE(S, A, 4, [64, 64], 1.0)
        t32, t16 = cvae_trainer(c1, 1e-3, 0.5), cvae_trainer(copy.deepcopy(c1), 1e-3, 0.5, precision="bf16")
        torch.manual_seed(1)
        o32 = t32.update(batch(n=64))
        torch.manual_seed(1)
        o16 = t16.update(batch(n=64))
    else:
        t32, _ = policy_pair(0.1, hidden=(64, 64))
        t16, _ = policy_pair(0.1, precision="bf16", hidden=(64, 64))
        o32, o16 = t32.update(batch(n=64)), t16.update(batch(n=64))
    for k in o32:  # bf16 has 8 mantissa bits: ~0.4 % per product, a few % through the network
        assert o16[k].item() == pytest.approx(o32[k].item(), rel=0.05, abs=0.02), k
        assert o16[k].dtype == torch.float32


def test_unknown_precision_is_refused():
    with pytest.raises(ValueError, match="precision"):
        cvae_trainer(CVAE(S, A, 4, [8], 1.0), 1e-3, 0.5, precision="fp8")


# ---- bf16 on a fixed small task: final results within seed-to-seed noise of fp32 ---------------------------
def _bandit(seed: int, n: int = 2048):
    """States s; the behaviour policy plays a = tanh(s W) + noise; reward -|a - a*(s)|^2 peaks at the
    behaviour's mean action, so a good PLAS policy decodes close to it."""
    g = torch.Generator().manual_seed(1234)  # the task is fixed; only training seeds vary
    w = torch.randn(S, A, generator=g)
    s = torch.randn(n, S, generator=g)
    best = torch.tanh(s @ w) * 0.8
    a = (best + 0.1 * torch.randn(n, A, generator=g)).clamp(-1, 1)
    r = -((a - best) ** 2).sum(1, keepdim=True)
    return s, a, r, best, w


def _final_results(precision: str, seed: int, steps: int = 300):
    s, a, r, _, w = _bandit(seed)
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    cvae = CVAE(S, A, 2 * A, [64, 64], 1.0)
    ct = cvae_trainer(cvae, 3e-3, 0.5, precision=precision)
    for _ in range(steps):
        idx = torch.randint(0, len(s), (64,), generator=g)
        ct.update(Batch(s[idx], a[idx], r[idx], s[idx], torch.zeros(64, 1)))
    torch.manual_seed(seed)
    decoded = cvae.decode(s[:512], torch.zeros(512, 2 * A))
    recon = (decoded - torch.tanh(s[:512] @ w) * 0.8).pow(2).mean().item()
    pt = policy_trainer(cvae, S, A, hidden=[64, 64], perturbation_hidden=[64, 64], max_latent_action=2.0,
                       epsilon=0.0, actor_lr=3e-3, critic_lr=3e-3, discount=0.0, tau=0.05, lmbda=1.0,
                       precision=precision)
    for _ in range(steps):
        idx = torch.randint(0, len(s), (64,), generator=g)
        pt.update(Batch(s[idx], a[idx], r[idx], s[idx], torch.zeros(64, 1)))
    test = torch.randn(512, S, generator=torch.Generator().manual_seed(99))
    with torch.no_grad():
        ret = -((pt.policy(test) - torch.tanh(test @ w) * 0.8) ** 2).sum(1).mean().item()
    return recon, ret


@pytest.mark.slow  # two whole tiny runs; test_bf16_step_is_close_to_fp32 stays in the default run
def test_bf16_final_results_within_noise_of_fp32():
    seeds = (0, 1, 2)
    fp32 = torch.tensor([_final_results("fp32", s) for s in seeds])
    bf16 = torch.tensor([_final_results("bf16", s) for s in seeds])
    noise = fp32.std(0)
    assert (fp32[:, 1] > -0.2).all()  # the task is learnt (a random policy scores about -1)
    # the two precisions' means differ by less than 3 standard errors of the seed-to-seed spread, or 0.01
    bound = torch.clamp(3 * noise / len(seeds) ** 0.5, min=0.01)
    assert ((bf16.mean(0) - fp32.mean(0)).abs() <= bound).all(), \
        (fp32, bf16)


def _adam_pair(fused=True):
    torch.manual_seed(0)
    params = [torch.nn.Parameter(torch.randn(7, 5)), torch.nn.Parameter(torch.randn(5))]
    twins = [torch.nn.Parameter(p.detach().clone()) for p in params]
    kw = {"fused": True} if fused else {"foreach": False}
    return params, torch.optim.Adam(params, lr=3e-3, **kw), twins, torch.optim.Adam(twins, lr=3e-3, **kw)


@pytest.mark.parametrize("fused", [True, False])
def test_adam_step_is_optim_step_to_the_bit(fused):
    from plas.algo.fast.kernels import AdamStep

    params, opt, twins, ref = _adam_pair(fused)
    step = AdamStep(opt)
    g = torch.Generator().manual_seed(1)
    grads = [torch.zeros_like(p) for p in params]  # persistent buffers, as the fast paths use
    for i in range(6):
        new = [torch.randn(p.shape, generator=g) for p in params]
        for buf, p, t, n in zip(grads, params, twins, new, strict=True):
            buf.copy_(n)
            p.grad = buf
            t.grad = n.clone()
        if i == 3:  # replaced optimiser state (a resumed run): the cached lists must follow it
            state = ref.state_dict()
            opt.load_state_dict(copy.deepcopy(state))  # separate copies: Adam may keep the step tensors
            ref.load_state_dict(copy.deepcopy(state))
        if i == 4:
            opt.param_groups[0]["lr"] = ref.param_groups[0]["lr"] = 1e-3  # a changed learning rate is read
        step()
        ref.step()
        for p, t in zip(params, twins, strict=True):
            assert torch.equal(p, t)
            assert torch.equal(opt.state[p]["exp_avg_sq"], ref.state[t]["exp_avg_sq"])
            assert opt.state[p]["step"].item() == ref.state[t]["step"].item() == i + 1


def test_flush_denormals_reaches_every_thread_of_an_existing_pool():
    """torch.set_flush_denormal sets the calling thread only; plas.utils.flush_denormals must also reach the
    OpenMP threads that already exist (the runner calls it after torch has run parallel kernels)."""
    from plas.utils import _denormals_flushed_everywhere, flush_denormals

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert flush_denormals(False)
        tiny = torch.ones(1 << 20, dtype=torch.int32).view(torch.float32)  # the smallest subnormal float32
        assert (tiny * 2.0).view(torch.int32).all()  # a parallel op: the pool exists, and nothing is flushed
        torch.set_flush_denormal(True)  # the calling thread only
        assert not _denormals_flushed_everywhere()
        assert flush_denormals(True)
        assert _denormals_flushed_everywhere()
        assert not (tiny * 2.0).view(torch.int32).any()
    finally:
        flush_denormals(True)  # what every run does
        torch.set_num_threads(threads)


def test_a_checkpoint_resumes_under_either_implementation():
    """Both trainers' state_dicts have the reference's layout (the fast one translates its stacked critics):
    a fast checkpoint resumes bit for bit in a fast trainer, and either resumes in the other
    implementation."""
    fast, ref = policy_pair(0.1, impls=("fast", "reference"))
    for i in range(3):
        fast.update(batch(seed=i))
        ref.update(batch(seed=i))
    fast_again, ref_from_fast = policy_pair(0.1, impls=("fast", "reference"))
    fast_from_ref, _ = policy_pair(0.1, impls=("fast", "reference"))
    fast_again.load_state_dict(copy.deepcopy(fast.state_dict()))
    ref_from_fast.load_state_dict(copy.deepcopy(fast.state_dict()))
    fast_from_ref.load_state_dict(copy.deepcopy(ref.state_dict()))
    for i in range(3, 5):
        b = batch(seed=i)
        o = fast.update(b)
        assert all(torch.equal(o[k], v) for k, v in fast_again.update(b).items())
        ref.update(b)
        ref_from_fast.update(b)
        fast_from_ref.update(b)
    for a, b in ((fast_again, fast), (ref_from_fast, fast), (fast_from_ref, ref)):
        assert_same_trainer_state(a, b)
    s1, s2 = fast.state_dict(), fast_again.state_dict()
    for net in ("policy", "critic", "critic_target"):
        assert all(torch.equal(t, s2[net][k]) for k, t in s1[net].items())
    for t in (fast_again, fast_from_ref):  # every parameter's own step counter (none shared by two)
        assert all(st["step"].item() == 5 for st in t.state_dict()["critic_optim"]["state"].values())
