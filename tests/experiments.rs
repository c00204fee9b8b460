//! The experiment commands end to end on the simulated HAL, reduced to a few trials: every trial
//! reaches a named terminal state, the reports have their schema, the figures exist, and the
//! results do not depend on `--jobs`.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn vsgrasp(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_vsgrasp"))
        .args(args)
        .output()
        .expect("vsgrasp runs");
    assert!(
        out.status.success(),
        "vsgrasp {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn assert_figure(dir: &Path, stem: &str) {
    for ext in ["png", "svg"] {
        let p = dir.join(format!("{stem}.{ext}"));
        let len = std::fs::metadata(&p)
            .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
            .len();
        assert!(len > 1000, "{} is only {len} bytes", p.display());
    }
}

#[test]
fn experiment2_reduced_has_table1_schema_and_is_independent_of_jobs() {
    let runs: Vec<(PathBuf, String)> = ["1", "2"]
        .iter()
        .map(|jobs| {
            let dir = scratch(&format!("experiment2_jobs{jobs}"));
            vsgrasp(&[
                "experiment2",
                "--trials-per-object",
                "1",
                "--objects",
                "tea_box",
                "--controllers",
                "switching,pbvs-open-loop",
                "--static-controllers",
                "pbvs-open-loop",
                "--seed",
                "3",
                "--jobs",
                jobs,
                "--out",
                dir.to_str().expect("utf-8 path"),
            ]);
            let json = std::fs::read_to_string(dir.join("table1.json")).expect("table1.json");
            (dir, json)
        })
        .collect();
    assert_eq!(runs[0].1, runs[1].1, "--jobs 1 and --jobs 2 differ");
    let (dir, json) = &runs[0];
    let t: Value = serde_json::from_str(json).expect("valid JSON");
    let rows = t["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), 3, "static baseline + two moving rows");
    assert_eq!(rows[0]["condition"], "static");
    assert_eq!(rows[1]["controller"], "switching");
    for r in rows {
        assert_eq!(r["trials"], 1);
        let g = r["grasped"].as_u64().expect("grasped");
        let failures: u64 = r["failures"]
            .as_object()
            .expect("failures")
            .values()
            .map(|v| v.as_u64().expect("count"))
            .sum();
        assert_eq!(
            g + failures,
            1,
            "every trial is a success or a named failure"
        );
    }
    let trials = t["trials"].as_array().expect("trials");
    assert_eq!(trials.len(), 3);
    for tr in trials {
        let state = tr["terminal_state"].as_str().expect("terminal_state");
        assert!(
            ["approach", "servo", "open_loop", "close", "verify"].contains(&state),
            "unnamed terminal state {state}"
        );
        assert!(tr["outcome"]["outcome"].is_string());
        assert_eq!(tr["limit_violations"], 0);
        assert_eq!(tr["truth"]["limit_violations"], 0);
        assert!(tr["time_in_state_s"].is_object());
    }
    assert_figure(dir, "fig6_feature_error");
    let md = std::fs::read_to_string(dir.join("table1.md")).expect("table1.md");
    assert!(md.contains("| switching | moving |"), "{md}");
    let timing: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("timing.json")).expect("timing"))
            .expect("timing JSON");
    assert!(timing["mean_trial"]["render_s"].as_f64().expect("render_s") > 0.0);
}

/// A mesh object through the whole experiment (`scripts/meshes.sh setup` provides it), and the
/// report's account of an object no grasp fits: pybullet's random:295 is 0.4 mm tall.
#[test]
fn experiment2_runs_on_meshes_and_names_the_objects_no_grasp_fits() {
    let dir = scratch("experiment2_meshes");
    vsgrasp(&[
        "experiment2",
        "--trials-per-object",
        "1",
        "--objects",
        "random:42,random:295",
        "--controllers",
        "switching",
        "--static-controllers",
        "--seed",
        "3",
        "--out",
        dir.to_str().expect("utf-8 path"),
    ]);
    let md = std::fs::read_to_string(dir.join("table1.md")).expect("table1.md");
    assert!(
        md.contains("1 of 2 objects fit no grasp of the hand"),
        "{md}"
    );
    assert!(
        md.contains("- random:295: 0.4 mm tall, too flat for the pads"),
        "{md}"
    );
    assert!(md.contains("| switching | moving | "), "{md}");
    let t: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("table1.json")).expect("table1.json"),
    )
    .expect("valid JSON");
    let trials = t["trials"].as_array().expect("trials");
    assert_eq!(trials.len(), 2);
    assert_eq!(trials[1]["object"], "random:295");
    assert_eq!(
        trials[1]["truth_held"], false,
        "a 0.4 mm sliver cannot be held"
    );
}

