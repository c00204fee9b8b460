//! Behaviour of the lockstep world: determinism, grasp outcomes, the camera mount, the start
//! pose, the arm's limit checks and the fault hooks.
#![allow(non_snake_case)] // `a_T_b` pose names, as everywhere in the project.

use hal::arm::ArmCommand;
use hal::{panda, ArmFault, Gripper, RgbdCamera, Twist};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sim_hal::{FaultConfig, GraspVerdict, MotionConfig, SimConfig, SimWorld};

fn config(object: &str, seed: u64) -> SimConfig {
    SimConfig {
        seed,
        object: object.into(),
        ..SimConfig::default()
    }
}

/// Hand pointing down with its closing axis (y) at `yaw` in the base frame.
fn down_rotation(yaw: f64) -> UnitQuaternion<f64> {
    let z = Vector3::new(0.0, 0.0, -1.0);
    let y = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let x = y.cross(&z);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(
        &[x, y, z],
    )))
}

/// Teleport the hand to `tcp` with closing axis at `yaw` (or `yaw ± π`, the same grasp, picking
/// the joint solution furthest from the limits).
fn place_hand(w: &mut SimWorld, tcp: Point3<f64>, yaw: f64) {
    let pi = std::f64::consts::PI;
    let margin = |q: &[f64; 7]| {
        (0..7)
            .map(|i| (q[i] - panda::Q_MIN_RAD[i]).min(panda::Q_MAX_RAD[i] - q[i]))
            .fold(f64::INFINITY, f64::min)
    };
    let q = [yaw, yaw - pi, yaw + pi]
        .iter()
        .filter_map(|y| {
            let target = Isometry3::from_parts(Translation3::from(tcp.coords), down_rotation(*y));
            panda::inverse_kinematics(&target, &panda::Q_READY_RAD)
        })
        .max_by(|a, b| margin(a).total_cmp(&margin(b)))
        .expect("reachable");
    w.set_joint_positions(&q).unwrap();
}

/// Close the hand on a static object and report the verdict and whether it is held.
fn grasp_at(offset_along_x: f64, yaw_extra: f64, height: f64) -> (GraspVerdict, bool) {
    let mut w = SimWorld::new(config("tea_box", 1)).unwrap();
    w.set_object_pose(0.45, 0.0, 0.2);
    let obj = w.object_pose();
    let tcp = obj * Point3::new(offset_along_x, 0.0, height);
    // Object y axis is its short (6.5 cm) side: close across it.
    place_hand(&mut w, tcp, 0.2 + std::f64::consts::FRAC_PI_2 + yaw_extra);
    w.grasp(0.065, 0.1, 20.0, 0.01).unwrap();
    for _ in 0..2000 {
        w.tick();
        if !Gripper::state(&w).is_moving {
            break;
        }
    }
    (w.grasp_verdict().unwrap(), Gripper::state(&w).is_grasped)
}

#[test]
fn a_slipped_object_comes_to_rest_clear_of_the_hand_and_can_be_grasped_again() {
    let mut w = SimWorld::new(config("tea_box", 1)).unwrap();
    w.set_object_pose(0.45, 0.0, 0.2);
    let before = w.object_pose();
    // 7.5 cm along the 14 cm box: the pads hang over its end and it twists out (OffCentre).
    let yaw = 0.2 + std::f64::consts::FRAC_PI_2;
    place_hand(&mut w, before * Point3::new(0.075, 0.0, 0.04), yaw);
    w.grasp(0.065, 0.1, 20.0, 0.01).unwrap();
    for _ in 0..2000 {
        w.tick();
    }
    assert_eq!(w.grasp_verdict(), Some(GraspVerdict::OffCentre));
    assert!(!w.object_held());
    let after = w.object_pose();
    let shift = after.translation.vector - before.translation.vector;
    // Pushed across the jaw (along the box's long x axis here), out past the fingers, not turned.
    let box_x = before.rotation * Vector3::x();
    assert!(
        shift.z.abs() < 1e-12 && shift.cross(&box_x).norm() < 1e-9,
        "{shift:?}"
    );
    assert!(
        shift.dot(&box_x) < -0.005,
        "pushed towards its centre's side: {shift:?}"
    );
    assert!(after.rotation.angle_to(&before.rotation) < 1e-12);
    assert_eq!(w.stats().objects_squeezed_out, 1);
    assert_eq!(w.stats().finger_collisions, 0);
    // It rests there, undisturbed: a centred grasp at the new place holds.
    for _ in 0..100 {
        w.tick();
    }
    assert_eq!(w.object_pose(), after);
    // Open well above it, then come down around it.
    place_hand(&mut w, after * Point3::new(0.0, 0.0, 0.2), yaw);
    w.move_to(panda::HAND_MAX_WIDTH_M, 0.1).unwrap();
    for _ in 0..1000 {
        w.tick();
    }
    place_hand(&mut w, after * Point3::new(0.0, 0.0, 0.04), yaw);
    w.grasp(0.065, 0.1, 20.0, 0.01).unwrap();
    for _ in 0..2000 {
        w.tick();
    }
    assert_eq!(w.grasp_verdict(), Some(GraspVerdict::Held));
    assert!(w.object_held());
    assert_eq!(w.stats().first_grasp_verdict, Some(GraspVerdict::OffCentre));
    assert_eq!(w.stats().grasp_commands, 2);
}

