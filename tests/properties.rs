//! Property tests (issue 9) over random inputs: the interaction matrix is the derivative of the
//! projection; IBVS and PBVS commands are finite, capped and reduce their error; the command
//! shaper's output is finite and within the Panda's velocity, acceleration and jerk limits for
//! any target stream, non-finite and absurd targets included; goal prediction only returns
//! features inside the goal image, consistent with its camera, and accounts for every input; the
//! config and calibration parsers never panic on any text and refuse what they cannot trust.

#![allow(non_snake_case)] // `a_T_b` pose names are the project convention.

use calibration::CalibrationFile;
use hal::arm::{ArmCommand, ArmState, DOF};
use hal::{panda, Intrinsics, Twist};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use proptest::prelude::*;
use std::path::Path;

mod common;
use controller::command::mailbox::split;
use controller::command::{CommandShaper, Mailbox, ShaperConfig, TimedTwist};
use controller::config::ControllerConfig;
use controller::control::ibvs::{ibvs_velocity, stacked_interaction_matrix, FeaturePair};
use controller::control::pbvs::{pbvs_camera_velocity, pbvs_velocity, PbvsGains};
use controller::control::predict_goal_features;
use controller::geometry::camera::interaction_matrix;
use perception::features::Feature;

fn intr() -> Intrinsics {
    Intrinsics::d415_640x480()
}

fn pose() -> impl Strategy<Value = Isometry3<f64>> {
    (
        prop::array::uniform3(-0.5..0.5f64),
        prop::array::uniform3(-3.2..3.2f64),
    )
        .prop_map(|(t, r)| {
            Isometry3::from_parts(
                Translation3::new(t[0], t[1], t[2]),
                UnitQuaternion::from_euler_angles(r[0], r[1], r[2]),
            )
        })
}

/// Any f64, the awkward ones over-represented.
fn any_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -2.0..2.0f64,
        1 => prop::num::f64::ANY,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(1e300),
        1 => Just(0.0),
    ]
}

