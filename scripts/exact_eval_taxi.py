"""Exact greedy evaluation of every run of a pgrl Taxi-v4 experiment.
usage: exact_eval_taxi.py DIR [DIR...]   (a Python with scripts/requirements.txt and scripts/requirements-onnx.txt installed;
`pgrl` is $PGRL, else pgrl on the PATH, with PGRL_PYTHON set for the bridge)
Exports each run's policy to ONNX (`pgrl export`), takes the logits at all 500 one-hot
observations, picks the best allowed action (the mask, unless the config has action_mask off;
ties to the lowest index) and evaluates that deterministic policy exactly with taxi_optimum."""
import json, os, subprocess, sys, glob
import numpy as np
import onnxruntime as ort
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import taxi_optimum as T

BIN = os.environ.get("PGRL", "pgrl")
nxt, rew, done, d0, u = T.load()
OPT = float(d0 @ T.optimum(nxt, rew, done, d0)[0])
MASK = np.array([u.action_mask(s) for s in range(500)], dtype=bool)

for d in sys.argv[1:]:
    cfg = json.load(open(os.path.join(d, "config.json")))
    masked = cfg["env"].get("action_mask", "auto") != "off"
    runs = sorted(int(p.rsplit("-", 1)[1]) for p in glob.glob(os.path.join(d, "run-*")))
    vals = []
    for k in runs:
        out = f"/tmp/t35_exact_{os.getpid()}_{k}.onnx"
        subprocess.run([BIN, "export", d, "--run", str(k), "--out", out],
                       check=True, capture_output=True)
        sess = ort.InferenceSession(out)
        logits = sess.run(["logits"], {"observation": np.eye(500, dtype=np.float32)})[0]
        os.remove(out)
        if masked:
            logits = np.where(MASK, logits, -np.inf)
        pi = logits.argmax(axis=1)
        v, unfinished = T.evaluate_policy(pi, nxt, rew, done, d0)
        vals.append(v)
        print(f"{d} run-{k}: exact greedy {v:.4f} (gap {OPT - v:.4f}, unfinished mass {unfinished:.4f})")
    vals = np.array(vals)
    print(f"{d}: exact greedy mean {vals.mean():.4f}, worst {vals.min():.4f}, "
          f"runs not within 0.5 of {OPT:.3f}: {(vals < OPT - 0.5).sum()} of {len(vals)}")
