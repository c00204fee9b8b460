//! The whole switching controller, closed loop on the simulated world: a static grasp end to
//! end, velocity continuity at the PBVS → IBVS switch, the Panda's limits never crossed, and a
//! grasp with a hand-eye calibration made by `vsgrasp calibrate` instead of the true mount.

#![allow(non_snake_case)] // `ee_T_cam` style pose names are the project convention.

use controller::config::{ControllerConfig, ControllerKind};
use controller::machine::Outcome;
use std::process::Command;
use vsgrasp::sim_cli::{run_sim_trial, sim_config, SimTrialReport, SynthesizerArgs};

fn trial(
    object: &str,
    seed: u64,
    ee_T_cam: Option<nalgebra::Isometry3<f64>>,
) -> (SimTrialReport, Vec<controller::machine::FrameLog>) {
    trial_in(sim_config(object, seed, 0.0), ee_T_cam)
}

/// A static `switching` trial with the antipodal synthesiser in the world `sim`.
fn trial_in(
    sim: sim_hal::SimConfig,
    ee_T_cam: Option<nalgebra::Isometry3<f64>>,
) -> (SimTrialReport, Vec<controller::machine::FrameLog>) {
    let (report, ctx) = run_sim_trial(
        sim,
        ControllerConfig::default(),
        ControllerKind::Switching,
        vsgrasp::trial::Latency::modelled(1.0 / 30.0),
        SynthesizerArgs::antipodal()
            .build(&ControllerConfig::default())
            .unwrap(),
        ee_T_cam,
        None,
    )
    .unwrap();
    (report, ctx.log)
}

#[test]
fn static_grasp_runs_every_state_within_the_limits_and_switches_without_a_step() {
    let (r, log) = trial("tea_box", 3, None);
    assert_eq!(r.summary.outcome, Outcome::Grasped, "{r:#?}");
    assert!(
        r.truth_held,
        "the simulator does not see the object in the hand"
    );
    for state in ["approach", "servo", "close", "verify"] {
        assert!(
            r.summary.time_in_state_s.contains_key(state),
            "never in {state}: {:?}",
            r.summary.time_in_state_s
        );
    }
    assert_eq!(r.summary.limit_violations, 0);
    assert_eq!(r.truth.limit_violations, 0, "{:?}", r.truth.first_violation);
    assert!(r.summary.max_ee_accel_m_s2 <= hal::panda::EE_LINEAR_ACC_MAX_M_S2);
    assert!(r.summary.max_ee_jerk_m_s3 <= hal::panda::EE_LINEAR_JERK_MAX_M_S3);
    assert!(r.truth.min_tcp_height_above_table_m > 0.0);
    let h = r.summary.handover_distance_m.expect("a handover happened");
    assert!(h <= 0.25 && h > 0.2, "handover at {h} m");
    // Continuity: the first IBVS target equals the last PBVS target (the blend starts there).
    let first_servo = log.iter().position(|l| l.state == "servo").unwrap();
    let last_pbvs = log[..first_servo]
        .iter()
        .rev()
        .find(|l| l.state == "approach" && l.base_twist != [0.0; 6])
        .unwrap();
    let jump: f64 = log[first_servo]
        .base_twist
        .iter()
        .zip(last_pbvs.base_twist.iter())
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(jump < 1e-9, "the command jumps by {jump} at the switch");
    // One log entry per frame: the frame that left the approach (depth too near) went through
    // Handover into Servo, and its one entry holds the approach's depth and Servo's matches.
    assert!(
        log.windows(2).all(|w| w[0].t_s < w[1].t_s),
        "a frame logged twice"
    );
    let switch = &log[first_servo];
    assert!(
        switch.object_depth_m.is_some_and(|d| d <= 0.25) && switch.n_matches > 0,
        "{switch:?}"
    );
}

