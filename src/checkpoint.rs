//! A run's checkpoint: one self-checking file holding everything needed to continue the run
//! exactly — both networks and both optimiser states (Burn's burnpack records), every RNG
//! state, the counters and the metrics so far.
//!
//! Layout of `checkpoint.pgrl`: the magic `PGRLCKPT`, a format version (u32 LE), then six
//! sections each prefixed by its length (u64 LE) — the run state as JSON, the policy, the
//! value network, the actor optimiser, the critic optimiser (each optimiser as the record
//! Burn's own Adam/SGD would write, see `optim.rs`), the actions a rollout run's envs
//! replay on resume (binary, `replay.rs`; version 1, before 2026-12-22, has no such section
//! and holds them in the JSON) — and an FNV-1a 64 checksum of everything before it. It is written atomically (temp file + rename), so a kill at any
//! moment leaves the previous complete checkpoint or the new one.

use crate::algo::Agent;
use crate::algo::rollout::RolloutState;
use crate::config::Config;
use crate::diagnostics::DiagnosticSeries;
use crate::record::RunRecord;
use crate::rng::RunRngs;
use crate::util::{fnv1a, write_atomic};
use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use serde::{Deserialize, Serialize};
use std::path::Path;

const MAGIC: &[u8; 8] = b"PGRLCKPT";
const VERSION: u32 = 2;
/// Version 1: the same sections but the replayed actions.
const VERSION_1: u32 = 1;
const SECTIONS: usize = 6;

/// Everything about a run that is not a tensor: its record (as `metrics.json` has it) and
/// what resuming it needs beside.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunState {
    #[serde(flatten)]
    pub record: RunRecord,
    pub rngs: RunRngs,
    /// Network shapes, to explain a checkpoint that does not fit the config.
    pub policy_hidden: Vec<usize>,
    pub value_hidden: Vec<usize>,
    /// The env and algorithm the run trained with (absent in checkpoints written before
    /// they were recorded), checked against the config on every load.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub algorithm: Option<String>,
    /// The diagnostics as checkpoints written before 2026-12-18 nest them (moved into
    /// `record` on load; never written).
    #[serde(default, rename = "diagnostics", skip_serializing)]
    nested_diagnostics: Option<DiagnosticSeries>,
    /// The config the run was last trained with, without the keys that do not change what
    /// it computes (`Config::trained_value`; absent in checkpoints written before it was
    /// recorded): a resume refuses a `config.json` edited since.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<serde_json::Value>,
    /// An a2c or ppo run: its envs' places in their episodes, normalisation statistics and
    /// updates (`algo::rollout`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rollout: Option<RolloutState>,
}

impl RunState {
    /// Run `run` (seeded `seed`) of `config` before its first episode.
    pub fn fresh(config: &Config, run: usize, seed: u64, rollout: Option<RolloutState>) -> Self {
        Self {
            record: RunRecord::new(run, seed),
            rngs: RunRngs::new(seed),
            policy_hidden: config.policy.hidden.clone(),
            value_hidden: config.value.hidden.clone(),
            env: Some(config.env.label()),
            algorithm: Some(config.algorithm.as_str().to_string()),
            nested_diagnostics: None,
            config: None,
            rollout,
        }
    }
}

/// Writes the checkpoint of `agent` and `state` atomically into `path`.
pub fn save(path: &Path, agent: &Agent, state: &RunState) -> Result<()> {
    let (json, replay) = crate::replay::collect(|| serde_json::to_vec(state));
    let sections: [Vec<u8>; SECTIONS] = [
        json.context("cannot checkpoint the run state")?,
        agent.policy.clone().into_record().into_bytes()?.to_vec(),
        agent.value.clone().into_record().into_bytes()?.to_vec(),
        agent.actor_opt.run_record(0, &agent.policy)?,
        agent.critic_opt.run_record(0, &agent.value)?,
        replay,
    ];
    let mut out = Vec::with_capacity(sections.iter().map(Vec::len).sum::<usize>() + 64);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    for s in &sections {
        out.extend_from_slice(&(s.len() as u64).to_le_bytes());
        out.extend_from_slice(s);
    }
    let sum = fnv1a(&out);
    out.extend_from_slice(&sum.to_le_bytes());
    write_atomic(path, &out)
}

/// The raw sections of a checkpoint file, after the integrity checks.
struct Sections(Vec<Vec<u8>>);

