//! Settings of a simulated trial. Every field has a default matching the authors' rig; a
//! config file only needs the fields it changes.

use crate::motion::MotionConfig;
use crate::targets::ChessboardSpec;
use hal::Intrinsics;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A rigid transform as written in config files: translation (m) and roll–pitch–yaw (rad,
/// applied as Rz(yaw)·Ry(pitch)·Rx(roll)).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    pub xyz_m: [f64; 3],
    pub rpy_rad: [f64; 3],
}

impl PoseConfig {
    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.xyz_m[0], self.xyz_m[1], self.xyz_m[2]),
            UnitQuaternion::from_euler_angles(self.rpy_rad[0], self.rpy_rad[1], self.rpy_rad[2]),
        )
    }

    pub fn from_isometry(t: &Isometry3<f64>) -> Self {
        let (r, p, y) = t.rotation.euler_angles();
        let v = t.translation.vector;
        Self {
            xyz_m: [v.x, v.y, v.z],
            rpy_rad: [r, p, y],
        }
    }
}

/// Default wrist mount of the D415, as on the authors' rig: the camera sits beside the hand
/// 3.5 cm off the gripper axis (along the hand's x, away from the closing axis y so the fingers
/// stay out of the way) and 8.5 cm behind the TCP, tilted 15° about the hand's y axis towards
/// the gripper axis — little enough that the depth images the grasp synthesiser sees are
/// nearly top-down, as GG-CNN assumes. At the grasp pose the TCP is ~2 cm below the object top,
/// so the camera is ~7 cm from the top surface (why the paper can fix Z = 5 cm in its Jacobian)
/// and the top-surface point above the TCP lies ~145 px left of the image centre, inside the
/// view; at 25 cm (Handover) the whole object is in view. Tested in `tests/world.rs`.
pub fn default_ee_T_cam() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.035, 0.0, -0.085),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), (-15.0f64).to_radians()),
    )
}

/// Fault injection (all off by default).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultConfig {
    /// Probability that a captured frame is never delivered.
    pub drop_frame_prob: f64,
    /// Extra delivery delay of every frame (s).
    pub frame_delay_s: f64,
    /// The camera stops delivering from this time on (s).
    pub camera_stops_at_s: Option<f64>,
    /// Probability per frame of a rectangular depth dropout (NaN) over part of the image.
    pub depth_dropout_prob: f64,
    /// Share of depth pixels replaced by outliers (random wrong depths).
    pub depth_outlier_fraction: f64,
    /// From this time on, the image brightness is multiplied by `brightness_gain`.
    pub brightness_change_at_s: Option<f64>,
    pub brightness_gain: f32,
    /// Exposure time over which motion blurs the image (s); 0 = no blur.
    pub motion_blur_exposure_s: f64,
    /// The arm raises a reflex at this time (s).
    pub arm_reflex_at_s: Option<f64>,
    /// The gripper accepts commands but its fingers do not move.
    pub gripper_stuck: bool,
    /// From this time on (s) an opaque grey card hovers `occluder_height_m` above the object's
    /// top and moves with it, hiding `occluder_cover_fraction` of its footprint from one side
    /// (which side is drawn from the seed): a hand or a tool reaching over part of the object.
    pub occluder_from_s: Option<f64>,
    pub occluder_cover_fraction: f64,
    pub occluder_height_m: f64,
}

/// Everything that defines one simulated trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// Fixes scene, textures, motion and noise.
    pub seed: u64,
    /// Name of the object to place (see `objects::OBJECT_NAMES`, or `blob_target`,
    /// `chessboard`).
    pub object: String,
    /// Layout of the printed board when `object` is `chessboard`.
    pub chessboard: ChessboardSpec,
    /// Height of the table top in the base frame (m).
    pub table_height_m: f64,
    pub intrinsics: Intrinsics,
    pub ee_T_cam: PoseConfig,
    pub camera_rate_hz: f64,
    /// Frames ready for delivery that the camera holds; when a newer one is ready the oldest is
    /// discarded unrendered, as the RealSense SDK's frame queue does. `None` keeps every frame.
    pub frame_queue_capacity: Option<u32>,
    /// Rated minimum and maximum depth range (m); outside it depth is NaN.
    pub min_range_m: f64,
    pub max_range_m: f64,
    /// Depth noise σ = coefficient · Z² (m⁻¹), as stereo error grows with range squared.
    pub depth_noise_per_m: f64,
    /// Colour noise σ in 8-bit levels.
    pub pixel_noise_levels: f64,
    /// Joint-encoder noise σ (rad, per joint) on the positions the arm reports; the arm
    /// itself moves on its true positions. 0 = exact encoders.
    pub joint_noise_rad: f64,
    /// Camera height above the table at the start (m), looking at the zone centre.
    pub start_camera_height_m: f64,
    pub motion: MotionConfig,
    /// Finger speed of the hand (width rate, m/s).
    pub gripper_speed_m_s: f64,
    /// Abort the motion, as the real robot does, when a command breaks the Panda's limits.
    pub enforce_motion_limits: bool,
    /// Consecutive command ticks that may be missed while moving before a communication fault.
    pub max_missed_commands: u32,
    pub faults: FaultConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            object: "tea_box".into(),
            chessboard: ChessboardSpec::default(),
            table_height_m: 0.0,
            intrinsics: Intrinsics::d415_640x480(),
            ee_T_cam: PoseConfig::from_isometry(&default_ee_T_cam()),
            camera_rate_hz: 30.0,
            frame_queue_capacity: None,
            min_range_m: 0.16,
            max_range_m: 3.0,
            depth_noise_per_m: 0.0,
            pixel_noise_levels: 1.0,
            joint_noise_rad: 0.0,
            start_camera_height_m: 0.40,
            motion: MotionConfig::default(),
            gripper_speed_m_s: 0.1,
            enforce_motion_limits: true,
            max_missed_commands: 20,
            faults: FaultConfig::default(),
        }
    }
}
