//! `pgrl plot`: PNG and SVG learning curves of a real (tiny) experiment, and its errors.

mod common;

use common::{pgrl, tiny_config, train_ok, write_config};
use std::path::Path;

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// Width and height from the PNG's IHDR chunk (the first chunk, right after the signature).
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert!(bytes.len() > 24, "PNG too short");
    assert_eq!(&bytes[..8], &PNG_SIGNATURE, "not a PNG");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    (be(16), be(20))
}

fn train_tiny(dir: &Path, algorithm: &str) -> std::path::PathBuf {
    let mut config = tiny_config(algorithm);
    config["episodes"] = 20.into();
    let cfg = write_config(dir, &format!("{algorithm}.json"), &config);
    let out = dir.join(algorithm);
    train_ok(&cfg, &out, &[]);
    out
}

/// The error is one line on stderr, starting with "error:".
fn assert_one_line_error(output: &std::process::Output, needle: &str) {
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.starts_with("error:"), "stderr: {stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "stderr: {stderr}");
    assert!(stderr.contains(needle), "stderr lacks {needle:?}: {stderr}");
}

#[test]
fn plots_png_and_svg_and_rejects_bad_input() {
    let tmp = common::tempdir();
    let exp = train_tiny(tmp.path(), "reinforce");

    // Default output: <DIR>/curves.png, 1024x640.
    pgrl().arg("plot").arg(&exp).assert().success();
    let png = std::fs::read(exp.join("curves.png")).unwrap();
    assert_eq!(png_size(&png), (1024, 640));

    // Explicit PNG, smoothed, custom size; no temporary file left behind.
    let out = tmp.path().join("small.png");
    pgrl()
        .arg("plot")
        .arg(&exp)
        .args([
            "--smooth", "5", "--width", "640", "--height", "400", "--out",
        ])
        .arg(&out)
        .assert()
        .success();
    assert_eq!(png_size(&std::fs::read(&out).unwrap()), (640, 400));
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    // SVG with the default label (the config name) and an overriding one.
    let svg_path = tmp.path().join("curves.svg");
    pgrl()
        .arg("plot")
        .arg(&exp)
        .arg("--out")
        .arg(&svg_path)
        .assert()
        .success();
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(200)]);
    for text in [
        "tiny-reinforce",
        "episode",
        "return (undiscounted)",
        "optimum (solver)",
        "±1 std over runs",
        "Cat-vs-Monsters",
    ] {
        assert!(svg.contains(text), "SVG lacks {text:?}");
    }
    pgrl()
        .arg("plot")
        .arg(&exp)
        .arg(&exp)
        .args([
            "--labels",
            "first run,second run",
            "--title",
            "My title",
            "--out",
        ])
        .arg(&svg_path)
        .assert()
        .success();
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    for text in ["first run", "second run", "My title"] {
        assert!(svg.contains(text), "SVG lacks {text:?}");
    }

    // Errors: one line, non-zero exit, and no output file.
    let bad = tmp.path().join("curves.jpg");
    let output = pgrl()
        .arg("plot")
        .arg(&exp)
        .arg("--out")
        .arg(&bad)
        .output()
        .unwrap();
    assert_one_line_error(&output, ".jpg");
    assert!(!bad.exists());

    let missing = tmp.path().join("no-such-experiment");
    let output = pgrl()
        .arg("plot")
        .arg(&missing)
        .arg("--out")
        .arg(tmp.path().join("x.png"))
        .output()
        .unwrap();
    assert_one_line_error(&output, "summary.json");

    let corrupt = tmp.path().join("corrupt");
    std::fs::create_dir(&corrupt).unwrap();
    std::fs::write(corrupt.join("summary.json"), "{ not json").unwrap();
    let output = pgrl()
        .arg("plot")
        .arg(&exp)
        .arg(&corrupt)
        .arg("--out")
        .arg(tmp.path().join("x.png"))
        .output()
        .unwrap();
    assert_one_line_error(&output, "summary.json");
    assert!(!tmp.path().join("x.png").exists());

    let output = pgrl()
        .arg("plot")
        .arg(&exp)
        .args(["--labels", "a,b", "--out"])
        .arg(tmp.path().join("x.png"))
        .output()
        .unwrap();
    assert_one_line_error(&output, "--labels");
}
