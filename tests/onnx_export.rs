//! `pgrl export` and `pgrl::Policy`: a run's policy outside pgrl.
//!
//! Every shipped tuned config (categorical and Gaussian, with and without observation
//! normalisation), plus a squashed Gaussian with a state-dependent log σ and a config with
//! `observation_scale`, is trained briefly (run 0 only: what is exported does not depend on
//! how long a run trained) and exported with `--samples`. Then:
//! - [`Policy::act`] and [`Policy::act_sampled`] take `pgrl eval`'s actions bit for bit;
//! - the file decodes (pgrl's own decoder) to a well-formed opset-17 graph with the
//!   metadata the issue lists, and the samples' gridworld actions are `pgrl eval`'s greedy
//!   policy in every cell;
//! - onnxruntime and onnx's reference evaluator (pinned in scripts/requirements-onnx.txt,
//!   in a venv under target/tmp made as tests/gymnasium_bridge.rs makes its own) give the
//!   same greedy actions at the 10,000 observations and at every gridworld cell, with
//!   logits, means, log σ and v̂ within 1e-5 relative (`scripts/check_onnx.py`), after
//!   onnx's checker;
//! - bad input is refused in one line with exit status 2.

mod common;

use common::pgrl;
use pgrl::env::Action;
use pgrl::eval::{eval_action_rng, eval_env_rng, evaluate_run, play_episode};
use pgrl::onnx::{Dim, Model};
use pgrl::policy::Policy;
use serde_json::Value;
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// A trained experiment: its case's name and directory.
struct Trained {
    name: String,
    dir: PathBuf,
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The configs exported: every tuned one without memory (export refuses recurrent and
/// frame-stacked policies: tests/memory.rs) on a built-in env (a Gymnasium env's policy is
/// the same network; its tuned configs need the bridge's venv and minutes of training), and
/// the variants no tuned config has.
fn cases() -> Vec<(String, String, Vec<String>)> {
    let has_memory = |p: &PathBuf| {
        let text = std::fs::read_to_string(p).unwrap();
        text.contains("\"recurrent\"")
            || text.contains("\"frame_stack\"")
            || text.contains("\"gymnasium\"")
    };
    let mut tuned: Vec<PathBuf> = std::fs::read_dir(root().join("configs/tuned"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json") && !has_memory(p))
        .collect();
    tuned.sort();
    let mut cases: Vec<(String, String, Vec<String>)> = tuned
        .iter()
        .map(|p| {
            let name = p.file_stem().unwrap().to_string_lossy().to_string();
            (name, p.display().to_string(), Vec::new())
        })
        .collect();
    let continuous = root().join("configs/tuned/mountaincar-continuous-ppo.json");
    cases.push((
        "squashed-state-dependent".into(),
        continuous.display().to_string(),
        vec![
            "--set".into(),
            "policy.squash=\"tanh\"".into(),
            "--set".into(),
            "policy.log_std.state_dependent=true".into(),
        ],
    ));
    cases.push((
        "observation-scale".into(),
        root()
            .join("configs/mountaincar-actor-critic.json")
            .display()
            .to_string(),
        Vec::new(),
    ));
    cases
}

/// Every case trained once per test process (a few seconds in all), into target/tmp.
fn trained() -> &'static [Trained] {
    static TRAINED: OnceLock<Vec<Trained>> = OnceLock::new();
    TRAINED.get_or_init(|| {
        let base = Path::new(env!("CARGO_TARGET_TMPDIR")).join("onnx-export-runs");
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir_all(&base).unwrap();
        cases()
            .into_iter()
            .map(|(name, config, extra)| {
                let dir = base.join(&name);
                let text = std::fs::read_to_string(&config).unwrap();
                let budget: &[&str] = if text.contains("\"env_steps\"") {
                    &["--env-steps", "1"]
                } else {
                    &["--episodes", "3"]
                };
                pgrl()
                    .args(["train", "-c", &config, "--runs", "1", "-o"])
                    .arg(&dir)
                    .args(budget)
                    .args(&extra)
                    .assert()
                    .success();
                Trained { name, dir }
            })
            .collect()
    })
}

fn find(name: &str) -> &'static Trained {
    trained().iter().find(|t| t.name == name).unwrap()
}

/// Greedy episodes played with `Policy::act` on the policy's own env: the actions and
/// returns, with the env's initial states from `pgrl eval --seed seed`'s stream.
fn play_with_policy(
    policy: &Policy,
    episodes: usize,
    seed: u64,
    greedy: bool,
) -> (Vec<Action>, Vec<f64>) {
    let mut env = policy.make_env().unwrap();
    let mut env_rng = eval_env_rng(seed);
    let mut action_rng = eval_action_rng(seed);
    let (mut actions, mut returns) = (Vec::new(), Vec::new());
    for _ in 0..episodes {
        let mut obs = env.reset(&mut env_rng).unwrap();
        let mut ret = 0.0;
        loop {
            let action = if greedy {
                policy.act(&obs).unwrap()
            } else {
                policy.act_sampled(&obs, &mut action_rng).unwrap()
            };
            let step = env.act(&action).unwrap();
            actions.push(action);
            ret += step.reward;
            obs = step.observation;
            if step.terminated || step.truncated {
                break;
            }
        }
        returns.push(ret);
    }
    (actions, returns)
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// `Policy::act` is `pgrl eval --greedy` and `Policy::act_sampled` is `pgrl eval`, step for
/// step and bit for bit, on every exported config.
#[test]
fn policy_acts_as_eval_bit_for_bit() {
    for t in trained() {
        let policy = Policy::load(&t.dir).unwrap();
        let run_dir = t.dir.join("run-0");
        assert_eq!(policy.run_dir(), run_dir);
        let config = policy.config().clone();
        for greedy in [true, false] {
            let (episodes, seed) = (3, 7);
            let eval = evaluate_run(&config, &run_dir, episodes, greedy, seed).unwrap();
            let (actions, returns) = play_with_policy(&policy, episodes, seed, greedy);
            assert_eq!(
                bits(&returns),
                bits(&eval.returns),
                "{} greedy {greedy}",
                t.name
            );
            // eval's own episode loop, step by step.
            let (agent, _, _) = pgrl::eval::load_agent(&config, &run_dir).unwrap();
            let inference = agent.inference_policy();
            let device = agent.device.clone().without_autodiff();
            let mut env = config.env.make().unwrap();
            let (mut env_rng, mut action_rng) = (eval_env_rng(seed), eval_action_rng(seed));
            let mut eval_actions = Vec::new();
            for _ in 0..episodes {
                play_episode(
                    env.as_mut(),
                    &inference,
                    &device,
                    greedy,
                    &mut env_rng,
                    &mut action_rng,
                    |m, _| {
                        eval_actions.extend(m.action.cloned());
                        Ok(())
                    },
                )
                .unwrap();
            }
            assert_eq!(actions, eval_actions, "{} greedy {greedy}", t.name);
        }
        // The gridworld's greedy policy, cell by cell.
        if let Some(world) = config.env.grid_world() {
            let eval = evaluate_run(&config, &run_dir, 1, true, 0).unwrap();
            let n = world.num_cells();
            let cells: Vec<Option<usize>> = (0..n)
                .map(|i| {
                    world.cell_type(i).is_decision().then(|| {
                        let mut onehot = vec![0.0f32; n];
                        onehot[i] = 1.0;
                        policy.greedy_index(&onehot).unwrap().unwrap()
                    })
                })
                .collect();
            assert_eq!(Some(cells), eval.grid_policy, "{}", t.name);
        }
        let wrong = vec![0.0f32; policy.observation_dim() + 1];
        let err = policy.act(&wrong).unwrap_err().to_string();
        assert!(err.contains("components"), "{err}");
    }
}

/// Every node reads only the graph's input, its constants and earlier nodes' outputs, and
/// the declared outputs are all computed: a well-formed graph in topological order.
fn check_graph(model: &Model, what: &str) {
    let graph = &model.graph;
    let mut known: HashSet<&str> = graph.inputs.iter().map(|i| i.name.as_str()).collect();
    let mut names = HashSet::new();
    for init in &graph.initializers {
        assert!(
            names.insert(init.name.as_str()),
            "{what}: {} twice",
            init.name
        );
        known.insert(&init.name);
    }
    for node in &graph.nodes {
        for input in &node.inputs {
            assert!(
                known.contains(input.as_str()),
                "{what}: {} reads {input} before it is made",
                node.name
            );
        }
        for output in &node.outputs {
            assert!(known.insert(output), "{what}: {output} made twice");
        }
    }
    for output in &graph.outputs {
        assert!(
            known.contains(output.name.as_str()),
            "{what}: output {} not computed",
            output.name
        );
    }
}

/// The exported files: decodable, opset 17, with the metadata and outputs; the
/// gridworld samples are eval's greedy policy; and onnxruntime agrees with pgrl.
#[test]
fn exported_files_agree_with_pgrl_under_onnxruntime() {
    let out = common::tempdir();
    let mut pairs = Vec::new();
    for t in trained() {
        let model_path = out.path().join(format!("{}.onnx", t.name));
        let samples_path = out.path().join(format!("{}.json", t.name));
        pgrl()
            .arg("export")
            .arg(&t.dir)
            .args(["--run", "0", "--out"])
            .arg(&model_path)
            .arg("--samples")
            .arg(&samples_path)
            .assert()
            .success();
        let model = Model::decode(&std::fs::read(&model_path).unwrap()).unwrap();
        assert!(model.opsets.contains(&(String::new(), 17)), "{}", t.name);
        check_graph(&model, &t.name);
        for key in [
            "pgrl.env",
            "pgrl.env_title",
            "pgrl.observation_space",
            "pgrl.action_space",
            "pgrl.algorithm",
            "pgrl.version",
            "pgrl.config_hash",
        ] {
            assert!(
                model.metadata_value(key).is_some_and(|v| !v.is_empty()),
                "{}: {key}",
                t.name
            );
        }
        let policy = Policy::load(&t.dir).unwrap();
        assert_eq!(
            model.metadata_value("pgrl.config_hash"),
            Some(pgrl::export::config_hash(policy.config()).as_str())
        );
        let input = &model.graph.inputs[0];
        assert_eq!(input.name, "observation");
        assert_eq!(input.shape[1], Dim::Fixed(policy.observation_dim() as i64));
        let outputs: Vec<&str> = model
            .graph
            .outputs
            .iter()
            .map(|o| o.name.as_str())
            .collect();
        let gaussian = model.metadata_value("pgrl.distribution") == Some("gaussian");
        let want: &[&str] = if gaussian {
            &["action", "mean", "log_std", "value"]
        } else {
            &["action", "logits", "value"]
        };
        assert_eq!(outputs, want, "{}", t.name);
        let samples: Value =
            serde_json::from_str(&std::fs::read_to_string(&samples_path).unwrap()).unwrap();
        assert!(samples["visited"]["observations"].as_array().unwrap().len() >= 10_000);
        if policy.config().env.grid_world().is_some() {
            let eval = pgrl()
                .arg("eval")
                .arg(&t.dir)
                .args(["--greedy", "--episodes", "1", "--json"])
                .assert()
                .success();
            let report: Value = serde_json::from_slice(&eval.get_output().stdout).unwrap();
            let greedy: Vec<Value> = report["runs"][0]["grid_policy"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|a| !a.is_null())
                .cloned()
                .collect();
            assert_eq!(
                &greedy,
                samples["grid_cells"]["actions"].as_array().unwrap(),
                "{}",
                t.name
            );
        }
        pairs.push(model_path);
        pairs.push(samples_path);
    }
    let Some(python) = onnx_python() else {
        eprintln!("skipped the onnxruntime check: no python3 with venv");
        return;
    };
    let check = std::process::Command::new(python)
        .arg(root().join("scripts/check_onnx.py"))
        .args(&pairs)
        .arg("--json")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&check.stdout);
    let report: Value = serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("{e}: {stdout}\n{}", String::from_utf8_lossy(&check.stderr)));
    let models = report["models"].as_array().unwrap();
    assert_eq!(models.len(), trained().len());
    for m in models {
        for c in m["checks"].as_array().unwrap() {
            assert_eq!(c["action_mismatches"], 0, "{}: {c}", m["model"]);
            assert_eq!(c["ok"], true, "{}: {c}", m["model"]);
        }
    }
    let grids = models.iter().filter(|m| {
        m["checks"]
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c["set"].as_str().unwrap().starts_with("grid_cells"))
    });
    assert!(
        grids.count() >= 2,
        "the gridworld configs were checked cell by cell"
    );
    assert!(check.status.success(), "{stdout}");
}

