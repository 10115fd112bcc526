//! The real `occugrasp` binary: `plan`'s options reach the server and the
//! in-process planner, and both refuse a bad option with the service's check;
//! `model info` survives a reader that stops early.

use std::path::PathBuf;
use std::process::{Command, Output, Stdio};

use crate::common::{self, model};

/// A PLY file of test scene 0 in a fresh directory.
fn scene_file(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("occugrasp-plan-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("scene.ply");
    std::fs::write(
        &path,
        occugrasp::formats::ply::write_binary(&common::scene(0)),
    )
    .unwrap();
    path
}

fn plan(file: &PathBuf, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_occugrasp"))
        .arg("plan")
        .arg(file)
        .args(extra)
        .env_remove("OCCUGRASP_SERVER")
        .env_remove("OCCUGRASP_WEIGHTS")
        .output()
        .expect("occugrasp runs")
}

fn widths(output: &Output) -> Vec<f64> {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let answer: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    answer["grasps"]
        .as_array()
        .expect("a grasp list")
        .iter()
        .map(|g| g["width"].as_f64().unwrap())
        .collect()
}

#[test]
fn the_width_margin_and_max_opening_reach_the_server() {
    let server = common::shared();
    let file = scene_file("remote");
    let url = format!("http://{}", server.http);
    let base = [
        "--server",
        &url,
        "--max-grasps",
        "10",
        "--no-collision-check",
    ];
    let raw = widths(&plan(
        &file,
        &[&base[..], &["--width-margin", "0"]].concat(),
    ));
    let opened = widths(&plan(
        &file,
        &[&base[..], &["--width-margin", "0.01"]].concat(),
    ));
    assert!(!raw.is_empty());
    assert_eq!(raw.len(), opened.len());
    for (r, o) in raw.iter().zip(&opened) {
        assert!((o - (r + 0.01).min(0.1)).abs() < 1e-5, "{r} opened to {o}");
    }
    let narrow = raw.iter().copied().fold(f64::INFINITY, f64::min) + 1e-4;
    let capped = widths(&plan(
        &file,
        &[
            &base[..],
            &["--width-margin", "0", "--max-opening", &narrow.to_string()],
        ]
        .concat(),
    ));
    assert!(!capped.is_empty() && capped.iter().all(|&w| w <= narrow));

    let refused = plan(&file, &[&base[..], &["--width-margin", "0.5"]].concat());
    assert!(!refused.status.success());
    let message = String::from_utf8_lossy(&refused.stderr);
    assert!(
        message.contains("width_margin must be in 0..=0.1"),
        "{message}"
    );
    std::fs::remove_dir_all(file.parent().unwrap()).unwrap();
}

#[test]
fn the_in_process_planner_checks_options_as_the_service_does() {
    let file = scene_file("local");
    let seed = model::SEED.to_string();
    let base = ["--init-seed", &seed, "--no-collision-check"];
    let raw = widths(&plan(
        &file,
        &[&base[..], &["--max-grasps", "5", "--width-margin", "0"]].concat(),
    ));
    assert!(!raw.is_empty() && raw.len() <= 5);
    for (option, message) in [
        ("--width-margin=0.5", "width_margin must be in 0..=0.1"),
        ("--max-opening=-1", "max_opening must be a positive width"),
        ("--max-grasps=0", "max_grasps must be in 1..=1024"),
    ] {
        let refused = plan(&file, &[&base[..], &[option]].concat());
        assert!(!refused.status.success(), "{option} was accepted");
        let stderr = String::from_utf8_lossy(&refused.stderr);
        assert!(stderr.contains(message), "{option}: {stderr}");
    }
    std::fs::remove_dir_all(file.parent().unwrap()).unwrap();
}

#[test]
fn model_info_survives_a_reader_that_closes_the_pipe() {
    let weights = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/occugrasp-cpu.safetensors"
    );
    let mut child = Command::new(env!("CARGO_BIN_EXE_occugrasp"))
        .args(["model", "info", weights])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("occugrasp runs");
    // Close the read end before the weights have loaded: every write fails
    // with EPIPE, as it does after `| head -1`.
    drop(child.stdout.take());
    let output = child.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// `occugrasp model heads`: the shipped default's heads tell grasp points
/// apart (many approach directions per scene; dead heads give one), and a
/// missing file is an error.
#[test]
fn model_heads_counts_the_shipped_defaults_approach_directions() {
    let weights = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/occugrasp-cpu.safetensors"
    );
    let output = Command::new(env!("CARGO_BIN_EXE_occugrasp"))
        .args([
            "model", "heads", weights, "--scenes", "1", "--points", "5000",
        ])
        .output()
        .expect("occugrasp runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}");
    let mean: f64 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("mean: "))
        .and_then(|l| l.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no mean line in {stdout}"));
    assert!(mean > 10.0, "{mean} distinct approaches: {stdout}");
    let missing = Command::new(env!("CARGO_BIN_EXE_occugrasp"))
        .args(["model", "heads", "/nonexistent.safetensors"])
        .output()
        .expect("occugrasp runs");
    assert!(!missing.status.success());
}
