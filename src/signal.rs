//! Ctrl-C and SIGTERM: the first one asks every run to stop after its current collection —
//! its envs' episodes (reinforce, actor-critic) or its rollout and update (a2c, ppo) — and
//! no new run, point or trial to start; a collection still going [`EPISODE_GRACE`] later is
//! dropped, its run left at its last checkpoint; a second one exits at once — the last
//! checkpoint stays valid, since checkpoints are written atomically.
//!
//! The handler only stores the signal (nothing else is async-signal-safe); a watcher thread
//! says what happens on stderr. Which signal came decides the exit status: 130 for SIGINT,
//! 143 for SIGTERM, as shells report them.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Once, OnceLock};
use std::time::{Duration, Instant};

/// Set by the first Ctrl-C / SIGTERM (or a worker's parent): stop after the current
/// collection.
pub static STOP: AtomicBool = AtomicBool::new(false);
/// The signal that set [`STOP`] (0: none, or a stop requested by a parent process).
static SIGNAL: AtomicI32 = AtomicI32::new(0);
/// Signals received so far.
static COUNT: AtomicI32 = AtomicI32::new(0);
/// Say on stderr what a signal does.
static VERBOSE: AtomicBool = AtomicBool::new(false);

/// Exit status when SIGINT stopped training (checkpoints written).
pub const EXIT_INTERRUPTED: i32 = 130;
/// Exit status when SIGTERM stopped training (checkpoints written).
pub const EXIT_TERMINATED: i32 = 143;

/// Whether a stop was asked for.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// How long the episodes in progress may run on after a stop before it interrupts them: an
/// env without a time limit (or a Python child that stopped answering) may never end one.
pub const EPISODE_GRACE: Duration = Duration::from_millis(500);

/// Whether a stop came at least [`EPISODE_GRACE`] ago (counted from the first call that saw
/// it): episodes still in progress are then dropped, each run leaving at its last checkpoint,
/// so that resume stays exact.
pub fn interrupt_episodes() -> bool {
    static SEEN_AT: OnceLock<Instant> = OnceLock::new();
    stop_requested() && SEEN_AT.get_or_init(Instant::now).elapsed() >= EPISODE_GRACE
}

/// The error of work a stop interrupted (an env call waiting on its Python child, an
/// episode): the CLI exits 130 / 143 for it, as for any stop, never 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stopped;

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted by a stop signal")
    }
}

impl std::error::Error for Stopped {}

/// Asks every run of this process to stop after its current collection (as a first signal
/// does, without one: a worker whose parent said `stop`).
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}

/// The exit status a stopped command should end with: 143 after SIGTERM, else 130.
pub fn exit_status() -> i32 {
    if SIGNAL.load(Ordering::SeqCst) == libc::SIGTERM {
        EXIT_TERMINATED
    } else {
        EXIT_INTERRUPTED
    }
}

extern "C" fn on_signal(signal: libc::c_int) {
    if COUNT.fetch_add(1, Ordering::SeqCst) >= 1 {
        let code = if signal == libc::SIGTERM {
            EXIT_TERMINATED
        } else {
            EXIT_INTERRUPTED
        };
        const MESSAGE: &[u8] = b"pgrl: second interrupt, exiting now\n";
        // SAFETY: `write` and `_exit` are async-signal-safe.
        unsafe {
            if VERBOSE.load(Ordering::SeqCst) {
                libc::write(2, MESSAGE.as_ptr().cast(), MESSAGE.len());
            }
            libc::_exit(code)
        };
    }
    SIGNAL.store(signal, Ordering::SeqCst);
    STOP.store(true, Ordering::SeqCst);
}

/// Installs the SIGINT / SIGTERM handler (once per process). `verbose`: say on stderr what
/// the first signal does (a worker process leaves that to its parent).
pub fn install_handler(verbose: bool) {
    static INSTALLED: Once = Once::new();
    INSTALLED.call_once(|| {
        VERBOSE.store(verbose, Ordering::SeqCst);
        let handler: extern "C" fn(libc::c_int) = on_signal;
        for signal in [libc::SIGINT, libc::SIGTERM] {
            // SAFETY: the handler only touches atomics and calls `_exit`.
            unsafe {
                let mut action: libc::sigaction = std::mem::zeroed();
                action.sa_sigaction = handler as libc::sighandler_t;
                action.sa_flags = libc::SA_RESTART;
                libc::sigemptyset(&mut action.sa_mask);
                libc::sigaction(signal, &action, std::ptr::null_mut());
            }
        }
        if verbose {
            std::thread::spawn(|| {
                while SIGNAL.load(Ordering::SeqCst) == 0 {
                    std::thread::sleep(Duration::from_millis(50));
                }
                eprintln!(
                    "pgrl: {}: finishing the current episodes and writing checkpoints; nothing new starts (again to exit now)",
                    if SIGNAL.load(Ordering::SeqCst) == libc::SIGTERM {
                        "terminated"
                    } else {
                        "interrupt"
                    }
                );
            });
        }
    });
}
