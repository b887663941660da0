//! The experiment directory: what every file is called, how it is created, extended and
//! locked. An experiment is a folder holding `config.json` (the resolved config it was made
//! from), one `run-<k>/` per seeded run (`checkpoint.pgrl`, `metrics.json`, logs), and the
//! files derived from the runs (`summary.json`, `eval.json`, `wall.json`).
//!
//! One writer at a time: every command that writes an experiment (or a sweep directory)
//! holds an OS lock on its `.pgrl.lock` ([`DirLock`]); a second writer is refused at once.
//! The lock dies with its process, so a crash never leaves a directory locked.

use crate::config::Config;
use crate::util::{Refused, read_json, write_json_atomic};
use anyhow::{Context, Result, bail};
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
        file.set_len(0)?;
        file.rewind()?;
        write!(file, "{}", std::process::id())?;
        file.flush()?;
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
                .is_some_and(|n| n.starts_with('.') && n.contains(".tmp-"));
            if is_temp && path.is_file() {
                std::fs::remove_file(&path)
                    .with_context(|| format!("cannot remove {}", path.display()))?;
            }
        }
    }
    Ok(())
}

/// Prepares a new experiment directory (locked by the caller): refuses to overwrite an
/// existing experiment — or run directories that no `config.json` vouches for — unless
/// `force`, which clears the directory's experiment files, runs included; then writes the
/// resolved config.
pub fn create_experiment(dir: &Path, config: &Config, force: bool) -> Result<()> {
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
    if force {
        for (_, path) in runs {
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("cannot remove {}", path.display()))?;
        }
        for name in [SUMMARY_FILE, CONFIG_FILE, EVAL_FILE, WALL_FILE] {
            let path = dir.join(name);
            if path.exists() {
                std::fs::remove_file(&path)
                    .with_context(|| format!("cannot remove {}", path.display()))?;
            }
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    write_json_atomic(&dir.join(CONFIG_FILE), config)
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
        if extended == *config && config.episodes > stored.episodes {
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
    create_experiment(dir, config, false)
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
            bail!("{} does not exist", shown.display());
        }
        bail!(
            "{} is not a pgrl experiment (no {CONFIG_FILE})",
            shown.display()
        );
    }
    Config::load(&path)
}

#[derive(Debug, Default, Serialize, Deserialize)]
struct WallTime {
    wall_seconds: f64,
}

/// Adds `seconds` to the wall time recorded in the experiment directory `dir`.
pub fn add_wall_time(dir: &Path, seconds: f64) -> Result<()> {
    let path = dir.join(WALL_FILE);
    let mut time: WallTime = if path.exists() {
        read_json(&path)?
    } else {
        WallTime::default()
    };
    time.wall_seconds += seconds;
    write_json_atomic(&path, &time)
}

/// The wall time recorded in `dir` (every `train` and `resume` of it together), if any.
pub fn wall_time(dir: &Path) -> Result<Option<f64>> {
    let path = dir.join(WALL_FILE);
    if !path.exists() {
        return Ok(None);
    }
    Ok(Some(read_json::<WallTime>(&path)?.wall_seconds))
}
