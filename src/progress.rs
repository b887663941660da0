//! Progress of runs: an indicatif bar per run on a terminal; when stderr is not a terminal
//! (CI logs, `nohup`), a plain line per run every few seconds instead.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// How often a plain progress line is printed when stderr is not a terminal.
const PLAIN_INTERVAL: Duration = Duration::from_secs(10);

/// Shared by the runs of one experiment.
pub struct ProgressBoard {
    multi: Option<MultiProgress>,
    quiet: bool,
}

impl ProgressBoard {
    pub fn new(quiet: bool) -> Self {
        let multi = (!quiet && std::io::stderr().is_terminal())
            .then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stderr_with_hz(8)));
        Self { multi, quiet }
    }

    /// A progress handle for one run that has `done` of `total` episodes.
    pub fn run(&self, label: String, done: usize, total: usize) -> RunProgress {
        let bar = self.multi.as_ref().map(|m| {
            let bar = m.add(ProgressBar::new(total as u64));
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix:>8} [{bar:30.cyan/blue}] {pos:>5}/{len} ep  {msg}  ETA {eta}",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            bar.set_prefix(label.clone());
            bar.set_position(done as u64);
            bar
        });
        RunProgress {
            bar,
            plain: !self.quiet && self.multi.is_none(),
            label,
            total,
            last_line: Instant::now(),
        }
    }

    /// Prints a line above the bars (or plainly).
    pub fn println(&self, line: &str) {
        match &self.multi {
            Some(m) => {
                let _ = m.println(line);
            }
            None => eprintln!("{line}"),
        }
    }
}

/// One run's progress display.
pub struct RunProgress {
    bar: Option<ProgressBar>,
    plain: bool,
    label: String,
    total: usize,
    last_line: Instant,
}

impl RunProgress {
    /// Reports `done` episodes, the mean of the last 100 returns and the env-step rate.
    pub fn update(&mut self, done: usize, last100: f64, steps_per_second: f64) {
        let msg = format!(
            "last-100 mean {last100:>8.2}  {:>7.0} steps/s",
            steps_per_second
        );
        if let Some(bar) = &self.bar {
            bar.set_position(done as u64);
            bar.set_message(msg);
        } else if self.plain && (self.last_line.elapsed() >= PLAIN_INTERVAL || done == self.total) {
            self.last_line = Instant::now();
            eprintln!("{}: {done}/{} episodes, {msg}", self.label, self.total);
        }
    }

    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish();
        }
    }
}
