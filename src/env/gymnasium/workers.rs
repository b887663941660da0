//! How many child processes a run's Gymnasium envs spread over when `env.workers` is unset:
//! one, unless the run has cores to spare and one child would spend long enough stepping
//! all its envs that splitting them pays for the extra hand-overs.
//!
//! Why a rule and not a constant: two children gave 1.34–1.44× on Box2D and MuJoCo and
//! 0.95× on CartPole's light envs (docs/performance.md, "Gymnasium bridge"). Which children
//! step which envs never changes a run's bits (each env is the same Python object stepped
//! with the same actions, whatever process holds it), so the choice may depend on the
//! machine.

use super::process::{kill_and_reap, wait_for_exit};
use super::protocol::SCRIPT;
use std::cell::Cell;
use std::ffi::OsStr;
use std::io::Read;
use std::process::{Command, Stdio};
use std::time::Duration;

/// One child's steps of all its envs below this long (µs) are not worth splitting: about
/// ten pipe round trips on the machines measured.
const SPLIT_ABOVE_MICROS: f64 = 500.0;

/// How long the timing child may take (start-up and `gymnasium.make` included).
const PROBE_TIMEOUT: Duration = Duration::from_secs(60);

thread_local! {
    /// The cores each run trained on this thread may use; 0: not set (all of them).
    static CORES_PER_RUN: Cell<usize> = const { Cell::new(0) };
}

/// Sets the cores each run trained on this thread may use (the trainer sets it for each
/// task: the machine's cores over the runs training at once).
pub fn set_cores_per_run(cores: usize) {
    CORES_PER_RUN.with(|c| c.set(cores));
}

fn cores_per_run() -> usize {
    match CORES_PER_RUN.with(Cell::get) {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
}

/// The rule: one child per `SPLIT_ABOVE_MICROS` of stepping, at most one per core of the
/// run and one per env.
pub fn workers_for(copies: usize, cores: usize, step_micros: f64) -> usize {
    if copies < 2 || cores < 2 || !step_micros.is_finite() {
        return 1;
    }
    let wanted = (copies as f64 * step_micros / SPLIT_ABOVE_MICROS).ceil();
    (wanted as usize).clamp(1, cores.min(copies))
}

/// The children for `copies` envs of `id` on this thread's share of the cores: the env's
/// step timed (CPU time) in a separate child (`gym_bridge.py --time`) when there is a choice. A timing
/// that fails (the real start will say why) gives one child.
pub fn auto_workers(python: &OsStr, id: &str, kwargs: &serde_json::Value, copies: usize) -> usize {
    let cores = cores_per_run();
    if copies < 2 || cores < 2 {
        return 1;
    }
    step_micros(python, id, kwargs).map_or(1, |us| workers_for(copies, cores, us))
}

/// The mean µs of one step of a throwaway copy of the env, from a child of its own.
fn step_micros(python: &OsStr, id: &str, kwargs: &serde_json::Value) -> Option<f64> {
    let mut child = Command::new(python)
        .args(["-c", SCRIPT, "--time", id, &kwargs.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .ok()?;
    if wait_for_exit(&mut child, PROBE_TIMEOUT).is_none() {
        kill_and_reap(&mut child);
        return None;
    }
    let mut line = String::new();
    child.stdout.take()?.read_to_string(&mut line).ok()?;
    let reply: serde_json::Value = serde_json::from_str(line.lines().next()?).ok()?;
    reply["step_us"].as_f64().filter(|us| *us > 0.0)
}

#[cfg(test)]
mod tests {
    use super::workers_for;

    /// The measured cases: CartPole's 8 light envs stay in one child, LunarLander's and
    /// Hopper's 16 go to both cores; one env, one core or a failed timing give one child.
    #[test]
    fn the_rule_splits_only_slow_batches_over_spare_cores() {
        assert_eq!(workers_for(8, 2, 15.0), 1);
        assert_eq!(workers_for(16, 2, 56.0), 2);
        assert_eq!(workers_for(16, 2, 186.0), 2);
        assert_eq!(workers_for(16, 8, 186.0), 6);
        assert_eq!(workers_for(4, 8, 1000.0), 4);
        assert_eq!(workers_for(1, 8, 1000.0), 1);
        assert_eq!(workers_for(16, 1, 186.0), 1);
        assert_eq!(workers_for(16, 2, f64::NAN), 1);
    }
}
