//! Progress of runs: an indicatif bar per run on a terminal; when stderr is not a terminal
//! (CI logs, `nohup`), a plain line per run every few seconds instead. In a worker process
//! (`worker.rs`) the board forwards [`ProgressEvent`]s to the parent, which draws them.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::io::IsTerminal;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// How often a plain progress line is printed when stderr is not a terminal.
const PLAIN_INTERVAL: Duration = Duration::from_secs(10);

/// How often a worker process forwards a run's progress.
const FORWARD_INTERVAL: Duration = Duration::from_millis(200);

/// What a worker process's board tells the parent's board.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum ProgressEvent {
    Open {
        id: usize,
        label: String,
        done: u64,
        total: u64,
        /// `done` and `total` count env steps (a step budget), not episodes.
        #[serde(default)]
        steps: bool,
    },
    Update {
        id: usize,
        done: u64,
        /// NaN (JSON `null`) before the run's first episode has ended (a rollout run's
        /// first update can come first).
        #[serde(with = "nan_as_null")]
        last100: f64,
        /// Mean policy entropy of the last 100 episodes.
        #[serde(default, with = "nan_as_null")]
        entropy: f64,
        steps_per_second: f64,
    },
    Finish {
        id: usize,
    },
    Line(String),
}

/// An f64 that may be NaN, as JSON: `null` for NaN (JSON has no NaN), and back.
mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// Where a forwarding board sends its events.
pub type ProgressSink = Arc<dyn Fn(ProgressEvent) + Send + Sync>;

/// Shared by the runs of one experiment.
pub struct ProgressBoard {
    multi: Option<MultiProgress>,
    quiet: bool,
    /// Set in a worker process: events go to the parent instead of the terminal.
    forward: Option<ProgressSink>,
    next_id: AtomicUsize,
}

impl ProgressBoard {
    pub fn new(quiet: bool) -> Self {
        let multi = (!quiet && std::io::stderr().is_terminal())
            .then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stderr_with_hz(8)));
        Self {
            multi,
            quiet,
            forward: None,
            next_id: AtomicUsize::new(0),
        }
    }

    /// A board that sends every event to `sink` (a worker process's; see `worker.rs`).
    pub fn forwarding(sink: ProgressSink) -> Self {
        Self {
            multi: None,
            quiet: false,
            forward: Some(sink),
            next_id: AtomicUsize::new(0),
        }
    }

    /// Draws an event forwarded by a worker; `bars` holds that worker's open runs.
    pub fn replay(&self, event: ProgressEvent, bars: &mut HashMap<usize, RunProgress>) {
        match event {
            ProgressEvent::Open {
                id,
                label,
                done,
                total,
                steps,
            } => {
                bars.insert(id, self.run(label, done, total, steps));
            }
            ProgressEvent::Update {
                id,
                done,
                last100,
                entropy,
                steps_per_second,
            } => {
                if let Some(bar) = bars.get_mut(&id) {
                    bar.update(done, last100, entropy, steps_per_second);
                }
            }
            ProgressEvent::Finish { id } => {
                if let Some(bar) = bars.remove(&id) {
                    bar.finish();
                }
            }
            ProgressEvent::Line(line) => self.println(&line),
        }
    }

    /// A progress handle for one run that has `done` of `total` episodes.
    /// With `steps`, `done` and `total` count env steps (a step budget).
    pub fn run(&self, label: String, done: u64, total: u64, steps: bool) -> RunProgress {
        if let Some(sink) = &self.forward {
            let id = self.next_id.fetch_add(1, Ordering::SeqCst);
            sink(ProgressEvent::Open {
                id,
                label: label.clone(),
                done,
                total,
                steps,
            });
            return RunProgress {
                bar: None,
                plain: false,
                label,
                total,
                steps,
                last_line: Instant::now(),
                forward: Some((id, sink.clone())),
                unsent: None,
            };
        }
        let bar = self.multi.as_ref().map(|m| {
            let bar = m.add(ProgressBar::new(total));
            let template = if steps {
                "{prefix:>8} [{bar:30.cyan/blue}] {pos:>7}/{len} steps  {msg}  ETA {eta}"
            } else {
                "{prefix:>8} [{bar:30.cyan/blue}] {pos:>5}/{len} ep  {msg}  ETA {eta}"
            };
            bar.set_style(
                ProgressStyle::with_template(template)
                    .expect("valid template")
                    .progress_chars("=> "),
            );
            bar.set_prefix(label.clone());
            bar.set_position(done);
            bar
        });
        RunProgress {
            bar,
            plain: !self.quiet && self.multi.is_none(),
            label,
            total,
            steps,
            last_line: Instant::now(),
            forward: None,
            unsent: None,
        }
    }

    /// Prints a line above the bars (or plainly).
    pub fn println(&self, line: &str) {
        match (&self.forward, &self.multi) {
            (Some(sink), _) => sink(ProgressEvent::Line(line.to_string())),
            (None, Some(m)) => {
                let _ = m.println(line);
            }
            (None, None) => eprintln!("{line}"),
        }
    }
}

