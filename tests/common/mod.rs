//! Helpers shared by the CLI tests: running the real binary, temp dirs, configs.
//!
//! The binary runner and the temp dir are written here instead of taken from assert_cmd
//! and tempfile: those dev-dependencies turn on features of crates Burn shares
//! (`getrandom`, `bitflags`, ...), so the test build and the normal build compiled Burn
//! twice on a fresh machine.
#![allow(dead_code)]

use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Output;

/// The `pgrl` binary this test run built.
pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_pgrl"))
}

pub fn pgrl() -> Cmd {
    Cmd(std::process::Command::new(bin()))
}

/// A command to run once and check (`assert_cmd`'s shape: `.args(..).assert().success()`).
pub struct Cmd(pub std::process::Command);

impl Cmd {
    pub fn arg(mut self, arg: impl AsRef<OsStr>) -> Self {
        self.0.arg(arg);
        self
    }
    pub fn args<I, S>(mut self, args: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: AsRef<OsStr>,
    {
        self.0.args(args);
        self
    }
    pub fn env(mut self, key: impl AsRef<OsStr>, value: impl AsRef<OsStr>) -> Self {
        self.0.env(key, value);
        self
    }
    pub fn env_remove(mut self, key: impl AsRef<OsStr>) -> Self {
        self.0.env_remove(key);
        self
    }
    pub fn current_dir(mut self, dir: impl AsRef<Path>) -> Self {
        self.0.current_dir(dir);
        self
    }
    /// Runs it (stdin closed) and returns its output.
    pub fn output(mut self) -> std::io::Result<Output> {
        self.0.stdin(std::process::Stdio::null()).output()
    }
    /// Runs it (stdin closed) and keeps its output.
    pub fn assert(mut self) -> Assert {
        let output = self
            .0
            .stdin(std::process::Stdio::null())
            .output()
            .expect("the pgrl binary runs");
        Assert(output)
    }
}

/// A finished command's output, checked step by step.
pub struct Assert(pub Output);

impl Assert {
    fn describe(&self) -> String {
        format!(
            "status {:?}\nstdout:\n{}\nstderr:\n{}",
            self.0.status,
            String::from_utf8_lossy(&self.0.stdout),
            String::from_utf8_lossy(&self.0.stderr)
        )
    }
    pub fn success(self) -> Self {
        assert!(
            self.0.status.success(),
            "expected success: {}",
            self.describe()
        );
        self
    }
    pub fn failure(self) -> Self {
        assert!(
            !self.0.status.success(),
            "expected failure: {}",
            self.describe()
        );
        self
    }
    pub fn code(self, code: i32) -> Self {
        assert_eq!(self.0.status.code(), Some(code), "{}", self.describe());
        self
    }
    pub fn get_output(&self) -> &Output {
        &self.0
    }
    /// Asserts that stdout contains `needle`.
    pub fn stdout_contains(self, needle: &str) -> Self {
        let out = String::from_utf8_lossy(&self.0.stdout).to_string();
        assert!(
            out.contains(needle),
            "stdout lacks {needle:?}: {}",
            self.describe()
        );
        self
    }
}

/// A temporary directory, removed when dropped (`tempfile::tempdir`'s shape).
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A fresh temporary directory under the build's temp dir.
pub fn tempdir() -> TempDir {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let root = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    loop {
        let path = root.join(format!(
            "t-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::SeqCst)
        ));
        match std::fs::create_dir_all(&root).and_then(|_| std::fs::create_dir(&path)) {
            Ok(()) => return TempDir(path),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => panic!("cannot create a temp dir under {}: {e}", root.display()),
        }
    }
}

/// A small, fast config (Cat-vs-Monsters, short episodes, small networks).
pub fn tiny_config(algorithm: &str) -> Value {
    json!({
        "name": format!("tiny-{algorithm}"),
        "env": {"name": "cat-monsters", "max_episode_steps": 60},
        "algorithm": algorithm,
        "gamma": 0.925,
        "episodes": 30,
        "runs": 2,
        "seed": 11,
        "policy": {"hidden": [16]},
        "value": {"hidden": [16]},
        "actor_optimizer": {"kind": "adam", "lr": 3e-3},
        "critic_optimizer": {"kind": "adam", "lr": 1e-2},
        "checkpoint_every": 5
    })
}

/// The per-algorithm settings of the small test configs: traces' λs (0.5 each), a2c's and
/// ppo's rollout (5 steps; 16 steps, 2 epochs of 2 minibatches).
pub fn set_algorithm_keys(c: &mut Value, algorithm: &str) {
    match algorithm {
        "actor-critic-traces" => {
            c["traces"] = json!({"lambda_actor": 0.5, "lambda_critic": 0.5});
        }
        "a2c" => c["n_steps"] = 5.into(),
        "ppo" => {
            c["n_steps"] = 16.into();
            c["epochs"] = 2.into();
            c["minibatches"] = 2.into();
        }
        _ => {}
    }
}

/// `pgrl train -q [extra...] --config CFG --out OUT`, which must succeed.
pub fn train_ok(cfg: &Path, out: &Path, extra: &[&str]) {
    pgrl()
        .args(["train", "-q"])
        .args(extra)
        .arg("--config")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .assert()
        .success();
}

/// `pgrl resume -q [extra...] DIR`, which must succeed.
pub fn resume_ok(dir: &Path, extra: &[&str]) {
    pgrl()
        .args(["resume", "-q"])
        .args(extra)
        .arg(dir)
        .assert()
        .success();
}

pub fn write_config(dir: &Path, name: &str, config: &Value) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, serde_json::to_string_pretty(config).unwrap()).unwrap();
    path
}

