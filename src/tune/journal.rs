//! The journal of a tuning study: one JSON event per line in `tune-journal.jsonl`, appended
//! under an exclusive OS file lock, so that any number of `pgrl tune` processes — on one
//! machine or many sharing the directory — agree on the trials (as Optuna's JournalStorage).
//! A process killed while appending leaves at most a torn last line, which the next writer
//! cuts off and every reader skips.

use super::space::Params;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

pub const JOURNAL_FILE: &str = "tune-journal.jsonl";

/// How a trial ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialState {
    Complete,
    Pruned,
    Failed,
}

impl TrialState {
    /// The state's name as the journal and `tune.json` write it.
    pub fn name(self) -> &'static str {
        match self {
            TrialState::Complete => "complete",
            TrialState::Pruned => "pruned",
            TrialState::Failed => "failed",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// The trial's parameters (written once, by the first process that needed them).
    Proposed { trial: usize, params: Params },
    /// A process took the trial (it holds the trial directory's lock while it trains).
    Claimed { trial: usize, by: String },
    /// The trial's intermediate value after `episodes` episodes (the pruner's input).
    Reported {
        trial: usize,
        episodes: usize,
        value: f64,
    },
    /// A process stopped training the trial before it ended (a signal); it can be taken again.
    Released { trial: usize, by: String },
    Finished {
        trial: usize,
        state: TrialState,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        value: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        error: Option<String>,
    },
}

impl Event {
    pub fn trial(&self) -> usize {
        match self {
            Event::Proposed { trial, .. }
            | Event::Claimed { trial, .. }
            | Event::Reported { trial, .. }
            | Event::Released { trial, .. }
            | Event::Finished { trial, .. } => *trial,
        }
    }
}

/// The journal file of a study directory.
pub struct Journal {
    path: PathBuf,
}

/// The journal, locked: read it and append to it; unlocked when dropped.
pub struct Locked {
    file: File,
    path: PathBuf,
}

impl Journal {
    pub fn new(dir: &Path) -> Self {
        Self {
            path: dir.join(JOURNAL_FILE),
        }
    }

    /// Waits for the exclusive lock (held only for the moments of reading and appending).
    pub fn lock(&self) -> Result<Locked> {
        let file = OpenOptions::new()
            .read(true)
            .append(true)
            .create(true)
            .open(&self.path)
            .with_context(|| format!("cannot open {}", self.path.display()))?;
        file.lock()
            .with_context(|| format!("cannot lock {}", self.path.display()))?;
        Ok(Locked {
            file,
            path: self.path.clone(),
        })
    }

    /// The events so far, read under the lock.
    pub fn read(&self) -> Result<Vec<Event>> {
        if !self.path.exists() {
            return Ok(Vec::new());
        }
        self.lock()?.events()
    }
}

impl Locked {
    /// Every complete line's event, in order.
    pub fn events(&mut self) -> Result<Vec<Event>> {
        let text = self.text()?;
        let complete = text.rfind('\n').map_or("", |end| &text[..=end]);
        complete
            .lines()
            .enumerate()
            .filter(|(_, line)| !line.trim().is_empty())
            .map(|(i, line)| {
                serde_json::from_str(line).with_context(|| {
                    format!(
                        "{} line {}: not a journal event",
                        self.path.display(),
                        i + 1
                    )
                })
            })
            .collect()
    }

    /// Appends events (one line each) and syncs them to disk.
    pub fn append(&mut self, events: &[Event]) -> Result<()> {
        if events.is_empty() {
            return Ok(());
        }
        // A torn last line (its writer was killed mid-write) is cut off first.
        let text = self.text()?;
        if !text.is_empty() && !text.ends_with('\n') {
            let keep = text.rfind('\n').map_or(0, |end| end + 1);
            self.file.set_len(keep as u64)?;
        }
        let mut lines = String::new();
        for event in events {
            lines.push_str(&serde_json::to_string(event)?);
            lines.push('\n');
        }
        self.file
            .write_all(lines.as_bytes())
            .and_then(|()| self.file.sync_data())
            .with_context(|| format!("cannot append to {}", self.path.display()))
    }

    fn text(&mut self) -> Result<String> {
        let mut text = String::new();
        let limit = crate::util::MAX_STATE_BYTES;
        if self.file.metadata()?.len() > limit {
            anyhow::bail!(
                "{}: larger than the limit of {limit} bytes",
                self.path.display()
            );
        }
        self.file.seek(SeekFrom::Start(0))?;
        (&mut self.file)
            .take(limit)
            .read_to_string(&mut text)
            .with_context(|| format!("cannot read {}", self.path.display()))?;
        Ok(text)
    }
}

impl Drop for Locked {
    fn drop(&mut self) {
        let _ = self.file.unlock();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_round_trip_and_torn_lines_are_cut() {
        let dir = std::env::temp_dir().join(format!("pgrl-journal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let journal = Journal::new(&dir);
        let _ = std::fs::remove_file(dir.join(JOURNAL_FILE));
        let a = Event::Claimed {
            trial: 0,
            by: "me".into(),
        };
        let b = Event::Finished {
            trial: 0,
            state: TrialState::Complete,
            value: Some(1.5),
            error: None,
        };
        journal
            .lock()
            .unwrap()
            .append(std::slice::from_ref(&a))
            .unwrap();
        // A writer killed mid-line.
        std::fs::OpenOptions::new()
            .append(true)
            .open(dir.join(JOURNAL_FILE))
            .unwrap()
            .write_all(b"{\"event\":\"fini")
            .unwrap();
        assert_eq!(journal.read().unwrap(), vec![a.clone()]);
        journal
            .lock()
            .unwrap()
            .append(std::slice::from_ref(&b))
            .unwrap();
        assert_eq!(journal.read().unwrap(), vec![a, b]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
