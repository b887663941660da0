#!/usr/bin/env python3
"""Cross-checks `pgrl compare` against rliable, an independent implementation.

Makes synthetic experiment directories (run-k/metrics.json whose returns are constant, so
each run's final score is known exactly), runs `pgrl compare --json` on them, and computes
the same figures with rliable (pinned in scripts/requirements-stats.txt) on the same score
matrices:

- point estimates (mean, median, IQM, optimality gap, probability of improvement) must be
  equal to 1e-9 (both are exact functions of the scores; the median over runs is
  np.median, since rliable's aggregate_median is a median over tasks);
- interval bounds come from different random streams, so they differ by Monte-Carlo error.
  With B replicates the error of a percentile estimate is about
  sqrt(q(1-q)/B) / f(x_q); for a roughly normal bootstrap distribution of spread s at
  q = 0.025 and B = 10,000 that is 0.027 s, so two independent estimates differ by about
  0.04 s, and by more than 0.15 s (about 4 standard errors) very rarely. The check allows
  0.15 s + 1e-9, with s = the bootstrap spread estimated as (hi - lo) / 3.92, and reports
  the largest deviation seen in units of s.
- the median and the probability of improvement are lumpy: their replicates take few
  distinct values (P(a>b) is a multiple of 1/(n m); a median is an order statistic or the
  mean of two), so when the 2.5 % point of their distribution falls near a jump, the two
  implementations' edges can land one value apart. For these an edge may also differ by
  one such step: 1/(n m) for P(a>b), and for the median the largest gap between adjacent
  scores in the middle half of the sample (beyond it the edges could not move by one
  step). Every such case is printed.

Usage: python3 scripts/check_stats_rliable.py [--pgrl target/release/pgrl] [--reps 10000]
"""
import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from rliable import library as rly
from rliable import metrics

ROOT = Path(__file__).resolve().parent.parent


def make_experiment(dir: Path, name: str, scores, seeds):
    dir.mkdir(parents=True)
    config = json.loads((ROOT / "configs" / "cartpole-reinforce.json").read_text())
    config["name"] = name
    config["runs"] = len(scores)
    (dir / "config.json").write_text(json.dumps(config))
    for k, (score, seed) in enumerate(zip(scores, seeds)):
        run = dir / f"run-{k}"
        run.mkdir()
        # 100 equal returns: the run's last-100 mean is exactly the score.
        (run / "metrics.json").write_text(
            json.dumps({"run": k, "seed": seed, "returns": [float(score)] * 100, "lengths": [10] * 100})
        )


def within(ours, theirs, tol_units, report, label, step=0.0):
    lo, hi = theirs
    s = max((hi - lo) / 3.92, 1e-12)
    edge = max(abs(ours[0] - lo), abs(ours[1] - hi))
    dev = edge / s
    report.append((dev, label, ours, theirs))
    if dev <= tol_units:
        return True
    if edge <= step + 1e-9:
        print(f"  one step apart (lumpy statistic, step {step:.4f}): {label}: pgrl {ours} rliable {list(theirs)}")
        return True
    print(f"FAIL {label}: pgrl {ours} rliable {list(theirs)} ({dev:.3f} s)")
    return False


def median_step(x):
    v = np.sort(x)
    n = len(v)
    middle = v[n // 4: n - n // 4]
    return float(np.max(np.diff(middle))) if len(middle) > 1 else float(np.ptp(v))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pgrl", default=str(ROOT / "target" / "release" / "pgrl"))
    ap.add_argument("--reps", type=int, default=10000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    cases = [(4, 4), (5, 5), (7, 9), (20, 20), (100, 60)]
    failures = 0
    report = []
    tmp = Path(tempfile.mkdtemp(prefix="pgrl-rliable-"))
    try:
        for case, (n, m) in enumerate(cases):
            # CartPole-like scores, capped at the optimum 500 (some runs at it).
            a = np.minimum(rng.normal(470, 40, n).round(2), 500.0)
            b = np.minimum(rng.normal(440, 60, m).round(2), 500.0)
            da, db = tmp / f"a{case}", tmp / f"b{case}"
            make_experiment(da, "a", a, range(n))
            make_experiment(db, "b", b, range(1000, 1000 + m))
            out = subprocess.run(
                [args.pgrl, "compare", str(da), str(db), "--json", "--reps", str(args.reps)],
                check=True, capture_output=True, text=True,
            ).stdout
            got = json.loads(out)
            ea, eb = got["experiments"]
            pair = got["pairs"][0]
            A, B = a.reshape(-1, 1) / 500.0, b.reshape(-1, 1) / 500.0  # normalised by the optimum
            fns = {
                "mean": lambda x: np.array([metrics.aggregate_mean(x)]),
                # rliable's aggregate_median is the median over tasks of the mean over runs
                # (the mean, with one task); pgrl's is the median over runs.
                "median": lambda x: np.array([np.median(x)]),
                "iqm": lambda x: np.array([metrics.aggregate_iqm(x)]),
                "optimality_gap": lambda x: np.array([metrics.aggregate_optimality_gap(x)]),
            }
            for e, X, label in [(ea, A, "a"), (eb, B, "b")]:
                points, cis = rly.get_interval_estimates({label: X}, lambda x: np.concatenate([f(x) for f in fns.values()]), reps=args.reps)
                for i, key in enumerate(fns):
                    ours = e[key]
                    theirs_value = points[label][i] * 500.0
                    theirs_ci = cis[label][:, i] * 500.0
                    if abs(ours["value"] - theirs_value) > 1e-9:
                        print(f"FAIL case n={n}: {label}.{key} = {ours['value']} vs rliable {theirs_value}")
                        failures += 1
                    step = median_step(X[:, 0] * 500.0) if key == "median" else 0.0
                    if not within(ours["ci"], theirs_ci, 0.15, report, f"n={n} {label}.{key}", step):
                        failures += 1
            poi_point, poi_ci = rly.get_interval_estimates(
                {"a,b": [A, B]}, metrics.probability_of_improvement, reps=args.reps
            )
            ours = pair["probability_of_improvement"]
            if abs(ours["value"] - poi_point["a,b"]) > 1e-12:
                print(f"FAIL case n={n}: P(a>b) = {ours['value']} vs rliable {poi_point['a,b']}")
                failures += 1
            theirs = poi_ci["a,b"][:, 0] if poi_ci["a,b"].ndim > 1 else poi_ci["a,b"]
            if not within(ours["ci"], theirs, 0.15, report, f"n={n},m={m} P(a>b)", 1.0 / (n * m)):
                failures += 1
    finally:
        shutil.rmtree(tmp)
    report.sort(reverse=True)
    print(f"{len(report)} intervals compared; largest deviations of an edge, in bootstrap spreads s:")
    for dev, label, ours, theirs in report[:8]:
        print(f"  {dev:6.3f} s  {label}: pgrl [{ours[0]:.4f}, {ours[1]:.4f}]  rliable [{theirs[0]:.4f}, {theirs[1]:.4f}]")
    print("point estimates: equal" if failures == 0 else f"{failures} failure(s)")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
