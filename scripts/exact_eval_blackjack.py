"""Exact greedy expected return of every run of a pgrl Blackjack-v1 experiment.
usage: exact_eval_blackjack.py DIR [DIR...]   (a Python with scripts/requirements.txt and scripts/requirements-onnx.txt installed;
`pgrl` is $PGRL, else pgrl on the PATH, with PGRL_PYTHON set for the bridge)
`pgrl export` each run to ONNX, take the greedy action at every observation (player sum 4..31,
dealer card 1..10, usable ace 0/1; flattened as gymnasium.spaces.flatten does: one-hot 32 + 11 + 2)
and evaluate that policy exactly with blackjack_optimum.solve (the registered rules, sab=True)."""
import glob, json, os, subprocess, sys
import numpy as np
import onnxruntime as ort
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import blackjack_optimum as B

OPT = B.solve(sab=True)[0]
keys = [(s, d, u) for s in range(32) for d in range(11) for u in (0, 1)]
X = np.zeros((len(keys), 45), dtype=np.float32)
for i, (s, d, u) in enumerate(keys):
    X[i, s] = 1; X[i, 32 + d] = 1; X[i, 43 + u] = 1
for dr in sys.argv[1:]:
    dr, _, only = dr.partition(":")
    runs = sorted(int(p.rsplit("-", 1)[1]) for p in glob.glob(os.path.join(dr, "run-*")))
    if only:
        runs = [int(x) for x in only.split(",")]
    vals = []
    for k in runs:
        out = f"/tmp/t35_bj_{os.getpid()}_{k}.onnx"
        subprocess.run([os.environ.get("PGRL", "pgrl"), "export", dr, "--run", str(k), "--out", out],
                       check=True, capture_output=True)
        act = ort.InferenceSession(out).run(["action"], {"observation": X})[0]
        os.remove(out)
        pol = {key: int(a) for key, a in zip(keys, act)}
        v = B.solve(pol, sab=True)[0]
        vals.append(v)
        print(f"{dr} run-{k}: exact greedy {v:.5f} (gap {OPT - v:.5f})")
    vals = np.array(vals)
    print(f"{dr}: exact greedy mean {vals.mean():.5f}, worst {vals.min():.5f}, runs not within 0.01 of "
          f"{OPT:.5f}: {(vals < OPT - 0.01).sum()} of {len(vals)}")