pub fn read_json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

pub fn returns_of(run_dir: &Path) -> Vec<f64> {
    serde_json::from_value(read_json(&run_dir.join("metrics.json"))["returns"].clone()).unwrap()
}

/// Every file under `dir` with its bytes (to check that nothing changed), except the
/// writers' lock file (it holds the pid of the last writer).
pub fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    if dir.is_dir() {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.file_name().is_some_and(|n| n == ".pgrl.lock") {
                continue;
            }
            if path.is_dir() {
                out.extend(snapshot(&path));
            } else {
                out.insert(path.clone(), std::fs::read(&path).unwrap());
            }
        }
    }
    out
}

/// All parameters of a run's saved networks, as host vectors (the last: a Gaussian policy's
/// log σ vector, empty for other policies).
pub fn saved_weights(exp_dir: &Path, run: usize) -> Vec<Vec<f32>> {
    let config = pgrl::experiment::load_experiment_config(exp_dir).unwrap();
    let (agent, _, _) =
        pgrl::eval::load_agent(&config, &exp_dir.join(format!("run-{run}"))).unwrap();
    let mut out = Vec::new();
    for mlp in [&agent.policy.mlp, &agent.value.mlp] {
        for l in &mlp.layers {
            out.push(pgrl::algo::to_host(l.weight.val()));
            out.push(pgrl::algo::to_host(l.bias.as_ref().unwrap().val()));
        }
    }
    // A Gaussian policy's log σ vector, where it has one.
    out.push(agent.policy.log_std_host());
    // Recurrent networks' memories.
    for memory in [&agent.policy.memory, &agent.value.memory]
        .into_iter()
        .flatten()
    {
        let cell = &memory.cell;
        for layer in &memory.before {
            out.extend([layer.weight.val(), layer.bias.val()].map(pgrl::algo::to_host));
        }
        out.extend(
            [
                cell.input_weight.val(),
                cell.hidden_weight.val(),
                cell.input_bias.val(),
                cell.hidden_bias.val(),
            ]
            .map(pgrl::algo::to_host),
        );
    }
    out
}

