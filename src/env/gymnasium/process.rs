//! The Python child as a process: which interpreter, spawning and probing it, reading its
//! replies with a timeout, its stderr's last lines, reaping it, and pinning a thread and its
//! children to one CPU.

use std::ffi::{OsStr, OsString};
use std::io::{self, BufRead, BufReader};
use std::process::{Child, ChildStderr, ChildStdout, ExitStatus};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// Keeps the training thread and its Python children on one CPU while a bridge env lives.
/// Every step is a round trip over pipes in which one side always waits for the other; on
/// two cores each hand-over waits for an idle core to wake up, which costs several times
/// the step itself (docs/performance.md, "Gymnasium bridge"). The first env of a thread pins it to
/// the CPU it runs on (children inherit the mask); when the thread's last env is dropped,
/// its previous mask comes back, so a short-lived env (the check before training) pins
/// nothing for good. `PGRL_GYMNASIUM_PIN=0` leaves every process free to run on any CPU:
/// faster on machines whose idle cores wake quickly (measure with `pgrl bench`).
pub(super) mod pinning {
    use std::cell::RefCell;
    use std::sync::OnceLock;

    /// `$PGRL_GYMNASIUM_PIN`: `0` turns the pinning off.
    pub const PIN_VAR: &str = "PGRL_GYMNASIUM_PIN";

    pub(super) fn wanted() -> bool {
        static WANTED: OnceLock<bool> = OnceLock::new();
        *WANTED.get_or_init(|| std::env::var_os(PIN_VAR).is_none_or(|v| v != "0"))
    }

    thread_local! {
        /// Bridge envs alive on this thread, and the affinity mask to restore.
        static PINNED: RefCell<(usize, Option<libc::cpu_set_t>)> = const { RefCell::new((0, None)) };
    }

    /// A pin that is undone when dropped (`std::mem::forget` hands it to the env).
    pub struct Pin;

    impl Pin {
        pub fn new() -> Self {
            pin();
            Pin
        }
    }

    impl Drop for Pin {
        fn drop(&mut self) {
            unpin();
        }
    }

    pub(super) fn pin() {
        if !wanted() {
            return;
        }
        PINNED.with(|p| {
            let mut p = p.borrow_mut();
            if p.0 == 0 {
                p.1 = current_mask();
                // SAFETY: plain syscalls on this thread with a mask built here.
                unsafe {
                    let cpu = libc::sched_getcpu();
                    if cpu >= 0 && p.1.is_some() {
                        let mut set: libc::cpu_set_t = std::mem::zeroed();
                        libc::CPU_SET(cpu as usize, &mut set);
                        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
                    }
                }
            }
            p.0 += 1;
        });
    }

    pub fn unpin() {
        if !wanted() {
            return;
        }
        PINNED.with(|p| {
            let mut p = p.borrow_mut();
            p.0 = p.0.saturating_sub(1);
            if p.0 == 0
                && let Some(mask) = p.1.take()
            {
                // SAFETY: restores the mask this thread had.
                unsafe {
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mask);
                }
            }
        });
    }

    pub(super) fn current_mask() -> Option<libc::cpu_set_t> {
        // SAFETY: sched_getaffinity writes at most size_of::<cpu_set_t>() bytes.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            (libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0)
                .then_some(set)
        }
    }
}

/// How long a broken pipe waits for the child's exit status and last stderr line.
pub(super) const EXIT_GRACE: Duration = Duration::from_secs(2);

/// How long pgrl waits for each reply of the child (the handshake included) before it
/// kills it: `$PGRL_GYMNASIUM_TIMEOUT` seconds, default 60.
pub const TIMEOUT_VAR: &str = "PGRL_GYMNASIUM_TIMEOUT";

pub(super) const DEFAULT_TIMEOUT: Duration = Duration::from_secs(60);

pub(super) fn reply_timeout() -> Duration {
    std::env::var(TIMEOUT_VAR)
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .map_or(DEFAULT_TIMEOUT, Duration::from_secs_f64)
}

/// Waits until the child's stdout has bytes (or is closed), at most until `deadline`; a
/// stop ([`crate::signal::interrupt_episodes`]) ends the wait too, as
/// `ErrorKind::Interrupted`.
pub(super) fn wait_readable(fd: std::os::fd::RawFd, deadline: Instant) -> io::Result<()> {
    loop {
        if crate::signal::interrupt_episodes() {
            return Err(io::Error::new(io::ErrorKind::Interrupted, "stopped"));
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(io::Error::new(io::ErrorKind::TimedOut, "no reply"));
        }
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let slice = left.min(Duration::from_millis(100)).as_millis() as libc::c_int;
        // SAFETY: one valid pollfd for the duration of the call.
        let n = unsafe { libc::poll(&mut pfd, 1, slice.max(1)) };
        if n > 0 {
            return Ok(());
        }
        if n < 0 {
            let e = io::Error::last_os_error();
            if e.kind() != io::ErrorKind::Interrupted {
                return Err(e);
            }
        }
    }
}

