//! Old checkpoints still resume exactly:
//! - tests/fixtures/checkpoint-acf9892 is a 6-episode Cat-vs-Monsters actor-critic run
//!   written by pgrl at acf9892 (before the algorithms were written once over cohorts, and
//!   before diagnostics). Resumed to 12 episodes it equals a run trained straight to 12 by
//!   the current code, bit for bit; diagnostics start where the old checkpoint left off.
//! - tests/fixtures/checkpoint-6420151 is a 400-step CartPole A2C run (2 envs, both
//!   normalisations) written at 6420151, whose checkpoint nests its diagnostics and counts
//!   `episodes_done` (before checkpoints and metrics shared one run record). Resumed
//!   mid-episode to 800 steps it equals a run trained straight, diagnostics included.

mod common;
use common::{read_json, returns_of};
use std::path::Path;

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        let target = to.join(path.file_name().unwrap());
        if path.is_dir() {
            copy_dir(&path, &target);
        } else {
            std::fs::copy(&path, &target).unwrap();
        }
    }
}

/// Resumes a copy of `fixture` to `budget` (`"episodes"` or `"env_steps"`) and trains its
/// config straight to the same budget: the two run-0 directories.
fn resumed_and_straight(
    tmp: &Path,
    fixture: &str,
    budget: &str,
    to: u64,
) -> (std::path::PathBuf, std::path::PathBuf) {
    let old = tmp.join("old");
    copy_dir(&Path::new(env!("CARGO_MANIFEST_DIR")).join(fixture), &old);
    common::pgrl()
        .args(["resume", "-q", &format!("--{}", budget.replace('_', "-"))])
        .arg(to.to_string())
        .arg(&old)
        .assert()
        .success();
    let mut config = read_json(&old.join("config.json"));
    config[budget] = to.into();
    let cfg = common::write_config(tmp, "c.json", &config);
    let straight = tmp.join("straight");
    common::train_ok(&cfg, &straight, &[]);
    (old.join("run-0"), straight.join("run-0"))
}

#[test]
fn a_checkpoint_of_acf9892_resumes_exactly() {
    let tmp = common::tempdir();
    let (old, straight) = resumed_and_straight(
        tmp.path(),
        "tests/fixtures/checkpoint-acf9892",
        "episodes",
        12,
    );
    let resumed = returns_of(&old);
    assert_eq!(resumed.len(), 12);
    assert_eq!(resumed, returns_of(&straight));
    let m = read_json(&old.join("metrics.json"));
    assert_eq!(m["first_episode"], 6);
    assert_eq!(m["entropy"].as_array().unwrap().len(), 6);
}

#[test]
fn a_checkpoint_of_6420151_resumes_exactly() {
    let tmp = common::tempdir();
    let (old, straight) = resumed_and_straight(
        tmp.path(),
        "tests/fixtures/checkpoint-6420151",
        "env_steps",
        800,
    );
    let (mut resumed, mut straight) = (
        read_json(&old.join("metrics.json")),
        read_json(&straight.join("metrics.json")),
    );
    for m in [&mut resumed, &mut straight] {
        m.as_object_mut().unwrap().remove("wall_seconds");
    }
    assert_eq!(resumed["env_steps"], 800);
    assert!(
        resumed["episodes"].as_u64().unwrap() > 15,
        "{}",
        resumed["episodes"]
    );
    assert_eq!(resumed["first_episode"], 0);
    assert_eq!(resumed, straight);
}
