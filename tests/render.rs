//! `pgrl render`: a GIF of a saved policy playing, for a gridworld, CartPole and
//! MountainCar; bad input is one line and exit 2.

mod common;
use common::write_config;

/// Frames and size of a GIF file, decoded.
fn gif_frames(path: &std::path::Path) -> (usize, (u16, u16)) {
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options
        .read_info(std::fs::File::open(path).unwrap())
        .unwrap();
    let size = (decoder.width(), decoder.height());
    let mut frames = 0;
    while decoder.read_next_frame().unwrap().is_some() {
        frames += 1;
    }
    (frames, size)
}

#[test]
fn renders_a_gridworld_and_cartpole() {
    let tmp = common::tempdir();
    let cat = write_config(tmp.path(), "cat.json", &common::tiny_config("actor-critic"));
    let exp = tmp.path().join("cat");
    common::train_ok(&cat, &exp, &[]);
    let gif = tmp.path().join("cat.gif");
    common::pgrl()
        .args(["render"])
        .arg(&exp)
        .args([
            "--run",
            "1",
            "--greedy",
            "--episodes",
            "2",
            "--max-frames",
            "20",
            "--out",
        ])
        .arg(&gif)
        .assert()
        .success();
    let (frames, size) = gif_frames(&gif);
    assert!((2..=2 * 21).contains(&frames), "{frames} frames");
    assert!(size.0 >= 200 && size.1 >= 200, "{size:?}");

    let mut c = common::tiny_config("reinforce");
    c["env"] = serde_json::json!({"name": "cartpole"});
    c["episodes"] = 3.into();
    let cp = write_config(tmp.path(), "cp.json", &c);
    let exp = tmp.path().join("cp");
    common::train_ok(&cp, &exp, &[]);
    let gif = tmp.path().join("cp.gif");
    common::pgrl()
        .args(["render"])
        .arg(&exp)
        .arg("--out")
        .arg(&gif)
        .assert()
        .success();
    let (frames, _) = gif_frames(&gif);
    assert!(frames >= 2);
    assert!(std::fs::metadata(&gif).unwrap().len() < 2_000_000);
}

#[test]
fn renders_mountaincar() {
    let tmp = common::tempdir();
    let mut c = common::tiny_config("actor-critic");
    c["env"] = serde_json::json!({"name": "mountaincar"});
    c["episodes"] = 2.into();
    c["runs"] = 1.into();
    let cfg = write_config(tmp.path(), "mc.json", &c);
    let exp = tmp.path().join("mc");
    common::train_ok(&cfg, &exp, &[]);
    let gif = tmp.path().join("mc.gif");
    common::pgrl()
        .args(["render"])
        .arg(&exp)
        .args(["--max-frames", "50", "--out"])
        .arg(&gif)
        .assert()
        .success();
    let (frames, size) = gif_frames(&gif);
    // An untrained policy does not reach the flag: 200 steps, every 5th frame and the last.
    assert_eq!(frames, 41, "{frames} frames");
    assert_eq!(size, (480, 340));
    assert!(std::fs::metadata(&gif).unwrap().len() < 2_000_000);
}

#[test]
fn bad_render_input_is_one_line() {
    let tmp = common::tempdir();
    let cfg = write_config(tmp.path(), "c.json", &common::tiny_config("reinforce"));
    let exp = tmp.path().join("e");
    common::train_ok(&cfg, &exp, &[]);
    for (args, needle) in [
        (vec!["--run", "7", "--out", "x.gif"], "--run"),
        (vec!["--out", "x.png"], ".gif"),
        (vec!["--episodes", "0", "--out", "x.gif"], "--episodes"),
    ] {
        let out = common::pgrl()
            .arg("render")
            .arg(&exp)
            .args(args)
            .current_dir(tmp.path())
            .assert()
            .code(2);
        let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{needle} not in {err}");
    }
    assert!(!tmp.path().join("x.gif").exists());
}
