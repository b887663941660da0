"""Plain PyTorch peers of pgrl's one-env learners: one-step actor-critic and REINFORCE with
baseline on CartPole-v1, one env, one torch thread, CPU.

What it measures
    Env steps per second of training (env steps, policy forwards, updates), the
    counterpart of `pgrl bench`'s "train st/s" for configs/tuned/cartpole-actor-critic.json
    and configs/cartpole-reinforce.json. The same networks (policy and value MLPs 4 -> 256 ->
    2 / 1, ReLU), the same updates (Sutton & Barto section 13.5 and 13.4 as pgrl computes them,
    without the textbook discounts I and gamma^t: docs/algorithms.md), each network with its
    own Adam (betas 0.9/0.999, eps 1e-8, fused) stepped separately, torch.distributions' argument
    checks off (they cost more than the sampling):

    actor-critic, per step: pi(.|s) sampled; delta = r + gamma v(s') (0 at termination) - v(s);
        actor loss -delta ln pi(a|s), critic loss -delta v(s) (semi-gradient: delta detached);
        two backward passes, two Adam steps.
    reinforce, per episode: G_t; delta_t = G_t - v(s_t); actor loss -sum delta_t ln pi(a_t|s_t),
        critic loss -sum delta_t v(s_t); one batched backward per network, two Adam steps.

    The env is Gymnasium's CartPole-v1 (pgrl's built-in CartPole is the same dynamics); its
    cost is small against the updates. A warm-up of 1,000 steps is not timed.

How to run
    python3 -m venv venv && venv/bin/pip install torch gymnasium
    venv/bin/python scripts/bench_torch_one_env.py --algo actor-critic --steps 20000
    venv/bin/python scripts/bench_torch_one_env.py --algo reinforce --steps 100000
    and, in turn on the same machine:
    pgrl bench --device flex --steps 20000 --config configs/tuned/cartpole-actor-critic.json \\
        --config configs/cartpole-reinforce.json
"""

import argparse
import json
import os
import time

import gymnasium
import torch
from torch import nn


def mlp(out: int) -> nn.Module:
    return nn.Sequential(nn.Linear(4, 256), nn.ReLU(), nn.Linear(256, out))


def adam(net: nn.Module, lr: float) -> torch.optim.Optimizer:
    # fused=True: torch's fastest CPU Adam (one kernel over the parameters).
    return torch.optim.Adam(net.parameters(), lr=lr, betas=(0.9, 0.999), eps=1e-8, fused=True)


def actor_critic(steps: int, seed: int) -> int:
    """Trains until `steps` env steps are done; returns the steps taken."""
    env = gymnasium.make("CartPole-v1")
    policy, value = mlp(2), mlp(1)
    actor, critic = adam(policy, 1e-4), adam(value, 1e-3)
    gamma = 0.99
    obs, _ = env.reset(seed=seed)
    s = torch.as_tensor(obs)
    for _ in range(steps):
        dist = torch.distributions.Categorical(logits=policy(s))
        a = dist.sample()
        obs, r, terminated, truncated, _ = env.step(int(a))
        s2 = torch.as_tensor(obs)
        v = value(s).squeeze()
        with torch.no_grad():
            target = r + (0.0 if terminated else gamma * value(s2).squeeze())
            delta = target - v
        critic.zero_grad()
        (-delta * v).backward()
        critic.step()
        actor.zero_grad()
        (-delta * dist.log_prob(a)).backward()
        actor.step()
        if terminated or truncated:
            obs, _ = env.reset()
            s2 = torch.as_tensor(obs)
        s = s2
    return steps


def reinforce(steps: int, seed: int) -> int:
    """Trains whole episodes until at least `steps` env steps; returns the steps taken."""
    env = gymnasium.make("CartPole-v1")
    policy, value = mlp(2), mlp(1)
    actor, critic = adam(policy, 1e-3), adam(value, 1e-2)
    gamma = 0.99
    done_steps = 0
    obs, _ = env.reset(seed=seed)
    while done_steps < steps:
        states, actions, rewards = [], [], []
        while True:
            s = torch.as_tensor(obs)
            with torch.no_grad():
                a = torch.distributions.Categorical(logits=policy(s)).sample()
            obs, r, terminated, truncated, _ = env.step(int(a))
            states.append(s)
            actions.append(a)
            rewards.append(r)
            if terminated or truncated:
                obs, _ = env.reset()
                break
        done_steps += len(rewards)
        g, returns = 0.0, []
        for r in reversed(rewards):
            g = r + gamma * g
            returns.append(g)
        returns = torch.tensor(returns[::-1])
        batch = torch.stack(states)
        v = value(batch).squeeze(1)
        delta = (returns - v).detach()
        critic.zero_grad()
        (-(delta * v).sum()).backward()
        critic.step()
        log_probs = torch.distributions.Categorical(logits=policy(batch)).log_prob(
            torch.stack(actions)
        )
        actor.zero_grad()
        (-(delta * log_probs).sum()).backward()
        actor.step()
    return done_steps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--algo", choices=["actor-critic", "reinforce"], required=True)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    # The argument checks of torch.distributions cost more than the sampling itself.
    torch.distributions.Distribution.set_default_validate_args(False)
    train = actor_critic if args.algo == "actor-critic" else reinforce
    train(1_000, args.seed + 1)
    start = time.perf_counter()
    steps = train(args.steps, args.seed)
    seconds = time.perf_counter() - start
    print(
        json.dumps(
            {
                "algo": args.algo,
                "steps": steps,
                "seconds": seconds,
                "steps_per_s": steps / seconds,
                "torch": torch.__version__,
                "torch_threads": torch.get_num_threads(),
                "load": os.getloadavg(),
            }
        )
    )


if __name__ == "__main__":
    main()
