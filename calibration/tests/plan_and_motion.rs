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
use hal::arm::{ArmCommand, ArmState, ControlStep, DOF};
use hal::{panda, Arm, ArmClock, HalError, RunEnd};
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

/// A long move at a quarter of the limits (joints 1, 4 and 7 by 0.6, -0.3 and -1.2 rad) from
/// the start of the chessboard world of seed 1.
fn long_move() -> (sim_hal::SimWorld, JointMove) {
    let w = chessboard_world(1);
    let q0 = w.arm_state().q_rad;
    let mut q1 = q0;
    q1[0] += 0.6;
    q1[3] -= 0.3;
    q1[6] -= 1.2;
    (w, JointMove::new(q0, q1, 0.25, 1.0))
}

/// A long move at a quarter of the limits: the simulated Panda records no limit violation and
/// ends where the profile ends (checked on the true camera pose).
#[test]
fn a_quintic_move_stays_within_the_pandas_limits_and_arrives() {
    let (mut w, mv) = long_move();
    let q1 = mv.q_goal;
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

/// An arm whose servo delivers only 90 % of each commanded joint velocity (franka-sim's landed
/// 0.008–0.09 rad off an open-loop move), and whose every 500th cycle comes 20 ms late, as a
/// loaded host's does: meanwhile the arm extrapolates the command at constant acceleration, as
/// the FCI does for missed cycles. Keeps the commands it was given.
struct Sluggish<A> {
    inner: A,
    commanded: Vec<([f64; DOF], f64)>,
}

impl<A: Arm> Arm for Sluggish<A> {
    fn state(&mut self) -> Result<ArmState, HalError> {
        self.inner.state()
    }
    fn run(
        &mut self,
        cycle: &mut dyn FnMut(&ArmState, f64) -> ControlStep,
    ) -> Result<RunEnd, HalError> {
        let commanded = &mut self.commanded;
        let (mut prev, mut last) = ([0.0; DOF], [0.0; DOF]);
        let mut late_s: Option<f64> = None;
        self.inner.run(&mut |s, period_s| {
            let given_s = late_s.map_or(period_s, |t| t + period_s);
            let step = match late_s {
                Some(t) if t + period_s < 0.02 => {
                    late_s = Some(t + period_s);
                    let dq: [f64; DOF] = std::array::from_fn(|i| 2.0 * last[i] - prev[i]);
                    (prev, last) = (last, dq);
                    return ControlStep {
                        command: ArmCommand::JointVelocity(dq),
                        finished: false,
                    };
                }
                _ => {
                    late_s = None;
                    cycle(s, given_s)
                }
            };
            let ArmCommand::JointVelocity(dq) = step.command else {
                panic!("a calibration move commands joint velocities");
            };
            commanded.push((dq, given_s));
            if commanded.len().is_multiple_of(500) {
                late_s = Some(0.0);
            }
            (prev, last) = (last, dq.map(|v| 0.9 * v));
            ControlStep {
                command: ArmCommand::JointVelocity(last),
                ..step
            }
        })
    }
    fn observe(&mut self, sample: &mut dyn FnMut(&ArmState) -> bool) -> Result<(), HalError> {
        self.inner.observe(sample)
    }
    fn recover(&mut self) -> Result<(), HalError> {
        self.inner.recover()
    }
    fn clock(&self) -> ArmClock {
        self.inner.clock()
    }
}

/// The same long move on the sluggish arm still arrives (within 0.5 mrad on every joint),
/// because the move corrects its position: open-loop it would stop 10 % short. What it
/// commands stays within the joint stream's limits throughout (differences over the real
/// periods, the late ones included), and ends at rest.
#[test]
fn a_move_on_an_arm_that_lags_its_commands_still_arrives_within_limits() {
    let (mut w, mv) = long_move();
    let q1 = mv.q_goal;
    let rig = SimRig::new(&mut w);
    let mut arm = Sluggish {
        inner: rig.arm(),
        commanded: Vec::new(),
    };
    execute(&mut arm, &mv, 0.1).unwrap();
    let q = arm.state().unwrap().q_rad;
    for i in 0..DOF {
        assert!(
            (q[i] - q1[i]).abs() < 5e-4,
            "joint {}: {} vs {}",
            i + 1,
            q[i],
            q1[i]
        );
    }
    let c = &arm.commanded;
    assert_eq!(c.last().unwrap().0, [0.0; DOF]);
    let (mut worst_a, mut worst_j) = (0.0f64, 0.0f64);
    for k in 2..c.len() {
        for i in 0..DOF {
            let a1 = (c[k].0[i] - c[k - 1].0[i]) / c[k].1;
            let a0 = (c[k - 1].0[i] - c[k - 2].0[i]) / c[k - 1].1;
            assert!(c[k].0[i].abs() <= 0.25 * panda::DQ_MAX_RAD_S[i] + 0.2 + 1e-9);
            worst_a = worst_a.max(a1.abs() / panda::DDQ_STREAM_MAX_RAD_S2[i]);
            worst_j = worst_j.max(((a1 - a0) / c[k].1).abs() / panda::DDDQ_STREAM_MAX_RAD_S3[i]);
        }
    }
    println!("worst acceleration {worst_a:.3}, jerk {worst_j:.3} of the stream limits");
    assert!(worst_a < 0.6 && worst_j < 0.6, "{worst_a} {worst_j}");
    drop(arm);
    assert_eq!(
        w.stats().limit_violations,
        0,
        "{:?}",
        w.stats().first_violation
    );
}
