#!/usr/bin/env python3
"""The kill matrix: SIGKILLs at random instants across every algorithm (the Gymnasium
bridge included), each killed training resumed (and killed again, `--kills` times in a
row) until it finishes, then compared with a straight run of the same config.

Usage: scripts/kill_matrix.py --pgrl target/release/pgrl --out /tmp/km \
           [--python target/tmp/gym-venv/bin/python] [--per-config 7] [--kills 2] [--seed 0]

Each config gets sequences until `--per-config` SIGKILLs have landed in it (an instant
drawn after the training ended kills nothing, and the sequence counts as a straight run).

Each SIGKILL goes to the training's whole process group (pgrl, its worker processes and
its Gymnasium children), as a machine losing power would. A sequence passes when every
run's metrics.json (returns, lengths, counters, every diagnostic series) and progress.csv
equal the straight run's, summary.json's curves equal, and `pgrl eval` (the final
policies, acting 5 episodes) prints the same returns. Prints one line per sequence and a
table; exits 1 if any sequence differs.
"""
import argparse, json, os, random, shutil, signal, subprocess, sys, time

BASE = {
    "gamma": 0.99, "runs": 2, "seed": 7, "checkpoint_every": 3,
    "policy": {"hidden": [32]}, "value": {"hidden": [32]},
    "actor_optimizer": {"kind": "adam", "lr": 1e-3},
    "critic_optimizer": {"kind": "adam", "lr": 1e-3},
}
ROLLOUT = {"n_envs": 4, "n_steps": 32}
CONFIGS = {
    "reinforce": {"env": {"name": "cartpole"}, "algorithm": "reinforce", "episodes": 60},
    "actor-critic": {"env": {"name": "cartpole"}, "algorithm": "actor-critic", "episodes": 60},
    "actor-critic-traces": {"env": {"name": "acrobot", "max_episode_steps": 150},
                            "algorithm": "actor-critic-traces", "episodes": 20,
                            "traces": {"lambda_actor": 0.9, "lambda_critic": 0.9}},
    "a2c": {"env": {"name": "cartpole"}, "algorithm": "a2c", "env_steps": 12000, **ROLLOUT,
            "normalize": {"observations": True, "rewards": True}},
    "ppo-pendulum": {"env": {"name": "pendulum"}, "algorithm": "ppo", "env_steps": 12000,
                     **ROLLOUT, "epochs": 4, "minibatches": 4,
                     "policy": {"hidden": [32], "distribution": "gaussian", "squash": "tanh"},
                     "advantage": {"kind": "gae", "lambda": 0.95}},
    "gym-ppo": {"env": {"gymnasium": "CartPole-v1"}, "algorithm": "ppo", "env_steps": 8000,
                **ROLLOUT, "epochs": 2, "minibatches": 4, "gym": True},
    "gym-a2c-pendulum": {"env": {"gymnasium": "Pendulum-v1"}, "algorithm": "a2c",
                         "env_steps": 6000, **ROLLOUT,
                         "policy": {"hidden": [32], "distribution": "gaussian"}, "gym": True},
    "gym-actor-critic": {"env": {"gymnasium": "CartPole-v1"}, "algorithm": "actor-critic",
                         "episodes": 40, "gym": True},
    "actor-critic-4env": {"env": {"name": "acrobot", "max_episode_steps": 120},
                          "algorithm": "actor-critic", "episodes": 24, "n_envs": 4},
    "gym-reinforce-4env": {"env": {"gymnasium": "CartPole-v1"}, "algorithm": "reinforce",
                           "episodes": 60, "n_envs": 4, "gym": True},
}


def run(cmd, env, check=True):
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if check and done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: exit {done.returncode}: {done.stderr.strip()}")
    return done


def fingerprint(pgrl, exp, runs, env):
    """What must be equal to a straight run's, bit for bit."""
    out = {}
    for k in range(runs):
        rdir = os.path.join(exp, f"run-{k}")
        m = json.load(open(os.path.join(rdir, "metrics.json")))
        m.pop("wall_seconds", None)
        out[f"run-{k}/metrics.json"] = m
        out[f"run-{k}/progress.csv"] = open(os.path.join(rdir, "progress.csv")).read()
    s = json.load(open(os.path.join(exp, "summary.json")))
    out["summary"] = {k: s.get(k) for k in ("mean_returns", "std_returns", "diagnostics", "final_mean")}
    out["eval"] = run([pgrl, "eval", "--episodes", "5", "--json", exp], env).stdout
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pgrl", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--python")
    ap.add_argument("--per-config", type=int, default=7)
    ap.add_argument("--max-sequences", type=int, default=20)
    ap.add_argument("--kills", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    shutil.rmtree(args.out, ignore_errors=True)
    os.makedirs(args.out)
    # A copy, so that a rebuild during the matrix does not change the binary under test.
    pgrl = os.path.join(args.out, "pgrl")
    shutil.copy2(args.pgrl, pgrl)
    env = dict(os.environ)
    if args.python:
        env["PGRL_PYTHON"] = os.path.abspath(args.python)
    rows, failed, total_kills = [], 0, 0
    for name, spec in CONFIGS.items():
        if args.only and name not in args.only:
            continue
        spec = dict(spec)
        if spec.pop("gym", False) and not args.python:
            print(f"{name}: skipped (no --python)")
            continue
        config = {"name": name, **BASE, **spec}
        cfg = os.path.join(args.out, f"{name}.json")
        json.dump(config, open(cfg, "w"), indent=1)
        straight = os.path.join(args.out, name, "straight")
        start = time.time()
        run([pgrl, "train", "-q", "-j", "1", "--config", cfg, "--out", straight], env)
        seconds = time.time() - start
        truth = fingerprint(pgrl, straight, config["runs"], env)
        landed = 0
        for seq in range(args.max_sequences):
            if landed >= args.per_config:
                break
            exp = os.path.join(args.out, name, f"seq-{seq}")
            cmd = [pgrl, "train", "-q", "-j", "1", "--config", cfg, "--out", exp]
            instants, kills = [], 0
            while True:
                child = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.PIPE, start_new_session=True)
                if kills < args.kills:
                    at = rng.uniform(0.02, max(0.05, 0.9 * seconds))
                    try:
                        child.wait(timeout=at)
                    except subprocess.TimeoutExpired:
                        os.killpg(child.pid, signal.SIGKILL)
                        child.wait()
                        kills += 1
                        instants.append(round(at, 2))
                        # Killed before config.json was written: the experiment is not
                        # there yet, so it is trained again (into what the kill left).
                        started = os.path.exists(os.path.join(exp, "config.json"))
                        cmd = ([pgrl, "resume", "-q", "-j", "1", exp] if started else
                               [pgrl, "train", "-q", "-j", "1", "--config", cfg, "--out", exp])
                        continue
                _, err = child.communicate()
                if child.returncode != 0:
                    raise RuntimeError(f"{name} seq {seq}: exit {child.returncode}: {err.strip()}")
                break
            total_kills += kills
            landed += kills
            got = fingerprint(pgrl, exp, config["runs"], env)
            differ = [k for k in truth if truth[k] != got[k]]
            ok = not differ
            failed += not ok
            line = f"{name} seq {seq}: {kills} SIGKILL at {instants} s (straight {seconds:.1f} s): {'same' if ok else 'DIFFERS in ' + ', '.join(differ)}"
            print(line, flush=True)
            rows.append((name, seq, kills, instants, ok))
            shutil.rmtree(exp)
    print(f"\n{total_kills} SIGKILLs in {len(rows)} sequences; {len(rows) - failed} resumed bit for bit, {failed} differ")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
