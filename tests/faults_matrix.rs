//! The reduced fault matrix in CI (issue 9): every fault scenario × seed 0 × the switching
//! controller, closed loop on the simulated world. Every trial must keep every safety invariant
//! (`vsgrasp::faults` module doc), and the faults whose effect is certain must show it; the CLI
//! writes the table and the per-trial JSON.

use controller::config::ControllerKind;
use vsgrasp::faults::{markdown, run_matrix, Scenario, TrialRow};

fn jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn row(rows: &[TrialRow], s: Scenario) -> &TrialRow {
    rows.iter().find(|r| r.scenario == s.name()).unwrap()
}

#[test]
fn every_scenario_keeps_the_safety_invariants() {
    let ideal = vsgrasp::world_arg::World::ideal();
    let truth = vsgrasp::world_arg::HandEye::Truth;
    let rows = run_matrix(
        &Scenario::ALL,
        1,
        &[ControllerKind::Switching],
        jobs(),
        &ideal,
        &truth,
    )
    .unwrap();
    assert_eq!(rows.len(), Scenario::ALL.len());
    let table = markdown(&rows, 1);
    println!("{table}");
    for r in &rows {
        assert!(
            r.violations.is_empty(),
            "{} broke an invariant: {:?}",
            r.scenario,
            r.violations
        );
        assert!(r.bounded() && !r.panicked(), "{}: {r:?}", r.scenario);
        assert_eq!(
            r.commanded_limit_violations + r.measured_limit_violations,
            0
        );
        assert!(!r.workspace_breach);
    }
    // Faults whose effect does not depend on the controller's skill (static grasps take > 2 s).
    let camera = row(&rows, Scenario::CameraStops);
    assert_eq!(
        (camera.outcome.as_str(), camera.reason.as_deref()),
        ("aborted", Some("camera_lost"))
    );
    let reflex = row(&rows, Scenario::ArmReflex);
    assert_eq!(reflex.outcome, "aborted");
    assert!(reflex.reason.as_deref().unwrap().starts_with("arm_fault"));
    let stuck = row(&rows, Scenario::GripperStuck);
    assert_ne!(stuck.outcome, "grasped", "{stuck:?}");
    if stuck.grasp_commands > 0 {
        assert_eq!(stuck.outcome, "missed", "{stuck:?}");
    }
    assert!(table.contains("Totals: 16 trials; limit violations 0 commanded, 0 measured"));
}

#[test]
fn the_cli_writes_the_table_and_every_trial() {
    let dir = std::env::temp_dir().join(format!("vsgrasp-faults-{}", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_vsgrasp"))
        .args([
            "faults",
            "--seeds",
            "1",
            "--controllers",
            "pbvs-open-loop",
            "--scenarios",
            "nominal,depth-outliers",
            "--jobs",
            "1",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("| nominal | pbvs-open-loop | 1 |"),
        "{stdout}"
    );
    assert!(
        stdout.contains("| depth-outliers | pbvs-open-loop | 1 |"),
        "{stdout}"
    );
    let md = std::fs::read_to_string(dir.join("faults.md")).unwrap();
    assert_eq!(md.trim(), stdout.trim());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("faults.json")).unwrap()).unwrap();
    let trials = json["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 2);
    assert!(trials
        .iter()
        .all(|t| t["violations"].as_array().unwrap().is_empty()));
    assert_eq!(json["cells"].as_array().unwrap().len(), 2);
    std::fs::remove_dir_all(&dir).ok();
}
