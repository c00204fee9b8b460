//! No panic for any frame content (issue 9): the whole controller, closed loop on the simulated
//! world, fed frames whose depth turns NaN/±inf/zero or whose image turns black, saturated or
//! to noise, from the first frame (Approach) or mid-servo; and the control law, perception and
//! grasp synthesis fed the same content directly. The defined safe result: finite commands
//! within the limits, the arm brought to rest, and a named outcome (a grasp, or an abort with
//! its reason) — never a panic.

#![allow(non_snake_case)] // `ee_T_cam` style pose names are the project convention.

use controller::command::StateRing;
use controller::config::ControllerConfig;
use controller::control::ibvs::{ibvs_velocity, FeaturePair, IbvsError};
use controller::machine::{AbortReason, Ctx, Outcome};
use controller::runner::grasp_machine;
use controller::runner::{self, RunSettings};
use hal::{DepthImage, HalError, Intrinsics, RgbImage, RgbdCamera, RgbdFrame};
use nalgebra::Point2;
use perception::features::{extract_features, make_detector, ExtractionInput, MaskRule};
use vsgrasp::sim_cli::{sim_config, SynthesizerArgs};

/// What happens to every frame exposed from `from_s` on.
#[derive(Debug, Clone, Copy)]
enum Corruption {
    DepthNan,
    DepthPosInf,
    DepthNegInf,
    DepthZero,
    Black,
    Saturated,
    Noise,
}

impl Corruption {
    fn apply(&self, f: &mut RgbdFrame) {
        let fill = |f: &mut RgbdFrame, z: f32| f.depth.data_m.fill(z);
        match self {
            Corruption::DepthNan => fill(f, f32::NAN),
            Corruption::DepthPosInf => fill(f, f32::INFINITY),
            Corruption::DepthNegInf => fill(f, f32::NEG_INFINITY),
            Corruption::DepthZero => fill(f, 0.0),
            Corruption::Black => f.color.data.fill(0),
            Corruption::Saturated => f.color.data.fill(255),
            Corruption::Noise => {
                // Deterministic hash noise: features everywhere, none of them the object's.
                let mut x = 0x9E37_79B9_7F4A_7C15u64 ^ f.frame_index;
                for v in f.color.data.iter_mut() {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    *v = x as u8;
                }
            }
        }
    }
}

/// The simulated world with its camera's frames corrupted from `from_s` on.
/// The simulated wrist camera, corrupting every frame exposed from `from_s` on.
struct CorruptCamera<'r, 'w> {
    camera: sim_hal::SimCamera<'r, 'w>,
    from_s: f64,
    corruption: Option<Corruption>,
}

impl RgbdCamera for CorruptCamera<'_, '_> {
    fn intrinsics(&self) -> Intrinsics {
        self.camera.intrinsics()
    }
    fn poll_frame(&mut self) -> Result<Option<RgbdFrame>, HalError> {
        let mut frame = self.camera.poll_frame()?;
        if let (Some(f), Some(c)) = (
            frame.as_mut().filter(|f| f.capture_time_s >= self.from_s),
            self.corruption,
        ) {
            c.apply(f);
        }
        Ok(frame)
    }
}

/// A static grasp of the cube (seed 3, grasped in 6 s without faults) with corrupted frames;
/// checks the safe result and returns the outcome and the states the controller went through.
fn corrupted_trial(corruption: Corruption, from_s: f64) -> (Outcome, Vec<&'static str>) {
    let (outcome, log) = run_corrupted(Some(corruption), from_s);
    let mut states: Vec<&'static str> = log.iter().map(|l| l.1).collect();
    states.dedup();
    (outcome, states)
}

/// The per-frame (time, state) of a trial, corrupted or (`None`) clean.
fn corrupted_trial_log(corruption: Option<Corruption>, from_s: f64) -> Vec<(f64, &'static str)> {
    run_corrupted(corruption, from_s).1
}

