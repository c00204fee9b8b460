//! The pose plan's promises checked independently (line of sight, distance, joint margins, the
//! board in view, conditioning), and smooth moves on the simulated Panda, whose limit checks are
//! the judge.
#![allow(non_snake_case)]

mod common;

use calibration::motion::{execute, JointMove};
use calibration::plan::{plan_poses, PlanConfig};
use calibration::quality::{rotation_spread, ConditioningLimits};
use calibration::ChessboardTarget;
use common::{chessboard_world, obj_T_target};
use hal::panda;
use nalgebra::{Isometry3, Point3};
use sim_hal::SimRig;

#[test]
fn every_planned_pose_looks_at_the_board_from_range_within_limits_and_sees_it_whole() {
    for seed in [0, 7, 11] {
        let w = chessboard_world(seed);
        let base_T_target = w.object_pose() * obj_T_target();
        let ee_T_cam = w.ee_T_cam();
        let intr = w.config().intrinsics;
        let target = ChessboardTarget::default();
        let cfg = PlanConfig::default();
        let q0 = w.arm_state().q_rad;
        let plan = plan_poses(&q0, &base_T_target, &ee_T_cam, &intr, &target, &cfg).unwrap();
        assert_eq!(
            plan.poses.len() + plan.skipped,
            cfg.num_poses,
            "{:?}",
            plan.notes
        );
        assert!(plan.poses.len() >= 12, "seed {seed}: {:?}", plan.notes);
        assert_eq!(plan.notes.len(), plan.replaced + plan.skipped);
        let centre = base_T_target * Point3::origin();
        for (k, p) in plan.poses.iter().enumerate() {
            // The joint solution really puts the camera where planned (FK, not the IK's word).
            let base_T_cam = panda::base_T_ee(&p.q_rad) * ee_T_cam;
            let d = base_T_cam.inverse() * p.base_T_cam;
            assert!(
                d.translation.vector.norm() < 2e-4 && d.rotation.angle() < 5e-4,
                "{k}"
            );
            assert!(panda::within_joint_limits(&p.q_rad, cfg.joint_margin_rad));
            // Optical axis through the board centre, at the planned distance.
            let cam_centre = base_T_cam.inverse() * centre;
            let off_axis = cam_centre.coords.xy().norm();
            assert!(
                off_axis < 1e-3,
                "pose {k}: centre {off_axis} m off the axis"
            );
            assert!(
                (cfg.distance_m[0] - 1e-3..=cfg.distance_m[1] + 1e-3).contains(&cam_centre.z),
                "pose {k}: {} m",
                cam_centre.z
            );
            // The rendered view shows every corner inside the image.
            let cam_T_target = base_T_cam.inverse() * base_T_target;
            for c in target.corners_m() {
                let uv = intr.project(&(cam_T_target * c)).unwrap();
                assert!(intr.contains(&uv), "pose {k}: corner at {uv}");
            }
        }
        let ee: Vec<Isometry3<f64>> = plan.poses.iter().map(|p| p.base_T_ee).collect();
        let spread = rotation_spread(&ee, &ConditioningLimits::default());
        assert!(!spread.poorly_conditioned, "{spread:?}");
        assert!(spread.principal_deg[2] > 10.0, "{spread:?}");
        assert!(spread.largest_relative_deg > 60.0, "{spread:?}");
    }
}

#[test]
fn a_board_out_of_reach_is_refused_with_advice() {
    let w = chessboard_world(0);
    let far = Isometry3::translation(1.4, 0.0, 0.0) * w.object_pose() * obj_T_target();
    let e = plan_poses(
        &w.arm_state().q_rad,
        &far,
        &w.ee_T_cam(),
        &w.config().intrinsics,
        &ChessboardTarget::default(),
        &PlanConfig::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("reachable") && e.contains("skipped"), "{e}");
}

#[test]
fn bad_plan_settings_are_refused() {
    let too_many = PlanConfig {
        num_poses: 25,
        ..PlanConfig::default()
    };
    assert!(too_many
        .validate()
        .unwrap_err()
        .to_string()
        .contains("10–20"));
    let mm = PlanConfig {
        distance_m: [300.0, 450.0],
        ..PlanConfig::default()
    };
    assert!(mm.validate().unwrap_err().to_string().contains("metres"));
}

/// A long move at a quarter of the limits: the simulated Panda records no limit violation and
/// ends where the profile ends (checked on the true camera pose).
#[test]
fn a_quintic_move_stays_within_the_pandas_limits_and_arrives() {
    let mut w = chessboard_world(1);
    let q0 = w.arm_state().q_rad;
    let mut q1 = q0;
    q1[0] += 0.6;
    q1[3] -= 0.3;
    q1[6] -= 1.2;
    let mv = JointMove::new(q0, q1, 0.25, 1.0);
    execute(&mut SimRig::new(&mut w).arm(), &mv, 0.1).unwrap();
    assert_eq!(
        w.stats().limit_violations,
        0,
        "{:?}",
        w.stats().first_violation
    );
    let reached = w.base_T_cam() * w.ee_T_cam().inverse();
    let d = reached.inverse() * panda::base_T_ee(&q1);
    assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9);
}

/// The same move squeezed into 0.1 s breaks the acceleration limit: the sim faults the arm and
/// the move reports it instead of carrying on.
#[test]
fn a_move_too_fast_for_the_arm_stops_with_the_arms_reason() {
    let mut w = chessboard_world(1);
    let q0 = w.arm_state().q_rad;
    let mut q1 = q0;
    q1[6] -= 1.2;
    let mv = JointMove {
        q_start: q0,
        q_goal: q1,
        duration_s: 0.1,
    };
    let e = execute(&mut SimRig::new(&mut w).arm(), &mv, 0.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("stopped itself"), "{e}");
    assert!(w.stats().limit_violations > 0);
}
