#!/usr/bin/env python3
"""The validation table (docs/results.md, "On seeds they were not tuned on") from the
directories scripts/validate.sh writes: per config, the mean ± std over runs of each run's
last-100 mean, the worst run, how many runs miss the task's "learned" bar, the last-100 mean
at episode 500, and the greedy figures (greedy.json: `pgrl eval --greedy --json`).

    python3 scripts/validation_table.py checkpoints/validation/*
"""
import json
import statistics
import sys
from pathlib import Path

# A run "fails to learn" below these (issue: Acrobot >= -100, Cat >= 6.5, CartPole >= 450).
BAR = {"acrobot": -100.0, "cat-monsters": 6.5, "cartpole": 450.0}


def row(d: Path) -> str:
    summary = json.loads((d / "summary.json").read_text())
    config = json.loads((d / "config.json").read_text())
    finals = [r["final_mean"] for r in summary["runs"]]
    runs = sorted(d.glob("run-*"), key=lambda p: int(p.name.split("-")[1]))
    at500 = []
    for r in runs:
        returns = json.loads((r / "metrics.json").read_text())["returns"]
        if len(returns) >= 500:
            at500.append(statistics.fmean(returns[400:500]))
    env = summary["env"]
    bar = BAR.get(env)
    below = sum(f < bar for f in finals) if bar is not None else None
    seeds = f"{config['seed']}–{config['seed'] + config['runs'] - 1}"
    greedy = ""
    g = d / "greedy.json"
    if g.exists():
        report = json.loads(g.read_text())
        greedy = f"{report['mean_return']:.2f}"
        off = report.get("reachable_cells_off")
        if off is not None:
            greedy += f"; optimal in every reached cell: {sum(len(o) == 0 for o in off)}/{len(off)}"
    mean, std = statistics.fmean(finals), statistics.pstdev(finals)
    return "| {} | {} | {} | {:.2f} ± {:.2f} | {:.2f} | {} | {} | {} |".format(
        config["name"],
        summary["algorithm"],
        seeds,
        mean,
        std,
        min(finals),
        "–" if below is None else f"{below}/{len(finals)}",
        f"{statistics.fmean(at500):.2f} (worst {min(at500):.2f})" if at500 else "–",
        greedy or "–",
    )


print("| config | algorithm | seeds | final mean ± std | worst run | runs below the bar | last-100 at episode 500 | greedy |")
print("|---|---|---|---:|---:|---:|---:|---|")
for arg in sys.argv[1:]:
    d = Path(arg)
    if (d / "summary.json").exists():
        print(row(d))
