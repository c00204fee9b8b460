//! Settings of a simulated trial. Every field has a default matching the authors' rig; a
//! config file only needs the fields it changes.

use crate::motion::MotionConfig;
use crate::stereo::StereoConfig;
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
    /// The card is taken away again after this long (s): a hand passing over; `None` = it stays.
    pub occluder_for_s: Option<f64>,
}

/// How the simulated Panda follows its commands (`[arm]` in a world file). The defaults are
/// the ideal arm: every command executed exactly, at once.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmModel {
    /// Cut-off of libfranka's first-order low-pass filter on every command (Hz); `None` or 1000
    /// (`kMaxCutoffFrequency`) = unfiltered, as the real backend sets it (`hal::panda_backend`:
    /// the command path shapes every command itself; libfranka's default is 100 Hz). The
    /// limits are checked on the filtered command, as the robot checks what libfranka sends,
    /// and the robot echoes the filtered command back.
    pub command_cutoff_hz: Option<f64>,
    /// Time constant of the joints following the filtered velocity command (s): a first-order
    /// tracking lag of the robot's joint controllers; 0 = exact tracking.
    pub tracking_time_constant_s: f64,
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
    /// The D415's stereo depth model (shadow, flying pixels, holes, minimum range, noise,
    /// quantisation); `None` = exact depth.
    pub stereo: Option<StereoConfig>,
    /// Exposure-to-delivery delay of every frame (s): readout and transfer.
    pub frame_delivery_delay_s: f64,
    /// Colour noise σ in 8-bit levels.
    pub pixel_noise_levels: f64,
    /// Joint-encoder noise σ (rad, per joint) on the positions the arm reports; the arm
    /// itself moves on its true positions. 0 = exact encoders.
    pub joint_noise_rad: f64,
    pub arm: ArmModel,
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
            stereo: None,
            frame_delivery_delay_s: 0.0,
            pixel_noise_levels: 1.0,
            joint_noise_rad: 0.0,
            arm: ArmModel::default(),
            start_camera_height_m: 0.40,
            motion: MotionConfig::default(),
            gripper_speed_m_s: 0.1,
            enforce_motion_limits: true,
            max_missed_commands: 20,
            faults: FaultConfig::default(),
        }
    }
}

/// libfranka's `kMaxCutoffFrequency`: a cut-off at it (the 1 kHz rate) means no filter.
pub const MAX_CUTOFF_HZ: f64 = 1000.0;

/// The named worlds every simulating command accepts (`--world ideal|d415|FILE`).
pub const WORLD_PRESETS: [&str; 2] = ["ideal", "d415"];

impl SimConfig {
    /// The world the controller was developed in: exact depth and intrinsics, an arm that
    /// executes every command at once, exact encoders.
    pub fn ideal() -> Self {
        Self::default()
    }

    /// The world as the real rig delivers it (figures in `docs/worlds.md`): the D415's stereo
    /// depth at 640×480, a frame delivered 15 ms after exposure into a one-frame queue, the
    /// command filter as the real
    /// backend sets it (off: 1000 Hz), a 10 ms joint tracking lag and 1e-4 rad encoder noise.
    pub fn d415() -> Self {
        Self {
            stereo: Some(StereoConfig::default()),
            frame_delivery_delay_s: 0.015,
            // A frame not taken before the next is ready is dropped: the SDK's pipeline keeps
            // the latest frames, so a slow reader sees the newest, not a growing backlog.
            frame_queue_capacity: Some(1),
            joint_noise_rad: 1e-4,
            arm: ArmModel {
                command_cutoff_hz: Some(MAX_CUTOFF_HZ),
                tracking_time_constant_s: 0.01,
            },
            ..Self::default()
        }
    }

    /// A named preset (see [`WORLD_PRESETS`]).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "ideal" => Some(Self::ideal()),
            "d415" => Some(Self::d415()),
            _ => None,
        }
    }

    /// Read a world file: a `SimConfig` in TOML, every field optional (defaults are the
    /// `ideal` world's), unknown fields and out-of-range values refused by name.
    pub fn load(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read world file {}: {e}", path.display()))?;
        let cfg: Self =
            toml::from_str(&text).map_err(|e| format!("world file {}: {e}", path.display()))?;
        cfg.validate()
            .map_err(|e| format!("world file {}: {e}", path.display()))?;
        Ok(cfg)
    }

    /// Each numeric field in range, or an error naming the first that is not.
    pub fn validate(&self) -> Result<(), String> {
        let named = |field: &str, why: String| Err(format!("`{field}` {why}"));
        let non_negative = [
            ("depth_noise_per_m", self.depth_noise_per_m),
            ("pixel_noise_levels", self.pixel_noise_levels),
            ("joint_noise_rad", self.joint_noise_rad),
            ("frame_delivery_delay_s", self.frame_delivery_delay_s),
            (
                "arm.tracking_time_constant_s",
                self.arm.tracking_time_constant_s,
            ),
            ("faults.frame_delay_s", self.faults.frame_delay_s),
            (
                "faults.motion_blur_exposure_s",
                self.faults.motion_blur_exposure_s,
            ),
        ];
        for (field, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return named(field, format!("must be a finite number ≥ 0, got {v}"));
            }
        }
        let positive = [
            ("camera_rate_hz", self.camera_rate_hz),
            ("min_range_m", self.min_range_m),
            ("start_camera_height_m", self.start_camera_height_m),
            ("gripper_speed_m_s", self.gripper_speed_m_s),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return named(field, format!("must be a positive number, got {v}"));
            }
        }
        if !(self.table_height_m.is_finite() && self.table_height_m.abs() <= 1.0) {
            return named(
                "table_height_m",
                format!(
                    "must be within ±1 m of the base, got {}",
                    self.table_height_m
                ),
            );
        }
        if !(self.max_range_m.is_finite() && self.max_range_m > self.min_range_m) {
            return named(
                "max_range_m",
                format!(
                    "must exceed min_range_m ({}), got {}",
                    self.min_range_m, self.max_range_m
                ),
            );
        }
        if self.camera_rate_hz > 1000.0 {
            return named(
                "camera_rate_hz",
                format!("must be at most 1000 Hz, got {}", self.camera_rate_hz),
            );
        }
        if let Some(fc) = self.arm.command_cutoff_hz {
            // libfranka's range: above 0, up to `kMaxCutoffFrequency` (1 kHz, the rate itself).
            if !(fc.is_finite() && fc > 0.0 && fc <= 1000.0) {
                return named(
                    "arm.command_cutoff_hz",
                    format!("must be in (0, 1000] Hz, got {fc}"),
                );
            }
        }
        let f = &self.faults;
        for (field, p) in [
            ("faults.drop_frame_prob", f.drop_frame_prob),
            ("faults.depth_dropout_prob", f.depth_dropout_prob),
            ("faults.depth_outlier_fraction", f.depth_outlier_fraction),
            ("faults.occluder_cover_fraction", f.occluder_cover_fraction),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return named(field, format!("must be a probability in [0, 1], got {p}"));
            }
        }
        if let Some(s) = &self.stereo {
            s.validate().or_else(|(field, why)| named(field, why))?;
        }
        Ok(())
    }
}
