"""Benchmark: gradient steps/s of the CVAE and policy phases at the paper's sizes on synthetic Hopper-sized data.

    python -m plas.bench [--steps 300] [--repeats 5] [--threads N] [--device cpu]

Prints the median over repeats (after a warm-up) for this project's updates and for a plain loop in the
original code's style (unfused Adam, critic weight gradients computed during the actor loss), measured
side by side in one process.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
import torch.nn.functional as F

from plas.algorithm import CVAE, Batch, CVAETrainer, PolicyTrainer, cvae_loss
from plas.data import TensorBuffer

STATE_DIM, ACTION_DIM, N = 11, 3, 200_000


def synthetic_buffer(device: torch.device, seed: int = 0) -> TensorBuffer:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(N, STATE_DIM, generator=g)
    act = torch.rand(N, ACTION_DIM, generator=g) * 2 - 1
    return TensorBuffer.from_arrays(obs, act, torch.randn(N, generator=g), torch.randn(N, STATE_DIM, generator=g),
                                    torch.zeros(N), device=device, seed=seed)


class PlainCVAE:
    """The original code's CVAE step: plain Adam, no fused kernels."""

    def __init__(self, cvae: CVAE):
        self.cvae = cvae
        self.optim = torch.optim.Adam(cvae.parameters(), lr=1e-4)

    def update(self, b: Batch):
        recon, mean, std = self.cvae(b.state, b.action)
        loss = cvae_loss(recon, b.action, mean, std, 0.5)[0]
        self.optim.zero_grad()
        loss.backward()
        self.optim.step()
        return loss


class PlainPolicy:
    """The original code's policy step: plain Adam, full backward (critic grads too), loop Polyak update."""

    def __init__(self, t: PolicyTrainer):
        self.t = t
        self.actor_optim = torch.optim.Adam(t.policy.parameters(), lr=1e-4)
        self.critic_optim = torch.optim.Adam(t.critic.parameters(), lr=1e-3)

    def update(self, b: Batch):
        t = self.t
        with torch.no_grad():
            tq1, tq2 = t.critic_target(b.next_state, t.policy_target(b.next_state))
            y = b.reward + b.not_done * 0.99 * torch.min(tq1, tq2)
        q1, q2 = t.critic(b.state, b.action)
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.critic_optim.zero_grad()
        critic_loss.backward()
        self.critic_optim.step()
        actor_loss = -t.critic.q1_value(b.state, t.policy(b.state)).mean()
        self.actor_optim.zero_grad()
        actor_loss.backward()
        self.actor_optim.step()
        for net, tgt in ((t.critic, t.critic_target), (t.policy, t.policy_target)):
            for p, tp in zip(net.parameters(), tgt.parameters(), strict=True):
                tp.data.copy_(0.005 * p.data + 0.995 * tp.data)
        return critic_loss


def steps_per_second(update, buffer: TensorBuffer, batch_size: int, steps: int, repeats: int) -> float:
    for _ in range(max(10, steps // 10)):  # warm-up
        update(buffer.sample(batch_size))
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            update(buffer.sample(batch_size))
        if buffer.device.type == "cuda":
            torch.cuda.synchronize()
        rates.append(steps / (time.perf_counter() - start))
    return statistics.median(rates)


def make_trainers(device: torch.device, epsilon: float = 0.0):
    torch.manual_seed(0)
    cvae = CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, (750, 750), 1.0).to(device)
    cvae_trainer = CVAETrainer(cvae, lr=1e-4, kl_weight=0.5)
    policy_cvae = CVAE(STATE_DIM, ACTION_DIM, 2 * ACTION_DIM, (750, 750), 1.0).to(device)
    policy_trainer = PolicyTrainer(policy_cvae, STATE_DIM, ACTION_DIM, hidden=(400, 300),
                                   perturbation_hidden=(400, 300), max_latent_action=2.0, epsilon=epsilon,
                                   actor_lr=1e-4, critic_lr=1e-3, discount=0.99, tau=0.005, lmbda=1.0)
    return cvae_trainer, policy_trainer


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=100)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    buffer = synthetic_buffer(device)
    cvae_trainer, policy_trainer = make_trainers(device)
    plain_cvae = PlainCVAE(make_trainers(device)[0].cvae)
    plain_policy = PlainPolicy(make_trainers(device)[1])

    rows = []
    for name, update in (("cvae phase (plas)", cvae_trainer.update), ("cvae phase (plain loop)", plain_cvae.update),
                         ("policy phase (plas)", policy_trainer.update),
                         ("policy phase (plain loop)", plain_policy.update)):
        rows.append((name, steps_per_second(update, buffer, args.batch_size, args.steps, args.repeats)))
    print(f"torch {torch.__version__}, device {device}, threads {torch.get_num_threads()}, "
          f"batch {args.batch_size}, CVAE (750, 750), actor/critic (400, 300), "
          f"median of {args.repeats} x {args.steps} steps")
    print(f"{'phase':<28}{'steps/s':>10}")
    for name, rate in rows:
        print(f"{name:<28}{rate:>10.1f}")
    print(f"ratio cvae plas/plain: {rows[0][1] / rows[1][1]:.2f}; policy plas/plain: {rows[2][1] / rows[3][1]:.2f}")


if __name__ == "__main__":
    main()