#[test]
fn centred_aligned_grasp_holds_and_the_object_rides_with_the_hand() {
    let mut w = SimWorld::new(config("tea_box", 1)).unwrap();
    w.set_object_pose(0.45, 0.0, 0.2);
    let tcp = w.object_pose() * Point3::new(0.0, 0.0, 0.04);
    place_hand(&mut w, tcp, 0.2 + std::f64::consts::FRAC_PI_2);
    w.grasp(0.065, 0.1, 20.0, 0.01).unwrap();
    for _ in 0..1000 {
        w.tick();
    }
    assert_eq!(w.grasp_verdict(), Some(GraspVerdict::Held));
    let g = Gripper::state(&w);
    assert!(g.is_grasped && (g.width_m - 0.065).abs() < 1e-6, "{g:?}");
    // Lift 5 cm with a smooth velocity profile; the object comes along.
    let z0 = w.object_pose().translation.z;
    for k in 0..1000 {
        let s = (std::f64::consts::PI * k as f64 / 1000.0).sin();
        let v = 0.05 * s * s;
        if let Err(e) = w.command(&ArmCommand::EeTwist(Twist::new(
            Vector3::new(0.0, 0.0, 2.0 * v),
            Vector3::zeros(),
        ))) {
            panic!("{e}: {:?}", w.stats().first_violation);
        }
        w.tick();
    }
    assert_eq!(
        w.stats().limit_violations,
        0,
        "{:?}",
        w.stats().first_violation
    );
    let lifted = w.object_pose().translation.z - z0;
    assert!((lifted - 0.05).abs() < 0.003, "lifted {lifted}");
    assert_eq!(
        w.stats().limit_violations,
        0,
        "{:?}",
        w.stats().first_violation
    );
}

#[test]
fn grasp_outcome_rule_rejects_bad_grasps() {
    assert_eq!(grasp_at(0.0, 0.0, 0.04), (GraspVerdict::Held, true));
    // 4.5 cm along the 14 cm box: both pads still on the long faces, it holds.
    assert_eq!(grasp_at(0.045, 0.0, 0.04), (GraspVerdict::Held, true));
    // 6.5 cm: the pads hang 4 mm over the end; 14 mm of each is still on the face, it holds.
    assert_eq!(grasp_at(0.065, 0.0, 0.04), (GraspVerdict::Held, true));
    // 7.5 cm: only 4 mm of each pad is on the face.
    assert_eq!(grasp_at(0.075, 0.0, 0.04).0, GraspVerdict::OffCentre);
    // Closing 24° off the face normal: outside the friction cone (21.8°).
    assert_eq!(
        grasp_at(0.0, 24f64.to_radians(), 0.04).0,
        GraspVerdict::OffCentre
    );
    // 30° off: the pads' far corners are already in the 6.5 cm box (4 cos 30° − 0.9 sin 30°
    // < 3.25 cm), a finger came down on it.
    assert_eq!(
        grasp_at(0.0, 30f64.to_radians(), 0.04).0,
        GraspVerdict::WiderThanOpening
    );
    // Long side (14 cm) across the fingers.
    assert_eq!(
        grasp_at(0.0, std::f64::consts::FRAC_PI_2, 0.04).0,
        GraspVerdict::WiderThanOpening
    );
    // TCP only 5 mm below the 7 cm top: pads do not overlap enough.
    assert_eq!(grasp_at(0.0, 0.0, 0.065).0, GraspVerdict::TooHigh);
    // Above the object entirely: the fingers close on nothing.
    assert_eq!(
        grasp_at(0.0, 0.0, 0.10),
        (GraspVerdict::ClosedOnNothing, false)
    );
}

