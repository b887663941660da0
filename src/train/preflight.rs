//! The checks before anything is trained or written: every existing checkpoint loads and
//! fits the config, the edits of `config.json` a resume cannot honour are refused, and the
//! networks and rollouts fit the size limits.

use crate::algo::{self, Agent};
use crate::checkpoint::{self, RunState};
use crate::config::Config;
use crate::experiment::{CHECKPOINT_FILE, CONFIG_CHANGES_FILE, METRICS_FILE, run_dir};
use anyhow::{Context, Result, bail};
use std::path::Path;

/// Refuses (exit 2) a config whose networks or rollout are too large for its env's `shape`
/// ([`Config::check_sizes`]), and a policy distribution that does not fit its actions.
pub fn check_size_limits(config: &Config, shape: &crate::env::EnvShape) -> Result<()> {
    let head = algo::distribution::PolicyHead::new(&config.policy, &shape.action_space)
        .map_err(crate::error::refused)?;
    algo::learner::check_algorithm_fits(config, &head).map_err(crate::error::refused)?;
    config.check_sizes(shape.observation_dim, head.outputs(), head.action_width())
}

/// Refuses (exit 2) an env whose first state's action mask does not fit its actions (its
/// length, or no allowed action): one reset of one env, where masks are used and the
/// actions are discrete. (`pgrl train` calls it before anything is written; a later mask
/// that does not fit fails its run.)
pub fn check_action_mask(config: &Config, shape: &crate::env::EnvShape) -> Result<()> {
    if !config.env.action_masks() || shape.action_space.mask_len().is_none() {
        return Ok(());
    }
    let mut env = config.env.make()?;
    let mut rng = crate::rng::env_stream(config.seed, 0);
    match env.reset(&mut rng) {
        Err(e) if e.is::<crate::env::BadMask>() => {
            Err(crate::error::Refused(format!("{e:#}")).into())
        }
        // Any other failure is the run's to report, as it would be without this check.
        _ => Ok(()),
    }
}

/// Loads every existing checkpoint of the experiment once before any training starts, so
/// that a corrupt checkpoint or one that does not fit the config is one clear error and
/// nothing is touched.
pub(super) fn preflight(dir: &Path, config: &Config, accept_changes: bool) -> Result<()> {
    let shape = config.env.shape()?;
    check_size_limits(config, &shape)?;
    crate::experiment::record_env(dir, &shape)?;
    for run in 0..config.runs {
        let rdir = run_dir(dir, run);
        let ckpt = rdir.join(CHECKPOINT_FILE);
        if ckpt.exists() {
            let state = checkpoint::load_state(&ckpt)?;
            let changed = state
                .config
                .as_ref()
                .map(|trained| crate::config::differing_keys(trained, &config.trained_value()))
                .unwrap_or_default();
            refuse_changes_not_honoured(dir, &state, config, &changed)?;
            let mut agent = Agent::for_shape(config, &shape, 0)?;
            checkpoint::load_into(&ckpt, &mut agent).map_err(|e| {
                let shaping: Vec<&str> = changed
                    .iter()
                    .map(|(k, _, _)| k.as_str())
                    .filter(|k| ["env.", "policy.", "value."].iter().any(|p| k.starts_with(p)))
                    .collect();
                if shaping.is_empty() {
                    e
                } else {
                    crate::error::Refused(format!(
                        "{}: run {run} cannot continue with the edited {}: its checkpoint's networks do not fit the new shapes ({e:#}); restore {}, or start over with `pgrl train --force`",
                        dir.display(),
                        shaping.join(", "),
                        crate::experiment::CONFIG_FILE
                    ))
                    .into()
                }
            })?;
            check_fits(&ckpt, &state, config, run)?;
            check_same_config(dir, &state, &changed, accept_changes)?;
        } else if rdir.join(METRICS_FILE).exists() {
            bail!(
                "{} has metrics but no {CHECKPOINT_FILE}: it cannot be continued (restore the checkpoint, or start over with --force)",
                rdir.display()
            );
        }
    }
    Ok(())
}

/// Refuses a run whose checkpoint was trained with another config than this one (a
/// `config.json` edited by hand between train and resume), naming the keys; with
/// `accept`, records the change instead and lets the run continue with the new values.
fn check_same_config(
    dir: &Path,
    state: &RunState,
    changed: &[(String, serde_json::Value, serde_json::Value)],
    accept: bool,
) -> Result<()> {
    if changed.is_empty() {
        return Ok(());
    }
    let shown: Vec<String> = changed
        .iter()
        .map(|(k, was, now)| format!("{k} ({})", describe_change(was, now)))
        .collect();
    if !accept {
        return Err(crate::error::Refused(format!(
            "{}: {} differs from the config run {}'s checkpoint was trained with: {}; restore it, or `pgrl resume --force` to continue with the new values",
            dir.display(),
            crate::experiment::CONFIG_FILE,
            state.record.run,
            shown.join(", ")
        ))
        .into());
    }
    let record = serde_json::json!({
        "run": state.record.run,
        "episode": state.record.episodes,
        "changed": changed
            .iter()
            .map(|(k, was, now)| (k.clone(), serde_json::json!({"was": was, "now": now})))
            .collect::<serde_json::Map<_, _>>(),
    });
    let path = dir.join(CONFIG_CHANGES_FILE);
    let mut line = record.to_string();
    line.push('\n');
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut f| std::io::Write::write_all(&mut f, line.as_bytes()))
        .with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!(
        "--force: run {} continues from episode {} with a changed config: {} (recorded in {})",
        state.record.run,
        state.record.episodes,
        shown.join(", "),
        path.display()
    );
    Ok(())
}