/// One run's progress display.
pub struct RunProgress {
    bar: Option<ProgressBar>,
    plain: bool,
    label: String,
    total: u64,
    /// `total` and the positions count env steps.
    steps: bool,
    last_line: Instant,
    /// In a worker process: the run's id and where its events go.
    forward: Option<(usize, ProgressSink)>,
    /// In a worker process: the last update not yet forwarded (sent by `finish`).
    unsent: Option<(u64, f64, f64, f64)>,
}

impl RunProgress {
    /// Reports `done` episodes (env steps with a step budget), the means of the last 100
    /// returns and policy entropies, and the env-step rate.
    pub fn update(&mut self, done: u64, last100: f64, entropy: f64, steps_per_second: f64) {
        if let Some((id, sink)) = &self.forward {
            if self.last_line.elapsed() >= FORWARD_INTERVAL || done >= self.total {
                self.last_line = Instant::now();
                self.unsent = None;
                sink(ProgressEvent::Update {
                    id: *id,
                    done,
                    last100,
                    entropy,
                    steps_per_second,
                });
            } else {
                self.unsent = Some((done, last100, entropy, steps_per_second));
            }
            return;
        }
        let msg = if last100.is_nan() {
            format!("no episode ended yet  {steps_per_second:>7.0} steps/s")
        } else {
            format!(
                "last-100 mean {last100:>8.2}  entropy {entropy:>5.3}  {:>7.0} steps/s",
                steps_per_second
            )
        };
        if let Some(bar) = &self.bar {
            bar.set_position(done);
            bar.set_message(msg);
        } else if self.plain && (self.last_line.elapsed() >= PLAIN_INTERVAL || done >= self.total) {
            self.last_line = Instant::now();
            let unit = if self.steps { "env steps" } else { "episodes" };
            eprintln!("{}: {done}/{} {unit}, {msg}", self.label, self.total);
        }
    }

    /// Prints a line above the bars (or plainly), as [`ProgressBoard::println`] does.
    pub fn println(&self, line: &str) {
        match (&self.forward, &self.bar) {
            (Some((_, sink)), _) => sink(ProgressEvent::Line(line.to_string())),
            (None, Some(bar)) => bar.println(line),
            (None, None) => eprintln!("{line}"),
        }
    }

    pub fn finish(&self) {
        if let Some((id, sink)) = &self.forward {
            if let Some((done, last100, entropy, steps_per_second)) = self.unsent {
                sink(ProgressEvent::Update {
                    id: *id,
                    done,
                    last100,
                    entropy,
                    steps_per_second,
                });
            }
            sink(ProgressEvent::Finish { id: *id });
        }
        if let Some(bar) = &self.bar {
            bar.finish();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::ProgressEvent;

    /// A progress line before any episode ended (NaN means) crosses the worker pipe: JSON
    /// `null`, read back as NaN (it was "unreadable message from a worker process").
    #[test]
    fn nan_progress_crosses_the_pipe() {
        let event = ProgressEvent::Update {
            id: 3,
            done: 4096,
            last100: f64::NAN,
            entropy: f64::NAN,
            steps_per_second: 1e4,
        };
        let line = serde_json::to_string(&event).unwrap();
        assert!(line.contains("\"last100\":null"), "{line}");
        match serde_json::from_str(&line).unwrap() {
            ProgressEvent::Update {
                last100, entropy, ..
            } => assert!(last100.is_nan() && entropy.is_nan()),
            other => panic!("{other:?}"),
        }
        let finite = r#"{"Update":{"id":1,"done":2,"last100":-77.5,"steps_per_second":3.0}}"#;
        match serde_json::from_str(finite).unwrap() {
            ProgressEvent::Update {
                last100, entropy, ..
            } => assert_eq!((last100, entropy), (-77.5, 0.0)),
            other => panic!("{other:?}"),
        }
    }
}
