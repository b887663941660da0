"""Exact optimal expected return of Gymnasium's Taxi-v4 (as pgrl's greedy eval plays it:
undiscounted return, episodes truncated at 200 steps).

Finite-horizon undiscounted value iteration over env.unwrapped.P (500 states x 6 actions,
deterministic), H = 200 steps; expected return = sum_s d0(s) V*_H(s) with
d0 = env.unwrapped.initial_state_distrib.  Also: exact evaluation of a deterministic
(stationary) policy the same way, and of a policy restricted to the mask."""
import sys
import numpy as np
import gymnasium as gym

H = 200


def load(env_id="Taxi-v4"):
    env = gym.make(env_id)
    u = env.unwrapped
    nS, nA = u.observation_space.n, u.action_space.n
    nxt = np.zeros((nS, nA), dtype=np.int64)
    rew = np.zeros((nS, nA))
    done = np.zeros((nS, nA), dtype=bool)
    for s in range(nS):
        for a in range(nA):
            outs = u.P[s][a]
            assert len(outs) == 1 and outs[0][0] == 1.0, "Taxi should be deterministic"
            _, s2, r, d = outs[0]
            nxt[s, a], rew[s, a], done[s, a] = s2, r, d
    d0 = np.asarray(u.initial_state_distrib, dtype=float)
    return nxt, rew, done, d0, u


def optimum(nxt, rew, done, d0, horizon=H):
    """V_k(s) = best return with k steps left. Returns (V_H, Q_H, greedy policy at k=H)."""
    nS = nxt.shape[0]
    V = np.zeros(nS)
    for _ in range(horizon):
        Q = rew + np.where(done, 0.0, V[nxt])
        V = Q.max(axis=1)
    return V, Q, Q.argmax(axis=1)


def evaluate_policy(pi, nxt, rew, done, d0, horizon=H):
    """Exact expected undiscounted return (truncated at `horizon` steps) of the deterministic
    stationary policy pi (array of 500 actions), from d0.  Also returns the fraction of the
    initial mass whose episode has not terminated by the horizon."""
    nS = nxt.shape[0]
    s = np.arange(nS)
    V = np.zeros(nS)
    alive = np.ones(nS, dtype=bool)
    cur = s.copy()
    # simulate all 500 start states in lockstep (deterministic env)
    for _ in range(horizon):
        a = pi[cur]
        V += np.where(alive, rew[cur, a], 0.0)
        alive &= ~done[cur, a]
        cur = nxt[cur, a]
    return float(d0 @ V), float(d0 @ alive)


def main():
    nxt, rew, done, d0, u = load()
    V, Q, pi = optimum(nxt, rew, done, d0)
    # the optimal policy finishes long before 200 steps: the same value with a shorter horizon
    V50, _, _ = optimum(nxt, rew, done, d0, horizon=50)
    opt = float(d0 @ V)
    print(f"Taxi-v4 optimal expected return (undiscounted, horizon {H}): {opt:.6f}")
    print(f"  same with horizon 50: {float(d0 @ V50):.6f}; initial states with mass: {(d0 > 0).sum()}")
    ev, unfinished = evaluate_policy(pi, nxt, rew, done, d0)
    print(f"  exact evaluation of the greedy optimal policy: {ev:.6f} (unfinished mass {unfinished})")
    # a discounted (gamma=0.99) optimal policy, for reference
    Vd = np.zeros(nxt.shape[0])
    for _ in range(2000):
        Vd = (rew + np.where(done, 0.0, 0.99 * Vd[nxt])).max(axis=1)
    pid = (rew + np.where(done, 0.0, 0.99 * Vd[nxt])).argmax(axis=1)
    print(f"  exact evaluation of the gamma=0.99 optimal policy: {evaluate_policy(pid, nxt, rew, done, d0)[0]:.6f}")
    return opt


if __name__ == "__main__":
    main()