/// Episodes recorded in a run's `metrics.json` so far (0 while there is none). It is
/// written with every checkpoint, so it is a marker of how far a running run has got.
pub fn episodes_recorded(run_dir: &Path) -> usize {
    std::fs::read_to_string(run_dir.join("metrics.json"))
        .ok()
        .and_then(|text| serde_json::from_str::<Value>(&text).ok())
        .and_then(|v| v["returns"].as_array().map(Vec::len))
        .unwrap_or(0)
}

/// Waits (at most a minute) until `marker` holds while `child` runs: tests that interrupt
/// training wait for a sign of progress this way (a checkpoint after some episodes), not
/// for a fixed time, which a slow machine would not fill and a fast one would overrun.
pub fn wait_for_marker(child: &mut std::process::Child, marker: impl Fn() -> bool) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while !marker() {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("pgrl exited ({status}) before the marker appeared");
        }
        assert!(
            std::time::Instant::now() < deadline,
            "timed out waiting for the marker"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// Polls `what` every 5 ms until it holds; fails after a minute.
pub fn wait_for(what: impl Fn() -> bool) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while !what() {
        assert!(std::time::Instant::now() < deadline, "timed out");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// SIGINT's and SIGTERM's bits in a `/proc/PID/status` signal mask.
const STOP_SIGNALS: u64 = (1 << (2 - 1)) | (1 << (15 - 1));

/// Whether the `field` mask (`SigCgt`: caught, `SigIgn`: ignored) of process `pid` holds
/// both SIGINT and SIGTERM, read from `/proc` (false if the process is gone).
fn has_stop_signals(pid: u32, field: &str) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|status| {
            let mask = status.lines().find_map(|l| l.strip_prefix(field))?;
            u64::from_str_radix(mask.trim_start_matches(':').trim(), 16).ok()
        })
        .is_some_and(|mask| mask & STOP_SIGNALS == STOP_SIGNALS)
}

/// Whether pgrl process `pid` has installed its stop handler (it catches SIGINT and
/// SIGTERM): the marker a test waits for before it sends a stop signal, instead of a fixed
/// sleep.
pub fn catches_stop_signals(pid: u32) -> bool {
    has_stop_signals(pid, "SigCgt")
}

/// Whether process `pid` ignores SIGINT and SIGTERM (the bridge's Python child does).
pub fn ignores_stop_signals(pid: u32) -> bool {
    has_stop_signals(pid, "SigIgn")
}

/// Starts `pgrl train -q` on `cfg` into `out` with `extra` arguments, as a child to stop
/// with a signal ([`wait_for_marker`], [`interrupt`]).
pub fn spawn_train(cfg: &Path, out: &Path, extra: &[&str]) -> std::process::Child {
    std::process::Command::new(bin())
        .args(["train", "-q"])
        .args(extra)
        .arg("--config")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap()
}