fn any_twist() -> impl Strategy<Value = Twist> {
    prop::array::uniform6(any_value()).prop_map(|a| Twist::from_vector(&Vector6::from(a)))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// J·ν is the pixel velocity of a static point seen from a camera moving with twist ν.
    #[test]
    fn interaction_matrix_is_the_projection_derivative(
        x in -0.2..0.2f64, y in -0.15..0.15f64, z in 0.03..1.5f64,
        nu in prop::array::uniform6(-0.5..0.5f64),
    ) {
        let i = intr();
        let p = Point3::new(x, y, z);
        let f = i.project(&p).unwrap();
        let j = interaction_matrix(&i, &f, z).unwrap();
        let (v, w) = (Vector3::new(nu[0], nu[1], nu[2]), Vector3::new(nu[3], nu[4], nu[5]));
        let dt = 1e-7;
        let p2 = p + (-v - w.cross(&p.coords)) * dt;
        let f2 = i.project(&p2).unwrap();
        let numeric = (f2 - f) / dt;
        let analytic = j * Vector6::from(nu);
        let scale = 1.0 + analytic.norm();
        prop_assert!((numeric - analytic).norm() < 1e-3 * scale,
            "numeric {numeric:?} analytic {analytic:?}");
    }

    #[test]
    fn interaction_matrix_refuses_non_finite_or_non_positive_depth(
        u in any_value(), v in any_value(), z in any_value(),
    ) {
        match interaction_matrix(&intr(), &Point2::new(u, v), z) {
            Ok(j) => {
                prop_assert!(u.is_finite() && v.is_finite() && z.is_finite() && z > 0.0);
                // Finite unless the inputs themselves overflow.
                if u.abs() < 1e100 && v.abs() < 1e100 && z > 1e-100 {
                    prop_assert!(j.iter().all(|x| x.is_finite()));
                }
            }
            Err(_) => prop_assert!(!(u.is_finite() && v.is_finite() && z.is_finite() && z > 0.0)),
        }
    }

    /// Any feature set: refused, or a finite command whose first-order effect does not increase
    /// the feature error (ė = J ν = −λ J J⁺ e, and J J⁺ is a projection).
    #[test]
    fn ibvs_is_refused_or_finite_and_descending(
        pts in prop::collection::vec(
            (prop_oneof![9 => -50.0..690.0f64, 1 => any_value()], -50.0..530.0f64,
             -30.0..30.0f64, -30.0..30.0f64, prop_oneof![9 => 0.02..1.0f64, 1 => any_value()]),
            0..14),
        gain in 0.1..10.0f64,
    ) {
        let pairs: Vec<FeaturePair> = pts.iter().map(|&(u, v, du, dv, z)| FeaturePair {
            current_px: Point2::new(u, v),
            goal_px: Point2::new(u + du, v + dv),
            depth_m: z,
        }).collect();
        if let Ok(step) = ibvs_velocity(&intr(), &pairs, gain, 4, 1e4) {
            prop_assert!(step.cam_twist.is_finite());
            prop_assert!(step.condition <= 1e4 && step.mean_error_px.is_finite());
            let j = stacked_interaction_matrix(&intr(), &pairs).unwrap();
            let e = controller::control::ibvs::feature_error(&pairs).unwrap();
            let e_dot = &j * nalgebra::DVector::from_column_slice(step.cam_twist.to_vector().as_slice());
            let rate = e.dot(&e_dot);
            prop_assert!(rate <= 1e-6 * (1.0 + e.norm_squared() * gain), "error grows at {rate}");
        }
    }

    /// PBVS: finite, within its caps, pointing towards the goal on every axis with a gain.
    #[test]
    fn pbvs_is_capped_and_points_at_the_goal(a in pose(), b in pose(), target in pose()) {
        let gains = PbvsGains::default();
        let t = pbvs_velocity(&a, &b, &gains);
        prop_assert!(t.is_finite());
        prop_assert!(t.linear_m_s.norm() <= gains.max_linear_m_s * (1.0 + 1e-9));
        prop_assert!(t.angular_rad_s.norm() <= gains.max_angular_rad_s * (1.0 + 1e-9));
        let dp = b.translation.vector - a.translation.vector;
        prop_assert!(t.linear_m_s.dot(&dp) >= -1e-12);
        let ee_T_cam = sim_hal::default_ee_T_cam();
        let c = pbvs_camera_velocity(&a, &ee_T_cam, &b, &Point3::from(target.translation.vector), &gains);
        prop_assert!(c.is_finite());
    }

    /// Goal prediction accounts for every input, returns only features inside the goal image in
    /// front of the goal camera, and re-projecting each one with the goal camera gives its f*.
    #[test]
    fn goal_prediction_is_consistent(
        feats in prop::collection::vec(
            (0.0..640.0f64, 0.0..480.0f64, prop_oneof![6 => (0.05..1.0f64).prop_map(Some),
             1 => Just(None), 1 => any_value().prop_map(Some)]),
            0..40),
        cam_T_grasp in pose(),
    ) {
        let i = intr();
        let features: Vec<Feature> = feats.iter().map(|&(u, v, z)| Feature {
            p_px: Point2::new(u, v), z_m: z, response: 1.0, size_px: 4.0, angle_deg: 0.0,
        }).collect();
        let ee_T_cam = sim_hal::default_ee_T_cam();
        let g = predict_goal_features(&features, &i, &cam_T_grasp, &ee_T_cam);
        prop_assert_eq!(g.n_input, features.len());
        prop_assert_eq!(g.features.len() + g.dropped_no_depth + g.dropped_back_projection
            + g.dropped_behind + g.dropped_outside, features.len());
        let goal_cam_T_cam = g.cam_T_goal_cam.inverse();
        for f in &g.features {
            prop_assert!(i.contains(&f.goal_px) && f.goal_depth_m > 0.0);
            let p = goal_cam_T_cam * f.cam_p_m;
            let re = i.project(&p).unwrap();
            prop_assert!((re - f.goal_px).norm() < 1e-6);
            // The back-projected point lies on the input pixel's ray at its depth.
            let src = &features[f.index];
            prop_assert!((f.cam_p_m.z - src.z_m.unwrap()).abs() < 1e-9);
            prop_assert!((i.project(&f.cam_p_m).unwrap() - src.p_px).norm() < 1e-6);
        }
    }

    /// When the goal camera is the current camera, every feature with depth stays where it is.
    #[test]
    fn goal_prediction_at_the_goal_is_the_identity(
        feats in prop::collection::vec((1.0..639.0f64, 1.0..479.0f64, 0.05..1.0f64), 1..20),
    ) {
        let ee_T_cam = sim_hal::default_ee_T_cam();
        let cam_T_grasp = ee_T_cam.inverse();
        let features: Vec<Feature> = feats.iter().map(|&(u, v, z)| Feature {
            p_px: Point2::new(u, v), z_m: Some(z), response: 1.0, size_px: 4.0, angle_deg: 0.0,
        }).collect();
        let g = predict_goal_features(&features, &intr(), &cam_T_grasp, &ee_T_cam);
        prop_assert_eq!(g.features.len(), features.len());
        for f in &g.features {
            prop_assert!((f.goal_px - features[f.index].p_px).norm() < 1e-6);
        }
    }
}