/// `read_exact` on the child's stdout, each wait for bytes bounded by `timeout`.
pub(super) fn read_timed(
    reader: &mut BufReader<ChildStdout>,
    out: &mut [u8],
    timeout: Duration,
) -> io::Result<()> {
    use std::os::fd::AsRawFd;
    let deadline = Instant::now() + timeout;
    let mut filled = 0;
    while filled < out.len() {
        if reader.buffer().is_empty() {
            wait_readable(reader.get_ref().as_raw_fd(), deadline)?;
        }
        let available = reader.fill_buf()?;
        if available.is_empty() {
            return Err(io::ErrorKind::UnexpectedEof.into());
        }
        let n = available.len().min(out.len() - filled);
        out[filled..filled + n].copy_from_slice(&available[..n]);
        reader.consume(n);
        filled += n;
    }
    Ok(())
}

/// One line of the child's stdout (the handshake), at most 1 MB, bounded by `timeout`.
pub(super) fn read_line_timed(
    reader: &mut BufReader<ChildStdout>,
    timeout: Duration,
) -> io::Result<String> {
    let mut line = Vec::new();
    let mut byte = [0u8; 1];
    while !line.ends_with(b"\n") {
        match read_timed(reader, &mut byte, timeout) {
            Ok(()) => line.push(byte[0]),
            Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => break,
            Err(e) => return Err(e),
        }
        if line.len() > 1 << 20 {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "a handshake line longer than 1 MB",
            ));
        }
    }
    Ok(String::from_utf8_lossy(&line).into_owned())
}

/// The Python to run: `$PGRL_PYTHON` if set and non-empty, else `python3`.
pub fn python_command() -> OsString {
    std::env::var_os("PGRL_PYTHON")
        .filter(|p| !p.is_empty())
        .unwrap_or_else(|| "python3".into())
}

pub(super) fn spawn_error(python: &OsStr, e: &io::Error) -> String {
    match e.kind() {
        io::ErrorKind::NotFound if python == "python3" => {
            "python3 not found (set PGRL_PYTHON)".to_string()
        }
        io::ErrorKind::NotFound => format!(
            "Python interpreter {} not found (check PGRL_PYTHON)",
            python.display()
        ),
        _ => format!("cannot run {}: {e}", python.display()),
    }
}

pub(super) fn stderr_suffix(line: Option<String>) -> String {
    line.map_or_else(String::new, |l| format!("; last stderr line: {l}"))
}

/// The last non-empty line of `bytes`, cleaned.
pub(super) fn last_line(bytes: &[u8]) -> Option<String> {
    bytes
        .split(|&b| b == b'\n')
        .map(clean)
        .rfind(|l| !l.is_empty())
}

/// One printable line: ANSI colour codes (gymnasium's warnings) and control characters
/// dropped, whitespace collapsed, long text cut.
pub(super) fn clean(bytes: &[u8]) -> String {
    const MAX_CHARS: usize = 300;
    let text = String::from_utf8_lossy(bytes);
    let mut out = String::new();
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // CSI sequence: ESC [ parameters final-byte.
            if chars.next() == Some('[') {
                for c in chars.by_ref() {
                    if ('@'..='~').contains(&c) {
                        break;
                    }
                }
            }
        } else if c.is_whitespace() {
            if !out.is_empty() && !out.ends_with(' ') {
                out.push(' ');
            }
        } else if !c.is_control() {
            out.push(c);
        }
    }
    let out = out.trim_end();
    match out.char_indices().nth(MAX_CHARS) {
        Some((i, _)) => format!("{}…", &out[..i]),
        None => out.to_string(),
    }
}

pub(super) fn wait_for_exit(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let start = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Some(status),
            Ok(None) if start.elapsed() < timeout => std::thread::sleep(Duration::from_millis(5)),
            _ => return None,
        }
    }
}

pub(super) fn kill_and_reap(child: &mut Child) {
    let _ = child.kill();
    let _ = child.wait();
}

/// Drains the child's stderr (so that a chatty env never blocks on a full pipe) and keeps
/// its last line for error messages.
pub(super) struct StderrTail {
    /// The last non-empty line, and whether the pipe has closed.
    pub(super) state: Mutex<(Option<String>, bool)>,
    pub(super) closed: Condvar,
}

impl StderrTail {
    pub(super) fn spawn(stderr: ChildStderr) -> io::Result<Arc<Self>> {
        let tail = Arc::new(Self {
            state: Mutex::new((None, false)),
            closed: Condvar::new(),
        });
        let reader_tail = Arc::clone(&tail);
        std::thread::Builder::new()
            .name("gym-stderr".into())
            .spawn(move || reader_tail.drain(stderr))?;
        Ok(tail)
    }

    pub(super) fn drain(&self, stderr: ChildStderr) {
        let mut reader = BufReader::new(stderr);
        let mut line = Vec::new();
        while matches!(reader.read_until(b'\n', &mut line), Ok(n) if n > 0) {
            let text = clean(&line);
            if !text.is_empty() {
                self.lock().0 = Some(text);
            }
            line.clear();
        }
        self.lock().1 = true;
        self.closed.notify_all();
    }

    pub(super) fn lock(&self) -> std::sync::MutexGuard<'_, (Option<String>, bool)> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The last line, once the pipe has closed or `timeout` has passed.
    pub(super) fn last_line(&self, timeout: Duration) -> Option<String> {
        let guard = self.lock();
        let (guard, _) = self
            .closed
            .wait_timeout_while(guard, timeout, |s| !s.1)
            .unwrap_or_else(|e| e.into_inner());
        guard.0.clone()
    }
}