/// Sends `signal` (`"-INT"`, `"-TERM"`) to `child`, then waits (at most a minute) for it
/// to exit.
pub fn stop(child: &mut std::process::Child, signal: &str) -> std::process::ExitStatus {
    let kill = std::process::Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "pgrl did not stop after {signal}"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Sends SIGINT to `child`, then waits (at most a minute) for it to exit.
pub fn interrupt(child: &mut std::process::Child) -> std::process::ExitStatus {
    stop(child, "-INT")
}

/// Interrupt, resume, compare: `cfg` (of `runs` runs) trained straight on one job into
/// `tmp/straight` (once, if not there yet) and on `jobs` into `tmp/split<signal>`, which is
/// stopped by `signal` once every run has recorded `after` episodes (exit 130 for SIGINT,
/// 143 for SIGTERM) and then resumed on `jobs`; every run must have stopped before its end,
/// and end with the straight run's returns and weights, bit for bit. `train_args` go to
/// both trainings. Returns the split experiment.
pub fn stop_resume_matches(
    tmp: &Path,
    cfg: &Path,
    runs: usize,
    after: usize,
    signal: &str,
    train_args: &[&str],
    jobs: &str,
) -> PathBuf {
    let straight = tmp.join("straight");
    let with_jobs = |jobs| [&["--jobs", jobs][..], train_args].concat();
    if !straight.exists() {
        train_ok(cfg, &straight, &with_jobs("1"));
    }
    let split = tmp.join(format!("split{signal}"));
    let mut child = spawn_train(cfg, &split, &with_jobs(jobs));
    let run = |dir: &Path, k: usize| dir.join(format!("run-{k}"));
    wait_for_marker(&mut child, || {
        (0..runs).all(|k| episodes_recorded(&run(&split, k)) >= after)
    });
    let status = stop(&mut child, signal);
    let code = if signal == "-TERM" { 143 } else { 130 };
    assert_eq!(status.code(), Some(code), "{signal}");
    for k in 0..runs {
        let (done, all) = (
            returns_of(&run(&split, k)).len(),
            returns_of(&run(&straight, k)).len(),
        );
        assert!(
            (after..all).contains(&done),
            "{signal}: run {k} stopped after {done} of {all} episodes, not mid-run"
        );
    }
    resume_ok(&split, &["--jobs", jobs]);
    for k in 0..runs {
        assert_eq!(
            returns_of(&run(&straight, k)),
            returns_of(&run(&split, k)),
            "{signal} run {k}"
        );
        assert_eq!(
            weight_bits(&straight, k),
            weight_bits(&split, k),
            "{signal} run {k} weights"
        );
    }
    split
}

/// `TrainOptions` with `jobs` worker processes, the rest default.
pub fn train_options(jobs: usize) -> pgrl::train::TrainOptions {
    pgrl::train::TrainOptions {
        jobs,
        ..pgrl::train::TrainOptions::default()
    }
}

/// Trains `config` in a fresh `dir` in process with `batched` forced on (the runs as one
/// cohort on one job) or off (each run alone); every run's returns.
pub fn train_batched(dir: &Path, config: &pgrl::config::Config, batched: bool) -> Vec<Vec<f64>> {
    let mut c = config.clone();
    c.batched = Some(batched);
    pgrl::experiment::create_experiment(dir, &c, true).unwrap();
    let outcome = pgrl::train::run_experiment(dir, &c, &train_options(1)).unwrap();
    assert!(outcome.failures().is_empty(), "{:?}", outcome.failures());
    run_returns(dir, c.runs)
}

/// The returns of runs 0..runs of an experiment.
pub fn run_returns(dir: &Path, runs: usize) -> Vec<Vec<f64>> {
    (0..runs)
        .map(|k| returns_of(&dir.join(format!("run-{k}"))))
        .collect()
}

/// A run's saved parameters as f32 bit patterns (for bit-for-bit comparisons).
pub fn weight_bits(dir: &Path, run: usize) -> Vec<Vec<u32>> {
    saved_weights(dir, run)
        .into_iter()
        .map(|p| p.into_iter().map(f32::to_bits).collect())
        .collect()
}

/// Runs 0..runs of experiments `a` and `b` are the same: returns, saved weights and the
/// metrics `keys`, bit for bit; and every diagnostic series a run records has one value per
/// episode (those before the first update too).
pub fn same_runs(a: &Path, b: &Path, runs: usize, keys: &[&str]) {
    for k in 0..runs {
        let run = format!("run-{k}");
        assert_eq!(
            returns_of(&a.join(&run)),
            returns_of(&b.join(&run)),
            "{run}"
        );
        assert_eq!(weight_bits(a, k), weight_bits(b, k), "{run} weights");
        let (ma, mb) = (
            read_json(&a.join(&run).join("metrics.json")),
            read_json(&b.join(&run).join("metrics.json")),
        );
        for key in keys {
            assert_eq!(ma[key], mb[key], "{run} {key}");
        }
        let episodes = ma["returns"].as_array().unwrap().len();
        for name in pgrl::diagnostics::NAMES {
            // Series of other algorithms (ppo's, a2c's) or policies (a Gaussian's) are absent.
            let optional = optional_series(name);
            if optional && ma[name].is_null() {
                continue;
            }
            let len = ma[name].as_array().map(Vec::len);
            assert_eq!(len, Some(episodes), "{run} {name}");
        }
    }
}

/// Whether a diagnostic series is recorded only by some algorithms or policies.
fn optional_series(name: &str) -> bool {
    let common = &pgrl::diagnostics::NAMES[..pgrl::diagnostics::COMMON];
    !common.contains(&name)
}

/// Asserts that a command failed with `code` and one line of stderr holding each of
/// `needles`.
pub fn one_line_error(out: &std::process::Output, code: i32, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(code), "{err}");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "one line expected: {err}"
    );
    for n in needles {
        assert!(err.contains(n), "{n:?} not in {err}");
    }
}

