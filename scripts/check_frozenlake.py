#!/usr/bin/env python3
"""Check `pgrl solve` on FrozenLake against Gymnasium's own transition table.

Runs value iteration (gamma = 0.99) on
`gym.make("FrozenLake-v1", map_name=..., is_slippery=True).unwrapped.P` for the 4x4 and
8x8 maps, takes the greedy policy, and prints for each map V*(start), the probability of
reaching the goal without a time limit, and within the registered limit, all computed
exactly (linear solve, finite-horizon recursion). The limits come from Gymnasium's
registry: FrozenLake-v1 100 steps, FrozenLake8x8-v1 200 (`gym.make("FrozenLake-v1",
map_name="8x8")` keeps FrozenLake-v1's 100, so the 8x8 limit is read from
FrozenLake8x8-v1, whose P is checked to be the same). A Monte Carlo run of the registered
env (TimeLimit included) cross-checks the within-limit figure.

Given `pgrl solve configs/envs/frozenlake-*.json --json` outputs as files, it compares
them (matched by their "name") side by side, to 1e-9, and exits 1 on a mismatch.

How to run (from the repository root; pinned versions in scripts/requirements.txt):

    python -m venv /tmp/flvenv && /tmp/flvenv/bin/pip install -r scripts/requirements.txt
    pgrl solve configs/envs/frozenlake-8x8.json --json > /tmp/fl8.json
    pgrl solve configs/envs/frozenlake-4x4.json --json > /tmp/fl4.json
    /tmp/flvenv/bin/python scripts/check_frozenlake.py /tmp/fl8.json /tmp/fl4.json

pgrl numbers actions 0 up, 1 down, 2 left, 3 right; Gymnasium's FrozenLake 0 left,
1 down, 2 right, 3 up. The greedy policy breaks ties (within 1e-12) towards the lower
pgrl action index, as `pgrl solve` does, so that both evaluate the same policy.
"""

import argparse
import json
import sys

import gymnasium as gym
import numpy as np

GAMMA = 0.99
TOLERANCE = 1e-12
GREEDY_TIE = 1e-12
AGREEMENT = 1e-9
# pgrl action index -> Gymnasium FrozenLake action.
PGRL_TO_GYM = [3, 1, 0, 2]
# map name -> (pgrl solution name, the Gymnasium id registering this map's time limit).
MAPS = {"4x4": ("frozenlake-4x4", "FrozenLake-v1"), "8x8": ("frozenlake-8x8", "FrozenLake8x8-v1")}


def tables(env):
    """Gymnasium's P as arrays: prob[s, a, k], next[s, a, k], reward, terminated."""
    P = env.unwrapped.P
    n_s, n_a = len(P), len(P[0])
    width = max(len(P[s][a]) for s in P for a in P[s])
    prob = np.zeros((n_s, n_a, width))
    nxt = np.zeros((n_s, n_a, width), dtype=int)
    rew = np.zeros((n_s, n_a, width))
    term = np.zeros((n_s, n_a, width), dtype=bool)
    for s in P:
        for a in P[s]:
            for k, (p, s2, r, t) in enumerate(P[s][a]):
                prob[s, a, k], nxt[s, a, k], rew[s, a, k], term[s, a, k] = p, s2, r, t
    return prob, nxt, rew, term


