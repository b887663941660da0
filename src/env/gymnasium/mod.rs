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

mod process;
mod protocol;
mod workers;

use super::{
    Action, ActionSpace, Env, Image, Step, box_env_step, check_action, check_box_action,
    check_multi_action,
};
use anyhow::{anyhow, bail};
use process::{
    EXIT_GRACE, StderrTail, kill_and_reap, pinning, read_line_timed, reply_timeout, spawn_error,
    stderr_suffix, wait_for_exit,
};
pub use process::{TIMEOUT_VAR, python_command};
use protocol::{Bridge, SCRIPT, parse_handshake, request};
pub use protocol::{MAX_OBSERVATION_DIM, NO_TIME_LIMIT, probe};
use rand::Rng;
use std::ffi::OsStr;
use std::io::{self, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;
pub use workers::{auto_workers, set_cores_per_run};

/// The step cap of an env registered without a time limit (and given none in `kwargs` or
/// `env.max_episode_steps`), so that an episode always ends; one warning line says so.
pub const DEFAULT_MAX_EPISODE_STEPS: usize = 10_000;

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
    reward_threshold: Option<f64>,
    /// Steps since the last reset.
    elapsed: usize,
    /// A step was sent whose reply is still to be read ([`Env::send_action`]).
    sent: bool,
    /// The current state's action mask, as the env gave it (`None`: it gave none).
    mask: Option<Vec<bool>>,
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

    /// [`start_many_with_python`](Self::start_many_with_python) for a Dict observation cut
    /// down to `keys` (`env.observation_keys`), flattened in their order; `frames` as in
    /// [`start_drawing`](Self::start_drawing); the copies spread over `workers` children
    /// (at most one per copy), each holding a contiguous share, so that their steps run at
    /// the same time ([`Env::flush_sent`]). Where a copy lives changes none of its bits: each
    /// is seeded and stepped on its own.
    pub fn start_many_with_keys(
        python: impl AsRef<OsStr>,
        id: &str,
        kwargs: &serde_json::Value,
        copies: usize,
        keys: Option<&[String]>,
        frames: bool,
        workers: usize,
    ) -> anyhow::Result<Vec<Self>> {
        let workers = workers.clamp(1, copies.max(1));
        let mut envs = Vec::with_capacity(copies);
        for w in 0..workers {
            let child = Child {
                id,
                kwargs,
                copies: copies / workers + usize::from(w < copies % workers),
                frames,
                keys,
                // Children that should step at the same time must not share one CPU.
                pin: workers == 1,
            };
            envs.extend(child.start(python.as_ref())?);
        }
        Ok(envs)
    }

    /// One env made with `render_mode="rgb_array"` (unless `kwargs` chose another), whose
    /// [`Env::frame`] is Gymnasium's own picture of it.
    pub fn start_drawing(id: &str, kwargs: &serde_json::Value) -> anyhow::Result<Vec<Self>> {
        Self::start_many_with_keys(python_command(), id, kwargs, 1, None, true, 1)
    }

    /// [`start_many`](Self::start_many) with an explicit interpreter.
    pub fn start_many_with_python(
        python: impl AsRef<OsStr>,
        id: &str,
        kwargs: &serde_json::Value,
        copies: usize,
    ) -> anyhow::Result<Vec<Self>> {
        Self::start_many_with_keys(python, id, kwargs, copies, None, false, 1)
    }
}

/// What a child process is started with.
struct Child<'a> {
    id: &'a str,
    kwargs: &'a serde_json::Value,
    copies: usize,
    frames: bool,
    keys: Option<&'a [String]>,
    /// Pin the thread and the child to the thread's CPU (`process::pinning`).
    pin: bool,
}

impl Child<'_> {
    fn start(self, python: &OsStr) -> anyhow::Result<Vec<GymnasiumEnv>> {
        let Child {
            id,
            kwargs,
            copies,
            frames,
            keys,
            pin,
        } = self;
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
            .args(keys.map(|k| format!("keys={}", serde_json::json!(k))))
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
        let pin = pin.then(pinning::Pin::new);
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
        let pinned = pin.is_some();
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
            awaiting: Vec::new(),
            pinned,
            replies: vec![None; copies],
            mask: None,
        }));
        let max_episode_steps = match handshake.max_episode_steps {
            _ if default_cap => DEFAULT_MAX_EPISODE_STEPS,
            Some(m) => usize::try_from(m).unwrap_or(NO_TIME_LIMIT),
            None => NO_TIME_LIMIT,
        };
        Ok((0..copies as u32)
            .map(|index| GymnasiumEnv {
                id: id.to_string(),
                bridge: bridge.clone(),
                index,
                observation_dim: handshake.obs_dim,
                action_space: action_space.clone(),
                max_episode_steps,
                gymnasium_version: handshake.gymnasium.clone(),
                default_cap,
                reward_threshold: handshake.reward_threshold.filter(|r| r.is_finite()),
                elapsed: 0,
                sent: false,
                mask: None,
            })
            .collect())
    }
}

impl GymnasiumEnv {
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
            _ => 0,
        }
    }

    fn action_mask(&self) -> Option<Vec<bool>> {
        self.mask.clone()
    }

    fn action_space(&self) -> ActionSpace {
        self.action_space.clone()
    }

    fn max_episode_steps(&self) -> usize {
        self.max_episode_steps
    }

    fn reward_threshold(&self) -> Option<f64> {
        self.reward_threshold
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
        let mut bridge = self.bridge();
        let obs = bridge.call(b'r', seed, index, 0, "reset");
        let mask = bridge.mask.take();
        drop(bridge);
        self.mask = mask;
        obs
    }

    fn step_multi(&mut self, action: &[usize]) -> anyhow::Result<Step> {
        self.send_action(&Action::MultiDiscrete(action.to_vec()))?;
        self.receive_step()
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
            (Action::MultiDiscrete(a), ActionSpace::MultiDiscrete(nvec)) => {
                check_multi_action(a, nvec)?;
                let payload = a.iter().flat_map(|&v| (v as u32).to_le_bytes()).collect();
                (b'm', a.len() as u64, payload)
            }
            (Action::Discrete(a), ActionSpace::Box { .. }) => {
                return box_env_step(*a, &self.action_space).map(|_| true);
            }
            (action, space) => bail!(
                "the action {action:?} given to an env with {}",
                space.describe()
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

    /// Writes this env's child's batch, if it is still queued (an error is the child's
    /// death, which every later call reports).
    fn flush_sent(&mut self) {
        let _ = self.bridge().write_batch();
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
        if bridge.replies[index].is_none() {
            if bridge.batched.contains(&self.index) {
                bridge.flush()?;
            } else if bridge.awaiting.contains(&self.index) {
                bridge.read_batch()?;
            }
        }
        let (observation, tail, mask) = match bridge.replies[index].take() {
            Some(Ok(reply)) => reply,
            Some(Err(raised)) => bail!("{raised}"),
            None => match &bridge.dead {
                Some(msg) => bail!("{msg}"),
                None => bail!("gymnasium env \"{}\": the step's reply is missing", self.id),
            },
        };
        drop(bridge);
        self.mask = mask;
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
