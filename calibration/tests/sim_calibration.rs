//! End to end on the simulator: plan, move, capture and solve, against the true mount.
//!
//! Noise levels of the noisy study (stated in the closing note): image noise σ = 1.5
//! grey levels per colour channel (the sim's `pixel_noise_levels`), joint-encoder noise
//! σ = 1e-4 rad per joint on every reported position (`joint_noise_rad`), the D415's 640x480
//! intrinsics, and a nominal mount 1 cm / 3° off the truth for the plan.
#![allow(non_snake_case)]

mod common;

use calibration::plan::PlanConfig;
use calibration::{
    calibrate, run_automatic, run_hand_guided, AutomaticRun, CaptureConfig, Cue, Method,
    SolveConfig,
};
use common::pose_difference;
use hal::panda;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use sim_hal::SimRig;
use sim_hal::{SimConfig, SimWorld};

const PIXEL_NOISE_LEVELS: f64 = 1.5;
const JOINT_NOISE_RAD: f64 = 1e-4;

/// The mount as the plan believes it: the truth off by ~1 cm and ~3°, as a CAD value would be.
fn nominal(ee_T_cam: &Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.006, -0.005, 0.006),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.03, -0.03, 0.03)),
    ) * ee_T_cam
}

fn world(seed: u64, pixel_noise_levels: f64, joint_noise_rad: f64) -> SimWorld {
    SimWorld::new(SimConfig {
        object: "chessboard".into(),
        seed,
        pixel_noise_levels,
        joint_noise_rad,
        frame_queue_capacity: Some(1),
        ..SimConfig::default()
    })
    .unwrap()
}

fn run(world: &mut SimWorld, cfg: &CaptureConfig) -> AutomaticRun {
    let rig = SimRig::new(world);
    run_automatic(&mut rig.arm(), &mut rig.camera(), cfg).unwrap()
}