/// "trained with 1, now 2", saying "not set" for an absent key (`null` in the diff).
fn describe_change(was: &serde_json::Value, now: &serde_json::Value) -> String {
    let shown = |v: &serde_json::Value| match v {
        serde_json::Value::Null => "not set".to_string(),
        v => v.to_string(),
    };
    match was {
        serde_json::Value::Null => format!("not set when trained, now {}", shown(now)),
        _ => format!("trained with {was}, now {}", shown(now)),
    }
}

/// Why an edit of `key` between train and resume cannot take effect on a run resumed from
/// its checkpoint (`None`: it can; the networks' shapes are checked as the checkpoint
/// loads).
fn not_honoured(key: &str) -> Option<&'static str> {
    let is = |prefix: &str| key == prefix || key.starts_with(&format!("{prefix}."));
    if is("n_envs") {
        Some("the checkpoint holds where each of its envs is in its episode")
    } else if is("env.name") || is("env.file") || is("env.gymnasium") {
        Some("the run was trained on another env")
    } else if is("policy.hidden") || is("value.hidden") || is("policy.distribution") {
        Some("the checkpoint's networks have the trained shapes")
    } else if is("policy.output_init_scale")
        || is("policy.output_init_bias")
        || is("value.output_init_scale")
        || is("value.output_init_bias")
        || is("policy.log_std.init")
    {
        Some(
            "it sets only a fresh network's initial weights, and a resumed run's come from its checkpoint",
        )
    } else if is("normalize") {
        Some("the checkpoint holds the normalisation statistics the run was trained with")
    } else {
        None
    }
}

/// Refuses (exit 2, with or without `--force`) the edits of `config.json` that a resume
/// cannot honour, naming each key and why, before anything is written or recorded; and an
/// `env.max_episode_steps` lowered to or below the steps an env of a rollout run is into
/// its episode (its replay would be cut short).
fn refuse_changes_not_honoured(
    dir: &Path,
    state: &RunState,
    config: &Config,
    changed: &[(String, serde_json::Value, serde_json::Value)],
) -> Result<()> {
    let refused: Vec<String> = changed
        .iter()
        .filter_map(|(k, was, now)| {
            not_honoured(k).map(|why| format!("{k} ({}): {why}", describe_change(was, now)))
        })
        .collect();
    if !refused.is_empty() {
        return Err(crate::error::Refused(format!(
            "{}: run {} cannot continue with an edited {}; restore {}, or start over with `pgrl train --force`",
            dir.display(),
            state.record.run,
            refused.join("; "),
            crate::experiment::CONFIG_FILE
        ))
        .into());
    }
    let cap_changed = changed.iter().any(|(k, _, _)| k == "env.max_episode_steps");
    if let (true, Some(rollout), Some(cap)) = (
        cap_changed,
        &state.rollout,
        config.env.options().max_episode_steps,
    ) && let Some((i, env)) = rollout
        .envs
        .iter()
        .enumerate()
        .find(|(_, e)| e.actions.len() >= cap)
    {
        return Err(crate::error::Refused(format!(
            "{}: env.max_episode_steps: {cap} is at or below the {} steps env {i} of run {} is into its episode, which a resume replays; restore {}, or raise it",
            dir.display(),
            env.actions.len(),
            state.record.run,
            crate::experiment::CONFIG_FILE
        ))
        .into());
    }
    Ok(())
}

/// Refuses a checkpoint that the config does not vouch for: another run's seed, env or
/// algorithm (the network shapes are checked when it loads).
pub(super) fn check_fits(ckpt: &Path, state: &RunState, config: &Config, run: usize) -> Result<()> {
    let seed = config.run_seed(run)?;
    if state.record.seed != seed || state.record.run != run {
        bail!(
            "checkpoint {} belongs to run {} (seed {}), not run {run} (seed {seed}) of this config",
            ckpt.display(),
            state.record.run,
            state.record.seed
        );
    }
    if let Some(env) = &state.env
        && *env != config.env.label()
    {
        bail!(
            "checkpoint {} was trained on env {env}, not {}",
            ckpt.display(),
            config.env.label()
        );
    }
    if let Some(algorithm) = &state.algorithm
        && algorithm != config.algorithm.as_str()
    {
        bail!(
            "checkpoint {} was trained with {algorithm}, not {}",
            ckpt.display(),
            config.algorithm.as_str()
        );
    }
    Ok(())
}