/// The venvs of the tests that run Gymnasium envs (tests/gymnasium_bridge.rs and others).
pub struct Pythons {
    /// A venv with the pinned requirements (`scripts/requirements.txt`).
    pub gym: PathBuf,
    /// A venv without gymnasium.
    pub bare: PathBuf,
}

/// The venvs under `target/tmp`: the first test to ask creates them, under a file lock so
/// that concurrent test processes build them once; a marker holding the requirements' text
/// says a venv is complete.
pub fn pythons() -> &'static Pythons {
    // A failed setup is kept (not retried by every test) and reported by each.
    static PYTHONS: std::sync::OnceLock<Result<Pythons, String>> = std::sync::OnceLock::new();
    let setup = PYTHONS.get_or_init(|| {
        std::panic::catch_unwind(|| {
            let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
            std::fs::create_dir_all(dir).unwrap();
            let lock = std::fs::File::create(dir.join("gym-venv.lock")).unwrap();
            lock.lock().unwrap();
            let requirements =
                Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/requirements.txt");
            Pythons {
                gym: ensure_venv(&dir.join("gym-venv"), Some(&requirements)),
                bare: ensure_venv(&dir.join("gym-venv-bare"), None),
            }
        })
        .map_err(|e| {
            let msg = e.downcast_ref::<String>().map(String::as_str);
            msg.or(e.downcast_ref::<&str>().copied())
                .unwrap_or("panic")
                .to_string()
        })
    });
    setup
        .as_ref()
        .unwrap_or_else(|e| panic!("venv setup failed: {e}"))
}

/// An executable script `name` in `dir` with `body` (a fake Python for the bridge).
pub fn script(dir: &Path, name: &str, body: &str) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.join(name);
    std::fs::write(&path, body).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    path
}

/// The venv's python, after (re)creating the venv (with `requirements` installed, or
/// without pip) unless its marker says it is complete.
pub fn ensure_venv(venv: &Path, requirements: Option<&Path>) -> PathBuf {
    let python = if cfg!(windows) {
        venv.join("Scripts/python.exe")
    } else {
        venv.join("bin/python")
    };
    let marker = match requirements {
        Some(path) => std::fs::read_to_string(path).unwrap(),
        None => "no pip".to_string(),
    };
    let marker_file = venv.join("pgrl-marker.txt");
    if std::fs::read_to_string(&marker_file).ok() == Some(marker.clone()) && python.exists() {
        return python;
    }
    let start = std::time::Instant::now();
    if venv.exists() {
        std::fs::remove_dir_all(venv).unwrap();
    }
    let mut create = std::process::Command::new("python3");
    create.args(["-m", "venv"]);
    if requirements.is_none() {
        create.arg("--without-pip");
    }
    run_ok(create.arg(venv));
    if let Some(path) = requirements {
        run_ok(
            std::process::Command::new(&python)
                .args([
                    "-m",
                    "pip",
                    "install",
                    "--disable-pip-version-check",
                    "--no-input",
                ])
                .args(["--quiet", "-r"])
                .arg(path),
        );
    }
    std::fs::write(&marker_file, marker).unwrap();
    eprintln!("{}: set up in {:.1?}", venv.display(), start.elapsed());
    python
}

pub fn run_ok(cmd: &mut std::process::Command) {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{cmd:?}: {e} (the tests need python3 with venv and pip)"));
    assert!(
        out.status.success(),
        "{cmd:?}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}
