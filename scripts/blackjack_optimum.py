"""Exact optimal expected return of Gymnasium's Blackjack-v1 by dynamic programming.

Rules as gymnasium/envs/toy_text/blackjack.py (gymnasium 1.4.0) implements them: infinite deck
(1-9 with p 1/13 each, 10 with p 4/13), dealer and player get two cards, the player hits or sticks,
a bust is -1, the dealer draws while its total < 17 (stands on soft 17), then cmp(score) in {-1,0,+1}.
NB: `gym.make("Blackjack-v1")` REGISTERS kwargs sab=True, natural=False (the class's own default
is sab=False): with sab=True a player natural (A+10 as the two-card hand, stuck) beats any dealer
hand but a dealer natural (draw then).  Both are computed; the registered one (sab=True) is what
pgrl trains on with "env": {"gymnasium": "Blackjack-v1"} and no kwargs.

Observation = (player sum, dealer up card, usable ace), a sufficient state for the decision except
for the 'natural' flag of a two-card 21, where sticking is optimal anyway, so the optimal
observation-based policy is optimal."""
from functools import lru_cache
import itertools
import numpy as np

CARDS = [(c, (4 if c == 10 else 1) / 13) for c in range(1, 11)]


def hand_value(hard, ace):
    """(sum as Gymnasium reports it, usable ace)"""
    if ace and hard + 10 <= 21:
        return hard + 10, 1
    return hard, 0


@lru_cache(None)
def dealer_final(hard, ace):
    """distribution over the dealer's final score (0 = bust) from a hand (hard total, has ace)."""
    s, _ = hand_value(hard, ace)
    if s > 21:
        return {0: 1.0}
    if s >= 17:
        return {s: 1.0}
    out = {}
    for c, p in CARDS:
        for k, q in dealer_final(hard + c, ace or c == 1).items():
            out[k] = out.get(k, 0.0) + p * q
    return out


def dealer_dist(up):
    """for up card `up`: distribution over final score, and P(dealer natural)."""
    out, p_nat = {}, 0.0
    for c, p in CARDS:
        if sorted([up, c]) == [1, 10]:
            p_nat += p
        for k, q in dealer_final(up + c, up == 1 or c == 1).items():
            out[k] = out.get(k, 0.0) + p * q
    return out, p_nat


DEALER = {d: dealer_dist(d) for d in range(1, 11)}


def stick_value(psum, d):
    dist, _ = DEALER[d]
    return sum(q * ((psum > k) - (psum < k)) for k, q in dist.items())


def natural_stick_value(d, sab):
    """sticking on a two-card A+10."""
    if not sab:
        return stick_value(21, d)
    dist, p_nat = DEALER[d]
    return 1.0 - p_nat  # win unless the dealer has a natural (then a draw)


def solve(policy=None, sab=True):
    """Optimal value (policy None) or the exact value of a deterministic policy
    policy[(psum, d, usable)] in {0 stick, 1 hit}.  Returns (expected return, table of actions)."""
    acts = {}

    @lru_cache(None)
    def V(hard, ace, d):
        s, u = hand_value(hard, ace)
        if s > 21:
            return -1.0
        st = stick_value(s, d)
        hit = sum(p * V(hard + c, ace or c == 1, d) for c, p in CARDS)
        if policy is None:
            a = 1 if hit > st else 0
            acts[(s, d, u)] = a
        else:
            a = policy[(s, d, u)]
        return hit if a == 1 else st

    total = 0.0
    for (c1, p1), (c2, p2), (d, pd) in itertools.product(CARDS, CARDS, CARDS):
        hard, ace = c1 + c2, (c1 == 1 or c2 == 1)
        if sorted([c1, c2]) == [1, 10]:
            # 21 with a usable ace: stick (optimal); a given policy may hit
            st = natural_stick_value(d, sab)
            if policy is None:
                v = st
            else:
                a = policy[(21, d, 1)]
                v = st if a == 0 else sum(p * V(hard + c, True, d) for c, p in CARDS)
        else:
            v = V(hard, ace, d)
        total += p1 * p2 * pd * v
    if policy is None:
        # states reached only as an initial natural
        for d in range(1, 11):
            acts.setdefault((21, d, 1), 0)
    return total, acts


if __name__ == "__main__":
    opt, acts = solve(sab=True)
    opt_f, _ = solve(sab=False)
    print(f"Blackjack-v1 as registered (sab=True, natural=False): optimal expected return {opt:.6f}")
    print(f"Blackjack class default (sab=False, natural=False):   optimal expected return {opt_f:.6f}")
    print(f"  exact value of the sab=True optimal policy re-evaluated: {solve(acts, sab=True)[0]:.6f}")
    stick_all = {k: 0 for k in acts}
    for s in range(4, 32):
        for d in range(1, 11):
            for u in (0, 1):
                stick_all[(s, d, u)] = 0 if s >= 20 else 1
    print(f"  S&B's 'stick only on 20 or 21' policy: {solve(stick_all, sab=True)[0]:.6f}")
    print("optimal policy, no usable ace (rows player sum 12..21, columns dealer A,2..10; H=hit):")
    for u in (0, 1):
        print(f" usable ace = {u}")
        for s in range(21, 11 - (0 if u == 0 else -0), -1):
            print(f"  {s:2d} " + " ".join("H" if acts.get((s, d, u), 0) else "S" for d in range(1, 11)))
