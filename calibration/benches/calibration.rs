//! Speed of the per-image and per-solve steps: corner detection and PnP on a rendered 640x480
//! view, all five hand-eye methods on 15 views, and the optional refinement.
#![allow(non_snake_case)]

use calibration::handeye::{self, View};
use calibration::target::{detect_corners, estimate_pose};
use calibration::{refine, ChessboardTarget};
use criterion::{criterion_group, criterion_main, Criterion};
use hal::panda;
use sim_hal::{SimConfig, SimWorld};

fn views(world: &mut SimWorld, target: &ChessboardTarget) -> Vec<View> {
    let base_T_target = world.object_pose()
        * nalgebra::Isometry3::translation(0.0, 0.0, sim_hal::targets::SHEET_THICKNESS_M);
    let plan = calibration::plan::plan_poses(
        &world.arm_state().q_rad,
        &base_T_target,
        &world.ee_T_cam(),
        &world.config().intrinsics,
        target,
        &calibration::plan::PlanConfig::default(),
    )
    .unwrap();
    plan.poses
        .iter()
        .map(|p| {
            let base_T_cam = panda::base_T_ee(&p.q_rad) * world.ee_T_cam();
            let img = world.render_view(&base_T_cam).color;
            let det = detect_corners(&img, target).unwrap().unwrap();
            let pose = estimate_pose(&det.corners_px, target, &world.config().intrinsics).unwrap();
            View {
                q_rad: p.q_rad,
                base_T_ee: panda::base_T_ee(&p.q_rad),
                cam_T_target: pose.cam_T_target,
                corners_px: det.corners_px,
                reprojection_rms_px: pose.reprojection_rms_px,
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let mut world = SimWorld::new(SimConfig {
        object: "chessboard".into(),
        seed: 1,
        ..SimConfig::default()
    })
    .unwrap();
    let target = ChessboardTarget::default();
    let intr = world.config().intrinsics;
    let img = world.render_view(&world.camera_above_object(0.35)).color;
    c.bench_function("detect_corners 640x480", |b| {
        b.iter(|| detect_corners(&img, &target).unwrap().unwrap())
    });
    let det = detect_corners(&img, &target).unwrap().unwrap();
    c.bench_function("estimate_pose (IPPE + LM)", |b| {
        b.iter(|| estimate_pose(&det.corners_px, &target, &intr).unwrap())
    });
    let v = views(&mut world, &target);
    c.bench_function("solve_all: 5 methods + scores, 15 views", |b| {
        b.iter(|| handeye::solve_all(&v, &target, &intr))
    });
    let (results, _) = handeye::solve_all(&v, &target, &intr);
    let best = handeye::best(&results).unwrap().clone();
    c.bench_function("refine, 15 views", |b| {
        b.iter(|| refine::refine(&v, &target, &intr, &best.ee_T_cam, &best.base_T_target).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
