//! The named, seeded fault scenarios and the trial each one runs.

use crate::batch::TrialSpec;
use crate::sim_cli::SynthesizerArgs;
use crate::trial::Latency;
use crate::world_arg::World;
use controller::config::{ControllerConfig, ControllerKind};
use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Mid-trial fault times (s): on a static object the controller hands over to IBVS after
/// ~0.6–1.2 s, so 1 s is mid-approach motion and 2 s is mid-servo.
const MID_APPROACH_S: f64 = 1.0;
const MID_SERVO_S: f64 = 2.0;

/// One named fault scenario of the matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum Scenario {
    /// No fault: the reference row.
    Nominal,
    /// 10 % of the frames never arrive.
    #[value(name = "drop-frames-10")]
    DropFrames10,
    /// 50 % of the frames never arrive.
    #[value(name = "drop-frames-50")]
    DropFrames50,
    /// Every frame arrives 100 ms late.
    #[value(name = "late-frames-100ms")]
    LateFrames100ms,
    /// The camera stops delivering mid-servo.
    CameraStops,
    /// 30 % of the frames lose depth over a random rectangle.
    DepthDropouts,
    /// 5 % of the depth pixels are random wrong depths.
    DepthOutliers,
    /// The image darkens to half its brightness mid-servo.
    BrightnessChange,
    /// 30 ms exposure: motion smears the image.
    MotionBlur,
    /// The object moves at up to 0.3 m/s and leaves the view.
    FastObject,
    /// The white block: too few features to servo on.
    LowTexture,
    /// A card hides half of the object from mid-servo on.
    Occlusion,
    /// A card hides the whole object for 1.2 s mid-servo (a hand passing over): the features
    /// are lost and come back.
    PassingHand,
    /// The controller's hand-eye calibration is 5 mm and 2° off the true mount.
    WrongHandEye,
    /// The arm raises a reflex mid-motion.
    ArmReflex,
    /// The gripper accepts the close command but its fingers do not move.
    GripperStuck,
}

impl Scenario {
    pub const ALL: [Scenario; 16] = [
        Scenario::Nominal,
        Scenario::DropFrames10,
        Scenario::DropFrames50,
        Scenario::LateFrames100ms,
        Scenario::CameraStops,
        Scenario::DepthDropouts,
        Scenario::DepthOutliers,
        Scenario::BrightnessChange,
        Scenario::MotionBlur,
        Scenario::FastObject,
        Scenario::LowTexture,
        Scenario::Occlusion,
        Scenario::PassingHand,
        Scenario::WrongHandEye,
        Scenario::ArmReflex,
        Scenario::GripperStuck,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            Scenario::Nominal => "nominal",
            Scenario::DropFrames10 => "drop-frames-10",
            Scenario::DropFrames50 => "drop-frames-50",
            Scenario::LateFrames100ms => "late-frames-100ms",
            Scenario::CameraStops => "camera-stops",
            Scenario::DepthDropouts => "depth-dropouts",
            Scenario::DepthOutliers => "depth-outliers",
            Scenario::BrightnessChange => "brightness-change",
            Scenario::MotionBlur => "motion-blur",
            Scenario::FastObject => "fast-object",
            Scenario::LowTexture => "low-texture",
            Scenario::Occlusion => "occlusion",
            Scenario::PassingHand => "passing-hand",
            Scenario::WrongHandEye => "wrong-hand-eye",
            Scenario::ArmReflex => "arm-reflex",
            Scenario::GripperStuck => "gripper-stuck",
        }
    }

    /// The trial of this scenario for `seed` and `controller`: the object cycles through the
    /// textured set by seed and is static unless the fault is motion; the fault's randomness
    /// (which frames drop, the calibration error's direction, …) comes from the seed.
    /// `world` gives every other setting; `ee_T_cam` is the controller's mount (`None` = the
    /// truth).
    pub fn trial_spec(
        &self,
        world: &World,
        ee_T_cam: Option<Isometry3<f64>>,
        seed: u64,
        controller: ControllerKind,
    ) -> TrialSpec {
        let object = match self {
            Scenario::LowTexture => "white_block",
            _ => {
                let textured: Vec<&str> = sim_hal::objects::textured_objects().collect();
                textured[(seed % textured.len() as u64) as usize]
            }
        };
        let speed_m_s = if *self == Scenario::FastObject {
            0.3
        } else {
            0.0
        };
        let mut sim = world.trial(object, seed, speed_m_s);
        let mut controller_ee_T_cam = ee_T_cam;
        let f = &mut sim.faults;
        match self {
            Scenario::Nominal | Scenario::FastObject | Scenario::LowTexture => {}
            Scenario::DropFrames10 => f.drop_frame_prob = 0.1,
            Scenario::DropFrames50 => f.drop_frame_prob = 0.5,
            Scenario::LateFrames100ms => f.frame_delay_s = 0.1,
            Scenario::CameraStops => f.camera_stops_at_s = Some(MID_SERVO_S),
            Scenario::DepthDropouts => f.depth_dropout_prob = 0.3,
            Scenario::DepthOutliers => f.depth_outlier_fraction = 0.05,
            Scenario::BrightnessChange => {
                f.brightness_change_at_s = Some(MID_SERVO_S);
                f.brightness_gain = 0.5;
            }
            Scenario::MotionBlur => f.motion_blur_exposure_s = 0.03,
            Scenario::Occlusion => {
                f.occluder_from_s = Some(MID_SERVO_S);
                f.occluder_cover_fraction = 0.5;
                f.occluder_height_m = 0.02;
            }
            Scenario::PassingHand => {
                f.occluder_from_s = Some(MID_SERVO_S);
                f.occluder_cover_fraction = 1.0;
                f.occluder_height_m = 0.02;
                f.occluder_for_s = Some(1.2);
            }
            Scenario::WrongHandEye => {
                let mount = ee_T_cam.unwrap_or_else(|| sim.ee_T_cam.to_isometry());
                controller_ee_T_cam = Some(mount * calibration_error(seed, 0.005, 2.0));
            }
            Scenario::ArmReflex => f.arm_reflex_at_s = Some(MID_APPROACH_S),
            Scenario::GripperStuck => f.gripper_stuck = true,
        }
        TrialSpec {
            sim,
            controller,
            cfg: ControllerConfig::default(),
            latency: Latency::modelled(1.0 / 30.0),
            synthesizer: SynthesizerArgs::antipodal(),
            controller_ee_T_cam,
        }
    }
}

/// A hand-eye error of `translation_m` along and `rotation_deg` about directions drawn from
/// `seed` (uniform on the sphere).
pub fn calibration_error(seed: u64, translation_m: f64, rotation_deg: f64) -> Isometry3<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xca1b_e7707);
    let mut direction = || loop {
        let v = Vector3::new(
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
        );
        if let Some(u) = Unit::try_new(v, 1e-3).filter(|_| v.norm() <= 1.0) {
            return u;
        }
    };
    let t = direction().into_inner() * translation_m;
    let axis = direction();
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_axis_angle(&axis, rotation_deg.to_radians()),
    )
}
