//! The experiment directory: what every file is called, how it is created, extended and
//! locked. An experiment is a folder holding `config.json` (the resolved config it was made
//! from), one `run-<k>/` per seeded run (`checkpoint.pgrl`, `metrics.json`, logs), and the
//! files derived from the runs (`summary.json`, `eval.json`, `wall.json`).
//!
//! One writer at a time: every command that writes an experiment (or a sweep directory)
//! holds an OS lock on its `.pgrl.lock` ([`DirLock`]); a second writer is refused at once.
//! The lock dies with its process, so a crash never leaves a directory locked.

use crate::config::{Budget, Config};
use crate::error::Refused;
use crate::util::{read_json, write_json_atomic};
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

pub const CONFIG_FILE: &str = "config.json";
pub const SUMMARY_FILE: &str = "summary.json";
pub const METRICS_FILE: &str = "metrics.json";
pub const CHECKPOINT_FILE: &str = "checkpoint.pgrl";
pub const EVAL_FILE: &str = "eval.json";
/// The wall time spent training the experiment (accumulated over resumes).
pub const WALL_FILE: &str = "wall.json";
pub const LOCK_FILE: &str = ".pgrl.lock";
/// Where `resume --force` records each config change it continued a run with.
pub const CONFIG_CHANGES_FILE: &str = "config-changes.jsonl";
/// What the env reported of itself when the experiment trained ([`EnvRecord`]).
pub const ENV_FILE: &str = "env.json";
/// A run's per-episode log as CSV (`logs.rs`).
pub const PROGRESS_FILE: &str = "progress.csv";
/// A run's TensorBoard event file (TensorBoard reads files whose name holds "tfevents").
pub const TENSORBOARD_FILE: &str = "events.out.tfevents.pgrl";

/// `dir/run-<run>`.
pub fn run_dir(dir: &Path, run: usize) -> PathBuf {
    dir.join(format!("run-{run}"))
}

/// The run directories of `dir` (`run-<k>` with a number), sorted by k.
pub fn existing_runs(dir: &Path) -> Result<Vec<(usize, PathBuf)>> {
    let mut runs = Vec::new();
    if !dir.exists() {
        return Ok(runs);
    }
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let path = entry?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().to_string());
        if let Some(k) = name
            .as_deref()
            .and_then(|n| n.strip_prefix("run-"))
            .and_then(|k| k.parse::<usize>().ok())
            && path.is_dir()
        {
            runs.push((k, path));
        }
    }
    runs.sort();
    Ok(runs)
}

/// An exclusive lock on a directory that pgrl writes, held until dropped (or the process
/// ends: it is an OS file lock, not a pid file).
#[derive(Debug)]
pub struct DirLock {
    _file: File,
}

impl DirLock {
    /// Locks `dir` (created if missing) for writing, or refuses in one line naming the
    /// holder's pid. Stale temp files of an earlier writer that was killed are removed.
    pub fn acquire(dir: &Path) -> Result<Self> {
        match Self::try_acquire(dir)? {
            Ok(lock) => Ok(lock),
            Err(who) => Err(Refused(format!(
                "{} is being written by {who}; wait for it to finish or stop it",
                dir.display()
            ))
            .into()),
        }
    }

    /// Locks `dir` as [`DirLock::acquire`] does, or says who holds it (`Err(holder)`) —
    /// for callers that take whatever is free, such as `pgrl tune` claiming trials.
    pub fn try_acquire(dir: &Path) -> Result<std::result::Result<Self, String>> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.join(LOCK_FILE);
        if std::fs::symlink_metadata(&path).is_ok_and(|m| !m.file_type().is_file()) {
            return Err(Refused(format!(
                "the lock {} is not a plain file (a symlink?): pgrl writes it itself; remove it",
                path.display()
            ))
            .into());
        }
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("cannot open the lock {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                let who = if holder.is_empty() {
                    "another pgrl process".to_string()
                } else {
                    format!("another pgrl process (pid {holder})")
                };
                return Ok(Err(who));
            }
            Err(TryLockError::Error(e)) => {
                return Err(e).with_context(|| format!("cannot lock {}", path.display()));
            }
        }
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| write!(file, "{}", std::process::id()))
            .and_then(|()| file.flush())
            .with_context(|| format!("cannot write the lock {}", path.display()))?;
        remove_stale_temp_files(dir)?;
        Ok(Ok(Self { _file: file }))
    }
}