fn run_corrupted(
    corruption: Option<Corruption>,
    from_s: f64,
) -> (Outcome, Vec<(f64, &'static str)>) {
    let cfg = ControllerConfig::default();
    let mut world = sim_hal::SimWorld::new(sim_config("cube", 3, 0.0)).unwrap();
    let mut ctx = Ctx {
        ee_T_cam: world.ee_T_cam(),
        detector: make_detector(&cfg.approach.extraction.detector).unwrap(),
        cfg,
        synthesizer: SynthesizerArgs::antipodal()
            .build(&ControllerConfig::default())
            .unwrap(),
        log: Vec::new(),
        grasps_commanded: 0,
    };
    let what = format!("{corruption:?} from {from_s} s");
    let settings = RunSettings::live(ctx.cfg.shaper, ctx.cfg.trial_timeout_s);
    let summary = {
        let rig = sim_hal::SimRig::new(&mut world);
        let mut cam = CorruptCamera {
            camera: rig.camera(),
            from_s,
            corruption,
        };
        let mut machine = grasp_machine(&mut ctx);
        runner::run(
            &mut rig.arm(),
            &mut rig.hand(),
            &mut cam,
            &mut machine,
            &settings,
            &StateRing::new(),
            None,
        )
        .unwrap_or_else(|e| panic!("{what}: the trial failed: {e}"))
    };
    for l in &ctx.log {
        assert!(
            l.base_twist.iter().all(|x| x.is_finite()),
            "{what}: non-finite target {:?} at {} s",
            l.base_twist,
            l.t_s
        );
    }
    let truth = world.stats();
    assert_eq!(summary.limit_violations, 0, "{what}");
    assert_eq!(
        truth.limit_violations, 0,
        "{what}: {:?}",
        truth.first_violation
    );
    assert!(truth.min_tcp_height_above_table_m > 0.005, "{what}");
    assert!(
        summary.time_to_rest_s.is_some_and(|t| t < 1.0),
        "{what}: {summary:?}"
    );
    assert!(truth.final_joint_speed_rad_s < 1e-4, "{what}");
    (
        summary.outcome,
        ctx.log.iter().map(|l| (l.t_s, l.state)).collect(),
    )
}

#[test]
fn corrupt_depth_from_the_start_ends_in_no_grasp() {
    for c in [
        Corruption::DepthNan,
        Corruption::DepthPosInf,
        Corruption::DepthNegInf,
        Corruption::DepthZero,
    ] {
        let (outcome, _) = corrupted_trial(c, 0.0);
        assert_eq!(outcome, Outcome::Aborted(AbortReason::NoGrasp), "{c:?}");
    }
}

#[test]
fn corrupt_images_from_the_start_never_panic() {
    for c in [Corruption::Black, Corruption::Saturated, Corruption::Noise] {
        let (outcome, states) = corrupted_trial(c, 0.0);
        // Depth is intact, so PBVS approaches; with no features to predict, IBVS cannot take
        // over and the switching controller falls back to reaching the grasp open-loop.
        // (Noise has features, fresh every frame: IBVS may start, then loses them.)
        if !matches!(c, Corruption::Noise) {
            assert!(!states.contains(&"servo"), "{c:?}: servoed on {states:?}");
            if outcome == Outcome::Grasped {
                assert!(states.contains(&"open_loop"), "{c:?}: {states:?}");
            }
        }
    }
}

#[test]
fn corrupt_depth_mid_servo_never_panics() {
    // IBVS needs no depth after Handover: any named outcome is right.
    for c in [Corruption::DepthNan, Corruption::DepthPosInf] {
        corrupted_trial(c, 2.0);
    }
}

/// When the clean trial enters Servo, plus 0.2 s: "mid-servo" for this controller's speed.
fn mid_servo_s() -> f64 {
    let log = corrupted_trial_log(None, 0.0);
    let first = log
        .iter()
        .find(|(_, s)| *s == "servo")
        .expect("the clean trial servoes");
    first.0 + 0.2
}

#[test]
fn corrupt_images_mid_servo_never_panic() {
    let from_s = mid_servo_s();
    for c in [Corruption::Black, Corruption::Saturated] {
        let (outcome, states) = corrupted_trial(c, from_s);
        // Nothing to match: IBVS holds, then `switching` backs off to valid depth and approaches
        // again; with still no features to record it can only reach the grasp open-loop, or
        // give up.
        assert!(states.contains(&"reacquire"), "{c:?}: {states:?}");
        match outcome {
            Outcome::Grasped | Outcome::Missed(_) => {
                assert!(states.contains(&"open_loop"), "{c:?}: {states:?}")
            }
            o => assert_eq!(o, Outcome::Aborted(AbortReason::LostFeatures), "{c:?}"),
        }
    }
    corrupted_trial(Corruption::Noise, from_s);
}

fn intr() -> Intrinsics {
    Intrinsics::d415_640x480()
}

fn pairs(points: &[(f64, f64)], depth_m: f64) -> Vec<FeaturePair> {
    points
        .iter()
        .map(|&(u, v)| FeaturePair {
            current_px: Point2::new(u, v),
            goal_px: Point2::new(u + 5.0, v - 3.0),
            depth_m,
        })
        .collect()
}

#[test]
fn ibvs_refuses_degenerate_features_instead_of_dividing_by_them() {
    let ibvs = |p: &[FeaturePair]| ibvs_velocity(&intr(), p, 4.0, 4, 1e4);
    assert!(matches!(
        ibvs(&[]),
        Err(IbvsError::TooFewFeatures { got: 0, .. })
    ));
    let square = [
        (200.0, 150.0),
        (400.0, 150.0),
        (400.0, 330.0),
        (200.0, 330.0),
    ];
    assert!(ibvs(&pairs(&square, 0.05)).is_ok());
    // Four copies of one point: rank 2.
    let same = [(320.0, 240.0); 4];
    assert!(matches!(
        ibvs(&pairs(&same, 0.05)),
        Err(IbvsError::IllConditioned { .. })
    ));
    // Collinear through the principal point: the stacked Jacobian loses rank.
    let row = [
        (100.0, 240.0),
        (200.0, 240.0),
        (300.0, 240.0),
        (500.0, 240.0),
    ];
    assert!(matches!(
        ibvs(&pairs(&row, 0.05)),
        Err(IbvsError::IllConditioned { .. })
    ));
    // Any other line: refused or a finite command, never NaN.
    let slanted: Vec<(f64, f64)> = (0..6)
        .map(|k| (50.0 + 90.0 * k as f64, 30.0 + 70.0 * k as f64))
        .collect();
    if let Ok(step) = ibvs(&pairs(&slanted, 0.05)) {
        assert!(step.cam_twist.is_finite());
    }
    for bad_depth in [0.0, -0.05, f64::NAN, f64::INFINITY] {
        assert!(
            ibvs(&pairs(&square, bad_depth)).is_err(),
            "depth {bad_depth}"
        );
    }
    let mut p = pairs(&square, 0.05);
    p[2].current_px.x = f64::NAN;
    assert!(matches!(ibvs(&p), Err(IbvsError::NonFinite(_))));
    p[2].current_px.x = f64::INFINITY;
    assert!(ibvs(&p).is_err());
    // Finite but absurd: the Jacobian overflows (an SVD of inf used to spin forever).
    p[2].current_px.x = 1e200;
    p[2].current_px.y = 1e200;
    assert!(matches!(ibvs(&p), Err(IbvsError::NonFinite(_))));
}

fn frame_images(rgb: u8, depth_m: f32) -> (RgbImage, DepthImage) {
    let mut image = RgbImage::new(640, 480);
    image.data.fill(rgb);
    let mut depth = DepthImage::new(640, 480);
    depth.data_m.fill(depth_m);
    (image, depth)
}

#[test]
fn perception_finds_nothing_in_blank_or_invalid_frames() {
    let cfg = ControllerConfig::default();
    let mut detector = make_detector(&cfg.approach.extraction.detector).unwrap();
    for (rgb, z) in [
        (0u8, f32::NAN),
        (255, f32::INFINITY),
        (128, f32::NEG_INFINITY),
        (0, 0.0),
        (255, -1.0),
    ] {
        let (image, depth) = frame_images(rgb, z);
        let input = ExtractionInput {
            image: &image,
            depth: Some(&depth),
            intrinsics: &intr(),
            mask: MaskRule::Everything,
            roi: None,
            scale: 1.0,
            goal_footprint: None,
        };
        let (theta, _) =
            extract_features(detector.as_mut(), &cfg.approach.extraction, &input).unwrap();
        assert!(
            theta.is_empty(),
            "{} features on a uniform image",
            theta.len()
        );
    }
}

#[test]
fn grasp_synthesis_refuses_depth_without_a_surface() {
    let mut synth = SynthesizerArgs::antipodal()
        .build(&ControllerConfig::default())
        .unwrap();
    for z in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.3] {
        let (_, depth) = frame_images(0, z);
        assert!(synth.synthesize(&depth, &intr()).is_err(), "depth {z}");
    }
    let mut ggcnn = SynthesizerArgs::ggcnn()
        .build(&ControllerConfig::default())
        .unwrap();
    for z in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0] {
        let (_, depth) = frame_images(0, z);
        match ggcnn.synthesize(&depth, &intr()) {
            Err(_) => {}
            Ok((_, g)) => panic!("GG-CNN found a grasp in depth {z}: {g:?}"),
        }
    }
}
