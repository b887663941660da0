//! The exit statuses of `pgrl` (`error.rs`): 2 and one line on stderr for input refused
//! before work starts, per subcommand; 1 for a failure during work; listed in `--help`.

mod common;
use common::write_config;
use std::path::Path;

/// Runs `pgrl ARGS` in `dir` and checks its exit status and that stderr is one line that
/// contains `needle`.
fn exits(dir: &Path, args: &[&str], code: i32, needle: &str) {
    let out = common::pgrl()
        .args(args)
        .current_dir(dir)
        .assert()
        .code(code);
    let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
    assert_eq!(err.trim_end().lines().count(), 1, "pgrl {args:?}: {err}");
    assert!(
        err.contains(needle),
        "pgrl {args:?}: {needle:?} not in {err}"
    );
}

#[test]
fn every_subcommand_refuses_bad_input_with_status_2() {
    let tmp = common::tempdir();
    let dir = tmp.path();
    let mut c = common::tiny_config("reinforce");
    c["episodes"] = 3.into();
    c["runs"] = 1.into();
    write_config(dir, "c.json", &c);
    common::train_ok(&dir.join("c.json"), &dir.join("e"), &[]);
    std::fs::create_dir(dir.join("empty")).unwrap();
    write_config(
        dir,
        "sweep.json",
        &serde_json::json!({"name": "s", "base": "c.json"}),
    );
    write_config(
        dir,
        "search.json",
        &serde_json::json!({"name": "t", "nope": 1}),
    );
    let cases: &[(&[&str], &str)] = &[
        (
            &["train", "-q", "-c", "c.json", "--set", "gamma=2", "-o", "t"],
            "gamma",
        ),
        (
            &["train", "-q", "-c", "missing.json", "-o", "t"],
            "missing.json",
        ),
        (&["resume", "e", "--episodes", "0"], "--episodes"),
        (&["resume", "empty"], "not a pgrl experiment"),
        (&["eval", "e", "--episodes", "0"], "--episodes"),
        (
            &["bench", "--config", "c.json", "--cohort-runs", "0"],
            "--cohort-runs",
        ),
        (&["bench", "--config", "missing.json"], "missing.json"),
        (&["solve", "missing.json"], "missing.json"),
        (&["plot", "empty"], "summary.json"),
        (
            &["render", "e", "--episodes", "0", "--out", "x.gif"],
            "--episodes",
        ),
        (&["sweep", "sweep.json", "-o", "s"], "grid"),
        (&["tune", "search.json", "-o", "u"], "nope"),
        (&["sweep", "empty"], "not a pgrl sweep"),
        (&["tune", "empty"], "not a pgrl tuning study"),
        (&["reproduce", "--configs", "empty", "-o", "r"], "empty"),
        (&["compare", "empty"], "not a pgrl experiment"),
        (&["configs", "--show", "nope"], "nope"),
    ];
    for (args, needle) in cases {
        exits(dir, args, 2, needle);
    }
    for made in ["t", "s", "u", "r", "x.gif"] {
        assert!(!dir.join(made).exists(), "{made} was written");
    }
}

#[test]
fn a_failure_during_work_exits_1() {
    let tmp = common::tempdir();
    let mut c = common::tiny_config("reinforce");
    c["runs"] = 1.into();
    c["actor_optimizer"]["lr"] = 1e30.into();
    write_config(tmp.path(), "c.json", &c);
    exits(
        tmp.path(),
        &["train", "-q", "-c", "c.json", "-o", "e"],
        1,
        "non-finite logits",
    );
}

#[test]
fn help_lists_the_exit_statuses() {
    let out = common::pgrl().arg("--help").assert().success();
    let help = String::from_utf8_lossy(&out.get_output().stdout).to_string();
    for status in [
        "0 done",
        "1 a failure during work",
        "2 input refused",
        "130 / 143",
    ] {
        assert!(help.contains(status), "{status:?} not in {help}");
    }
}