#[test]
fn camera_mount_sees_the_grasp_point_from_a_few_centimetres() {
    let w = SimWorld::new(config("tea_box", 0)).unwrap();
    let ee_T_cam = w.ee_T_cam();
    let intr = w.config().intrinsics;
    // TCP 2 cm below a top face: where does the top-surface point above the TCP appear?
    let top_in_ee = Point3::new(0.0, 0.0, -0.02);
    let cam_p = ee_T_cam.inverse() * top_in_ee;
    let uv = intr.project(&cam_p).unwrap();
    assert!(intr.contains(&uv), "{uv}");
    assert!(
        (0.05..=0.08).contains(&cam_p.z),
        "camera {} m from the top",
        cam_p.z
    );
    println!(
        "grasp point at the goal: ({:.1}, {:.1}) px, {:.3} m in front of the camera",
        uv.x, uv.y, cam_p.z
    );
}

#[test]
fn start_pose_has_the_camera_40cm_above_looking_at_the_zone() {
    let w = SimWorld::new(config("tea_box", 0)).unwrap();
    let cam = w.base_T_cam();
    assert!(
        (cam.translation.z - 0.40).abs() < 1e-3,
        "{}",
        cam.translation.z
    );
    let axis = cam.rotation * Vector3::z();
    let t = -cam.translation.z / axis.z;
    let hit = cam.translation.vector + axis * t;
    let zone = MotionConfig::default().zone_centre_m;
    assert!(
        (hit.x - zone[0]).abs() < 1e-3 && (hit.y - zone[1]).abs() < 1e-3,
        "{hit}"
    );
    // The hand points down.
    let ee_z = w.arm_state().base_T_ee.rotation * Vector3::z();
    assert!(ee_z.z < -0.999);
}

/// A scripted run: smooth twist, then a grasp; returns a digest of every frame and state.
fn scripted_run(seed: u64) -> (Vec<u64>, Vec<[f64; 7]>, Option<GraspVerdict>) {
    let mut cfg = config("soup_can", seed);
    cfg.motion.max_speed_m_s = 0.05;
    cfg.motion.max_yaw_rate_rad_s = 0.2;
    cfg.depth_noise_per_m = 0.005;
    let mut w = SimWorld::new(cfg).unwrap();
    let mut digests = Vec::new();
    let mut qs = Vec::new();
    for k in 0..400 {
        let s = (std::f64::consts::PI * k as f64 / 400.0).sin();
        let v = 0.04 * s * s;
        w.command(&ArmCommand::EeTwist(Twist::new(
            Vector3::new(v, -v * 0.5, -v),
            Vector3::new(0.0, 0.0, v),
        )))
        .unwrap();
        if k == 200 {
            w.grasp(0.03, 0.1, 20.0, 0.01).unwrap();
        }
        w.tick();
        if let Some(f) = w.poll_frame().unwrap() {
            let mut h: u64 = 0xcbf2_9ce4_8422_2325;
            for b in f.color.data.iter().copied().chain(
                f.depth
                    .data_m
                    .iter()
                    .flat_map(|d| d.to_bits().to_le_bytes()),
            ) {
                h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
            }
            digests.push(h ^ f.frame_index);
        }
        qs.push(w.arm_state().q_rad);
    }
    (digests, qs, w.grasp_verdict())
}

#[test]
fn same_seed_is_bit_identical_other_seed_differs() {
    let a = scripted_run(5);
    let b = scripted_run(5);
    let c = scripted_run(6);
    assert_eq!(a.0.len(), 13, "13 frames in 400 ms at 30 Hz");
    assert_eq!(a.0, b.0, "frames differ between identical runs");
    let bits = |q: &Vec<[f64; 7]>| q.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.1), bits(&b.1), "joint trajectories differ");
    assert_eq!(a.2, b.2);
    assert_ne!(a.0, c.0, "another seed gave the same frames");
}

#[test]
fn a_velocity_step_faults_the_arm_and_silence_while_moving_too() {
    let mut w = SimWorld::new(config("cube", 0)).unwrap();
    w.command(&ArmCommand::EeTwist(Twist::new(
        Vector3::new(0.1, 0.0, 0.0),
        Vector3::zeros(),
    )))
    .unwrap();
    w.tick();
    assert_eq!(w.arm_state().fault, Some(ArmFault::MotionLimit));
    assert!(w
        .stats()
        .first_violation
        .as_deref()
        .unwrap()
        .contains("acceleration"));
    assert!(w.command(&ArmCommand::JointVelocity([0.0; 7])).is_err());

    let mut w = SimWorld::new(config("cube", 0)).unwrap();
    for k in 0..50 {
        let v = 1e-3 * k as f64 * 0.001 * 1000.0; // 1 m/s² ramp
        w.command(&ArmCommand::EeTwist(Twist::new(
            Vector3::new(0.0, 0.0, -v * 0.01),
            Vector3::zeros(),
        )))
        .unwrap();
        w.tick();
    }
    assert_eq!(w.arm_state().fault, None, "{:?}", w.stats().first_violation);
    for _ in 0..25 {
        w.tick();
    }
    assert_eq!(w.arm_state().fault, Some(ArmFault::CommunicationLost));
}

