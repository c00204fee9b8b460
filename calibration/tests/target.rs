#![allow(non_snake_case)]

//! Chessboard detection and pose on rendered views, against the simulator's ground truth.

mod common;

use calibration::target::{detect_corners, estimate_pose};
use calibration::ChessboardTarget;
use common::{chessboard_world, look_at, obj_T_target, pose_difference};
use nalgebra::{Point3, Vector3};
use sim_hal::targets::{ChessboardSpec, SHEET_THICKNESS_M};

#[test]
fn target_corners_match_the_simulated_print() {
    let ours = ChessboardTarget::default().corners_m();
    let sim = ChessboardSpec::default().corners_m();
    assert_eq!(ours.len(), sim.len());
    for (a, b) in ours.iter().zip(&sim) {
        let b_on_print = Point3::new(b.x, b.y, b.z - SHEET_THICKNESS_M);
        assert!((a - b_on_print).norm() < 1e-12, "{a} vs {b}");
    }
}

#[test]
fn symmetric_or_mis_scaled_boards_are_refused_with_the_reason() {
    let even = ChessboardTarget {
        inner_cols: 8,
        inner_rows: 6,
        square_m: 0.02,
    };
    let msg = even.validate().unwrap_err().to_string();
    assert!(msg.contains("half turn") && msg.contains("odd"), "{msg}");
    let mm = ChessboardTarget {
        square_m: 20.0,
        ..ChessboardTarget::default()
    };
    let msg = mm.validate().unwrap_err().to_string();
    assert!(msg.contains("metres"), "{msg}");
}

/// Views from several directions, with the camera rolled through a full turn: the corners come
/// back in the target's order (so their half-turn ambiguity is resolved) within 0.2 px of the
/// true projections, and the pose is within 1 mm and 0.1° of the truth.
#[test]
fn corners_and_pose_match_ground_truth_from_any_roll() {
    let world = chessboard_world(3);
    let intr = world.config().intrinsics;
    let target = ChessboardTarget::default();
    let base_T_target = world.object_pose() * obj_T_target();
    let centre = base_T_target * Point3::origin();
    let mut checked = 0;
    for (k, roll_deg) in [0.0f64, 60.0, 135.0, 180.0, 250.0, 315.0]
        .iter()
        .enumerate()
    {
        let azimuth = k as f64 * 1.1;
        let tilt: f64 = [0.15, 0.45, 0.3][k % 3];
        let dir = Vector3::new(
            tilt.sin() * azimuth.cos(),
            tilt.sin() * azimuth.sin(),
            tilt.cos(),
        );
        let base_T_cam = look_at(
            centre + dir * 0.36,
            centre,
            Vector3::y(),
            roll_deg.to_radians(),
        );
        let view = world.render_view(&base_T_cam);
        let det = detect_corners(&view.color, &target)
            .unwrap()
            .unwrap_or_else(|| panic!("board not found at roll {roll_deg}"));
        let cam_T_target = base_T_cam.inverse() * base_T_target;
        let mut worst = 0.0f64;
        for (p, uv) in target.corners_m().iter().zip(&det.corners_px) {
            let truth = intr.project(&(cam_T_target * p)).unwrap();
            worst = worst.max((truth - uv).norm());
        }
        assert!(worst < 0.2, "roll {roll_deg}: worst corner {worst:.3} px");
        let pose = estimate_pose(&det.corners_px, &target, &intr).unwrap();
        let (dt_mm, dr_deg) = pose_difference(&pose.cam_T_target, &cam_T_target);
        assert!(
            dt_mm < 1.0 && dr_deg < 0.1,
            "roll {roll_deg}: {dt_mm:.3} mm {dr_deg:.4}°"
        );
        assert!(
            pose.reprojection_rms_px < 0.2,
            "{}",
            pose.reprojection_rms_px
        );
        checked += 1;
    }
    assert_eq!(checked, 6);
}

#[test]
fn a_view_without_the_board_detects_nothing() {
    let world = chessboard_world(3);
    let centre = world.object_pose() * Point3::origin();
    // Looking at the table 40 cm beside the board.
    let aside = centre + Vector3::new(0.0, 0.4, 0.0);
    let view = world.render_view(&look_at(
        aside + Vector3::new(0.0, 0.0, 0.35),
        aside,
        Vector3::y(),
        0.0,
    ));
    assert!(detect_corners(&view.color, &ChessboardTarget::default())
        .unwrap()
        .is_none());
}
