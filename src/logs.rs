//! A run's logs in the formats other tools read: `progress.csv` (pandas, spreadsheets) and
//! a TensorBoard event file (`tensorboard --logdir checkpoints/<name>`, `wandb sync
//! --sync-tensorboard`). Both are derived from the run's state and rewritten atomically with
//! every checkpoint, so after a kill and a resume they hold exactly the checkpointed
//! episodes, never one twice.

use crate::checkpoint::RunState;
use crate::experiment::{PROGRESS_FILE, TENSORBOARD_FILE};
use crate::tensorboard::{Scalar, encode_events};
use crate::util::write_atomic;
use anyhow::Result;
use std::fmt::Write;
use std::path::Path;

/// The CSV's header: `episode, env_steps, return, length` and the diagnostics the run
/// records (`names`).
pub fn csv_header(names: &[&str]) -> String {
    let mut header = String::from("episode,env_steps,return,length");
    for name in names {
        header.push(',');
        header.push_str(name);
    }
    header
}

/// `progress.csv`: one row per episode (1-based), `env_steps` counted to the episode's end;
/// diagnostics cells are empty for episodes before they were recorded. Numbers are written
/// in Rust's shortest round-trip form, so the CSV holds the same values as `metrics.json`.
pub fn progress_csv(state: &RunState) -> String {
    let names = state.record.diagnostics.names();
    let mut out = csv_header(&names);
    out.push('\n');
    let mut steps = 0u64;
    for (e, (ret, len)) in state
        .record
        .returns
        .iter()
        .zip(&state.record.lengths)
        .enumerate()
    {
        steps += *len as u64;
        let _ = write!(out, "{},{steps},{ret},{len}", e + 1);
        for name in &names {
            out.push(',');
            if let Some(v) = state.record.diagnostics.at(name, e) {
                let _ = write!(out, "{v}");
            }
        }
        out.push('\n');
    }
    out
}

/// The TensorBoard scalars of a run: `episode/return`, `episode/length` and
/// `train/<diagnostic>`, step = the episode's number (1-based, as in `progress.csv`). Wall times are spread evenly over
/// the run's training time ending `now` (per-episode times are not recorded).
pub fn tensorboard_scalars(state: &RunState, now: f64) -> Vec<Scalar> {
    let episodes = state.record.returns.len();
    let start = now - state.record.wall_seconds;
    let wall =
        |e: usize| start + state.record.wall_seconds * (e + 1) as f64 / episodes.max(1) as f64;
    let names = state.record.diagnostics.names();
    let mut scalars = Vec::with_capacity(episodes * (2 + names.len()));
    for e in 0..episodes {
        let mut push = |tag: &str, value: f64| {
            scalars.push(Scalar {
                tag: tag.to_string(),
                step: e as i64 + 1,
                value: value as f32,
                wall_time: wall(e),
            })
        };
        push("episode/return", state.record.returns[e]);
        push("episode/length", state.record.lengths[e] as f64);
        for name in &names {
            if let Some(v) = state.record.diagnostics.at(name, e) {
                push(&format!("train/{name}"), v);
            }
        }
    }
    scalars
}

/// Rewrites the run's `progress.csv` and TensorBoard event file in `run_dir`.
pub fn write_run_logs(run_dir: &Path, state: &RunState) -> Result<()> {
    write_atomic(&run_dir.join(PROGRESS_FILE), progress_csv(state).as_bytes())?;
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    let events = encode_events(
        now - state.record.wall_seconds,
        &tensorboard_scalars(state, now),
    );
    write_atomic(&run_dir.join(TENSORBOARD_FILE), &events)
}
