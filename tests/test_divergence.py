"""Training that breaks: NaN or inf put for real into a weight, a target or an optimiser state (not only the
logged losses) stops the run at the next check with the step and the tensor named; a diverged run exits 3."""

from __future__ import annotations

import json
import subprocess

import pytest
import torch
from conftest import PLAS, cvae_trainer, policy_trainer, write_d4rl_file

from plas.algo.fast.batched import BatchedPolicyTrainer
from plas.algo.networks import CVAE
from plas.data.batch import Batch
from plas.train.loop import Diverged, first_nonfinite, train_loop

OBS, ACT = 5, 2


def batch(n: int = 16, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(torch.randn(n, OBS, generator=g), torch.rand(n, ACT, generator=g) * 2 - 1,
                 torch.randn(n, 1, generator=g), torch.randn(n, OBS, generator=g), torch.ones(n, 1))


def cvae_only(impl: str = "fast"):
    torch.manual_seed(0)
    return cvae_trainer(CVAE(OBS, ACT, 2 * ACT, [16, 16], 1.0), 1e-3, 0.5, impl=impl)


def trainers(impl: str = "fast", epsilon: float = 0.05):
    """A CVAE trainer and a policy trainer on its CVAE (which the policy trainer freezes)."""
    ct = cvae_only(impl)
    cvae = ct.cvae
    pt = policy_trainer(cvae, OBS, ACT, hidden=[16, 16], perturbation_hidden=[16, 16], max_latent_action=2.0,
                        epsilon=epsilon, actor_lr=1e-3, critic_lr=1e-3, discount=0.99, tau=0.005, lmbda=1.0,
                        impl=impl)
    return ct, pt


def test_first_nonfinite_names_the_tensor_and_ignores_large_finite_values():
    big = torch.full((4,), 3e38)  # their sum overflows float32, each value is finite
    nan = torch.ones(3)
    nan[1] = float("nan")
    inf = torch.ones(2, dtype=torch.bfloat16)
    inf[0] = float("-inf")
    assert first_nonfinite({"a": torch.ones(5), "big": big}) is None
    assert first_nonfinite({"a": torch.ones(5), "big": big, "nan": nan, "inf": inf}) == "nan"
    assert first_nonfinite({"inf": inf}) == "inf"
    assert first_nonfinite({}) is None


def run_until(trainer, phase: str, inject, at: int, steps: int = 30, log_every: int = 10):
    """The training loop on `trainer`, with `inject(trainer)` called right after update number `at`."""
    count = {"n": 0}
    logged = []

    def update():
        out = trainer.update(batch(seed=count["n"]))
        count["n"] += 1
        if count["n"] == at:
            inject(trainer)
        return out

    train_loop(phase, update, steps=steps, start_step=0, log_every=log_every, checkpoint_every=1000,
               on_log=lambda step, metrics: logged.append(step) or "", tensors=trainer.named_tensors)
    return logged


def _poison(tensor: torch.Tensor, value: float = float("nan")) -> None:
    with torch.no_grad():
        tensor.view(-1)[0] = value


# the fast trainer holds the twin critics as one stacked ensemble (critic.weights.N), the reference as two
# networks (critic.q1_net, critic.q2_net)
CRITIC_CASES = {"fast": [
    (lambda c, p: p.critic.weights[1], "critic.weights.1"),
    (lambda c, p: p.critic_target.biases[0], "critic_target.biases.0"),
    (lambda c, p: p.critic_optim.state[p.critic.weights[0]]["exp_avg_sq"],
     "critic optimiser exp_avg_sq of critic.weights.0"),
], "reference": [
    (lambda c, p: p.critic.q1_net[2].weight, "critic.q1_net.2.weight"),
    (lambda c, p: p.critic_target.q2_net[0].bias, "critic_target.q2_net.0.bias"),
    (lambda c, p: p.critic_optim.state[p.critic.q1_net[0].weight]["exp_avg_sq"],
     "critic optimiser exp_avg_sq of critic.q1_net.0.weight"),
]}


@pytest.mark.parametrize("impl,where,name", [(impl, where, name) for impl in ("fast", "reference")
                                             for where, name in [
    (lambda c, p: p.policy.actor.net[0].weight, "policy.actor.net.0.weight"),
    (lambda c, p: p.policy.perturbation.net[2].bias, "policy.perturbation.net.2.bias"),
    (lambda c, p: p.policy_target.actor.net[4].weight, "policy_target.actor.net.4.weight"),
    (lambda c, p: p.actor_optim.state[p.policy.actor.net[0].weight]["exp_avg"],
     "actor optimiser exp_avg of policy.actor.net.0.weight"),
] + CRITIC_CASES[impl]])
def test_nan_in_the_policy_phase_state_is_named_at_the_next_check(impl, where, name):
    """Put in right after update 20, found by the check of step 20 (log.every 10) before it spreads: the
    tensor named is the one poisoned."""
    ct, pt = trainers(impl)
    with pytest.raises(Diverged) as e:
        run_until(pt, "policy", lambda t: _poison(where(ct, t)), at=20, steps=30)
    assert str(e.value).startswith(f"policy phase diverged at step 20: {name} holds NaN or inf values"), str(
        e.value
    )


@pytest.mark.parametrize("impl", ["fast", "reference"])
def test_inf_in_the_cvae_and_its_optimiser_is_named(impl):
    ct = cvae_only(impl)
    with pytest.raises(Diverged, match=r"^cvae phase diverged at step 10: cvae optimiser exp_avg of "
                                       r"cvae.decoder.0.weight holds NaN or inf"):
        run_until(
            ct,
            "cvae",
            lambda t: _poison(t.optim.state[t.cvae.decoder[0].weight]["exp_avg"], float("inf")),
            at=10,
        )
    ct = cvae_only(impl)
    with pytest.raises(Diverged, match=r"^cvae phase diverged at step 20: cvae.log_std.bias holds"):
        run_until(ct, "cvae", lambda t: _poison(t.cvae.log_std.bias), at=20)


def test_nan_put_in_between_checks_stops_the_run_at_the_next_check():
    _, pt = trainers()
    with pytest.raises(
        Diverged, match=r"^policy phase diverged at step 20: \S+ holds NaN or inf values \(losses: "
    ):
        run_until(pt, "policy", lambda t: _poison(t.critic.weights[0]), at=13, steps=30)


def test_an_overflowing_adam_moment_is_caught_while_the_losses_are_still_finite():
    """Rewards of 1e18 (refused by the data check; given to the trainer directly here): the critic's squared
    gradients overflow its exp_avg_sq after a few hundred steps, while every logged loss is still finite."""
    _, pt = trainers(epsilon=0.0)
    step = {"n": 0}

    def update():
        b = batch(100, seed=step["n"])
        step["n"] += 1
        return pt.update(Batch(b.state, b.action, torch.full_like(b.reward, 1e18), b.next_state, b.not_done))

    with pytest.raises(Diverged) as e:
        train_loop("policy", update, steps=3000, start_step=0, log_every=100, checkpoint_every=10_000,
                   on_log=lambda s, metrics: "", tensors=pt.named_tensors)
    line = str(e.value)
    assert "critic optimiser exp_avg_sq of critic.weights." in line and "holds NaN or inf" in line, line
    losses = line.partition("(losses: ")[2]
    assert losses and "nan" not in losses and "inf" not in losses, line


def test_the_check_runs_only_at_logged_steps_and_the_last():
    ct, pt = trainers()
    assert run_until(pt, "policy", lambda t: None, at=0, steps=25, log_every=10) == [10, 20, 25]


def test_a_batched_member_is_checked_on_its_own_slice_of_the_stacked_state():
    _, a = trainers()
    _, b = trainers()
    stacked = BatchedPolicyTrainer([a, b])
    for i in range(3):
        stacked.update([batch(seed=i), batch(seed=10 + i)])
    names = set(stacked.member_tensors(1))
    assert names >= {"policy.actor.net.0.weight", "critic_target.weights.2",
                     "critic optimiser exp_avg_sq of critic.weights.0",
                     "actor optimiser exp_avg of policy.perturbation.net.0.weight"}
    assert names == set(a.named_tensors()) | {n for n in names if " optimiser " in n}
    # member 1
    stacked.critic_optim.state[stacked.critic_params[0]]["exp_avg_sq"][3].view(-1)[0] = float("nan")
    assert first_nonfinite(stacked.member_tensors(0)) is None
    assert first_nonfinite(stacked.member_tensors(1)) == "critic optimiser exp_avg_sq of critic.weights.0"


def test_a_diverging_run_exits_3_with_the_step_and_tensor_named(tmp_path, plas_env):
    """A learning rate so large that the critic's weights overflow float32 at its first steps: a real
    divergence through the `plas` command."""
    data = write_d4rl_file(tmp_path / "d.hdf5", n=200)
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [
            *PLAS,
            "experiment=debug",
            "dataset=hopper-medium",
            f"dataset.path={data}",
            "eval.episodes=0",
            "cvae.steps=10",
            "policy.critic_lr=1e38",
            f"hydra.run.dir={run_dir}",
        ],
        env=plas_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 3, proc.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "diverged" and summary["policy_steps_done"] == 0
    assert (
        summary["error"].startswith("policy phase diverged at step 10: ")
        and " holds NaN or inf values" in summary["error"]
    ), summary["error"]
    assert f"plas: {summary['error']}" in proc.stderr
