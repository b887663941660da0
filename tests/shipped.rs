//! Installed, not only cloned: the shipped configs, gridworlds and sweeps are inside the
//! binary, so a copy of it run from an empty directory far from the repository (what
//! `cargo install --path .` gives) trains, sweeps, solves and reproduces by name.

mod common;
use std::path::{Path, PathBuf};

#[test]
fn the_shipped_list_is_every_file_under_configs() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    fn walk(dir: &Path, out: &mut Vec<String>, root: &Path) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(&path, out, root);
            } else if path.extension().is_some_and(|e| e == "json") {
                out.push(path.strip_prefix(root).unwrap().display().to_string());
            }
        }
    }
    let mut on_disk = Vec::new();
    walk(&root.join("configs"), &mut on_disk, &root);
    on_disk.sort();
    let mut shipped: Vec<String> = pgrl::shipped::FILES
        .iter()
        .map(|(p, _)| p.to_string())
        .collect();
    shipped.sort();
    assert_eq!(
        shipped, on_disk,
        "src/shipped.rs lists exactly configs/**/*.json"
    );
    for (path, text) in pgrl::shipped::FILES {
        assert_eq!(
            *text,
            std::fs::read_to_string(root.join(path)).unwrap(),
            "{path}"
        );
    }
}

#[test]
fn an_installed_binary_works_from_any_directory() {
    let tmp = common::tempdir();
    let bin_dir = tmp.path().join("bin");
    std::fs::create_dir_all(&bin_dir).unwrap();
    let exe = bin_dir.join("pgrl");
    std::fs::copy(common::bin(), &exe).unwrap();
    let work = tmp.path().join("work");
    std::fs::create_dir_all(&work).unwrap();
    let run = |args: &[&str]| {
        common::Cmd(std::process::Command::new(&exe))
            .current_dir(&work)
            .args(args)
            .assert()
            .success()
    };
    let listed = run(&["configs"]);
    let listing = String::from_utf8_lossy(&listed.get_output().stdout).to_string();
    assert!(listing.contains("tuned/cartpole-reinforce"), "{listing}");
    run(&[
        "train",
        "-q",
        "--config",
        "tuned/cartpole-reinforce",
        "--runs",
        "1",
        "--episodes",
        "3",
    ]);
    assert!(
        work.join("checkpoints/cartpole-reinforce-tuned/run-0/checkpoint.pgrl")
            .exists()
    );
    // A shipped config that names a shipped gridworld file.
    run(&[
        "train",
        "-q",
        "--config",
        "gridworld-687-actor-critic",
        "--runs",
        "1",
        "--episodes",
        "3",
        "--out",
        "g",
    ]);
    run(&["solve", "envs/frozenlake-8x8"]);
    run(&["sweep", "sweeps/cartpole-reinforce", "--list"]);
    run(&["reproduce", "--quick", "--eval-episodes", "2", "--out", "r"]);
    assert!(work.join("r/REPORT.md").exists());
}
