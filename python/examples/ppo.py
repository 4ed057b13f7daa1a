"""A short CleanRL-style PPO on acp_gpu.VecEnv (PyTorch): one shared actor over all UAVs
(parameter sharing, as the Rust trainer), a Gaussian policy around a tanh mean, a per-agent
value function, GAE, clipped surrogate. Small on purpose; the Rust trainer (`acp-gpu train`) is
the measured recipe (docs/TRAINING.md).

    python python/examples/ppo.py --num-envs 64 --iterations 20
    python python/examples/ppo.py --num-envs 4 --iterations 2 --set env.slots=16   # smoke test

Needs torch (`pip install torch`). Prints one line per iteration (mean episode ACS / fairness
when an episode ended) and the final mean ACS.
"""

import argparse
import time

import numpy as np
import torch
from torch import nn

import acp_gpu


def flat_obs(obs, n):
    """Agent-major features for an MLP: each agent's own, masked neighbour and masked PoI
    features (the `mlp` encoder of docs/MODEL.md)."""
    e = obs["self_feat"].shape[0]
    s = obs["self_feat"].reshape(e * n, -1)
    u = (obs["nbr_feat"] * obs["nbr_mask"][..., None]).reshape(e * n, -1)
    poi = np.repeat(obs["poi_feat"], n, axis=0)
    p = (poi * obs["poi_mask"].reshape(e * n, -1)[..., None]).reshape(e * n, -1)
    return torch.from_numpy(np.concatenate([s, u, p], axis=1))


class Agent(nn.Module):
    def __init__(self, d_in, hidden=64):
        super().__init__()
        self.actor = nn.Sequential(nn.Linear(d_in, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, 2))
        self.critic = nn.Sequential(nn.Linear(d_in, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, 1))
        self.log_std = nn.Parameter(torch.full((2,), -0.5))

    def dist(self, x):
        return torch.distributions.Normal(torch.tanh(self.actor(x)), self.log_std.exp())

    def value(self, x):
        return self.critic(x).squeeze(-1)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--num-steps", type=int, default=32, help="slots per rollout")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--minibatches", type=int, default=4)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--gae-lambda", type=float, default=0.95)
    ap.add_argument("--clip", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", default="cpu")
    args = ap.parse_args(argv)
    torch.manual_seed(args.seed)

    overrides = dict(s.split("=", 1) for s in args.sets)
    env = acp_gpu.VecEnv(config=args.config, num_envs=args.num_envs, backend=args.backend, overrides=overrides)
    n, e, T = env.num_uavs, args.num_envs, args.num_steps
    obs = env.reset(args.seed)
    x = flat_obs(obs, n)
    agent = Agent(x.shape[1])
    opt = torch.optim.Adam(agent.parameters(), lr=args.lr, eps=1e-5)
    b = e * n  # agents per slot

    # ALGO LOGIC: storage
    xs = torch.zeros(T, b, x.shape[1])
    acts = torch.zeros(T, b, 2)
    logps = torch.zeros(T, b)
    rews = torch.zeros(T, b)
    dones = torch.zeros(T, b)
    vals = torch.zeros(T, b)
    acs_log = []
    t0 = time.time()
    for it in range(args.iterations):
        # ALGO LOGIC: rollout
        for t in range(T):
            with torch.no_grad():
                d = agent.dist(x)
                a = d.sample()
                xs[t], acts[t], logps[t], vals[t] = x, a, d.log_prob(a).sum(-1), agent.value(x)
            obs, r, done, info = env.step(a.clamp(-1, 1).numpy().reshape(e, n, 2).astype(np.float32))
            rews[t] = torch.from_numpy(r.reshape(b))
            dones[t] = torch.from_numpy(np.repeat(done, n).astype(np.float32))
            if done.any():
                acs_log.append((float(info["acs"].mean()), float(info["fairness"].mean())))
            x = flat_obs(obs, n)
        # ALGO LOGIC: GAE (an episode end cuts the bootstrap)
        with torch.no_grad():
            nxt = agent.value(x)
            adv = torch.zeros(T, b)
            last = torch.zeros(b)
            for t in reversed(range(T)):
                nv = nxt if t == T - 1 else vals[t + 1]
                nonterm = 1.0 - dones[t]
                delta = rews[t] + args.gamma * nv * nonterm - vals[t]
                last = delta + args.gamma * args.gae_lambda * nonterm * last
                adv[t] = last
            ret = adv + vals
        # ALGO LOGIC: clipped surrogate updates
        fx, fa, flp, fadv, fret = (v.reshape(T * b, *v.shape[2:]) for v in (xs, acts, logps, adv, ret))
        mb = max(T * b // args.minibatches, 1)
        for _ in range(args.epochs):
            perm = torch.randperm(T * b)
            for i in range(0, T * b, mb):
                j = perm[i : i + mb]
                d = agent.dist(fx[j])
                ratio = (d.log_prob(fa[j]).sum(-1) - flp[j]).exp()
                a_n = (fadv[j] - fadv[j].mean()) / (fadv[j].std() + 1e-8)
                pg = torch.max(-a_n * ratio, -a_n * ratio.clamp(1 - args.clip, 1 + args.clip)).mean()
                vl = 0.5 * ((agent.value(fx[j]) - fret[j]) ** 2).mean()
                loss = pg + 0.5 * vl - 0.0 * d.entropy().sum(-1).mean()
                opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                opt.step()
        msg = f"iter {it + 1}/{args.iterations}: mean reward {rews.mean().item():.4f}, {e * T * (it + 1) / (time.time() - t0):.0f} env-steps/s"
        if acs_log:
            msg += f", last episodes ACS {acs_log[-1][0]:.3f} fairness {acs_log[-1][1]:.3f}"
        print(msg, flush=True)
    final = acs_log[-1][0] if acs_log else float("nan")
    print(f"final mean ACS {final:.3f}")
    return final


if __name__ == "__main__":
    main()
