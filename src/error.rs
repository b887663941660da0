//! The one kind of user error, and the exit codes of `pgrl`.
//!
//! A [`Refused`] anywhere in an error's chain is input refused before work starts (a bad
//! config, file, directory or flag): exit 2. Any other error is a failure during work (a
//! run that diverged, a damaged checkpoint, a disk that filled): exit 1. A stop by SIGINT /
//! SIGTERM (`signal::Stopped`) exits 130 / 143.

use std::fmt;

/// Exit status of a failure during work.
pub const EXIT_FAILED: i32 = 1;
/// Exit status of input refused before work starts.
pub const EXIT_REFUSED: i32 = 2;

/// The exit codes, as `pgrl --help` and docs/experiments.md list them.
pub const EXIT_CODES_HELP: &str = "Exit status: 0 done; 1 a failure during work (a run \
that diverged, a damaged checkpoint, a write that failed); 2 input refused before work starts (a bad config, \
file, directory or flag: one line on stderr); 130 / 143 stopped by SIGINT / SIGTERM \
(checkpoints saved, resumable).";

/// An error that is the user's input or situation, not a failure: a bad config or file, a
/// directory held by another writer. The CLI exits with status 2 for it (1 otherwise).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refused(pub String);

impl fmt::Display for Refused {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Refused {}

/// `e` as a refusal of input (its message in one line), unless it is one already or a stop.
pub fn refused(e: anyhow::Error) -> anyhow::Error {
    if e.chain()
        .any(|c| c.is::<Refused>() || c.is::<crate::signal::Stopped>())
    {
        e
    } else {
        Refused(format!("{e:#}")).into()
    }
}

/// The exit status of a command that ended with `e` (not a stop: see `signal::exit_status`).
pub fn exit_code(e: &anyhow::Error) -> i32 {
    if e.chain().any(|c| c.is::<Refused>()) {
        EXIT_REFUSED
    } else {
        EXIT_FAILED
    }
}
