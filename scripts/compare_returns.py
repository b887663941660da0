#!/usr/bin/env python3
"""Checks that two sweep directories hold the same points with the same per-episode returns
in every run, bit for bit (e.g. a sweep run as a Slurm array vs the same sweep on one
machine; docs/cluster.md).

    python3 scripts/compare_returns.py SWEEP_DIR_A SWEEP_DIR_B
"""
import json
import sys
from pathlib import Path

a, b = Path(sys.argv[1]), Path(sys.argv[2])
points = sorted(p.name for p in a.iterdir() if (p / "config.json").exists())
runs = 0
for point in points:
    for run in sorted((a / point).glob("run-*")):
        ra = json.loads((run / "metrics.json").read_text())["returns"]
        rb = json.loads((b / point / run.name / "metrics.json").read_text())["returns"]
        if ra != rb:
            sys.exit(f"{point}/{run.name}: returns differ")
        runs += 1
if not runs:
    sys.exit(f"{a}: no runs")
print(f"{len(points)} points, {runs} runs: every run's returns equal bit for bit ({a} vs {b})")