/// The venv with scripts/requirements-onnx.txt, or `None` where the machine has no
/// `python3` at all (CI and developers' machines have it, with PyPI: there a failing setup
/// fails the test).
fn onnx_python() -> Option<PathBuf> {
    let has_python = std::process::Command::new("python3")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_python {
        return None;
    }
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    std::fs::create_dir_all(dir).unwrap();
    let lock = std::fs::File::create(dir.join("onnx-venv.lock")).unwrap();
    lock.lock().unwrap();
    Some(common::ensure_venv(
        &dir.join("onnx-venv"),
        Some(&root().join("scripts/requirements-onnx.txt")),
    ))
}

/// One line on stderr, exit status 2, and nothing written.
fn refused(args: &[&str], dir: &Path, out: &Path, needle: &str) {
    let result = pgrl()
        .arg("export")
        .arg(dir)
        .args(args)
        .arg("--out")
        .arg(out)
        .assert()
        .code(2);
    let stderr = String::from_utf8_lossy(&result.get_output().stderr).to_string();
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    assert!(stderr.contains(needle), "{needle}: {stderr}");
    assert!(!out.is_file(), "{} was written", out.display());
}

#[test]
fn bad_exports_are_refused_in_one_line() {
    let tmp = common::tempdir();
    let trained = &find("cartpole-ppo").dir;
    let out = tmp.path().join("policy.onnx");
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    refused(&[], &empty, &out, "no trained run");
    refused(&[], &tmp.path().join("missing"), &out, "not a directory");
    // An experiment whose run has metrics but no checkpoint.
    let broken = tmp.path().join("broken");
    std::fs::create_dir_all(broken.join("run-0")).unwrap();
    std::fs::copy(trained.join("config.json"), broken.join("config.json")).unwrap();
    std::fs::copy(
        trained.join("run-0/metrics.json"),
        broken.join("run-0/metrics.json"),
    )
    .unwrap();
    refused(&[], &broken, &out, "no checkpoint");
    refused(&["--run", "3"], trained, &out, "--run 3");
    std::fs::create_dir_all(tmp.path().join("bare/run-0")).unwrap();
    refused(&[], &tmp.path().join("bare/run-0"), &out, "no trained run");
    refused(&["--run", "1"], &trained.join("run-0"), &out, "--run 1");
    refused(
        &[],
        trained,
        &tmp.path().join("no/such/dir/p.onnx"),
        "--out: directory",
    );
    refused(&[], trained, tmp.path(), "is a directory");
    let samples_missing = tmp.path().join("nowhere/s.json");
    refused(
        &["--samples", samples_missing.to_str().unwrap()],
        trained,
        &out,
        "--samples: directory",
    );
    assert!(!out.exists());
    // A run directory exports its own run.
    pgrl()
        .arg("export")
        .arg(trained.join("run-0"))
        .arg("--out")
        .arg(&out)
        .assert()
        .success()
        .stdout_contains("run 0");
    assert!(Model::decode(&std::fs::read(&out).unwrap()).is_ok());
}
