#!/usr/bin/env python3
"""Checks that two pgrl binaries train every shipped config to the same metrics, bit for bit
(wall time aside): each config of configs/ and configs/tuned/ (or those given) trained with
`--runs 2` and a short budget by both, every run's metrics.json compared key by key.

    python3 scripts/compare_binaries.py OLD_PGRL NEW_PGRL [--env-steps 6000] [--jobs 2]
        [--set KEY=VALUE ...] [CONFIG ...]

Exit 0 when every run is equal; else the first differing key of each unequal run.
"""
import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ap = argparse.ArgumentParser()
ap.add_argument("old")
ap.add_argument("new")
ap.add_argument("configs", nargs="*")
ap.add_argument("--env-steps", type=int, default=6000)
ap.add_argument("--runs", type=int, default=2)
ap.add_argument("--jobs", type=int, default=2)
ap.add_argument("--set", action="append", default=[])
args = ap.parse_args()

root = Path(__file__).resolve().parent.parent
configs = [Path(c) for c in args.configs] or sorted(
    p for d in ("configs", "configs/tuned") for p in (root / d).glob("*.json")
)


def train(binary, config, out):
    cmd = [binary, "train", "--config", str(config), "--out", str(out), "-q",
           "--runs", str(args.runs), "--env-steps", str(args.env_steps), "-j", str(args.jobs)]
    for s in args.set:
        cmd += ["--set", s]
    done = subprocess.run(cmd, capture_output=True, text=True)
    return done.returncode, done.stderr.strip()


def metrics(out):
    runs = {}
    for m in sorted(out.glob("run-*/metrics.json")):
        record = json.loads(m.read_text())
        record.pop("wall_seconds", None)
        runs[m.parent.name] = record
    return runs


unequal, runs = 0, 0
with tempfile.TemporaryDirectory() as tmp:
    for config in configs:
        outs = [Path(tmp) / side / config.parent.name / config.stem for side in ("old", "new")]
        codes = [train(b, config, o) for b, o in zip((args.old, args.new), outs)]
        if codes[0][0] != codes[1][0]:
            print(f"{config.name}: exit {codes[0][0]} vs {codes[1][0]}: {codes[1][1] or codes[0][1]}")
            unequal += 1
            continue
        if codes[0][0] != 0:
            print(f"{config.name}: skipped, both exit {codes[0][0]}: {codes[0][1][:200]}")
            continue
        a, b = metrics(outs[0]), metrics(outs[1])
        for run in sorted(set(a) | set(b)):
            runs += 1
            if a.get(run) != b.get(run):
                unequal += 1
                keys = [k for k in set(a.get(run, {})) | set(b.get(run, {}))
                        if a.get(run, {}).get(k) != b.get(run, {}).get(k)]
                print(f"{config.name} {run}: differs in {sorted(keys)}")
print(f"{runs} runs of {len(configs)} configs compared: {runs - unequal} equal, {unequal} not")
sys.exit(1 if unequal else 0)