#[test]
fn fault_hooks_drop_delay_stop_and_break() {
    let count_frames = |faults: FaultConfig, ticks: u32| {
        let mut cfg = config("cube", 3);
        cfg.faults = faults;
        let mut w = SimWorld::new(cfg).unwrap();
        let mut got = Vec::new();
        for _ in 0..ticks {
            w.tick();
            if let Some(f) = w.poll_frame().unwrap() {
                got.push((f.frame_index, f.capture_time_s, w.time_s(), f.color));
            }
        }
        (got, w)
    };
    let (base, _) = count_frames(FaultConfig::default(), 1000);
    assert_eq!(base.len(), 31, "frames at 0, 1/30, …, 1 s");
    let (dropped, _) = count_frames(
        FaultConfig {
            drop_frame_prob: 0.5,
            ..Default::default()
        },
        1000,
    );
    assert!(
        (8..=22).contains(&dropped.len()),
        "{} of 30 delivered",
        dropped.len()
    );
    let (late, _) = count_frames(
        FaultConfig {
            frame_delay_s: 0.1,
            ..Default::default()
        },
        1000,
    );
    assert!(late.iter().all(|(_, cap, now, _)| now - cap >= 0.0995));
    let (stopped, _) = count_frames(
        FaultConfig {
            camera_stops_at_s: Some(0.5),
            ..Default::default()
        },
        1000,
    );
    assert!(stopped.iter().all(|(_, cap, _, _)| *cap < 0.5) && stopped.len() == 15);
    let (dim, _) = count_frames(
        FaultConfig {
            brightness_change_at_s: Some(0.0),
            brightness_gain: 0.5,
            ..Default::default()
        },
        40,
    );
    let mean = |img: &hal::RgbImage| {
        img.data.iter().map(|v| *v as f64).sum::<f64>() / img.data.len() as f64
    };
    assert!(mean(&dim[0].3) < 0.6 * mean(&base[0].3));
    let (_, w) = count_frames(
        FaultConfig {
            arm_reflex_at_s: Some(0.2),
            ..Default::default()
        },
        300,
    );
    assert_eq!(w.arm_state().fault, Some(ArmFault::Reflex));
    let mut cfg = config("cube", 3);
    cfg.faults.gripper_stuck = true;
    let mut w = SimWorld::new(cfg).unwrap();
    w.grasp(0.05, 0.1, 20.0, 0.01).unwrap();
    for _ in 0..500 {
        w.tick();
    }
    assert_eq!(Gripper::state(&w).width_m, panda::HAND_MAX_WIDTH_M);
}

/// Encoder noise: exact by default; with `joint_noise_rad` the reported positions scatter around
/// the true ones with that σ, repeat within a tick, differ between ticks, and `base_T_ee` is FK
/// of the reported positions. The true arm does not move.
#[test]
fn joint_encoder_noise_has_the_configured_sigma_and_is_repeatable_within_a_tick() {
    let q_true = [0.1, -0.6, 0.05, -2.3, 0.02, 1.7, 0.8];
    let mut exact = SimWorld::new(config("cube", 5)).unwrap();
    exact.set_joint_positions(&q_true).unwrap();
    exact.tick();
    assert_eq!(exact.arm_state().q_rad, q_true);

    let sigma = 1e-4;
    let mut cfg = config("cube", 5);
    cfg.joint_noise_rad = sigma;
    let mut w = SimWorld::new(cfg).unwrap();
    w.set_joint_positions(&q_true).unwrap();
    let (mut sum, mut sum_sq, mut n) = (0.0, 0.0, 0.0);
    let mut previous = w.arm_state().q_rad;
    for _ in 0..2000 {
        w.tick();
        let s = w.arm_state();
        assert_eq!(s.q_rad, w.arm_state().q_rad, "same tick, same reading");
        assert_ne!(s.q_rad, previous, "a new tick draws new noise");
        previous = s.q_rad;
        let fk = panda::base_T_ee(&s.q_rad);
        assert!((fk.translation.vector - s.base_T_ee.translation.vector).norm() < 1e-12);
        for (measured, truth) in s.q_rad.iter().zip(q_true.iter()) {
            let e = measured - truth;
            sum += e;
            sum_sq += e * e;
            n += 1.0;
        }
    }
    let mean = sum / n;
    let std = (sum_sq / n - mean * mean).sqrt();
    assert!(mean.abs() < 0.1 * sigma, "mean {mean}");
    assert!((std - sigma).abs() < 0.05 * sigma, "std {std}");
    // The true arm stayed put: the camera pose is that of the true joint positions.
    let truth = panda::base_T_ee(&q_true) * w.ee_T_cam();
    assert!((w.base_T_cam().translation.vector - truth.translation.vector).norm() < 1e-12);
}

