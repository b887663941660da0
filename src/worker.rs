//! Parallel jobs as worker processes.
//!
//! Why not threads: Burn 0.22's autodiff keeps one process-wide lock (the graph locator in
//! `burn-autodiff/src/runtime/graph.rs`) that the registration of every op takes, and that
//! every backward pass holds while it cleans up its graph. Two training threads of one
//! process therefore mostly wait for each other (measured in docs/performance.md, "Parallel
//! jobs"). Each worker process has its own lock, so `--jobs 2` really uses two cores.
//!
//! Protocol: the parent runs `pgrl worker` (hidden) and writes one [`WorkerJob`] as a JSON
//! line on its stdin; the worker trains it exactly as a thread would (same code, same
//! files: the results do not depend on where a task runs) and writes [`WorkerMessage`]s as
//! JSON lines on stdout: progress events while it trains, then the outcomes. A `stop` line
//! on stdin — or stdin closing, should the parent die — asks it to stop after the current
//! episodes, as a first Ctrl-C does.

use crate::jobs::{Member, RunOutcome, WorkerJob, WorkerMessage};
use crate::metrics::RunFailure;
use crate::progress::ProgressBoard;
use crate::signal;
use anyhow::{Context, Result, bail};
use std::collections::HashMap;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The hidden subcommand that runs as the worker: reads the job, trains it with `train`
/// (`train::train_job`: passed in, so that this module needs nothing of the trainer),
/// reports.
pub fn serve(
    train: impl FnOnce(&WorkerJob, &ProgressBoard) -> Vec<(Member, RunOutcome)>,
) -> Result<i32> {
    let mut stdin = BufReader::new(std::io::stdin());
    let mut line = String::new();
    stdin
        .read_line(&mut line)
        .context("worker: cannot read its job")?;
    let job: WorkerJob = serde_json::from_str(&line).context("worker: bad job")?;
    // Ctrl-C on a terminal reaches the whole process group: stop like the parent does.
    signal::install_handler(false);
    crate::env::gymnasium::silence_warnings();
    std::thread::spawn(move || {
        let mut line = String::new();
        loop {
            line.clear();
            match stdin.read_line(&mut line) {
                Ok(0) | Err(_) => break,
                Ok(_) if line.trim() == "stop" => break,
                Ok(_) => {}
            }
        }
        signal::request_stop();
    });
    let stdout = Arc::new(Mutex::new(std::io::stdout()));
    let send = move |message: &WorkerMessage| {
        let mut out = stdout.lock().expect("no poisoned lock");
        let _ = writeln!(
            out,
            "{}",
            serde_json::to_string(message).expect("messages serialise")
        );
        let _ = out.flush();
    };
    let progress = send.clone();
    let board = ProgressBoard::forwarding(Arc::new(move |event| {
        progress(&WorkerMessage::Progress(event))
    }));
    let outcomes = train(&job, &board);
    send(&WorkerMessage::Outcomes(outcomes));
    Ok(0)
}

/// Trains `job` in a worker process of `exe`, drawing its progress on `board`; a worker
/// that fails leaves each of the task's runs failed with its error.
pub fn train_in_process(
    exe: &Path,
    job: &WorkerJob,
    board: &ProgressBoard,
) -> Vec<(Member, RunOutcome)> {
    run_worker(exe, job, board).unwrap_or_else(|e| {
        job.task
            .members
            .iter()
            .map(|&m| {
                // A stop reached the worker too (Ctrl-C signals the whole process group; a
                // second one ends it at once): its runs stopped at their last checkpoints,
                // which is no failure.
                if signal::stop_requested() {
                    return (m, RunOutcome::NotStarted { run: m.run });
                }
                let outcome = RunOutcome::Failed {
                    failure: RunFailure {
                        run: m.run,
                        episode: 0,
                        error: format!("{e:#}"),
                    },
                    metrics: None,
                };
                (m, outcome)
            })
            .collect()
    })
}

fn run_worker(
    exe: &Path,
    job: &WorkerJob,
    board: &ProgressBoard,
) -> Result<Vec<(Member, RunOutcome)>> {
    let mut child = Command::new(exe)
        .arg("worker")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("cannot start a worker process ({})", exe.display()))?;
    let mut stdin = child.stdin.take().expect("piped stdin");
    writeln!(stdin, "{}", serde_json::to_string(job)?).context("cannot send the job")?;
    let stdout = child.stdout.take().expect("piped stdout");
    // Passes a stop request on; ends when the worker's stdout does (it exited).
    let done = std::sync::atomic::AtomicBool::new(false);
    let outcomes = std::thread::scope(|scope| {
        scope.spawn(|| {
            // A worker that already exited must not kill this process with SIGPIPE when it
            // is told to stop: blocked in this thread, the write fails with EPIPE instead.
            // SAFETY: changes this thread's signal mask only.
            unsafe {
                let mut set: libc::sigset_t = std::mem::zeroed();
                libc::sigemptyset(&mut set);
                libc::sigaddset(&mut set, libc::SIGPIPE);
                libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            }
            while !done.load(Ordering::SeqCst) {
                if signal::stop_requested() {
                    let _ = writeln!(stdin, "stop");
                    let _ = stdin.flush();
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        });
        let mut bars = HashMap::new();
        let mut outcomes = None;
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            // Only the worker's messages come on this pipe (its stderr is the terminal's).
            match serde_json::from_str(&line) {
                Ok(WorkerMessage::Progress(event)) => board.replay(event, &mut bars),
                Ok(WorkerMessage::Outcomes(o)) => outcomes = Some(o),
                Err(e) => board.println(&format!(
                    "pgrl: unreadable message from a worker process: {e}"
                )),
            }
        }
        done.store(true, Ordering::SeqCst);
        outcomes
    });
    let status = child.wait().context("worker process")?;
    match outcomes {
        Some(outcomes) => Ok(outcomes),
        None => bail!(
            "its worker process ended ({status}) before reporting (killed?); its last checkpoint is kept"
        ),
    }
}