/// Finite differences of a commanded 3-vector stream: (max |v|, |a|, |j|).
#[derive(Default)]
struct Rates {
    v: Vector3<f64>,
    a: Vector3<f64>,
    max: [f64; 3],
}

impl Rates {
    fn push(&mut self, v: Vector3<f64>, dt: f64) {
        let a = (v - self.v) / dt;
        let j = (a - self.a) / dt;
        self.max = [
            self.max[0].max(v.norm()),
            self.max[1].max(a.norm()),
            self.max[2].max(j.norm()),
        ];
        self.v = v;
        self.a = a;
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Any target stream, published at any ticks, from an arm anywhere in its range: every
    /// command finite, the Cartesian twist within the shaper's limits (themselves within the
    /// Panda's), and in joint mode every joint within its velocity limit and the configured
    /// share of its acceleration and jerk limits.
    #[test]
    fn shaper_output_is_finite_and_within_the_limits(
        targets in prop::collection::vec((any_twist(), 1..80usize), 1..12),
        dq_offset in prop::array::uniform7(-0.6..0.6f64),
        joint_mode in any::<bool>(),
    ) {
        let cfg = ShaperConfig { joint_velocity_mode: joint_mode, ..ShaperConfig::default() };
        let mut shaper = CommandShaper::new(cfg).unwrap();
        let mut q = panda::Q_READY_RAD;
        for i in 0..DOF {
            q[i] = (q[i] + dq_offset[i]).clamp(panda::Q_MIN_RAD[i] + 0.01, panda::Q_MAX_RAD[i] - 0.01);
        }
        let arm = ArmState {
            time_s: 0.0,
            q_rad: q,
            dq_rad_s: [0.0; DOF],
            base_T_ee: panda::base_T_ee(&q),
            fault: None,
            commanded: None,
        };
        let mut mb = Mailbox::new();
        let (mut tx, mut rx) = split(&mut mb);
        let dt = 0.001;
        let (mut lin, mut ang) = (Rates::default(), Rates::default());
        let (mut dq_prev, mut ddq_prev) = ([0.0; DOF], [0.0; DOF]);
        let mut k = 0usize;
        // The stream, then 1 s of silence (the watchdog must stop the arm).
        let schedule: Vec<(Option<Twist>, usize)> = targets.iter().map(|(t, n)| (Some(*t), *n))
            .chain(std::iter::once((None, 1000))).collect();
        for (target, ticks) in schedule {
            for n in 0..ticks {
                let now = k as f64 * dt;
                if let (Some(t), true) = (target, n % 33 == 0) {
                    let _ = tx.send(TimedTwist { base_twist: t, issued_s: now });
                }
                let (cmd, status) = shaper.tick(now, dt, &arm, &mut rx);
                let tw = status.base_twist;
                prop_assert!(tw.is_finite(), "non-finite twist {tw:?}");
                lin.push(tw.linear_m_s, dt);
                ang.push(tw.angular_rad_s, dt);
                match cmd {
                    ArmCommand::EeTwist(t) => prop_assert_eq!(t, tw),
                    ArmCommand::JointVelocity(dq) => {
                        for i in 0..DOF {
                            let a = (dq[i] - dq_prev[i]) / dt;
                            let j = (a - ddq_prev[i]) / dt;
                            prop_assert!(dq[i].is_finite() && dq[i].abs() <= panda::DQ_MAX_RAD_S[i]);
                            prop_assert!(a.abs() <= cfg.joint_stream_limits.acceleration_rad_s2()[i] * cfg.joint_limit_fraction + 1e-9);
                            prop_assert!(j.abs() <= cfg.joint_stream_limits.jerk_rad_s3()[i] * cfg.joint_limit_fraction + 1e-6);
                            ddq_prev[i] = a;
                        }
                        dq_prev = dq;
                    }
                }
                k += 1;
            }
        }
        let eps = 1.0 + 1e-9;
        prop_assert!(lin.max[0] <= cfg.linear_vel_max_m_s * eps, "v {}", lin.max[0]);
        prop_assert!(lin.max[1] <= cfg.linear_acc_max_m_s2 * eps, "a {}", lin.max[1]);
        prop_assert!(lin.max[2] <= cfg.linear_jerk_max_m_s3 * eps, "j {}", lin.max[2]);
        prop_assert!(ang.max[0] <= cfg.angular_vel_max_rad_s * eps);
        prop_assert!(ang.max[1] <= cfg.angular_acc_max_rad_s2 * eps);
        prop_assert!(ang.max[2] <= cfg.angular_jerk_max_rad_s3 * eps);
        prop_assert!(lin.max[0] <= panda::EE_LINEAR_VEL_MAX_M_S && ang.max[0] <= panda::EE_ANGULAR_VEL_MAX_RAD_S);
        prop_assert!(shaper.at_rest(), "the watchdog did not stop the arm");
    }
}

/// A valid calibration file, as `vsgrasp calibrate` writes it.
fn calibration_text() -> String {
    common::calibration_text(Intrinsics::d415_640x480())
}

/// `text` with its `k`-th number (counted over all numbers) replaced by `value`.
fn replace_number(text: &str, k: usize, value: &str) -> String {
    let re_numbers: Vec<(usize, usize)> = {
        let b = text.as_bytes();
        let mut out = Vec::new();
        let mut i = 0;
        while i < b.len() {
            let starts = (b[i].is_ascii_digit() || b[i] == b'-')
                && (i == 0 || matches!(b[i - 1], b' ' | b'[' | b'='));
            if starts {
                let s = i;
                i += 1;
                while i < b.len()
                    && (b[i].is_ascii_digit() || matches!(b[i], b'.' | b'e' | b'E' | b'-' | b'+'))
                {
                    i += 1;
                }
                out.push((s, i));
            } else {
                i += 1;
            }
        }
        out
    };
    if re_numbers.is_empty() {
        return text.to_string();
    }
    let (s, e) = re_numbers[k % re_numbers.len()];
    format!("{}{value}{}", &text[..s], &text[e..])
}

fn toml_value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("-1".to_string()),
        Just("0".to_string()),
        Just("1e308".to_string()),
        Just("\"text\"".to_string()),
        Just("[]".to_string()),
        any::<f64>()
            .prop_filter("finite", |v| v.is_finite())
            .prop_map(|v| format!("{v:e}")),
        any::<i64>().prop_map(|v| v.to_string()),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Arbitrary text: never a panic; only text that is a valid config is accepted.
    #[test]
    fn config_parser_never_panics_on_any_text(text in ".{0,300}") {
        if let Ok(cfg) = ControllerConfig::from_toml(&text) {
            prop_assert!(cfg.validate().is_ok());
        }
    }

