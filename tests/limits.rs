//! Issue 32, item 2 (the unit test of each checked product is `config::size_tests`): size
//! limits computed in checked arithmetic and in bytes, refused before anything is written
//! (exit 2).

mod common;
use common::{one_line_error, script, tiny_config, write_config};
use std::path::Path;

/// A fake Python whose env has `obs_dim` observation values and 2 actions, then sleeps.
fn wide_python(dir: &Path, obs_dim: usize) -> std::path::PathBuf {
    script(
        dir,
        "wide-python",
        &format!(
            "#!/bin/sh\necho '{{\"ok\": true, \"obs_dim\": {obs_dim}, \"num_actions\": 2, \"max_episode_steps\": 10, \"gymnasium\": \"1.4.0\"}}'\nexec sleep 600\n"
        ),
    )
}

fn refused(cfg: &Path, out: &Path, sets: &[&str], python: Option<&Path>, needles: &[&str]) {
    let mut cmd = common::pgrl().args(["train", "-q"]);
    for s in sets {
        cmd = cmd.args(["--set", s]);
    }
    if let Some(p) = python {
        cmd = cmd.env("PGRL_PYTHON", p);
    }
    let done = cmd.arg("--config").arg(cfg).arg("--out").arg(out).assert();
    one_line_error(done.get_output(), 2, needles);
    assert!(!out.exists(), "nothing written");
}

/// `n_steps × n_envs` wrapped in release builds (1024 × (2^54 + 1) = 1024), passing the
/// 2^20-row limit; an input layer (60,000 observation values × 65,536 units) was not
/// counted; a rollout of 2^20 rows × 60,000 values was counted in rows, not bytes. Each
/// aborted or grew without bound; each is now one line, exit 2, nothing written.
#[test]
fn products_past_a_limit_are_refused_before_anything_is_written() {
    let tmp = common::tempdir();
    let mut c = tiny_config("a2c");
    c["runs"] = 1.into();
    let cfg = write_config(tmp.path(), "a2c.json", &c);
    refused(
        &cfg,
        &tmp.path().join("wrap"),
        &["n_envs=1024", "n_steps=18014398509481985"],
        None,
        &[
            "n_steps × n_envs",
            "18014398509481985 × 1024",
            "above the limit",
        ],
    );
    c["env"] = serde_json::json!({"gymnasium": "Wide-v0"});
    let cfg = write_config(tmp.path(), "wide.json", &c);
    let python = wide_python(tmp.path(), 60_000);
    refused(
        &cfg,
        &tmp.path().join("input"),
        &["policy.hidden=[65536]"],
        Some(&python),
        &[
            "policy: layers of [60000, 65536, 2] units",
            "above the limit",
        ],
    );
    refused(
        &cfg,
        &tmp.path().join("rows"),
        &["n_envs=2", "n_steps=524288"],
        Some(&python),
        &["524288 × 2 transitions", "bytes, above the limit"],
    );
}
