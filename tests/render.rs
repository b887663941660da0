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

/// A policy trained with `env.observation_scale` is drawn as it acts: its greedy arrows and
/// its episodes are those of `eval`, which feeds it the scaled observations training fed it.
/// Checked against the same policy with the scale folded into its first layer (row i of the
/// weights times factor i, so that both see the same products, bit for bit) and no scale
/// in its config: the two GIFs are the same bytes, and so are the two `eval`s.
#[test]
fn renders_a_scaled_policy_as_eval_plays_it() {
    use pgrl::algo::{tensor2, to_host};
    let tmp = common::tempdir();
    let n = pgrl::env::cat_monsters::NUM_CELLS;
    // Factors far from 1 (some negative), so that the unscaled one-hot cells get other
    // greedy actions than the scaled ones.
    let scale: Vec<f64> = (0..n).map(|i| [-3.0, 0.25, 4.0, -0.5][i % 4]).collect();
    let mut c = common::tiny_config("actor-critic");
    c["runs"] = 1.into();
    // Little training, so that the greedy actions still differ from cell to cell.
    c["episodes"] = 3.into();
    c["env"]["observation_scale"] = serde_json::json!(scale);
    let cfg = write_config(tmp.path(), "scaled.json", &c);
    let scaled = tmp.path().join("scaled");
    common::train_ok(&cfg, &scaled, &[]);

    // The same experiment without the scale: `folded` holds the folded weights, `bare`
    // the trained ones as they are (what a drawing that skips the scale draws).
    let config = pgrl::experiment::load_experiment_config(&scaled).unwrap();
    let checkpoint = scaled.join("run-0").join("checkpoint.pgrl");
    let state = pgrl::checkpoint::load_state(&checkpoint).unwrap();
    let mut unscaled = common::read_json(&scaled.join("config.json"));
    unscaled["env"]
        .as_object_mut()
        .unwrap()
        .remove("observation_scale");
    let experiment = |name: &str, fold: bool| {
        let dir = tmp.path().join(name);
        std::fs::create_dir_all(dir.join("run-0")).unwrap();
        write_config(&dir, "config.json", &unscaled);
        let (mut agent, _, _) = pgrl::eval::load_agent(&config, &scaled.join("run-0")).unwrap();
        if fold {
            let layer = &mut agent.policy.mlp.layers[0];
            let [rows, cols] = layer.weight.val().dims();
            assert_eq!(rows, n, "the first layer's weights are [inputs, outputs]");
            let folded: Vec<f32> = to_host(layer.weight.val())
                .chunks(cols)
                .zip(&scale)
                .flat_map(|(row, &s)| row.iter().map(move |w| w * s as f32))
                .collect();
            layer.weight =
                burn::module::Param::from_tensor(tensor2(folded, rows, cols, &agent.device));
        }
        pgrl::checkpoint::save(&dir.join("run-0").join("checkpoint.pgrl"), &agent, &state).unwrap();
        dir
    };
    let folded = experiment("folded", true);
    let bare = experiment("bare", false);

    let eval = |dir: &std::path::Path| {
        let out = common::pgrl()
            .arg("eval")
            .arg(dir)
            .args(["--greedy", "--episodes", "3", "--json"])
            .assert()
            .success();
        let v: serde_json::Value = serde_json::from_slice(&out.get_output().stdout).unwrap();
        v["runs"][0].clone()
    };
    let (scaled_eval, folded_eval) = (eval(&scaled), eval(&folded));
    assert_eq!(scaled_eval["grid_policy"], folded_eval["grid_policy"]);
    assert_eq!(scaled_eval["returns"], folded_eval["returns"]);
    // The test can fail: skipping the scale changes the greedy policy.
    assert_ne!(scaled_eval["grid_policy"], eval(&bare)["grid_policy"]);

    let render = |dir: &std::path::Path, greedy: bool| {
        let gif = dir.with_extension(if greedy { "greedy.gif" } else { "gif" });
        common::pgrl()
            .arg("render")
            .arg(dir)
            .args(["--episodes", "2", "--max-frames", "40", "--out"])
            .arg(&gif)
            .args(greedy.then_some("--greedy"))
            .assert()
            .success();
        std::fs::read(&gif).unwrap()
    };
    for greedy in [true, false] {
        assert!(
            render(&scaled, greedy) == render(&folded, greedy),
            "the GIF of the scaled policy (greedy: {greedy}) is not that of the folded one"
        );
    }
}