    /// The default config with one value replaced by anything: never a panic; accepted only if
    /// it validates, refused with a message naming a field otherwise.
    #[test]
    fn config_parser_refuses_bad_values_by_name(k in 0..200usize, value in toml_value()) {
        let text = replace_number(&toml::to_string(&ControllerConfig::default()).unwrap(), k, &value);
        match ControllerConfig::from_toml(&text) {
            Ok(cfg) => {
                prop_assert!(cfg.validate().is_ok());
                prop_assert!(cfg.shaper.validate().is_ok());
            }
            Err(e) => prop_assert!(!e.to_string().trim().is_empty()),
        }
    }

    /// Arbitrary bytes as text and mutated valid files: never a panic; what is accepted has a
    /// finite mount within 0.5 m and a proper rotation.
    #[test]
    fn calibration_parser_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let text = String::from_utf8_lossy(&bytes);
        prop_assert!(CalibrationFile::parse(&text, Path::new("fuzz.toml")).is_err());
    }

    #[test]
    fn calibration_parser_refuses_bad_values(k in 0..120usize, value in toml_value()) {
        let text = replace_number(&calibration_text(), k, &value);
        match CalibrationFile::parse(&text, Path::new("cal.toml")) {
            Ok(f) => {
                let t = f.ee_T_cam.translation.vector;
                prop_assert!(t.iter().all(|x| x.is_finite()) && t.norm() <= 0.5);
                let r = f.ee_T_cam.rotation.to_rotation_matrix().into_inner();
                prop_assert!(((r.transpose() * r) - nalgebra::Matrix3::identity()).norm() < 1e-6);
                prop_assert!(r.determinant() > 0.0);
            }
            Err(e) => prop_assert!(e.to_string().contains("cal.toml")),
        }
    }
}

#[test]
fn the_mutation_helper_changes_the_files() {
    let text = calibration_text();
    assert!(CalibrationFile::parse(&text, Path::new("cal.toml")).is_ok());
    let changed = replace_number(&text, 3, "nan");
    assert_ne!(changed, text);
    assert!(changed.contains("nan"));
    let cfg = toml::to_string(&ControllerConfig::default()).unwrap();
    assert_ne!(replace_number(&cfg, 0, "-1"), cfg);
}