/// A bounded frame queue keeps only the newest ready frames: polling once after a second
/// returns the latest frame, identical to the same-index frame of an unbounded queue, and the
/// discarded ones count as dropped.
#[test]
fn bounded_frame_queue_delivers_the_newest_frame_and_drops_the_rest() {
    let mut all = SimWorld::new(config("chessboard", 2)).unwrap();
    let mut delivered = Vec::new();
    for _ in 0..1000 {
        all.tick();
        while let Some(f) = all.poll_frame().unwrap() {
            delivered.push(f);
        }
    }
    let mut cfg = config("chessboard", 2);
    cfg.frame_queue_capacity = Some(1);
    let mut latest = SimWorld::new(cfg).unwrap();
    for _ in 0..1000 {
        latest.tick();
    }
    let f = latest
        .poll_frame()
        .unwrap()
        .expect("the newest frame is held");
    assert!(latest.poll_frame().unwrap().is_none());
    let newest = delivered.last().unwrap();
    assert_eq!(f.frame_index, newest.frame_index);
    assert_eq!(f.color, newest.color);
    assert_eq!(latest.stats().frames_dropped, delivered.len() as u64 - 1);
    let mut zero = config("chessboard", 2);
    zero.frame_queue_capacity = Some(0);
    assert!(SimWorld::new(zero).is_err());
}

/// The chessboard's layout comes from the config: the sheet has the configured size, and a
/// board that would not fit on a table is refused.
#[test]
fn chessboard_layout_is_configurable() {
    let mut cfg = config("chessboard", 1);
    cfg.chessboard = sim_hal::targets::ChessboardSpec {
        inner_cols: 7,
        inner_rows: 6,
        square_m: 0.025,
    };
    let w = SimWorld::new(cfg.clone()).unwrap();
    match w.object().shape {
        sim_hal::objects::Shape::Box { size_m } => {
            assert!((size_m[0] - 0.25).abs() < 1e-12 && (size_m[1] - 0.225).abs() < 1e-12);
        }
        _ => panic!("a sheet is a box"),
    }
    cfg.chessboard.square_m = 20.0;
    let err = SimWorld::new(cfg).err().expect("a 20 m square is refused");
    assert!(err.contains("metres"), "{err}");
}

/// The hand reports what the Franka Hand reports, not the simulator's truth: "grasped" once the
/// fingers rest within the tolerance of the target, so closing on nothing to 0 with ε = 8 cm
/// reads as grasped at width 0 (only the width tells it from a hold), and a hold reads as
/// grasped at the object's width. A new move clears it.
#[test]
fn hand_reports_grasped_by_its_width_band_not_by_the_truth() {
    let close_at = |height: f64| {
        let mut w = SimWorld::new(config("tea_box", 1)).unwrap();
        w.set_object_pose(0.45, 0.0, 0.2);
        let tcp = w.object_pose() * Point3::new(0.0, 0.0, height);
        place_hand(&mut w, tcp, 0.2 + std::f64::consts::FRAC_PI_2);
        w.grasp(0.0, 0.1, 20.0, 0.08).unwrap();
        for _ in 0..2000 {
            w.tick();
            if !Gripper::state(&w).is_moving {
                break;
            }
        }
        w
    };
    let mut over = close_at(0.10);
    let g = Gripper::state(&over);
    assert_eq!(over.grasp_verdict(), Some(GraspVerdict::ClosedOnNothing));
    assert!(g.is_grasped && g.width_m == 0.0, "{g:?}");
    over.move_to(0.08, 0.1).unwrap();
    assert!(!Gripper::state(&over).is_grasped);
    let held = close_at(0.04);
    let g = Gripper::state(&held);
    assert_eq!(held.grasp_verdict(), Some(GraspVerdict::Held));
    assert!(g.is_grasped && (g.width_m - 0.065).abs() < 1e-6, "{g:?}");
}