fn read_sections(path: &Path) -> Result<Sections> {
    let bytes = crate::util::read_limited(path, crate::util::MAX_CHECKPOINT_BYTES)
        .with_context(|| format!("cannot read checkpoint {}", path.display()))?;
    let corrupt = |why: &str| anyhow::anyhow!("corrupted checkpoint {}: {why}", path.display());
    if bytes.len() < MAGIC.len() + 4 + 8 || &bytes[..8] != MAGIC {
        return Err(corrupt("not a pgrl checkpoint (bad header)"));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    let stored = u64::from_le_bytes(tail.try_into().expect("8 bytes"));
    if fnv1a(body) != stored {
        return Err(corrupt("checksum mismatch (truncated or modified file)"));
    }
    let version = u32::from_le_bytes(body[8..12].try_into().expect("4 bytes"));
    let count = match version {
        VERSION => SECTIONS,
        VERSION_1 => SECTIONS - 1,
        _ => bail!(
            "checkpoint {} has format version {version}, this pgrl reads {VERSION_1} and {VERSION}",
            path.display()
        ),
    };
    let mut pos = 12;
    let mut sections = Vec::with_capacity(SECTIONS);
    for _ in 0..count {
        let len_end = pos + 8;
        if len_end > body.len() {
            return Err(corrupt("section table runs past the end"));
        }
        let len = u64::from_le_bytes(body[pos..len_end].try_into().expect("8 bytes")) as usize;
        let end = len_end
            .checked_add(len)
            .filter(|&e| e <= body.len())
            .ok_or_else(|| corrupt("section runs past the end"))?;
        sections.push(body[len_end..end].to_vec());
        pos = end;
    }
    if pos != body.len() {
        return Err(corrupt("trailing bytes"));
    }
    // Version 1: no replayed actions beside the JSON.
    sections.resize(SECTIONS, Vec::new());
    Ok(Sections(sections))
}

/// Reads only the run state (metrics, counters) of a checkpoint.
pub fn load_state(path: &Path) -> Result<RunState> {
    let Sections(mut s) = read_sections(path)?;
    let replay = std::mem::take(&mut s[5]);
    parse_state(path, &s[0], replay)
}

/// The run state from its JSON and the section of its replayed actions.
fn parse_state(path: &Path, json: &[u8], replay: Vec<u8>) -> Result<RunState> {
    let mut state: RunState = crate::replay::with_section(replay, || serde_json::from_slice(json))
        .with_context(|| format!("corrupted checkpoint {}: bad run state", path.display()))?;
    if let Some(diagnostics) = state.nested_diagnostics.take() {
        state.record.diagnostics = diagnostics;
    }
    Ok(state)
}

/// Restores `agent` (built fresh from the config) and returns the run state. The networks
/// are loaded before the optimisers: Burn keys optimiser state by parameter id, and the ids
/// come back with the weights.
pub fn load_into(path: &Path, agent: &mut Agent) -> Result<RunState> {
    let Sections(mut s) = read_sections(path)?;
    let replay = std::mem::take(&mut s[5]);
    let state = parse_state(path, &s[0], replay)?;
    let fit = |what: &str, err: burn::store::RecordError| {
        anyhow::anyhow!(
            "checkpoint {} does not fit the config ({what}): {err}",
            path.display()
        )
    };
    let record = |bytes: &[u8]| ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()));
    let policy_record = record(&s[1]).map_err(|e| fit("policy", e))?;
    let value_record = record(&s[2]).map_err(|e| fit("value", e))?;
    agent.policy = agent
        .policy
        .clone()
        .try_load_record(policy_record)
        .map_err(|e| {
            fit(
                &format!("policy hidden {:?} in the checkpoint", state.policy_hidden),
                e,
            )
        })?;
    agent.value = agent
        .value
        .clone()
        .try_load_record(value_record)
        .map_err(|e| {
            fit(
                &format!("value hidden {:?} in the checkpoint", state.value_hidden),
                e,
            )
        })?;
    let opt_fit = |what: &str, err: anyhow::Error| {
        anyhow::anyhow!(
            "checkpoint {} does not fit the config ({what}): {err:#}",
            path.display()
        )
    };
    agent
        .actor_opt
        .load_run_record(0, &agent.policy, &s[3])
        .map_err(|e| opt_fit("actor optimiser", e))?;
    agent
        .critic_opt
        .load_run_record(0, &agent.value, &s[4])
        .map_err(|e| opt_fit("critic optimiser", e))?;
    agent.observation_stats = state
        .rollout
        .as_ref()
        .and_then(|r| r.observation_stats.clone());
    Ok(state)
}
