//! What `pgrl sweep` and `pgrl tune` share at the command line: a study is given as its
//! file (a new study, or one to extend) or as its directory (to continue), lives in
//! `checkpoints/<folder>/<name>` unless `--out` says otherwise, can be written out as a
//! Slurm array instead of trained, and says how to continue it when a stop interrupts it.

use crate::error::Refused;
use anyhow::Result;
use std::path::{Path, PathBuf};

/// The kind of study a command runs.
pub struct StudyKind {
    /// The command (`"sweep"`, `"tune"`).
    pub command: &'static str,
    /// How messages name a study of this kind (`"sweep"`, `"study"`).
    pub noun: &'static str,
    /// How messages name it in full (`"sweep"`, `"tuning study"`).
    pub long_noun: &'static str,
    /// The file that marks a study's directory.
    pub spec_file: &'static str,
    /// Where studies of this kind go by default, under `checkpoints/`.
    pub folder: &'static str,
    /// Whether `path` is the directory of a study of this kind.
    pub is_dir: fn(&Path) -> bool,
    /// What the options that change a study apply to (a study's directory refuses them).
    pub overrides: &'static str,
}

/// Where a study comes from.
pub enum Source {
    /// An existing study's directory.
    Dir(PathBuf),
    /// A study file (a new study, or an existing one extended).
    File(PathBuf),
}

impl StudyKind {
    /// Reads what `path` names: the directory of an existing study (which takes no
    /// options that change it, `overridden`, and no other `--out`), or a study file. A
    /// directory that is not such a study is refused.
    pub fn source(&self, path: &Path, out: Option<&Path>, overridden: bool) -> Result<Source> {
        if (self.is_dir)(path) {
            if overridden {
                return Err(Refused(format!(
                    "{} is an existing {}: its settings are fixed ({})",
                    path.display(),
                    self.noun,
                    self.overrides
                ))
                .into());
            }
            if let Some(out) = out
                && out != path
            {
                return Err(Refused(format!(
                    "give either a {} directory or --out, not both",
                    self.noun
                ))
                .into());
            }
            return Ok(Source::Dir(path.to_path_buf()));
        }
        if path.is_dir() {
            return Err(Refused(format!(
                "{} is a directory but not a pgrl {} (no {})",
                path.display(),
                self.long_noun,
                self.spec_file
            ))
            .into());
        }
        Ok(Source::File(path.to_path_buf()))
    }

    /// The directory of a study named `name` read from a file: `--out`, or the default.
    pub fn dir(&self, out: Option<&Path>, name: &str) -> PathBuf {
        out.map_or_else(
            || Path::new("checkpoints").join(self.folder).join(name),
            Path::to_path_buf,
        )
    }

    /// Writes (and shows) the sbatch scripts of a Slurm array of `tasks` tasks running this
    /// study in `dir`, `jobs` CPUs each.
    pub fn write_slurm(
        &self,
        name: &str,
        dir: &Path,
        tasks: usize,
        jobs: Option<usize>,
    ) -> Result<i32> {
        crate::slurm::write_and_show(&crate::slurm::ArrayJob {
            command: self.command,
            name,
            target: dir,
            dir,
            tasks,
            cpus_per_task: jobs.unwrap_or(1),
        })?;
        Ok(0)
    }

    /// After a stop: how to continue, and the signal's exit status.
    pub fn interrupted(&self, dir: &Path) -> i32 {
        eprintln!(
            "interrupted: checkpoints written; continue with `pgrl {} {}`",
            self.command,
            dir.display()
        );
        crate::signal::exit_status()
    }
}