/// Removes the temp files of atomic writes that a killed writer left behind (in `dir` and
/// its run directories); only called under the directory's lock.
fn remove_stale_temp_files(dir: &Path) -> Result<()> {
    let mut dirs = vec![dir.to_path_buf()];
    dirs.extend(existing_runs(dir)?.into_iter().map(|(_, p)| p));
    for d in dirs {
        for entry in
            std::fs::read_dir(&d).with_context(|| format!("cannot list {}", d.display()))?
        {
            let path = entry?.path();
            let is_temp = path
                .file_name()
                .map(|n| n.to_string_lossy())
                .is_some_and(|n| is_temp_file(&n));
            if is_temp && path.is_file() {
                std::fs::remove_file(&path)
                    .with_context(|| format!("cannot remove {}", path.display()))?;
            }
        }
    }
    Ok(())
}

/// The files pgrl writes at the top of an experiment directory (`pgrl plot`'s default
/// image included) and in each run directory: all that `--force` removes.
const EXPERIMENT_FILES: &[&str] = &[
    CONFIG_FILE,
    SUMMARY_FILE,
    EVAL_FILE,
    WALL_FILE,
    CONFIG_CHANGES_FILE,
    ENV_FILE,
    "curves.png",
];
const RUN_FILES: &[&str] = &[
    CHECKPOINT_FILE,
    METRICS_FILE,
    PROGRESS_FILE,
    TENSORBOARD_FILE,
];

/// A temp file of an atomic write (`util::write_atomic`).
fn is_temp_file(name: &str) -> bool {
    name.starts_with('.') && name.contains(".tmp-")
}

/// Refuses (exit 2, naming what is there) a directory that exists, is neither empty nor a
/// pgrl experiment, so that its files — the user's, a sweep's or a study's — are never
/// overwritten or mixed with an experiment's.
pub fn refuse_foreign(dir: &Path) -> Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    if !dir.is_dir() {
        return Err(Refused(format!("{} exists and is not a directory", dir.display())).into());
    }
    if dir.join(CONFIG_FILE).exists() || !existing_runs(dir)?.is_empty() {
        return Ok(());
    }
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n != LOCK_FILE && !is_temp_file(n))
        .collect();
    if names.is_empty() {
        return Ok(());
    }
    names.sort();
    let shown = if names.len() > 3 {
        format!("{}, ... ({} entries)", names[..3].join(", "), names.len())
    } else {
        names.join(", ")
    };
    Err(Refused(format!(
        "{} is neither empty nor a pgrl experiment (it holds {shown}); use another --out",
        dir.display()
    ))
    .into())
}

