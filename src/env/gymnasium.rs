//! Any Gymnasium environment with discrete or box (continuous) actions, run in a Python
//! child process.
//!
//! A [`GymnasiumEnv`] runs in a Python child (`$PGRL_PYTHON`, else `python3`) on the
//! embedded `scripts/gym_bridge.py`, driven over the child's stdin/stdout in a small binary
//! protocol (specified at the top of the script). A run's envs share one child, which holds
//! a copy of the env for each ([`GymnasiumEnv::start_many`]): a reset is one round trip,
//! and the steps of all the copies ([`act_all`](super::act_all)) are one round trip too.
//! Every reset draws one `u64` from the caller's RNG and passes it unchanged as
//! `env.reset(seed=…)`, so a seeded run is reproducible and resumes exactly.
//!
//! Nothing waits on a child that has died: a closed pipe turns into an error naming the
//! exit status and the child's last stderr line, and every later call repeats it.

use super::{Action, ActionSpace, Env, Image, Step, box_env_step, check_action, check_box_action};
use anyhow::{anyhow, bail};
use rand::Rng;
use serde::Deserialize;
use std::ffi::{OsStr, OsString};
use std::io::{self, BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStderr, ChildStdin, ChildStdout, Command, ExitStatus, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// The child's source, embedded so that an installed binary works from any directory.
const SCRIPT: &str = include_str!("../../scripts/gym_bridge.py");

/// Keeps the training thread and its Python children on one CPU while a bridge env lives.
/// Every step is a round trip over pipes in which one side always waits for the other; on
/// two cores each hand-over waits for an idle core to wake up, which costs several times
/// the step itself (docs/performance.md, "Gymnasium bridge"). The first env of a thread pins it to
/// the CPU it runs on (children inherit the mask); when the thread's last env is dropped,
/// its previous mask comes back, so a short-lived env (the check before training) pins
/// nothing for good. `PGRL_GYMNASIUM_PIN=0` leaves every process free to run on any CPU:
/// faster on machines whose idle cores wake quickly (measure with `pgrl bench`).
mod pinning {
    use std::cell::RefCell;
    use std::sync::OnceLock;

    /// `$PGRL_GYMNASIUM_PIN`: `0` turns the pinning off.
    pub const PIN_VAR: &str = "PGRL_GYMNASIUM_PIN";

    fn wanted() -> bool {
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

    fn pin() {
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

    fn current_mask() -> Option<libc::cpu_set_t> {
        // SAFETY: sched_getaffinity writes at most size_of::<cpu_set_t>() bytes.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            (libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0)
                .then_some(set)
        }
    }
}

/// What [`Env::max_episode_steps`] reports for an env registered without a time limit:
/// large, yet far enough from `usize::MAX` that arithmetic on it cannot overflow.
pub const NO_TIME_LIMIT: usize = u32::MAX as usize;

/// The most values an observation may have (the networks' input layer grows with it).
pub const MAX_OBSERVATION_DIM: usize = 65_536;

/// How long a broken pipe waits for the child's exit status and last stderr line.
const EXIT_GRACE: Duration = Duration::from_secs(2);

/// The step cap of an env registered without a time limit (and given none in `kwargs` or
/// `env.max_episode_steps`), so that an episode always ends; one warning line says so.
pub const DEFAULT_MAX_EPISODE_STEPS: usize = 10_000;

/// How long pgrl waits for each reply of the child (the handshake included) before it
/// kills it: `$PGRL_GYMNASIUM_TIMEOUT` seconds, default 60.
pub const TIMEOUT_VAR: &str = "PGRL_GYMNASIUM_TIMEOUT";
const DEFAULT_TIMEOUT: Duration = Duration::from_secs(60);

fn reply_timeout() -> Duration {
    std::env::var(TIMEOUT_VAR)
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .map_or(DEFAULT_TIMEOUT, Duration::from_secs_f64)
}

/// Waits until the child's stdout has bytes (or is closed), at most until `deadline`; a
/// stop ([`crate::signal::interrupt_episodes`]) ends the wait too, as
/// `ErrorKind::Interrupted`.
fn wait_readable(fd: std::os::fd::RawFd, deadline: Instant) -> io::Result<()> {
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
fn read_timed(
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
fn read_line_timed(reader: &mut BufReader<ChildStdout>, timeout: Duration) -> io::Result<String> {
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

/// Checks that `python` runs and imports gymnasium; returns gymnasium's version, or the
/// one-line reason why not (the same wording [`GymnasiumEnv::start`] would fail with).
pub fn probe(python: impl AsRef<OsStr>) -> Result<String, String> {
    let python = python.as_ref();
    let output = Command::new(python)
        .args(["-c", SCRIPT, "--probe"])
        .stdin(Stdio::null())
        .output()
        .map_err(|e| spawn_error(python, &e))?;
    let stdout = String::from_utf8_lossy(&output.stdout);
    match stdout.lines().next() {
        Some(line) => parse_handshake(line, python).map(|h| h.gymnasium),
        None => Err(format!(
            "{} exited before the handshake ({}){}",
            python.display(),
            output.status,
            stderr_suffix(last_line(&output.stderr))
        )),
    }
}

/// One Python child and its pipes, shared by the [`GymnasiumEnv`]s started with it (its
/// copies of the env, told apart by their index in every request); the last of them to go
/// kills and reaps it.
struct Bridge {
    id: String,
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    stderr: Arc<StderrTail>,
    observation_dim: usize,
    /// Reply bytes after the status byte, reused across replies.
    buf: Vec<u8>,
    /// Set once the child is gone: the error every later call returns.
    dead: Option<String>,
    /// How long each reply may take.
    timeout: Duration,
    /// Steps sent by [`Env::send_action`], written as one batch when the first of their
    /// replies is awaited, and the envs they are for, in order.
    batch: Vec<u8>,
    batched: Vec<u32>,
    /// The batch's replies, by env.
    replies: Vec<Option<StepReply>>,
}

/// A step's reply: the observation and the 10 bytes after it (reward, flags), or what the
/// env raised.
type StepReply = Result<(Vec<f32>, [u8; 10]), String>;

/// A request: the command, its argument, the env it is for, then the payload.
fn request(out: &mut Vec<u8>, cmd: u8, arg: u64, index: u32, payload: &[u8]) {
    out.push(cmd);
    out.extend_from_slice(&arg.to_le_bytes());
    out.extend_from_slice(&index.to_le_bytes());
    out.extend_from_slice(payload);
}

impl Bridge {
    /// One request and its reply: the observation, or what the env raised.
    fn call(
        &mut self,
        cmd: u8,
        arg: u64,
        index: u32,
        extra: usize,
        what: &str,
    ) -> anyhow::Result<Vec<f32>> {
        self.check_alive()?;
        let mut bytes = Vec::with_capacity(13);
        request(&mut bytes, cmd, arg, index, &[]);
        if let Err(e) = self.stdin.write_all(&bytes) {
            return Err(self.child_gone(what, &e));
        }
        self.reply(extra, what)?.map_err(|raised| anyhow!(raised))
    }

    /// The env's picture (the `f` request): Gymnasium's `render()`.
    fn frame(&mut self, index: u32) -> anyhow::Result<Image> {
        self.check_alive()?;
        let mut bytes = Vec::with_capacity(13);
        request(&mut bytes, b'f', 0, index, &[]);
        let timeout = self.timeout;
        let mut head = [0u8; 9];
        let read = self
            .stdin
            .write_all(&bytes)
            .and_then(|()| read_timed(&mut self.stdout, &mut head[..1], timeout));
        if let Err(e) = read {
            return Err(self.child_gone("render", &e));
        }
        if head[0] != b'i' {
            // An error reply (what render() raised), or a protocol error.
            return match self.reply_after(head[0], 0, "render")? {
                Err(raised) => Err(anyhow!(raised)),
                Ok(_) => bail!("gymnasium env \"{}\": render gave no frame", self.id),
            };
        }
        if let Err(e) = read_timed(&mut self.stdout, &mut head[1..], timeout) {
            return Err(self.child_gone("render", &e));
        }
        let height = u32::from_le_bytes(head[1..5].try_into().expect("4 bytes"));
        let width = u32::from_le_bytes(head[5..9].try_into().expect("4 bytes"));
        let mut rgb = vec![0u8; height as usize * width as usize * 3];
        if let Err(e) = read_timed(&mut self.stdout, &mut rgb, timeout) {
            return Err(self.child_gone("render", &e));
        }
        Ok(Image { width, height, rgb })
    }

    fn check_alive(&self) -> anyhow::Result<()> {
        match &self.dead {
            Some(msg) => bail!("{msg}"),
            None if !self.batched.is_empty() => bail!(
                "gymnasium env \"{}\": a request before the sent steps' replies were read",
                self.id
            ),
            None => Ok(()),
        }
    }

    /// Writes the batch of sent steps and reads every reply of it into `replies`.
    fn flush(&mut self) -> anyhow::Result<()> {
        let mut bytes = Vec::with_capacity(13 + self.batch.len());
        request(&mut bytes, b'b', self.batched.len() as u64, 0, &[]);
        bytes.append(&mut self.batch);
        let batched = std::mem::take(&mut self.batched);
        if let Err(e) = self.stdin.write_all(&bytes) {
            return Err(self.child_gone("step", &e));
        }
        for index in batched {
            let reply = self.reply(10, "step")?.map(|obs| {
                let tail = &self.buf[4 * self.observation_dim..];
                (obs, tail.try_into().expect("10 bytes"))
            });
            self.replies[index as usize] = Some(reply);
        }
        Ok(())
    }

    /// Reads one reply: the observation and `extra` bytes after it (in `buf`), or the
    /// one-line message of what the env raised (the env stays up).
    fn reply(&mut self, extra: usize, what: &str) -> anyhow::Result<Result<Vec<f32>, String>> {
        let mut status = [0u8; 1];
        if let Err(e) = read_timed(&mut self.stdout, &mut status, self.timeout) {
            return Err(self.child_gone(what, &e));
        }
        self.reply_after(status[0], extra, what)
    }

    /// [`Self::reply`] after its status byte.
    fn reply_after(
        &mut self,
        status: u8,
        extra: usize,
        what: &str,
    ) -> anyhow::Result<Result<Vec<f32>, String>> {
        let timeout = self.timeout;
        match status {
            b'k' => {
                let obs_bytes = 4 * self.observation_dim;
                self.buf.resize(obs_bytes + extra, 0);
                if let Err(e) = read_timed(&mut self.stdout, &mut self.buf, timeout) {
                    return Err(self.child_gone(what, &e));
                }
                Ok(Ok(self.buf[..obs_bytes]
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect()))
            }
            b'e' => {
                let mut len = [0u8; 4];
                let mut text = Vec::new();
                let read = self.stdout.read_exact(&mut len).and_then(|()| {
                    let len = u32::from_le_bytes(len) as usize;
                    if len > 1 << 20 {
                        return Err(io::Error::other("a garbled error reply"));
                    }
                    text.resize(len, 0);
                    read_timed(&mut self.stdout, &mut text, timeout)
                });
                if let Err(e) = read {
                    return Err(self.child_gone(what, &e));
                }
                Ok(Err(format!(
                    "gymnasium env \"{}\": {what} raised {}",
                    self.id,
                    clean(&text)
                )))
            }
            other => {
                kill_and_reap(&mut self.child);
                let msg = format!(
                    "gymnasium env \"{}\": protocol error during {what}: reply byte {other:#04x} \
                     (the Python child was killed)",
                    self.id
                );
                self.dead = Some(msg.clone());
                Err(anyhow!(msg))
            }
        }
    }

    /// The pipe broke: collects the exit status and last stderr line into the error that
    /// this and every later call returns.
    fn child_gone(&mut self, what: &str, cause: &io::Error) -> anyhow::Error {
        // Mid-reply, the protocol cannot go on: the child goes in every case.
        if cause.kind() == io::ErrorKind::Interrupted {
            kill_and_reap(&mut self.child);
            self.dead = Some(format!(
                "gymnasium env \"{}\": {what} was interrupted by a stop",
                self.id
            ));
            return anyhow!(crate::signal::Stopped)
                .context(format!("gymnasium env \"{}\": {what}", self.id));
        }
        if cause.kind() == io::ErrorKind::TimedOut {
            kill_and_reap(&mut self.child);
            let msg = format!(
                "gymnasium env \"{}\": the Python child did not answer {what} within {} s and was killed (${TIMEOUT_VAR} sets the limit){}",
                self.id,
                self.timeout.as_secs_f64(),
                stderr_suffix(self.stderr.last_line(Duration::ZERO))
            );
            self.dead = Some(msg.clone());
            return anyhow!(msg);
        }
        let how = match wait_for_exit(&mut self.child, EXIT_GRACE) {
            Some(s) if s.code().is_some() => format!("exited ({s})"),
            Some(s) => format!("was killed ({s})"),
            None => {
                kill_and_reap(&mut self.child);
                format!("stopped answering ({cause}) and was killed")
            }
        };
        let msg = format!(
            "gymnasium env \"{}\": the Python child {how} during {what}{}",
            self.id,
            stderr_suffix(self.stderr.last_line(EXIT_GRACE))
        );
        self.dead = Some(msg.clone());
        anyhow!(msg)
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        kill_and_reap(&mut self.child);
        pinning::unpin();
    }
}

/// A Gymnasium env in a Python child process, which it may share with other copies of the
/// same env started with it ([`GymnasiumEnv::start_many`]).
pub struct GymnasiumEnv {
    id: String,
    bridge: Arc<Mutex<Bridge>>,
    /// Which of the child's envs this is.
    index: u32,
    observation_dim: usize,
    /// `Discrete(n)` (0 < n), or a box of 1 or more components.
    action_space: ActionSpace,
    max_episode_steps: usize,
    gymnasium_version: String,
    /// pgrl truncates episodes at `max_episode_steps` itself (no registered time limit).
    default_cap: bool,
    /// Steps since the last reset.
    elapsed: usize,
    /// A step was sent whose reply is still to be read ([`Env::send_action`]).
    sent: bool,
}

/// Set in worker processes: their parent, which made the env before training, has warned.
static SILENT: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Leaves the default-cap warning to the parent process (a worker's).
pub fn silence_warnings() {
    SILENT.store(true, std::sync::atomic::Ordering::SeqCst);
}

/// Says once per process and id that episodes are capped at the default.
fn warn_default_cap(id: &str) {
    static WARNED: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let mut warned = WARNED.lock().unwrap_or_else(|e| e.into_inner());
    if !SILENT.load(std::sync::atomic::Ordering::SeqCst) && !warned.iter().any(|w| w == id) {
        warned.push(id.to_string());
        eprintln!(
            "pgrl: gymnasium env \"{id}\" has no registered time limit: episodes are truncated at {DEFAULT_MAX_EPISODE_STEPS} steps (set env.max_episode_steps to change it)"
        );
    }
}

impl GymnasiumEnv {
    /// `gym.make(id, **kwargs)` in a child running [`python_command`]. Fails with a one-line
    /// message if Python or gymnasium is missing, the id is unknown, `gym.make` raises, or
    /// the action space is neither `Discrete` nor a `Box` of floats (or the observation
    /// space neither `Box` nor `Discrete`).
    pub fn start(id: &str, kwargs: &serde_json::Value) -> anyhow::Result<Self> {
        Self::start_with_python(python_command(), id, kwargs)
    }

    /// [`start`](Self::start) with an explicit interpreter instead of `$PGRL_PYTHON`.
    pub fn start_with_python(
        python: impl AsRef<OsStr>,
        id: &str,
        kwargs: &serde_json::Value,
    ) -> anyhow::Result<Self> {
        let mut envs = Self::start_many_with_python(python, id, kwargs, 1)?;
        Ok(envs.pop().expect("one env"))
    }

    /// `copies` envs `gym.make(id, **kwargs)` in one child: each steps, resets and is seeded
    /// on its own, exactly as if it had a child of its own, but a batch of their steps
    /// ([`act_all`](super::act_all)) is one round trip.
    pub fn start_many(
        id: &str,
        kwargs: &serde_json::Value,
        copies: usize,
    ) -> anyhow::Result<Vec<Self>> {
        Self::start_many_with_python(python_command(), id, kwargs, copies)
    }

    /// One env made with `render_mode="rgb_array"` (unless `kwargs` chose another), whose
    /// [`Env::frame`] is Gymnasium's own picture of it.
    pub fn start_drawing(id: &str, kwargs: &serde_json::Value) -> anyhow::Result<Vec<Self>> {
        Self::start_child(&python_command(), id, kwargs, 1, true)
    }

    /// [`start_many`](Self::start_many) with an explicit interpreter.
    pub fn start_many_with_python(
        python: impl AsRef<OsStr>,
        id: &str,
        kwargs: &serde_json::Value,
        copies: usize,
    ) -> anyhow::Result<Vec<Self>> {
        Self::start_child(python.as_ref(), id, kwargs, copies, false)
    }

    fn start_child(
        python: &OsStr,
        id: &str,
        kwargs: &serde_json::Value,
        copies: usize,
        frames: bool,
    ) -> anyhow::Result<Vec<Self>> {
        assert!(
            copies > 0 && u32::try_from(copies).is_ok(),
            "1 to 2^32 - 1 envs"
        );
        let prefix = || format!("gymnasium env \"{id}\"");
        let kwargs = match kwargs {
            serde_json::Value::Null => "{}".to_string(),
            serde_json::Value::Object(_) => kwargs.to_string(),
            other => bail!("{}: kwargs must be a JSON object, not {other}", prefix()),
        };
        let mut command = Command::new(python);
        command
            .arg("-c")
            .arg(SCRIPT)
            .arg(id)
            .arg(&kwargs)
            .arg(copies.to_string())
            .args(frames.then_some("frames"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        // pgrl runs one child per run in parallel: numpy's thread pools in each would only
        // oversubscribe the cores (unless the user chose otherwise).
        for var in ["OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"] {
            if std::env::var_os(var).is_none() {
                command.env(var, "1");
            }
        }
        // Unpins again unless the env is made (then its Drop unpins).
        let pin = pinning::Pin::new();
        let mut child = command
            .spawn()
            .map_err(|e| anyhow!("{}: {}", prefix(), spawn_error(python, &e)))?;
        let stdin = child.stdin.take().expect("stdin is piped");
        let mut stdout = BufReader::new(child.stdout.take().expect("stdout is piped"));
        let stderr = match StderrTail::spawn(child.stderr.take().expect("stderr is piped")) {
            Ok(tail) => tail,
            Err(e) => {
                kill_and_reap(&mut child);
                bail!("{}: cannot start the stderr reader: {e}", prefix());
            }
        };
        let timeout = reply_timeout();
        let handshake = match read_line_timed(&mut stdout, timeout) {
            Ok(line) if !line.is_empty() => parse_handshake(&line, python),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {
                kill_and_reap(&mut child);
                return Err(anyhow!(crate::signal::Stopped).context(format!(
                    "{}: waiting for the Python child to start",
                    prefix()
                )));
            }
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                kill_and_reap(&mut child);
                bail!(
                    "{}: {} did not answer within {} s and was killed (${TIMEOUT_VAR} sets the limit){}",
                    prefix(),
                    python.display(),
                    timeout.as_secs_f64(),
                    stderr_suffix(stderr.last_line(Duration::ZERO))
                );
            }
            Err(e) if e.kind() == io::ErrorKind::InvalidData => {
                kill_and_reap(&mut child);
                bail!(
                    "{}: the Python child's handshake line passed the 1 MB limit (its spaces are too large to describe: an action box's bounds take 16 hex digits a value) and the child was killed",
                    prefix()
                );
            }
            _ => {
                let status = wait_for_exit(&mut child, EXIT_GRACE)
                    .map_or_else(|| "no exit status".to_string(), |s| s.to_string());
                Err(format!(
                    "{} exited before the handshake ({status}){}",
                    python.display(),
                    stderr_suffix(stderr.last_line(EXIT_GRACE))
                ))
            }
        };
        let handshake = match handshake {
            Ok(h) => h,
            Err(msg) => {
                kill_and_reap(&mut child);
                bail!("{}: {msg}", prefix());
            }
        };
        if handshake.obs_dim > MAX_OBSERVATION_DIM {
            kill_and_reap(&mut child);
            bail!(
                "{}: observations have {} values, above the limit of {MAX_OBSERVATION_DIM}",
                prefix(),
                handshake.obs_dim
            );
        }
        let action_space = match handshake.action_space() {
            Ok(space) => space,
            Err(msg) => {
                kill_and_reap(&mut child);
                bail!("{}: {msg}", prefix());
            }
        };
        // An env registered without a time limit gets one, unless the user chose (kwargs).
        let chose = serde_json::from_str::<serde_json::Value>(&kwargs)
            .ok()
            .is_some_and(|k| k.get("max_episode_steps").is_some());
        let default_cap = handshake.max_episode_steps.is_none() && !chose;
        if default_cap {
            warn_default_cap(id);
        }
        std::mem::forget(pin);
        let bridge = Arc::new(Mutex::new(Bridge {
            id: id.to_string(),
            child,
            stdin,
            stdout,
            stderr,
            observation_dim: handshake.obs_dim,
            buf: Vec::new(),
            dead: None,
            timeout,
            batch: Vec::new(),
            batched: Vec::new(),
            replies: vec![None; copies],
        }));
        let max_episode_steps = match handshake.max_episode_steps {
            _ if default_cap => DEFAULT_MAX_EPISODE_STEPS,
            Some(m) => usize::try_from(m).unwrap_or(NO_TIME_LIMIT),
            None => NO_TIME_LIMIT,
        };
        Ok((0..copies as u32)
            .map(|index| Self {
                id: id.to_string(),
                bridge: bridge.clone(),
                index,
                observation_dim: handshake.obs_dim,
                action_space: action_space.clone(),
                max_episode_steps,
                gymnasium_version: handshake.gymnasium.clone(),
                default_cap,
                elapsed: 0,
                sent: false,
            })
            .collect())
    }

    /// The child's process id (for tests that kill it).
    pub fn child_pid(&self) -> u32 {
        self.bridge().child.id()
    }

    /// The Gymnasium id this env was made from.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The version of gymnasium the child runs.
    pub fn gymnasium_version(&self) -> &str {
        &self.gymnasium_version
    }

    fn bridge(&self) -> std::sync::MutexGuard<'_, Bridge> {
        self.bridge.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Env for GymnasiumEnv {
    fn observation_dim(&self) -> usize {
        self.observation_dim
    }

    fn num_actions(&self) -> usize {
        match self.action_space {
            ActionSpace::Discrete(n) => n,
            ActionSpace::Box { .. } => 0,
        }
    }

    fn action_space(&self) -> ActionSpace {
        self.action_space.clone()
    }

    fn max_episode_steps(&self) -> usize {
        self.max_episode_steps
    }

    fn reset(&mut self, rng: &mut dyn Rng) -> anyhow::Result<Vec<f32>> {
        if self.sent {
            bail!(
                "gymnasium env \"{}\": a reset before the sent step's reply was read",
                self.id
            );
        }
        self.bridge().check_alive()?;
        let seed = rng.next_u64();
        self.elapsed = 0;
        let index = self.index;
        self.bridge().call(b'r', seed, index, 0, "reset")
    }

    fn step(&mut self, action: usize) -> anyhow::Result<Step> {
        self.send_action(&Action::Discrete(action))?;
        self.receive_step()
    }

    fn step_box(&mut self, action: &[f32]) -> anyhow::Result<Step> {
        self.send_action(&Action::Box(action.to_vec()))?;
        self.receive_step()
    }

    /// Queues the step in the child's next batch. A continuous action's float32 values go
    /// as they are (the env clips them to its box, as Gymnasium's envs do themselves).
    fn send_action(&mut self, action: &Action) -> anyhow::Result<bool> {
        let (cmd, arg, payload) = match (action, &self.action_space) {
            (Action::Discrete(a), ActionSpace::Discrete(n)) => {
                check_action(*a, *n)?;
                (b's', *a as u64, Vec::new())
            }
            (Action::Box(a), ActionSpace::Box { low, .. }) => {
                check_box_action(a, low.len())?;
                let payload = a.iter().flat_map(|v| v.to_le_bytes()).collect();
                (b'a', a.len() as u64, payload)
            }
            (Action::Discrete(a), ActionSpace::Box { .. }) => {
                return box_env_step(*a, &self.action_space).map(|_| true);
            }
            (Action::Box(a), ActionSpace::Discrete(_)) => bail!(
                "a continuous action {a:?} given to an env with {}",
                self.action_space.describe()
            ),
        };
        if self.sent {
            bail!(
                "gymnasium env \"{}\": a step sent before the last one's reply was read",
                self.id
            );
        }
        let index = self.index;
        let mut bridge = self.bridge();
        if let Some(msg) = &bridge.dead {
            bail!("{msg}");
        }
        request(&mut bridge.batch, cmd, arg, index, &payload);
        bridge.batched.push(index);
        drop(bridge);
        self.sent = true;
        Ok(true)
    }

    fn frame(&mut self) -> anyhow::Result<Option<Image>> {
        let index = self.index;
        self.bridge().frame(index).map(Some)
    }

    /// The step's reply (the batch is written and read when the first of its replies is
    /// awaited), then pgrl's own cap.
    fn receive_step(&mut self) -> anyhow::Result<Step> {
        if !std::mem::take(&mut self.sent) {
            bail!("gymnasium env \"{}\": no action was sent", self.id);
        }
        let index = self.index as usize;
        let mut bridge = self.bridge();
        if bridge.replies[index].is_none() && bridge.batched.contains(&self.index) {
            bridge.flush()?;
        }
        let (observation, tail) = match bridge.replies[index].take() {
            Some(Ok(reply)) => reply,
            Some(Err(raised)) => bail!("{raised}"),
            None => match &bridge.dead {
                Some(msg) => bail!("{msg}"),
                None => bail!("gymnasium env \"{}\": the step's reply is missing", self.id),
            },
        };
        drop(bridge);
        let reward = f64::from_le_bytes(tail[..8].try_into().expect("8 bytes"));
        self.elapsed += 1;
        let capped = self.default_cap && self.elapsed >= self.max_episode_steps;
        Ok(Step {
            observation,
            reward,
            terminated: tail[8] != 0,
            truncated: tail[9] != 0 || capped,
        })
    }
}
/// The fields of the child's handshake line (see the script).
#[derive(Deserialize)]
struct Handshake {
    ok: bool,
    #[serde(default)]
    kind: String,
    #[serde(default)]
    message: String,
    #[serde(default)]
    python: String,
    #[serde(default)]
    obs_dim: usize,
    #[serde(default)]
    num_actions: usize,
    /// A Box action space's bounds: its float32 values, little-endian, in hex.
    #[serde(default)]
    action_low: Option<String>,
    #[serde(default)]
    action_high: Option<String>,
    #[serde(default)]
    max_episode_steps: Option<u64>,
    #[serde(default)]
    gymnasium: String,
}

impl Handshake {
    /// The action space the handshake describes, or why it cannot be used.
    fn action_space(&self) -> Result<ActionSpace, String> {
        let (low, high) = match (&self.action_low, &self.action_high) {
            (None, None) if self.num_actions == 0 => {
                return Err("the action space has no actions".to_string());
            }
            (None, None) => return Ok(ActionSpace::Discrete(self.num_actions)),
            (Some(low), Some(high)) => (decode_f32s(low), decode_f32s(high)),
            _ => return Err("a handshake with only one bound of the action box".to_string()),
        };
        match (low, high) {
            (Some(low), Some(high))
                if low.len() == high.len()
                    && !low.is_empty()
                    && low.len() <= MAX_OBSERVATION_DIM
                    && low.iter().zip(&high).all(|(l, h)| l <= h) =>
            {
                Ok(ActionSpace::Box { low, high })
            }
            _ => Err("a handshake with garbled action bounds".to_string()),
        }
    }
}

/// Hex of little-endian float32 values (the handshake's action bounds).
fn decode_f32s(hex: &str) -> Option<Vec<f32>> {
    let bytes = hex.as_bytes();
    if !bytes.len().is_multiple_of(8) {
        return None;
    }
    bytes
        .chunks_exact(8)
        .map(|c| {
            let text = std::str::from_utf8(c).ok()?;
            u32::from_str_radix(text, 16)
                .ok()
                .map(|be| f32::from_le_bytes(be.to_be_bytes()))
        })
        .collect()
}

/// The handshake, or its failure as a one-line message.
fn parse_handshake(line: &str, python: &OsStr) -> Result<Handshake, String> {
    let h: Handshake = serde_json::from_str(line).map_err(|_| {
        format!(
            "{} answered {:?} instead of the handshake (is it Python 3?)",
            python.display(),
            clean(line.as_bytes())
        )
    })?;
    if h.ok {
        return Ok(h);
    }
    let exe = if h.python.is_empty() {
        python.display().to_string()
    } else {
        h.python.clone()
    };
    let message = clean(h.message.as_bytes());
    Err(match h.kind.as_str() {
        "no_gymnasium" if message.contains("'gymnasium'") || message.contains("'numpy'") => {
            format!("gymnasium is not installed for {exe} (pip install gymnasium)")
        }
        "no_gymnasium" => format!("cannot import gymnasium with {exe}: {message}"),
        "unknown_id" => format!("unknown id ({message})"),
        "make_failed" => format!("gym.make failed: {message}"),
        "action_space" => {
            format!("action space {message} is neither Discrete nor a Box of floats")
        }
        "observation_space" => {
            format!("observation space {message} is neither Box nor Discrete")
        }
        _ => message,
    })
}

fn spawn_error(python: &OsStr, e: &io::Error) -> String {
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

fn stderr_suffix(line: Option<String>) -> String {
    line.map_or_else(String::new, |l| format!("; last stderr line: {l}"))
}

/// The last non-empty line of `bytes`, cleaned.
fn last_line(bytes: &[u8]) -> Option<String> {
    bytes
        .split(|&b| b == b'\n')
        .map(clean)
        .rfind(|l| !l.is_empty())
}

/// One printable line: ANSI colour codes (gymnasium's warnings) and control characters
/// dropped, whitespace collapsed, long text cut.
fn clean(bytes: &[u8]) -> String {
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

fn wait_for_exit(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let start = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Some(status),
            Ok(None) if start.elapsed() < timeout => std::thread::sleep(Duration::from_millis(5)),
            _ => return None,
        }
    }
}

fn kill_and_reap(child: &mut Child) {
    let _ = child.kill();
    let _ = child.wait();
}

/// Drains the child's stderr (so that a chatty env never blocks on a full pipe) and keeps
/// its last line for error messages.
struct StderrTail {
    /// The last non-empty line, and whether the pipe has closed.
    state: Mutex<(Option<String>, bool)>,
    closed: Condvar,
}

impl StderrTail {
    fn spawn(stderr: ChildStderr) -> io::Result<Arc<Self>> {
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

    fn drain(&self, stderr: ChildStderr) {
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

    fn lock(&self) -> std::sync::MutexGuard<'_, (Option<String>, bool)> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The last line, once the pipe has closed or `timeout` has passed.
    fn last_line(&self, timeout: Duration) -> Option<String> {
        let guard = self.lock();
        let (guard, _) = self
            .closed
            .wait_timeout_while(guard, timeout, |s| !s.1)
            .unwrap_or_else(|e| e.into_inner());
        guard.0.clone()
    }
}
