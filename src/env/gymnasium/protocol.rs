//! The bridge's protocol (specified at the top of `scripts/gym_bridge.py`): the handshake
//! line, and the binary requests and replies over one child's pipes, shared by the envs it
//! holds.

use super::process::{
    EXIT_GRACE, StderrTail, TIMEOUT_VAR, clean, kill_and_reap, last_line, pinning, read_timed,
    spawn_error, stderr_suffix, wait_for_exit,
};
use crate::env::{ActionSpace, Image};
use anyhow::{anyhow, bail};
use serde::Deserialize;
use std::ffi::OsStr;
use std::io::{self, BufReader, Read, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

/// The child's source, embedded so that an installed binary works from any directory.
pub(super) const SCRIPT: &str = include_str!("../../../scripts/gym_bridge.py");

/// What [`Env::max_episode_steps`] reports for an env registered without a time limit:
/// large, yet far enough from `usize::MAX` that arithmetic on it cannot overflow.
pub const NO_TIME_LIMIT: usize = u32::MAX as usize;

/// The most values an observation may have (the networks' input layer grows with it).
pub const MAX_OBSERVATION_DIM: usize = 65_536;

/// One Python child and its pipes, shared by the [`GymnasiumEnv`]s started with it (its
/// copies of the env, told apart by their index in every request); the last of them to go
/// kills and reaps it.
pub(super) struct Bridge {
    pub(super) id: String,
    pub(super) child: Child,
    pub(super) stdin: ChildStdin,
    pub(super) stdout: BufReader<ChildStdout>,
    pub(super) stderr: Arc<StderrTail>,
    pub(super) observation_dim: usize,
    /// Reply bytes after the status byte, reused across replies.
    pub(super) buf: Vec<u8>,
    /// Set once the child is gone: the error every later call returns.
    pub(super) dead: Option<String>,
    /// How long each reply may take.
    pub(super) timeout: Duration,
    /// Steps sent by [`Env::send_action`], written as one batch when the first of their
    /// replies is awaited, and the envs they are for, in order.
    pub(super) batch: Vec<u8>,
    pub(super) batched: Vec<u32>,
    /// The envs of a batch written ([`Bridge::write_batch`]) whose replies are unread.
    pub(super) awaiting: Vec<u32>,
    /// The child was started pinned to its thread's CPU (`process::pinning`), one pin to
    /// undo when it goes.
    pub(super) pinned: bool,
    /// The batch's replies, by env.
    pub(super) replies: Vec<Option<StepReply>>,
    /// The action mask of the last reply read (`None`: the env gave none).
    pub(super) mask: Option<Vec<bool>>,
}

/// A step's reply: the observation, the 10 bytes after it (reward, flags) and the next
/// state's action mask, or what the env raised.
pub(super) type StepReply = Result<(Vec<f32>, [u8; 10], Option<Vec<bool>>), String>;

/// The most flags an action mask may have.
const MAX_MASK_LEN: usize = 1 << 20;

/// A request: the command, its argument, the env it is for, then the payload.
pub(super) fn request(out: &mut Vec<u8>, cmd: u8, arg: u64, index: u32, payload: &[u8]) {
    out.push(cmd);
    out.extend_from_slice(&arg.to_le_bytes());
    out.extend_from_slice(&index.to_le_bytes());
    out.extend_from_slice(payload);
}

impl Bridge {
    /// One request and its reply: the observation, or what the env raised.
    pub(super) fn call(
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
    pub(super) fn frame(&mut self, index: u32) -> anyhow::Result<Image> {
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

    pub(super) fn check_alive(&self) -> anyhow::Result<()> {
        match &self.dead {
            Some(msg) => bail!("{msg}"),
            None if !self.batched.is_empty() || !self.awaiting.is_empty() => bail!(
                "gymnasium env \"{}\": a request before the sent steps' replies were read",
                self.id
            ),
            None => Ok(()),
        }
    }

    /// Writes the batch of sent steps and reads every reply of it into `replies`.
    pub(super) fn flush(&mut self) -> anyhow::Result<()> {
        self.write_batch()?;
        self.read_batch()
    }

    /// Writes the batch of sent steps (if any): the child steps them while the caller
    /// writes other children's batches ([`Bridge::read_batch`] reads the replies).
    pub(super) fn write_batch(&mut self) -> anyhow::Result<()> {
        if self.batched.is_empty() {
            return Ok(());
        }
        let mut bytes = Vec::with_capacity(13 + self.batch.len());
        request(&mut bytes, b'b', self.batched.len() as u64, 0, &[]);
        bytes.append(&mut self.batch);
        self.awaiting.append(&mut self.batched);
        if let Err(e) = self.stdin.write_all(&bytes) {
            return Err(self.child_gone("step", &e));
        }
        Ok(())
    }

    /// Reads every reply of the written batch into `replies`.
    pub(super) fn read_batch(&mut self) -> anyhow::Result<()> {
        for index in std::mem::take(&mut self.awaiting) {
            let reply = self.reply(10, "step")?.map(|obs| {
                let tail = &self.buf[4 * self.observation_dim..];
                (obs, tail.try_into().expect("10 bytes"), self.mask.take())
            });
            self.replies[index as usize] = Some(reply);
        }
        Ok(())
    }

    /// Reads one reply: the observation and `extra` bytes after it (in `buf`), or the
    /// one-line message of what the env raised (the env stays up).
    pub(super) fn reply(
        &mut self,
        extra: usize,
        what: &str,
    ) -> anyhow::Result<Result<Vec<f32>, String>> {
        let mut status = [0u8; 1];
        if let Err(e) = read_timed(&mut self.stdout, &mut status, self.timeout) {
            return Err(self.child_gone(what, &e));
        }
        self.reply_after(status[0], extra, what)
    }

    /// [`Self::reply`] after its status byte.
    pub(super) fn reply_after(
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
                let obs = self.buf[..obs_bytes]
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect();
                self.mask = self.read_mask(what)?;
                Ok(Ok(obs))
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

    /// The action mask that ends a reply (see the script).
    fn read_mask(&mut self, what: &str) -> anyhow::Result<Option<Vec<bool>>> {
        let timeout = self.timeout;
        let mut flag = [0u8; 5];
        if let Err(e) = read_timed(&mut self.stdout, &mut flag[..1], timeout) {
            return Err(self.child_gone(what, &e));
        }
        if flag[0] == 0 {
            return Ok(None);
        }
        if let Err(e) = read_timed(&mut self.stdout, &mut flag[1..], timeout) {
            return Err(self.child_gone(what, &e));
        }
        let len = u32::from_le_bytes(flag[1..].try_into().expect("4 bytes")) as usize;
        if flag[0] != 1 || len > MAX_MASK_LEN {
            kill_and_reap(&mut self.child);
            let msg = format!(
                "gymnasium env \"{}\": protocol error during {what}: a garbled action mask (the Python child was killed)",
                self.id
            );
            self.dead = Some(msg.clone());
            bail!(msg);
        }
        let mut bytes = vec![0u8; len];
        if let Err(e) = read_timed(&mut self.stdout, &mut bytes, timeout) {
            return Err(self.child_gone(what, &e));
        }
        Ok(Some(bytes.into_iter().map(|b| b != 0).collect()))
    }

    /// The pipe broke: collects the exit status and last stderr line into the error that
    /// this and every later call returns.
    pub(super) fn child_gone(&mut self, what: &str, cause: &io::Error) -> anyhow::Error {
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
        if self.pinned {
            pinning::unpin();
        }
    }
}

/// The fields of the child's handshake line (see the script).
#[derive(Deserialize)]
pub(super) struct Handshake {
    pub(super) ok: bool,
    #[serde(default)]
    pub(super) kind: String,
    #[serde(default)]
    pub(super) message: String,
    #[serde(default)]
    pub(super) python: String,
    #[serde(default)]
    pub(super) obs_dim: usize,
    #[serde(default)]
    pub(super) num_actions: usize,
    /// A Box action space's bounds: its float32 values, little-endian, in hex.
    #[serde(default)]
    pub(super) action_low: Option<String>,
    #[serde(default)]
    pub(super) action_high: Option<String>,
    /// A MultiDiscrete action space's component sizes.
    #[serde(default)]
    pub(super) action_nvec: Option<Vec<usize>>,
    #[serde(default)]
    pub(super) max_episode_steps: Option<u64>,
    /// The registered `reward_threshold`, a reference line of plots.
    #[serde(default)]
    pub(super) reward_threshold: Option<f64>,
    #[serde(default)]
    pub(super) gymnasium: String,
}

impl Handshake {
    /// The action space the handshake describes, or why it cannot be used.
    pub(super) fn action_space(&self) -> Result<ActionSpace, String> {
        if let Some(nvec) = &self.action_nvec {
            return match nvec.iter().position(|&n| n == 0) {
                _ if nvec.is_empty() => {
                    Err("the MultiDiscrete action space has no component".to_string())
                }
                Some(k) => Err(format!(
                    "the MultiDiscrete action space {nvec:?} has a component ({k}) with no action"
                )),
                None if nvec.len() > MAX_OBSERVATION_DIM => {
                    Err("the MultiDiscrete action space has too many components".to_string())
                }
                None => Ok(ActionSpace::MultiDiscrete(nvec.clone())),
            };
        }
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
pub(super) fn decode_f32s(hex: &str) -> Option<Vec<f32>> {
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
pub(super) fn parse_handshake(line: &str, python: &OsStr) -> Result<Handshake, String> {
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
            format!("action space {message} is neither Discrete, MultiDiscrete nor a Box of floats")
        }
        "observation_space" => format!("observation space: {message}"),
        "observation_keys" => format!("env.observation_keys: {message}"),
        _ => message,
    })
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