def solve(map_name, registered_id):
    env = gym.make("FrozenLake-v1", map_name=map_name, is_slippery=True)
    registered = gym.make(registered_id, is_slippery=True)
    assert registered.unwrapped.P == env.unwrapped.P, registered_id
    desc = env.unwrapped.desc
    limit = registered.spec.max_episode_steps
    prob, nxt, rew, term = tables(env)
    n_s = prob.shape[0]
    # Cells where the agent acts: not a hole or the goal (Gymnasium makes those absorbing).
    flat = desc.ravel()
    acting = np.array([c not in (b"H", b"G") for c in flat])
    start = int(np.flatnonzero(flat == b"S")[0])

    def q_of(v):
        cont = np.where(term, 0.0, v[nxt])
        return (prob * (rew + GAMMA * cont)).sum(axis=2)

    v = np.zeros(n_s)
    sweeps = 0
    while True:
        sweeps += 1
        new = np.where(acting, q_of(v).max(axis=1), 0.0)
        delta = np.abs(new - v).max()
        v = new
        if delta < TOLERANCE:
            break
    q = q_of(v)
    # Greedy in pgrl's action order, lower pgrl index on ties.
    policy = np.zeros(n_s, dtype=int)  # pgrl action index
    for s in range(n_s):
        best = 0
        for a in range(1, 4):
            if q[s, PGRL_TO_GYM[a]] > q[s, PGRL_TO_GYM[best]] + GREEDY_TIE:
                best = a
        policy[s] = best
    gym_action = np.array([PGRL_TO_GYM[a] for a in policy])

    # The policy's chain on the acting cells; success = a terminal step with reward > 0.
    p_pi = prob[np.arange(n_s), gym_action]
    n_pi = nxt[np.arange(n_s), gym_action]
    r_pi = rew[np.arange(n_s), gym_action]
    t_pi = term[np.arange(n_s), gym_action]
    succ = (p_pi * (t_pi & (r_pi > 0))).sum(axis=1)
    M = np.zeros((n_s, n_s))
    for s in range(n_s):
        if acting[s]:
            for k in range(p_pi.shape[1]):
                if not t_pi[s, k]:
                    M[s, n_pi[s, k]] += p_pi[s, k]
    idx = np.flatnonzero(acting)
    A = np.eye(len(idx)) - M[np.ix_(idx, idx)]
    success = np.zeros(n_s)
    success[idx] = np.linalg.solve(A, succ[idx])
    # Finite horizon: x_k = probability of a success within k steps.
    x = np.zeros(n_s)
    for _ in range(limit):
        x = np.where(acting, succ + M @ x, 0.0)
    return {
        "env": registered,
        "limit": limit,
        "sweeps": sweeps,
        "values": v,
        "policy": policy,
        "gym_action": gym_action,
        "start_value": v[start],
        "success": success[start],
        "within": x[start],
        "acting": acting,
    }


def monte_carlo(result, episodes, seed):
    """The real env with its TimeLimit: the fraction of episodes that end at the goal."""
    env = result["env"]
    wins = 0
    obs, _ = env.reset(seed=seed)
    for _ in range(episodes):
        while True:
            obs, r, terminated, truncated, _ = env.step(int(result["gym_action"][obs]))
            if terminated or truncated:
                wins += r > 0
                break
        obs, _ = env.reset()
    p = wins / episodes
    return p, (p * (1 - p) / episodes) ** 0.5


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("pgrl_json", nargs="*", help="outputs of `pgrl solve FILE --json`")
    parser.add_argument("--episodes", type=int, default=20000, help="Monte Carlo episodes per map (0: none)")
    args = parser.parse_args()
    pgrl = {}
    for path in args.pgrl_json:
        with open(path) as f:
            sol = json.load(f)
        pgrl[sol["name"]] = sol
    print(f"gymnasium {gym.__version__}, numpy {np.__version__}, gamma {GAMMA}")
    ok = True
    for map_name, (pgrl_name, registered_id) in MAPS.items():
        res = solve(map_name, registered_id)
        limit = res["limit"]
        print(
            f"\nFrozenLake-v1 {map_name} slippery (value iteration: {res['sweeps']} sweeps; "
            f"{registered_id} registers TimeLimit {limit})"
        )
        rows = [
            ("V*(start)", res["start_value"], "start_value"),
            ("P(goal), no limit", res["success"], "start_success_probability"),
            (f"P(goal within {limit} steps)", res["within"], "start_success_within_limit"),
        ]
        sol = pgrl.get(pgrl_name)
        print(f"  {'':<28} {'gymnasium P':>18} {'pgrl solve':>18} {'difference':>11}")
        for label, ours, key in rows:
            if sol is None:
                print(f"  {label:<28} {ours:>18.12f}")
                continue
            theirs = sol[key]
            diff = abs(ours - theirs)
            ok &= diff <= AGREEMENT
            print(f"  {label:<28} {ours:>18.12f} {theirs:>18.12f} {diff:>11.1e}")
        if sol is not None:
            if sol.get("max_steps") != limit:
                ok = False
                print(f"  MISMATCH: pgrl max_steps {sol.get('max_steps')} vs registered {limit}")
            values = np.array(sol["values"])
            dv = np.abs(values - res["values"]).max()
            ok &= dv <= AGREEMENT
            acting = res["acting"]
            pol = [p for p, a in zip(sol["policy"], acting) if a]
            same = pol == [int(p) for p in res["policy"][acting]]
            ok &= same
            print(f"  max |V* difference| over all cells: {dv:.1e}; greedy policies identical: {same}")
        if args.episodes:
            p, se = monte_carlo(res, args.episodes, seed=2024)
            print(
                f"  Monte Carlo, gym.make({registered_id!r}) with its TimeLimit, "
                f"{args.episodes} episodes: {p:.4f} +- {se:.4f}"
            )
    if pgrl:
        print("\nagreement to 1e-9:", "yes" if ok else "NO")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