#[test]
fn a_grasp_with_the_calibrated_mount_succeeds_like_one_with_the_true_mount() {
    let dir = std::env::temp_dir().join(format!("vsgrasp-calib-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("ee_T_cam.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_vsgrasp"))
        .args(["calibrate", "--sim", "--seed", "1", "--out"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cal = calibration::CalibrationFile::load(&file).unwrap();
    let (truth, _) = trial("tea_box", 3, None);
    let (calibrated, _) = trial("tea_box", 3, Some(cal.ee_T_cam));
    assert_eq!(truth.summary.outcome, Outcome::Grasped);
    assert_eq!(
        calibrated.summary.outcome,
        Outcome::Grasped,
        "{calibrated:#?}"
    );
    let (a, b) = (
        truth.summary.final_feature_error_px.unwrap(),
        calibrated.summary.final_feature_error_px.unwrap(),
    );
    assert!(
        (a - b).abs() < 3.0,
        "final feature error {a} px (true mount) vs {b} px (calibrated)"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Tea box seed 2 starts at the image border: the approach centres it (and finds no grasp on
/// some frames) and never goes open-loop.
fn border_trial() -> (SimTrialReport, Vec<controller::machine::FrameLog>) {
    let (r, log) = trial("tea_box", 2, None);
    assert!(
        log.iter()
            .any(|l| l.note == Some("centring a partly visible object")),
        "the scene no longer starts with the object at the border"
    );
    (r, log)
}

/// Log bug 1 (issue 23): the approach's "centring a partly visible object" note was reported as
/// the trial's open-loop reason.
#[test]
fn centring_is_no_open_loop_reason() {
    let (r, log) = border_trial();
    assert!(log.iter().all(|l| l.state != "open_loop"));
    assert_eq!(r.summary.open_loop_reason, None);
}

/// Log bug 2 (issue 23): a frame without a grasp logged a zero twist while the camera was being
/// moved over the object.
#[test]
fn frames_without_a_grasp_log_the_twist_they_command() {
    let (_, log) = border_trial();
    let no_grasp: Vec<_> = log
        .iter()
        .filter(|l| l.state == "approach" && l.grasp.is_none())
        .collect();
    assert!(!no_grasp.is_empty(), "every frame had a grasp");
    assert!(
        no_grasp.iter().any(|l| l.base_twist != [0.0; 6]),
        "frames without a grasp logged only zero twists: {:?}",
        no_grasp.iter().map(|l| l.base_twist).collect::<Vec<_>>()
    );
}

/// The controller is told the table height, never handed the simulator's: with the table 5 cm
/// higher than configured it aborts on the first frame without moving, and told the right
/// height (and the floor above it) it grasps.
#[test]
fn a_wrong_table_height_aborts_before_moving_and_the_right_one_grasps() {
    use controller::machine::AbortReason;
    let run = |cfg: ControllerConfig| {
        let mut sim = sim_config("tea_box", 3, 0.0);
        sim.table_height_m = 0.05;
        run_sim_trial(
            sim,
            cfg,
            ControllerKind::Switching,
            vsgrasp::trial::Latency::modelled(1.0 / 30.0),
            SynthesizerArgs::antipodal()
                .build(&ControllerConfig::default())
                .unwrap(),
            None,
            None,
        )
        .unwrap()
        .0
    };
    let wrong = run(ControllerConfig::default());
    assert_eq!(
        wrong.summary.outcome,
        Outcome::Aborted(AbortReason::TableHeightMismatch {
            configured_mm: 0,
            seen_mm: 50
        })
    );
    assert!(wrong.summary.max_ee_speed_m_s < 1e-9, "{:?}", wrong.summary);
    let mut told = ControllerConfig {
        table_height_m: 0.05,
        ..ControllerConfig::default()
    };
    told.shaper.workspace.floor_z_m += 0.05;
    let right = run(told);
    assert_eq!(
        right.summary.outcome,
        Outcome::Grasped,
        "{:?}",
        right.summary
    );
    assert!(right.truth_held);
}

/// The trial grasped after its first frames backed the camera off (climbing).
fn assert_backed_off_then_grasped(report: &SimTrialReport, log: &[controller::machine::FrameLog]) {
    let first: Vec<_> = log.iter().take(3).map(|l| (l.note, l.base_twist)).collect();
    assert_eq!(report.summary.outcome, Outcome::Grasped, "{first:?}");
    let backing: Vec<_> = log
        .iter()
        .take_while(|l| l.note.is_some_and(|n| n.contains("backing off")))
        .collect();
    assert!(!backing.is_empty(), "never backed off: {:?}", log[0]);
    assert!(
        backing.iter().all(|l| l.base_twist[2] > 0.0),
        "backing off climbs: {backing:?}"
    );
    assert_eq!(report.truth.limit_violations, 0);
}

/// The arm starts low over the object, its first grasp already nearer than depth is valid
/// (`handover.min_valid_range_m`): nothing was recorded to hand over or reach. The controller
/// backs off up the approach axis until depth is valid, then approaches and grasps (it used to
/// abort `no_grasp` on the first frame).
#[test]
fn a_start_too_near_for_depth_backs_off_and_grasps() {
    let mut sim = sim_config("cube", 3, 0.0);
    sim.start_camera_height_m = 0.28;
    let (report, log) = trial_in(sim, None);
    assert_backed_off_then_grasped(&report, &log);
}

#[test]
fn a_start_so_low_the_object_fills_the_view_backs_off_and_grasps() {
    // The tea box's top 13 cm from the camera: no depth on it at all, so no grasp is seen.
    let mut sim = sim_config("tea_box", 3, 0.0);
    sim.start_camera_height_m = 0.20;
    let (report, log) = trial_in(sim, None);
    assert_backed_off_then_grasped(&report, &log);
}