#[test]
fn experiment1_static_converges_to_the_predicted_goal() {
    let dir = scratch("experiment1");
    vsgrasp(&[
        "experiment1",
        "--seed",
        "2",
        "--duration-s",
        "4",
        "--out",
        dir.to_str().expect("utf-8 path"),
    ]);
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("experiment1.json")).expect("json"))
            .expect("valid JSON");
    let t = &r["trials"][0];
    assert_eq!(t["n_blobs"], 6, "all six blobs of the target found");
    assert_eq!(t["n_goals"], 6, "a goal predicted for each");
    let e0 = t["initial_error_px"].as_f64().expect("initial error");
    let e1 = t["final_feature_error_px"].as_f64().expect("final error");
    assert!(e0 > 20.0, "the start is away from the goal ({e0} px)");
    assert!(e1 < 3.0, "converged to the predicted goal: {e1} px");
    assert_eq!(t["outcome"]["outcome"], "reached");
    assert_figure(&dir, "fig5_feature_error");
    assert_figure(&dir, "fig7a_static_predicted");
    assert_figure(&dir, "fig7b_static_trajectories");
}

#[test]
fn experiment_commands_refuse_bad_values() {
    for args in [
        &["experiment2", "--speed", "-1"][..],
        &["experiment2", "--objects", "banana"],
        &["experiment2", "--jobs", "0"],
        &["sweep", "--speeds", "0.05,nan"],
        &["experiment1", "--duration-s", "0"],
        &["experiment2", "--calibration", "/nonexistent/calib.toml"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_vsgrasp"))
            .args(args)
            .output()
            .expect("vsgrasp runs");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} was accepted");
        assert!(err.contains("error"), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

/// Experiments run on a hand-eye calibration instead of the true mount when given one, and the
/// report says which mount the controller used and how far it is from the truth.
#[test]
fn experiment2_uses_a_simulated_calibration_and_reports_its_error() {
    let dir = scratch("experiment2_calibrated");
    std::fs::create_dir_all(&dir).unwrap();
    let calib = dir.join("calib.toml");
    let calib = calib.to_str().expect("utf-8 path");
    vsgrasp(&["calibrate", "--sim", "--seed", "11", "--out", calib]);
    let out = vsgrasp(&[
        "experiment2",
        "--trials-per-object",
        "1",
        "--objects",
        "tea_box",
        "--controllers",
        "switching",
        "--static-controllers",
        "--synthesizer",
        "antipodal",
        "--seed",
        "3",
        "--calibration",
        calib,
        "--out",
        dir.to_str().expect("utf-8 path"),
    ]);
    let md = String::from_utf8_lossy(&out.stdout);
    let line = md
        .lines()
        .find(|l| l.contains("hand-eye: `"))
        .unwrap_or_else(|| panic!("no hand-eye line in:\n{md}"));
    // calibrate --sim seed 11 is ~0.13 mm and ~0.02° off the true mount.
    let mm: f64 = line
        .split("`, ")
        .nth(1)
        .and_then(|r| r.split(" mm").next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no error in {line}"));
    assert!(mm > 0.0 && mm < 1.0, "{line}");
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("table1.json")).unwrap()).unwrap();
    assert_eq!(
        json["trials"][0]["outcome"]["outcome"], "grasped",
        "{json:#}"
    );
}

#[test]
fn sim_view_writes_the_ggcnn_maps_figure_with_a_grasp_on_the_object() {
    let dir = scratch("sim_view_maps");
    let out = vsgrasp(&[
        "sim-view",
        "--object",
        "wallet",
        "--height-m",
        "0.35",
        "--maps",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("wallet_maps.png"), "{text}");
    let img = image::open(dir.join("wallet_maps.png")).unwrap().to_rgb8();
    // Depth, Q, Φ and W side by side, 300 px each.
    assert_eq!((img.width(), img.height()), (1200, 300));
    // The grasp is drawn in white on the Q tile at its centre region, where the wallet is.
    let white = (300..600)
        .flat_map(|x| (100..200).map(move |y| (x, y)))
        .filter(|&(x, y)| img.get_pixel(x, y).0 == [255, 255, 255])
        .count();
    assert!(
        white > 20,
        "no grasp drawn near the Q tile's centre ({white} px)"
    );
}