#[test]
fn noise_free_recovers_the_mount_within_1_mm_and_0_1_deg() {
    let mut w = world(1, 0.0, 0.0);
    let mut cfg = CaptureConfig::new(nominal(&w.ee_T_cam()));
    cfg.solve.refine = true; // check the refined answer too
    let r = run(&mut w, &cfg);
    assert_eq!(r.calibration.method, Method::Refined);
    assert_eq!(r.calibration.methods.len(), 6);
    println!("{}", r.calibration.report());
    let cal = &r.calibration;
    assert!(cal.views >= 10, "{} views", cal.views);
    assert!(!cal.rotation_spread.poorly_conditioned);
    for m in &cal.methods {
        let (dt, dr) = pose_difference(&m.ee_T_cam, &w.ee_T_cam());
        println!("{:<10} {dt:.4} mm {dr:.5}°", m.method.name());
        assert!(dt <= 1.0 && dr <= 0.1, "{}: {dt} mm {dr}°", m.method);
    }
    let (dt, dr) = pose_difference(&cal.ee_T_cam, &w.ee_T_cam());
    assert!(dt <= 1.0 && dr <= 0.1, "{dt} mm {dr}°");
    // The arm moved within its limits all along and came back to where it started.
    assert_eq!(
        w.stats().limit_violations,
        0,
        "{:?}",
        w.stats().first_violation
    );
    assert!(w.arm_state().fault.is_none());
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Twenty seeds (board pose, image and encoder noise) with realistic noise: every method's
/// error against the true mount (the five closed-form ones and the refinement), and the answer
/// the default solve chooses, whose median must be within 2 mm and 0.2°. Print with
/// `--nocapture` for the table.
#[test]
fn noisy_study_over_20_seeds() {
    let methods = [
        Method::Tsai,
        Method::Park,
        Method::Horaud,
        Method::Andreff,
        Method::Daniilidis,
        Method::Refined,
    ];
    let mut err: Vec<(Vec<f64>, Vec<f64>)> = vec![(Vec::new(), Vec::new()); methods.len()];
    let (mut chosen_mm, mut chosen_deg) = (Vec::new(), Vec::new());
    let mut picked = std::collections::BTreeMap::new();
    for seed in 0..20 {
        let mut w = world(seed, PIXEL_NOISE_LEVELS, JOINT_NOISE_RAD);
        let mut cfg = CaptureConfig::new(nominal(&w.ee_T_cam()));
        cfg.solve.refine = true; // to report the refined answer too
        let r = run(&mut w, &cfg);
        let cal = &r.calibration;
        assert!(cal.views >= 10, "seed {seed}: {} views", cal.views);
        assert!(!cal.rotation_spread.poorly_conditioned, "seed {seed}");
        for m in &cal.methods {
            let k = methods.iter().position(|x| *x == m.method).unwrap();
            let (dt, dr) = pose_difference(&m.ee_T_cam, &w.ee_T_cam());
            err[k].0.push(dt);
            err[k].1.push(dr);
        }
        // The default solve (best of the five by consistency, no refinement) on the same views.
        let default = calibrate(
            &r.views,
            &cfg.target,
            &w.config().intrinsics,
            &SolveConfig::default(),
        )
        .unwrap();
        *picked.entry(default.method.name()).or_insert(0) += 1;
        let (dt, dr) = pose_difference(&default.ee_T_cam, &w.ee_T_cam());
        chosen_mm.push(dt);
        chosen_deg.push(dr);
    }
    println!(
        "20 seeds, image noise σ = {PIXEL_NOISE_LEVELS} grey levels, joint noise σ = \
         {JOINT_NOISE_RAD} rad"
    );
    println!("method       median mm   max mm   median °    max °");
    for (m, (mm, deg)) in methods.iter().zip(err.iter_mut()) {
        assert_eq!(mm.len(), 20, "{m} failed on some seeds");
        let (max_mm, max_deg) = (
            mm.iter().copied().fold(0.0, f64::max),
            deg.iter().copied().fold(0.0, f64::max),
        );
        println!(
            "{:<12} {:>8.3} {:>8.3} {:>10.4} {:>8.4}",
            m.name(),
            median(mm),
            max_mm,
            median(deg),
            max_deg
        );
    }
    println!("chosen by the consistency residual (default solve): {picked:?}");
    let max_mm = chosen_mm.iter().copied().fold(0.0, f64::max);
    let max_deg = chosen_deg.iter().copied().fold(0.0, f64::max);
    let (med_mm, med_deg) = (median(&mut chosen_mm), median(&mut chosen_deg));
    println!(
        "{:<12} {med_mm:>8.3} {max_mm:>8.3} {med_deg:>10.4} {max_deg:>8.4}",
        "chosen"
    );
    assert!(med_mm <= 2.0 && med_deg <= 0.2, "{med_mm} mm {med_deg}°");
}

/// Straight above the board with only roll and distance varied (no tilt): every relative
/// rotation is about the optical axis. The run completes and the report says it is poorly
/// conditioned.
#[test]
fn a_plan_without_tilt_is_reported_as_poorly_conditioned() {
    let mut w = world(4, PIXEL_NOISE_LEVELS, JOINT_NOISE_RAD);
    let mut cfg = CaptureConfig::new(nominal(&w.ee_T_cam()));
    cfg.plan = PlanConfig {
        max_tilt_deg: 0.0,
        ..PlanConfig::default()
    };
    let r = run(&mut w, &cfg);
    let sp = &r.calibration.rotation_spread;
    println!("{}", r.calibration.report());
    assert!(sp.poorly_conditioned, "{sp:?}");
    assert!(
        sp.principal_deg[0] > 30.0 && sp.principal_deg[1] < 5.0,
        "{sp:?}"
    );
    assert!(r
        .calibration
        .warnings
        .iter()
        .any(|w| w.contains("one axis")));
    assert!(r.calibration.report().contains("POORLY CONDITIONED"));
}

/// Hand-guided capture (a person places the arm; here the cue teleports it at rest): at the
/// planned poses it calibrates like the automatic run, and a view without the board is
/// rejected with the reason rather than used.
#[test]
fn hand_guided_views_calibrate_and_a_view_without_the_board_is_rejected() {
    let mut w = world(8, PIXEL_NOISE_LEVELS, JOINT_NOISE_RAD);
    let cfg = CaptureConfig::new(nominal(&w.ee_T_cam()));
    let base_T_target = w.object_pose() * common::obj_T_target();
    let plan = calibration::plan::plan_poses(
        &w.arm_state().q_rad,
        &base_T_target,
        &cfg.nominal_ee_T_cam,
        &w.config().intrinsics,
        &cfg.target,
        &cfg.plan,
    )
    .unwrap();
    let mut poses: Vec<[f64; 7]> = plan.poses.iter().map(|p| p.q_rad).collect();
    let mut away = poses[0];
    away[0] += 0.8; // turn the base: the camera looks at bare table
    poses.insert(3, away);
    let rig = SimRig::new(&mut w);
    let r = run_hand_guided(&mut rig.arm(), &mut rig.camera(), &cfg, |_views| {
        let Some(q) = poses.pop() else {
            return Ok(Cue::Finish);
        };
        rig.world().set_joint_positions(&q).unwrap();
        Ok(Cue::Capture)
    })
    .unwrap();
    assert_eq!(r.views.len(), plan.poses.len());
    assert!(
        r.calibration
            .warnings
            .iter()
            .any(|m| m.contains("rejected") && m.contains("not in view")),
        "{:?}",
        r.calibration.warnings
    );
    let (dt, dr) = pose_difference(&r.calibration.ee_T_cam, &w.ee_T_cam());
    assert!(dt <= 1.0 && dr <= 0.1, "{dt} mm {dr}°");
}

/// Hand-guided views turning only the last joint rotate the camera about one axis, which the
/// solve reports.
#[test]
fn hand_guided_views_turning_one_joint_are_reported_as_poorly_conditioned() {
    let mut w = world(5, PIXEL_NOISE_LEVELS, JOINT_NOISE_RAD);
    let q0 = w.arm_state().q_rad;
    let cfg = CaptureConfig::new(nominal(&w.ee_T_cam()));
    let rig = SimRig::new(&mut w);
    let r = run_hand_guided(&mut rig.arm(), &mut rig.camera(), &cfg, |views| {
        if views == 10 {
            return Ok(Cue::Finish);
        }
        let mut q = q0;
        q[6] += (views as f64 - 4.5) * 0.12;
        assert!(panda::within_joint_limits(&q, 0.05));
        rig.world().set_joint_positions(&q).unwrap();
        Ok(Cue::Capture)
    })
    .unwrap();
    let cal = &r.calibration;
    let sp = &cal.rotation_spread;
    assert!(sp.poorly_conditioned && sp.principal_deg[1] < 1.0, "{sp:?}");
    assert!(
        cal.warnings[0].contains("essentially about one axis"),
        "{:?}",
        cal.warnings
    );
}

/// Another board layout (7 × 6 inner corners, 25 mm squares), printed so by the simulator:
/// the routine calibrates with it as well.
#[test]
fn a_configured_board_layout_calibrates_as_well() {
    let board = calibration::ChessboardTarget {
        inner_cols: 7,
        inner_rows: 6,
        square_m: 0.025,
    };
    let mut w = SimWorld::new(SimConfig {
        object: "chessboard".into(),
        chessboard: sim_hal::targets::ChessboardSpec {
            inner_cols: board.inner_cols,
            inner_rows: board.inner_rows,
            square_m: board.square_m,
        },
        seed: 6,
        pixel_noise_levels: PIXEL_NOISE_LEVELS,
        joint_noise_rad: JOINT_NOISE_RAD,
        frame_queue_capacity: Some(1),
        ..SimConfig::default()
    })
    .unwrap();
    let mut cfg = CaptureConfig::new(nominal(&w.ee_T_cam()));
    cfg.target = board;
    let r = run(&mut w, &cfg);
    assert!(r.calibration.views >= 10);
    let (dt, dr) = pose_difference(&r.calibration.ee_T_cam, &w.ee_T_cam());
    assert!(dt <= 1.0 && dr <= 0.1, "{dt} mm {dr}°");
}

/// A clearance above the board that no planned path keeps: every view is skipped before the
/// arm moves towards it, so the arm never leaves the start pose and the solve has too few views.
#[test]
fn moves_that_would_bring_the_tcp_under_the_clearance_are_not_made() {
    let mut w = world(2, 0.0, 0.0);
    let q0 = w.arm_state().q_rad;
    let mut cfg = CaptureConfig::new(nominal(&w.ee_T_cam()));
    cfg.tcp_clearance_m = 0.45; // above the start pose's TCP
    let result = {
        let rig = SimRig::new(&mut w);
        run_automatic(&mut rig.arm(), &mut rig.camera(), &cfg)
    };
    let e = result.expect_err("no view can be taken").to_string();
    assert!(e.contains("view"), "{e}");
    let moved = w
        .arm_state()
        .q_rad
        .iter()
        .zip(q0)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(moved < 1e-3, "the arm moved {moved} rad");
}