/// Prepares a new experiment directory (locked by the caller): refuses to overwrite an
/// existing experiment — or run directories that no `config.json` vouches for — unless
/// `force`, and a directory holding anything else; then writes the resolved config.
/// `force` removes only the files pgrl writes (runs included) and returns them, relative to
/// `dir`: the user's own files stay.
pub fn create_experiment(dir: &Path, config: &Config, force: bool) -> Result<Vec<String>> {
    refuse_foreign(dir)?;
    let has_config = dir.join(CONFIG_FILE).exists();
    let runs = existing_runs(dir)?;
    if (has_config || !runs.is_empty()) && !force {
        if has_config {
            return Err(Refused(format!(
                "{} already holds an experiment (use --force to overwrite it, or `pgrl resume {}` to continue it)",
                dir.display(),
                dir.display()
            ))
            .into());
        }
        return Err(Refused(format!(
            "{} holds run directories but no {CONFIG_FILE}, so nothing says what they were trained with (use --force to clear them)",
            dir.display()
        ))
        .into());
    }
    let mut removed = Vec::new();
    if force {
        let remove = |path: &Path, removed: &mut Vec<String>| -> Result<()> {
            if path.is_file() {
                std::fs::remove_file(path)
                    .with_context(|| format!("cannot remove {}", path.display()))?;
                let shown = path.strip_prefix(dir).unwrap_or(path);
                removed.push(shown.display().to_string());
            }
            Ok(())
        };
        for (_, rdir) in runs {
            for name in RUN_FILES {
                remove(&rdir.join(name), &mut removed)?;
            }
            // An empty run directory goes too; one holding other files stays with them.
            let _ = std::fs::remove_dir(&rdir);
        }
        for name in EXPERIMENT_FILES {
            remove(&dir.join(name), &mut removed)?;
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    write_json_atomic(&dir.join(CONFIG_FILE), config)?;
    Ok(removed)
}

/// Creates the experiment directory of `config`, or checks that the existing one was made
/// from the same config (then training continues from its checkpoints). A config that
/// differs only by more episodes extends the experiment (`pgrl reproduce --episodes 500`,
/// then `pgrl reproduce` continues every run to 2000).
pub fn ensure_experiment(dir: &Path, config: &Config) -> Result<()> {
    if dir.join(CONFIG_FILE).exists() {
        let stored = load_experiment_config(dir)?;
        let mut extended = stored.clone();
        extended.episodes = config.episodes;
        extended.env_steps = config.env_steps;
        let longer = match (stored.budget(), config.budget()) {
            (Budget::Episodes(a), Budget::Episodes(b)) => b > a,
            (Budget::EnvSteps(a), Budget::EnvSteps(b)) => b > a,
            _ => false,
        };
        if extended == *config && longer {
            return write_json_atomic(&dir.join(CONFIG_FILE), config);
        }
        if stored != *config {
            return Err(Refused(format!(
                "{} holds an experiment with a different config; move it away or use another --out",
                dir.display()
            ))
            .into());
        }
        return Ok(());
    }
    create_experiment(dir, config, false).map(drop)
}

/// Reads the config of an experiment directory.
pub fn load_experiment_config(dir: &Path) -> Result<Config> {
    let path = dir.join(CONFIG_FILE);
    if !path.exists() {
        let shown = if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        };
        if !shown.exists() {
            return Err(Refused(format!("{} does not exist", shown.display())).into());
        }
        return Err(Refused(format!(
            "{} is not a pgrl experiment (no {CONFIG_FILE})",
            shown.display()
        ))
        .into());
    }
    Config::load(&path)
}

/// `env.json`: what only a made env knows of itself and plots need (a Gymnasium id's
/// registered `reward_threshold`), recorded when the experiment trains so that `pgrl plot`
/// needs no Python.
#[derive(Debug, Default, PartialEq, Serialize, Deserialize)]
struct EnvRecord {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    reward_threshold: Option<f64>,
}

/// Records in `dir` what `shape` knows that the config does not (nothing is written for an
/// env that reports nothing).
pub fn record_env(dir: &Path, shape: &crate::env::EnvShape) -> Result<()> {
    let record = EnvRecord {
        reward_threshold: shape.reward_threshold,
    };
    let path = dir.join(ENV_FILE);
    if record == EnvRecord::default()
        || read_json::<EnvRecord>(&path).ok().as_ref() == Some(&record)
    {
        return Ok(());
    }
    write_json_atomic(&path, &record)
}

/// The reference lines of the experiment in `dir`: its env's own, and a recorded
/// threshold (an unreadable `env.json` draws none).
pub fn references(dir: &Path, config: &Config) -> Vec<crate::env::Reference> {
    let mut refs = config.env.references();
    let recorded = read_json::<EnvRecord>(&dir.join(ENV_FILE)).unwrap_or_default();
    if let Some(value) = recorded.reward_threshold
        && !refs.iter().any(|r| r.value == value)
    {
        refs.push(crate::env::Reference::solved(value));
    }
    refs
}

#[derive(Debug, Default, Serialize, Deserialize)]
struct WallTime {
    wall_seconds: f64,
}

/// The recorded wall time, `None` where `wall.json` is missing, unreadable or garbled:
/// it is bookkeeping for reports, so a damaged one never blocks training (it heals, from
/// the next invocation's time, as `summary.json` heals from the runs).
fn read_wall(path: &Path) -> Option<f64> {
    read_json::<WallTime>(path)
        .ok()
        .map(|t| t.wall_seconds)
        .filter(|s| s.is_finite() && *s >= 0.0)
}

/// Adds `seconds` to the wall time recorded in the experiment directory `dir`.
pub fn add_wall_time(dir: &Path, seconds: f64) -> Result<()> {
    let path = dir.join(WALL_FILE);
    let time = WallTime {
        wall_seconds: read_wall(&path).unwrap_or(0.0) + seconds,
    };
    write_json_atomic(&path, &time)
}

/// The wall time recorded in `dir` (every `train` and `resume` of it together), if any.
pub fn wall_time(dir: &Path) -> Result<Option<f64>> {
    Ok(read_wall(&dir.join(WALL_FILE)))
}
