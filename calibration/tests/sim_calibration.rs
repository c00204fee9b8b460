//! End to end on the simulator: plan, move, capture and solve, against the true mount.
#![allow(non_snake_case)]

mod common;

use calibration::{run_automatic, AutomaticRun, CaptureConfig};
use common::pose_difference;
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use sim_hal::{SimConfig, SimWorld};

/// The mount as the plan believes it: the truth off by 1 cm and 3°, as a CAD value would be.
fn nominal(ee_T_cam: &Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        nalgebra::Translation3::new(0.006, -0.005, 0.006),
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

fn run(world: &mut SimWorld) -> AutomaticRun {
    let cfg = CaptureConfig::new(nominal(&world.ee_T_cam()));
    run_automatic(world, &cfg).unwrap()
}

#[test]
fn noise_free_recovers_the_mount_within_1_mm_and_0_1_deg() {
    let mut w = world(1, 0.0, 0.0);
    let t0 = std::time::Instant::now();
    let r = run(&mut w);
    eprintln!("{:?}", t0.elapsed());
    eprintln!("{}", r.calibration.report());
    for m in &r.calibration.methods {
        let (dt, dr) = pose_difference(&m.ee_T_cam, &w.ee_T_cam());
        eprintln!("{}: {dt:.3} mm {dr:.4} deg", m.method);
    }
    let (dt, dr) = pose_difference(&r.calibration.ee_T_cam, &w.ee_T_cam());
    assert!(dt <= 1.0 && dr <= 0.1, "{dt} mm {dr}°");
}
