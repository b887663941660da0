#!/usr/bin/env python3
"""Checks a policy exported by `pgrl export` against its run.

    pgrl export DIR --out policy.onnx --samples samples.json
    python3 scripts/check_onnx.py policy.onnx samples.json [MODEL SAMPLES ...] [--json]

`samples.json` holds what pgrl computed at the observations the run's greedy episodes
visit (and at every gridworld cell): its greedy actions, logits (or mean and log std) and
value estimates. This script runs the exported file under onnxruntime, one batch of all
observations and, for the first 100, one observation per call, and under onnx's
reference evaluator (a second, pure-numpy runtime), after onnx's own checker
(`full_check`, with shape inference), and requires

- the same greedy actions: equal indices (categorical), or box components within 1e-5
  relative (Gaussian: the squash's tanh may differ by an ulp between runtimes);
- logits, means, log stds and values within 1e-5 relative: max |onnx - pgrl| over all
  observations <= 1e-5 * max |pgrl| of that quantity (an element near 0 is a difference of
  terms of the quantity's size, rounded at that size: its own relative error means
  nothing).

Exit status 0 when everything agrees, 1 otherwise; 2 when the inputs cannot be read.
Needs the pinned packages of scripts/requirements-onnx.txt.
"""
import argparse
import json
import sys

import numpy as np

RTOL = 1e-5


def relative_error(got, want):
    """max |got - want| / max |want|."""
    got = np.asarray(got, dtype=np.float64)
    want = np.asarray(want, dtype=np.float64)
    if got.shape != want.shape:
        return float("inf")
    if got.size == 0:
        return 0.0
    return float(np.max(np.abs(got - want)) / max(float(np.max(np.abs(want))), 1e-30))


def compare(name, outputs, expected, discrete):
    """Per-quantity maximal relative errors, and whether all actions agree."""
    report = {}
    action = outputs["action"]
    if discrete:
        want = np.asarray(expected["actions"], dtype=np.int64)
        report["action_mismatches"] = int(np.sum(action != want))
    else:
        want = np.asarray(expected["actions"], dtype=np.float64)
        err = np.abs(action.astype(np.float64) - want)
        tol = RTOL * max(float(np.max(np.abs(want))), 1e-30)
        report["action_mismatches"] = int(np.sum(np.any(err > tol, axis=1)))
        report["action_exact"] = int(
            np.sum(np.all(action == np.asarray(expected["actions"], dtype=np.float32), axis=1))
        )
    for key in ("logits", "mean", "log_std", "value"):
        if key in expected:
            report[key] = relative_error(outputs[key], expected[key])
    report["ok"] = report["action_mismatches"] == 0 and all(
        report[k] <= RTOL for k in ("logits", "mean", "log_std", "value") if k in report
    )
    report["observations"] = len(expected["observations"])
    report["set"] = name
    return report


def check(model_path, samples_path, onnx, ort):
    """The reports of one exported file against its samples."""
    model = onnx.load(model_path)
    with open(samples_path) as f:
        samples = json.load(f)
    onnx.checker.check_model(model, full_check=True)
    meta = {p.key: p.value for p in model.metadata_props}
    discrete = meta.get("pgrl.distribution") == "categorical"
    session = ort.InferenceSession(model_path, providers=["CPUExecutionProvider"])
    names = [o.name for o in session.get_outputs()]
    reference = onnx.reference.ReferenceEvaluator(model)
    reports = []
    sets = [("visited", samples["visited"])]
    if samples.get("grid_cells"):
        sets.append(("grid_cells", samples["grid_cells"]))
    for name, expected in sets:
        obs = np.asarray(expected["observations"], dtype=np.float32)
        batch = dict(zip(names, session.run(None, {"observation": obs})))
        reports.append(compare(f"{name} (onnxruntime, one batch)", batch, expected, discrete))
        first = {k: v[:100] for k, v in expected.items()}
        single = [session.run(None, {"observation": o[None, :]}) for o in obs[:100]]
        single = {n: np.concatenate([s[i] for s in single]) for i, n in enumerate(names)}
        reports.append(compare(f"{name} (onnxruntime, one per call)", single, first, discrete))
        ref = dict(zip(names, reference.run(None, {"observation": obs})))
        reports.append(compare(f"{name} (onnx reference)", ref, expected, discrete))
    return meta, reports


def time_calls(model_path, samples_path, n, ort):
    """Mean µs of `n` single-observation calls, cycling through the visited observations."""
    import time

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(model_path, options, providers=["CPUExecutionProvider"])
    with open(samples_path) as f:
        obs = np.asarray(json.load(f)["visited"]["observations"], dtype=np.float32)
    rows = [o[None, :] for o in obs[: min(len(obs), 1000)]]
    for o in rows[:100]:
        session.run(None, {"observation": o})
    start = time.perf_counter()
    for i in range(n):
        session.run(None, {"observation": rows[i % len(rows)]})
    return (time.perf_counter() - start) / n * 1e6


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="+", metavar="MODEL SAMPLES")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    ap.add_argument("--time", type=int, default=0, metavar="N",
                    help="also time N onnxruntime calls of one observation each (one thread)")
    args = ap.parse_args()
    if len(args.files) % 2:
        print("error: give pairs of MODEL SAMPLES", file=sys.stderr)
        return 2
    try:
        import onnx
        import onnx.reference
        import onnxruntime as ort
    except ImportError as e:
        print(f"error: {e} (pip install -r scripts/requirements-onnx.txt)", file=sys.stderr)
        return 2
    results = []
    for model_path, samples_path in zip(args.files[::2], args.files[1::2]):
        try:
            meta, reports = check(model_path, samples_path, onnx, ort)
        except (OSError, ValueError, KeyError) as e:
            print(f"error: {model_path}, {samples_path}: {e}", file=sys.stderr)
            return 2
        result = {"model": model_path, "metadata": meta, "checks": reports,
                  "ok": all(r["ok"] for r in reports)}
        if args.time:
            result["microseconds_per_call"] = time_calls(model_path, samples_path, args.time, ort)
        results.append(result)
    ok = all(r["ok"] for r in results)
    if args.json:
        print(json.dumps({"ok": ok, "models": results}))
        return 0 if ok else 1
    for result in results:
        meta = result["metadata"]
        print(f"{result['model']}: {meta.get('pgrl.experiment')} run {meta.get('pgrl.run')}, "
              f"{meta.get('pgrl.distribution')}, onnx checker passed")
        for r in result["checks"]:
            errs = ", ".join(
                f"{k} {r[k]:.2e}" for k in ("logits", "mean", "log_std", "value") if k in r
            )
            print(f"  {r['set']}: {r['observations']} observations, "
                  f"{r['action_mismatches']} actions differ; max relative error {errs}"
                  f" -> {'ok' if r['ok'] else 'MISMATCH'}")
        if "microseconds_per_call" in result:
            print(f"  onnxruntime {ort.__version__}, one observation per call, one thread: "
                  f"{result['microseconds_per_call']:.1f} µs per call (mean of {args.time})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
