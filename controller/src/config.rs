//! Controller configuration, read from TOML. Every field has a default; a file names only what
//! it changes, and unknown or out-of-range fields are refused with a message saying which.

use crate::command::ShaperConfig;
use crate::control::hand_fit::HandFitConfig;
use crate::control::object_motion::ObjectMotionConfig;
use crate::control::pbvs::PbvsGains;
pub use crate::error::ConfigError;
use perception::features::ExtractionConfig;
use perception::grasp::{GgCnnCrop, TrackerConfig as GraspTrackerConfig};
use perception::tracker::TrackerConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which controller runs the trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// The default: the paper's switching controller with the object's velocity estimated by a
    /// Kalman filter and fed forward in PBVS and IBVS, and re-acquisition (back off, re-detect,
    /// hand over again) when the features are lost.
    Switching,
    /// The depth-only closed-loop baseline: PBVS while depth is valid, then the last grasp pose
    /// frozen and reached open-loop.
    PbvsOpenLoop,
    /// Switching without feed-forward or re-acquisition (the `switching` of earlier rounds).
    SwitchingFeedback,
    /// Switching-feedback plus feed-forward of an exponentially smoothed finite difference of
    /// the object's position (the `switching-ff` of earlier rounds).
    SwitchingFf,
    /// The paper's exact IBVS: every feature at the fixed depth Z = 5 cm in the interaction
    /// matrix, no feed-forward, no re-acquisition.
    SwitchingPaper,
}

/// How a controller feeds the object's motion forward.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FeedForward {
    Off,
    /// Exponentially smoothed finite differences (`ff_smoothing`), added after the blend.
    Smoothed,
    /// The constant-velocity Kalman filter (`[object_motion]`), shrunk by its covariance.
    Kalman,
}

/// The descent gate of the rounds before the retreat (px), which the earlier controllers keep.
pub const EARLIER_DESCENT_GATE_PX: f64 = 40.0;

/// The paper's depth in the interaction matrix (§III-B.1: "we fix the depth value Z … at 5 cm").
pub const PAPER_IBVS_DEPTH_M: f64 = 0.05;

impl ControllerKind {
    /// Every controller, in the order the CLI lists them.
    pub const ALL: [ControllerKind; 5] = [
        ControllerKind::Switching,
        ControllerKind::PbvsOpenLoop,
        ControllerKind::SwitchingFeedback,
        ControllerKind::SwitchingFf,
        ControllerKind::SwitchingPaper,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            ControllerKind::Switching => "switching",
            ControllerKind::PbvsOpenLoop => "pbvs-open-loop",
            ControllerKind::SwitchingFeedback => "switching-feedback",
            ControllerKind::SwitchingFf => "switching-ff",
            ControllerKind::SwitchingPaper => "switching-paper",
        }
    }

    /// One line on what the controller does (the CLI's help).
    pub fn description(&self) -> &'static str {
        match self {
            ControllerKind::Switching => {
                "The default: PBVS while depth is valid, IBVS on predicted goal features after, the object's velocity from a Kalman filter fed forward in both, re-acquisition when the features are lost"
            }
            ControllerKind::PbvsOpenLoop => {
                "The depth-only closed-loop baseline: PBVS while depth is valid, then the last grasp pose frozen and reached open-loop"
            }
            ControllerKind::SwitchingFeedback => {
                "Switching without feed-forward or re-acquisition (earlier rounds' `switching`)"
            }
            ControllerKind::SwitchingFf => {
                "Switching-feedback plus a smoothed finite-difference velocity fed forward (earlier rounds' `switching-ff`)"
            }
            ControllerKind::SwitchingPaper => {
                "The paper's exact IBVS: fixed Z = 5 cm in the interaction matrix, no feed-forward"
            }
        }
    }

    pub fn feed_forward(&self) -> FeedForward {
        match self {
            ControllerKind::Switching => FeedForward::Kalman,
            ControllerKind::SwitchingFf => FeedForward::Smoothed,
            _ => FeedForward::Off,
        }
    }

    /// Whether lost features send the arm back to re-detect the grasp (else: the named abort).
    pub fn reacquires(&self) -> bool {
        *self == ControllerKind::Switching
    }

    /// Whether IBVS weights the features against mismatches (`servo.robust_weights`, which
    /// only `switching` follows).
    pub fn robust_weights(&self, configured: bool) -> bool {
        configured && *self == ControllerKind::Switching
    }

    /// Whether IBVS holds the wrist's tilt (`servo.hold_tilt`, which only `switching` follows).
    pub fn holds_tilt(&self, configured: bool) -> bool {
        configured && *self == ControllerKind::Switching
    }

    /// The servo's descent gate and retreat threshold (px): the configured ones
    /// (`servo.descent_gate_px`, `servo.retreat_error_px`) for `switching`; the earlier rounds'
    /// 40 px gate and no retreat for the others, which were measured and kept that way (a
    /// feedback-only servo lags a moving object by about the 25 px retreat threshold, so with
    /// it the hand went up and down until the trial's timeout: `switching-feedback` at 7.5 cm/s
    /// on a tuning trial, tea box seed 7003).
    pub fn descent_thresholds_px(&self, gate_px: f64, retreat_px: f64) -> (f64, f64) {
        match self {
            ControllerKind::Switching => (gate_px, retreat_px),
            _ => (EARLIER_DESCENT_GATE_PX, f64::INFINITY),
        }
    }

    /// The depth in the interaction matrix: the configured one, or the paper's fixed 5 cm.
    pub fn ibvs_depth(&self, configured: IbvsDepth) -> IbvsDepth {
        match self {
            ControllerKind::SwitchingPaper => IbvsDepth::Fixed {
                depth_m: PAPER_IBVS_DEPTH_M,
            },
            _ => configured,
        }
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ControllerKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Self::ALL.iter().map(|k| k.name()).collect();
                format!("unknown controller `{s}` (one of: {})", names.join(", "))
            })
    }
}

/// How Close commands the hand, and what counts as a hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CloseRule {
    /// As the GG-CNN authors' controllers do: close until the fingers stop on the object with
    /// `gripper_force_n`; any hold of at least `min_held_width_m` counts. GG-CNN's widths run
    /// 1.5–2× the object (its Cornell labels), so they cannot be the width to check against.
    UntilContact,
    /// Command the synthesiser's width; the hold counts when the fingers stop within
    /// `gripper_epsilon_m` of it.
    PredictedWidth,
}

/// Depth used in the interaction matrix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IbvsDepth {
    /// The paper's choice: every feature at the same fixed depth.
    Fixed { depth_m: f64 },
    /// Each feature's 3-D point now, expressed in the current camera frame by the arm's
    /// odometry: its pixel back-projected onto its Handover point's height (exact for an object
    /// that moves on the table; `control::object_motion::points_on_their_heights`).
    Odometry,
}

/// Approach: PBVS on the synthesised grasp, and recording Θ near the handover range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ApproachConfig {
    pub pbvs_gains: PbvsGains,
    /// Give the synthesiser depth measured along the table normal (as if the camera looked
    /// straight down, GG-CNN's assumption) rather than along the tilted optical axis.
    pub synthesizer_depth_along_normal: bool,
    /// Turn the synthesiser's window against the wrist's yaw, so that it keeps its orientation
    /// on the table (GG-CNN's answer on a square top follows the window's axes; with the window
    /// fixed to the image it turned with the wrist).
    pub synthesizer_window_fixed_on_table: bool,
    /// Smoothing of the grasp's jaw direction across frames (weight of the new one).
    pub jaw_smoothing: f64,
    /// Fastest the approached jaw direction may turn (rad/s), a bound on how fast a pushed
    /// object turns. On a round object every jaw angle is equally good and the synthesiser's
    /// choice follows the camera (the tilted view foreshortens the circle): unbounded, the
    /// hand would chase its own view into the wrist's joint limit.
    pub max_jaw_rate_rad_s: f64,
    /// Smoothing of the grasp position in the base frame (weight of the new one), and the
    /// largest frame-to-frame move accepted as the object moving (m).
    pub grasp_smoothing: f64,
    pub max_grasp_jump_m: f64,
    /// Grasps of lower quality than this are no grasp at all.
    pub min_grasp_quality: f64,
    /// The TCP goes this far below the grasp surface point (m).
    pub grasp_depth_below_surface_m: f64,
    /// The approach's first frame with a table in view must see it within this of
    /// `table_height_m` (m), else it aborts before moving.
    pub table_height_tolerance_m: f64,
    /// Give up after this long without a grasp in Approach (s).
    pub no_grasp_timeout_s: f64,
    /// Before any grasp is seen, no grasp in a frame whose centre (the middle half of its width
    /// and height) has no depth over at least this share, while the rest mostly has: the object
    /// fills the view nearer than the camera measures, and the camera backs off as for a grasp
    /// seen too near (`reacquire.back_off_speed_m_s`, within `no_grasp_timeout_s`).
    pub too_near_no_depth_fraction: f64,
    /// Start extracting Θ with depth once the object is nearer than this (m): only the last
    /// valid frame's Θ is used, so earlier frames need no SIFT.
    pub feature_range_m: f64,
    /// The open hand laid over each grasp on the depth frame's height map, and the nearest
    /// grasp it fits taken instead (not in the paper; docs/meshes.md).
    pub hand_fit: HandFitConfig,
    /// Grasp tracking across frames (GG-CNN authors' rule).
    pub grasp_tracker: GraspTrackerConfig,
    /// GG-CNN's window: the metric scale it was trained at (default) or the authors' fixed crop.
    pub ggcnn_crop: GgCnnCrop,
    pub extraction: ExtractionConfig,
}

impl Default for ApproachConfig {
    fn default() -> Self {
        Self {
            pbvs_gains: PbvsGains::default(),
            synthesizer_depth_along_normal: true,
            synthesizer_window_fixed_on_table: true,
            jaw_smoothing: 0.3,
            max_jaw_rate_rad_s: 0.4,
            grasp_smoothing: 0.5,
            max_grasp_jump_m: 0.02,
            min_grasp_quality: 0.02,
            grasp_depth_below_surface_m: 0.018,
            table_height_tolerance_m: 0.02,
            no_grasp_timeout_s: 2.0,
            too_near_no_depth_fraction: 0.5,
            feature_range_m: 0.32,
            hand_fit: HandFitConfig::default(),
            grasp_tracker: GraspTrackerConfig::default(),
            ggcnn_crop: GgCnnCrop::default(),
            extraction: ExtractionConfig::default(),
        }
    }
}

/// When range data stops being valid, which hands over from PBVS to IBVS (paper §III-C).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandoverConfig {
    /// Paper §III-C: range data invalid once the object is within this distance (m).
    pub min_valid_range_m: f64,
    /// …or when more than this share of the grasp neighbourhood has no depth.
    pub max_invalid_depth_fraction: f64,
    /// Radius of that neighbourhood (px).
    pub depth_window_px: u32,
}

impl Default for HandoverConfig {
    fn default() -> Self {
        Self {
            min_valid_range_m: 0.25,
            max_invalid_depth_fraction: 0.5,
            depth_window_px: 20,
        }
    }
}

/// Servo: IBVS on the matched features to the predicted goal, and when to close.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServoConfig {
    /// IBVS gain λ_i (1/s).
    pub ibvs_gain_per_s: f64,
    /// Depth Z in the interaction matrix. Default: odometry. With the paper's fixed 5 cm the
    /// translational gain is λ·0.05/Z, a fifth of λ at Handover, and a moving object outruns
    /// the servo (measured: 4/16 moving trials grasped at λ = 4 with fixed Z, 14/16 with
    /// odometry Z and λ = 6, `vsgrasp sweep --speeds 0.05 --controllers switching`).
    pub ibvs_depth: IbvsDepth,
    /// Speeds the IBVS command may not exceed (scaled as a whole).
    pub ibvs_max_linear_m_s: f64,
    pub ibvs_max_angular_rad_s: f64,
    /// Fewest matched features for an IBVS step (≥ 3).
    pub min_features: usize,
    /// Largest condition number of the stacked Jacobian accepted.
    pub max_condition: f64,
    /// Weight each feature by how far its error is from the others' (Tukey's biweight, not in
    /// the paper; `control::feature_weights`), so that a mismatch RANSAC could not remove
    /// (under 8 matches) neither pulls the twist nor moves the error the descent, the retreat
    /// and the close go by. `switching` only; the earlier controllers keep the plain law.
    pub robust_weights: bool,
    /// The smallest scale of those weights (px): features within about 4.7 times this of the
    /// median error always keep some weight.
    pub robust_min_scale_px: f64,
    /// Servo four of the camera's degrees of freedom on the features (the shifts and the turn
    /// about the approach axis) and hold the wrist's tilt at the grasp's from the arm's state
    /// (not in the paper; `control::ibvs::held_tilt_ibvs_velocity`): the object moves on the
    /// table, so its grasp's tilt does not change after Handover, and a few features on a small
    /// patch cannot tell a tilt from a shift. `switching` only.
    pub hold_tilt: bool,
    /// The held tilt's gain (1/s).
    pub tilt_gain_per_s: f64,
    /// Rate μ of the exponential blend from the last PBVS command into IBVS (1/s).
    pub blend_rate_per_s: f64,
    /// IBVS first to the pose this far above the grasp along the approach axis (m), then down;
    /// 0 servos straight to the grasp.
    pub pregrasp_height_m: f64,
    /// From there the goal comes down the approach axis at this speed (m/s) …
    pub descent_speed_m_s: f64,
    /// … slowing as the mean feature error nears this (px), waiting above it (`switching`
    /// only, as the retreat: [`ControllerKind::descent_thresholds_px`]).
    pub descent_gate_px: f64,
    /// Above this mean error (px, ≥ `descent_gate_px`) the goal goes back up towards the
    /// pre-grasp pose, so the fingers leave the object's sides while the hand is off it (`inf`:
    /// never). Measured on the tuning seeds 7001–7004 at 15 cm/s: knocked 6 → 3 of 32 trials,
    /// grasped 21 → 25 (both with the gate at 25 px; the gate alone changed nothing on
    /// 7001–7002). On the
    /// report seeds it cost 15 cm/s grasps (README, issue 22): the retreat is not yet bounded.
    /// `switching` only ([`ControllerKind::descent_thresholds_px`]).
    pub retreat_error_px: f64,
    /// Close when the mean feature error stays below this (px) …
    pub close_error_px: f64,
    /// … for this many consecutive frames.
    pub close_frames: u32,
    /// Give up after this long without enough features (s); the arm decelerates meanwhile.
    pub lost_features_timeout_s: f64,
    pub tracker: TrackerConfig,
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self {
            ibvs_gain_per_s: 8.0,
            ibvs_depth: IbvsDepth::Odometry,
            ibvs_max_linear_m_s: 0.2,
            ibvs_max_angular_rad_s: 0.6,
            min_features: 4,
            max_condition: 1e4,
            robust_weights: true,
            robust_min_scale_px: 2.0,
            hold_tilt: true,
            tilt_gain_per_s: 4.0,
            blend_rate_per_s: 6.0,
            pregrasp_height_m: 0.04,
            descent_speed_m_s: 0.1,
            descent_gate_px: 25.0,
            retreat_error_px: 25.0,
            close_error_px: 12.0,
            close_frames: 3,
            lost_features_timeout_s: 1.0,
            tracker: TrackerConfig::default(),
        }
    }
}

/// The depth-only baseline: the last grasp pose reached blind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OpenLoopConfig {
    /// Open-loop baseline: close when the pose error is below these.
    pub open_loop_close_m: f64,
    pub open_loop_close_rad: f64,
}

impl Default for OpenLoopConfig {
    fn default() -> Self {
        Self {
            open_loop_close_m: 0.004,
            open_loop_close_rad: 0.05,
        }
    }
}

/// Close: how the hand is commanded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CloseConfig {
    pub close_rule: CloseRule,
    pub gripper_force_n: f64,
    pub gripper_speed_m_s: f64,
    /// With `predicted-width`: accepted deviation of the final finger width from the commanded
    /// one (m).
    pub gripper_epsilon_m: f64,
    /// While the fingers close the servo follows the object; once its mean feature error
    /// exceeds this (px) the object has left the grasp (it slipped out, or was pushed), and the
    /// hand holds still rather than drag the closing fingers after it.
    pub follow_error_px: f64,
}

impl Default for CloseConfig {
    fn default() -> Self {
        Self {
            close_rule: CloseRule::UntilContact,
            gripper_force_n: 20.0,
            gripper_speed_m_s: 0.1,
            gripper_epsilon_m: 0.03,
            follow_error_px: 25.0,
        }
    }
}

/// Verify: the lift and what counts as a hold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VerifyConfig {
    /// Verify: lift by this much (m) at this speed (m/s), then check the grasp again.
    pub lift_m: f64,
    pub lift_speed_m_s: f64,
    /// Smallest finger width that counts as holding something (m).
    pub min_held_width_m: f64,
    /// Grasps tried again after the fingers closed on nothing: the hand rises by
    /// `regrasp_rise_m` at up to `regrasp_rise_speed_m_s` with the fingers shut, opens, and a new
    /// Approach detects the grasp afresh. 0: a miss ends the trial.
    pub regrasps: u32,
    pub regrasp_rise_m: f64,
    pub regrasp_rise_speed_m_s: f64,
}

/// More regrasps than this are refused: each takes seconds of the trial's bound.
pub const MAX_REGRASPS: u32 = 5;

impl Default for VerifyConfig {
    fn default() -> Self {
        Self {
            lift_m: 0.05,
            lift_speed_m_s: 0.05,
            min_held_width_m: 0.003,
            regrasps: 0,
            regrasp_rise_m: 0.3,
            regrasp_rise_speed_m_s: 0.15,
        }
    }
}

/// Re-acquisition: with the features lost (or the object predicted out of the image) the camera
/// backs off along its optical axis, following the object's estimated motion, until depth at
/// the object is valid again; Approach then re-detects the grasp, re-records Θ and hands over
/// again.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReacquireConfig {
    /// Re-acquisitions allowed per trial; after the last, lost features abort.
    pub max_attempts: u32,
    /// Give up after this long without enough features before backing off (s).
    pub lost_features_s: f64,
    /// Backing-off speed along the optical axis (m/s).
    pub back_off_speed_m_s: f64,
    /// Back off until the object is at least this far (m): room for Approach to record Θ again
    /// before depth is lost (`approach.feature_range_m` and below).
    pub clear_range_m: f64,
    /// A re-acquisition that takes longer than this aborts (s).
    pub timeout_s: f64,
}

impl Default for ReacquireConfig {
    fn default() -> Self {
        Self {
            max_attempts: 2,
            lost_features_s: 0.3,
            back_off_speed_m_s: 0.12,
            clear_range_m: 0.31,
            timeout_s: 3.0,
        }
    }
}

/// The config file's format: version 2 groups the fields by state (`[approach]`,
/// `[handover]`, `[servo]`, `[open_loop]`, `[close]`, `[verify]`, `[object_motion]`,
/// `[reacquire]`, `[shaper]`).
pub const CONFIG_FORMAT_VERSION: i64 = 2;

/// Everything the controller is told. Read from TOML: every field has a default, a file names
/// only what it changes, and unknown, moved (version 1) or out-of-range fields are refused by
/// name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// The file format ([`CONFIG_FORMAT_VERSION`]).
    pub format_version: i64,
    pub controller: ControllerKind,
    /// Height of the table top in the base frame (m): the mask of the object's features and the
    /// floor the TCP may not cross (plus the workspace margin).
    pub table_height_m: f64,
    /// Whole-trial bound (s).
    pub trial_timeout_s: f64,
    /// Feed-forward (switching-ff): smoothing of the object velocity estimate per frame.
    pub ff_smoothing: f64,
    /// The object's motion filter (`switching`'s feed-forward and re-acquisition).
    pub object_motion: ObjectMotionConfig,
    pub approach: ApproachConfig,
    pub handover: HandoverConfig,
    pub servo: ServoConfig,
    pub open_loop: OpenLoopConfig,
    pub close: CloseConfig,
    pub verify: VerifyConfig,
    /// Re-acquisition after lost features (`switching`).
    pub reacquire: ReacquireConfig,
    pub shaper: ShaperConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            format_version: CONFIG_FORMAT_VERSION,
            controller: ControllerKind::Switching,
            table_height_m: 0.0,
            trial_timeout_s: 20.0,
            ff_smoothing: 0.3,
            object_motion: ObjectMotionConfig::default(),
            approach: ApproachConfig::default(),
            handover: HandoverConfig::default(),
            servo: ServoConfig::default(),
            open_loop: OpenLoopConfig::default(),
            close: CloseConfig::default(),
            verify: VerifyConfig::default(),
            reacquire: ReacquireConfig::default(),
            shaper: ShaperConfig::default(),
        }
    }
}

/// Where each version-1 (flat) key lives in version 2.
const MOVED_KEYS: [(&str, &str); 41] = [
    ("pbvs_gains", "approach.pbvs_gains"),
    (
        "synthesizer_depth_along_normal",
        "approach.synthesizer_depth_along_normal",
    ),
    (
        "synthesizer_window_fixed_on_table",
        "approach.synthesizer_window_fixed_on_table",
    ),
    ("jaw_smoothing", "approach.jaw_smoothing"),
    ("max_jaw_rate_rad_s", "approach.max_jaw_rate_rad_s"),
    ("grasp_smoothing", "approach.grasp_smoothing"),
    ("max_grasp_jump_m", "approach.max_grasp_jump_m"),
    ("min_grasp_quality", "approach.min_grasp_quality"),
    (
        "grasp_depth_below_surface_m",
        "approach.grasp_depth_below_surface_m",
    ),
    (
        "table_height_tolerance_m",
        "approach.table_height_tolerance_m",
    ),
    ("no_grasp_timeout_s", "approach.no_grasp_timeout_s"),
    ("feature_range_m", "approach.feature_range_m"),
    ("grasp_tracker", "approach.grasp_tracker"),
    ("ggcnn_crop", "approach.ggcnn_crop"),
    ("extraction", "approach.extraction"),
    ("min_valid_range_m", "handover.min_valid_range_m"),
    (
        "max_invalid_depth_fraction",
        "handover.max_invalid_depth_fraction",
    ),
    ("depth_window_px", "handover.depth_window_px"),
    ("ibvs_gain_per_s", "servo.ibvs_gain_per_s"),
    ("ibvs_depth", "servo.ibvs_depth"),
    ("ibvs_max_linear_m_s", "servo.ibvs_max_linear_m_s"),
    ("ibvs_max_angular_rad_s", "servo.ibvs_max_angular_rad_s"),
    ("min_features", "servo.min_features"),
    ("max_condition", "servo.max_condition"),
    ("blend_rate_per_s", "servo.blend_rate_per_s"),
    ("pregrasp_height_m", "servo.pregrasp_height_m"),
    ("descent_speed_m_s", "servo.descent_speed_m_s"),
    ("descent_gate_px", "servo.descent_gate_px"),
    ("close_error_px", "servo.close_error_px"),
    ("close_frames", "servo.close_frames"),
    ("lost_features_timeout_s", "servo.lost_features_timeout_s"),
    ("tracker", "servo.tracker"),
    ("open_loop_close_m", "open_loop.open_loop_close_m"),
    ("open_loop_close_rad", "open_loop.open_loop_close_rad"),
    ("close_rule", "close.close_rule"),
    ("gripper_force_n", "close.gripper_force_n"),
    ("gripper_speed_m_s", "close.gripper_speed_m_s"),
    ("gripper_epsilon_m", "close.gripper_epsilon_m"),
    ("lift_m", "verify.lift_m"),
    ("lift_speed_m_s", "verify.lift_speed_m_s"),
    ("min_held_width_m", "verify.min_held_width_m"),
];

impl ControllerConfig {
    /// Read a TOML file; unknown fields, wrong types and out-of-range values are errors.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text).map_err(|e| ConfigError::InFile {
            path: path.to_path_buf(),
            source: Box::new(e),
        })
    }

    /// Parse and check a TOML text; a version-1 (flat) key is refused with where it lives now.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ConfigError::Syntax(e.to_string()))?;
        if let Some((old, new)) = MOVED_KEYS.iter().find(|(old, _)| table.contains_key(*old)) {
            return Err(ConfigError::MovedKey {
                old: old.to_string(),
                new: new.to_string(),
            });
        }
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Syntax(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.format_version != CONFIG_FORMAT_VERSION {
            return Err(ConfigError::Version {
                found: self.format_version,
                supported: CONFIG_FORMAT_VERSION,
            });
        }
        let positive = [
            (
                "handover.min_valid_range_m",
                self.handover.min_valid_range_m,
            ),
            ("approach.feature_range_m", self.approach.feature_range_m),
            ("servo.ibvs_gain_per_s", self.servo.ibvs_gain_per_s),
            ("servo.max_condition", self.servo.max_condition),
            ("servo.blend_rate_per_s", self.servo.blend_rate_per_s),
            ("servo.close_error_px", self.servo.close_error_px),
            ("servo.robust_min_scale_px", self.servo.robust_min_scale_px),
            ("servo.tilt_gain_per_s", self.servo.tilt_gain_per_s),
            (
                "open_loop.open_loop_close_m",
                self.open_loop.open_loop_close_m,
            ),
            (
                "open_loop.open_loop_close_rad",
                self.open_loop.open_loop_close_rad,
            ),
            (
                "servo.lost_features_timeout_s",
                self.servo.lost_features_timeout_s,
            ),
            (
                "approach.no_grasp_timeout_s",
                self.approach.no_grasp_timeout_s,
            ),
            ("trial_timeout_s", self.trial_timeout_s),
            ("close.gripper_force_n", self.close.gripper_force_n),
            ("close.gripper_speed_m_s", self.close.gripper_speed_m_s),
            ("close.gripper_epsilon_m", self.close.gripper_epsilon_m),
            ("close.follow_error_px", self.close.follow_error_px),
            ("verify.lift_m", self.verify.lift_m),
            ("verify.lift_speed_m_s", self.verify.lift_speed_m_s),
            ("verify.regrasp_rise_m", self.verify.regrasp_rise_m),
            (
                "verify.regrasp_rise_speed_m_s",
                self.verify.regrasp_rise_speed_m_s,
            ),
            ("servo.ibvs_max_linear_m_s", self.servo.ibvs_max_linear_m_s),
            (
                "servo.ibvs_max_angular_rad_s",
                self.servo.ibvs_max_angular_rad_s,
            ),
            (
                "approach.max_jaw_rate_rad_s",
                self.approach.max_jaw_rate_rad_s,
            ),
            ("servo.descent_speed_m_s", self.servo.descent_speed_m_s),
            ("servo.descent_gate_px", self.servo.descent_gate_px),
            (
                "approach.table_height_tolerance_m",
                self.approach.table_height_tolerance_m,
            ),
            ("approach.hand_fit.cell_m", self.approach.hand_fit.cell_m),
            (
                "approach.hand_fit.turn_step_rad",
                self.approach.hand_fit.turn_step_rad,
            ),
            (
                "approach.hand_fit.fine_turn_step_rad",
                self.approach.hand_fit.fine_turn_step_rad,
            ),
            (
                "approach.hand_fit.max_face_slope",
                self.approach.hand_fit.max_face_slope,
            ),
            (
                "approach.hand_fit.map_reach_m",
                self.approach.hand_fit.map_reach_m,
            ),
            (
                "approach.hand_fit.flying_jump_m",
                self.approach.hand_fit.flying_jump_m,
            ),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::refused(
                    name,
                    format!("{name} = {v} must be a positive number"),
                ));
            }
        }
        for (name, v) in [
            (
                "approach.grasp_depth_below_surface_m",
                self.approach.grasp_depth_below_surface_m,
            ),
            ("verify.min_held_width_m", self.verify.min_held_width_m),
            ("servo.pregrasp_height_m", self.servo.pregrasp_height_m),
            (
                "approach.hand_fit.clearance_m",
                self.approach.hand_fit.clearance_m,
            ),
            (
                "approach.hand_fit.descent_dip_m",
                self.approach.hand_fit.descent_dip_m,
            ),
            (
                "approach.hand_fit.max_raise_m",
                self.approach.hand_fit.max_raise_m,
            ),
            (
                "approach.hand_fit.max_turn_rad",
                self.approach.hand_fit.max_turn_rad,
            ),
            (
                "approach.hand_fit.max_side_shift_m",
                self.approach.hand_fit.max_side_shift_m,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::refused(
                    name,
                    format!("{name} = {v} must be ≥ 0"),
                ));
            }
        }
        if !self.table_height_m.is_finite() {
            return Err(ConfigError::refused(
                "table_height_m",
                "table_height_m must be a finite number of metres",
            ));
        }
        if self.servo.retreat_error_px.is_nan()
            || self.servo.retreat_error_px < self.servo.descent_gate_px
        {
            return Err(ConfigError::refused(
                "servo.retreat_error_px",
                format!(
                    "servo.retreat_error_px = {} must be at least servo.descent_gate_px ({})",
                    self.servo.retreat_error_px, self.servo.descent_gate_px
                ),
            ));
        }
        let fit = &self.approach.hand_fit;
        if !(0.0..=fit.clearance_m).contains(&fit.tight_clearance_m) {
            return Err(ConfigError::refused(
                "approach.hand_fit.tight_clearance_m",
                format!(
                    "approach.hand_fit.tight_clearance_m = {} must be in [0, approach.hand_fit.clearance_m = {}]",
                    fit.tight_clearance_m, fit.clearance_m
                ),
            ));
        }
        if !(fit.preferred_face_slope > 0.0 && fit.preferred_face_slope <= fit.max_face_slope) {
            return Err(ConfigError::refused(
                "approach.hand_fit.preferred_face_slope",
                format!(
                    "approach.hand_fit.preferred_face_slope = {} must be in (0, approach.hand_fit.max_face_slope = {}]",
                    fit.preferred_face_slope, fit.max_face_slope
                ),
            ));
        }
        if !(fit.unfitted_side_shift_m.is_finite()
            && fit.unfitted_side_shift_m >= fit.max_side_shift_m)
        {
            return Err(ConfigError::refused(
                "approach.hand_fit.unfitted_side_shift_m",
                format!(
                    "approach.hand_fit.unfitted_side_shift_m = {} must be at least approach.hand_fit.max_side_shift_m = {} (m)",
                    fit.unfitted_side_shift_m, fit.max_side_shift_m
                ),
            ));
        }
        if self.verify.regrasps > MAX_REGRASPS {
            return Err(ConfigError::refused(
                "verify.regrasps",
                format!(
                    "verify.regrasps = {} must be at most {MAX_REGRASPS}",
                    self.verify.regrasps
                ),
            ));
        }
        if self.approach.hand_fit.candidates == 0 {
            return Err(ConfigError::refused(
                "approach.hand_fit.candidates",
                "approach.hand_fit.candidates must be at least 1 (the synthesiser's strongest peak)",
            ));
        }
        if !(0.0..=1.0).contains(&self.approach.hand_fit.min_seen_fraction) {
            return Err(ConfigError::refused(
                "approach.hand_fit.min_seen_fraction",
                "approach.hand_fit.min_seen_fraction must be in [0, 1]",
            ));
        }
        let near = self.approach.too_near_no_depth_fraction;
        if !(near > 0.0 && near <= 1.0) {
            return Err(ConfigError::refused(
                "approach.too_near_no_depth_fraction",
                format!("approach.too_near_no_depth_fraction = {near} must be in (0, 1]"),
            ));
        }
        if !(0.0..=1.0).contains(&self.handover.max_invalid_depth_fraction) {
            return Err(ConfigError::refused(
                "handover.max_invalid_depth_fraction",
                "handover.max_invalid_depth_fraction must be in [0, 1]",
            ));
        }
        for (name, v) in [
            ("approach.jaw_smoothing", self.approach.jaw_smoothing),
            ("approach.grasp_smoothing", self.approach.grasp_smoothing),
        ] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(ConfigError::refused(
                    name,
                    format!("{name} = {v} must be in (0, 1]"),
                ));
            }
        }
        if !(self.approach.max_grasp_jump_m.is_finite() && self.approach.max_grasp_jump_m > 0.0) {
            return Err(ConfigError::refused(
                "approach.max_grasp_jump_m",
                "approach.max_grasp_jump_m must be a positive number of metres",
            ));
        }
        if !(0.0..=1.0).contains(&self.ff_smoothing) {
            return Err(ConfigError::refused(
                "ff_smoothing",
                "ff_smoothing must be in [0, 1]",
            ));
        }
        if self.approach.feature_range_m < self.handover.min_valid_range_m {
            return Err(ConfigError::refused(
                "approach.feature_range_m",
                format!(
                    "approach.feature_range_m ({}) must be at least handover.min_valid_range_m ({}): Θ must be \
                     extracted before depth becomes invalid",
                    self.approach.feature_range_m, self.handover.min_valid_range_m
                ),
            ));
        }
        if let Err((name, why)) = self.object_motion.check() {
            return Err(ConfigError::refused(name, why));
        }
        for (name, v) in [
            ("reacquire.lost_features_s", self.reacquire.lost_features_s),
            (
                "reacquire.back_off_speed_m_s",
                self.reacquire.back_off_speed_m_s,
            ),
            ("reacquire.timeout_s", self.reacquire.timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::refused(
                    name,
                    format!("{name} = {v} must be a positive number"),
                ));
            }
        }
        if self.reacquire.max_attempts > 0
            && self.reacquire.lost_features_s >= self.servo.lost_features_timeout_s
        {
            return Err(ConfigError::refused(
                "reacquire.lost_features_s",
                format!(
                    "reacquire.lost_features_s ({}) must be shorter than servo.lost_features_timeout_s \
                     ({}): lost features would abort before re-acquisition starts",
                    self.reacquire.lost_features_s, self.servo.lost_features_timeout_s
                ),
            ));
        }
        if !(self.reacquire.clear_range_m.is_finite()
            && self.reacquire.clear_range_m > self.handover.min_valid_range_m)
        {
            return Err(ConfigError::refused(
                "reacquire.clear_range_m",
                format!(
                    "reacquire.clear_range_m ({}) must exceed handover.min_valid_range_m ({}): \
                     the camera backs off until depth is valid again",
                    self.reacquire.clear_range_m, self.handover.min_valid_range_m
                ),
            ));
        }
        if self.servo.min_features < 3 {
            return Err(ConfigError::refused(
                "servo.min_features",
                format!(
                    "servo.min_features = {} must be ≥ 3 (six unknowns)",
                    self.servo.min_features
                ),
            ));
        }
        if self.close.gripper_force_n > 70.0 {
            return Err(ConfigError::refused(
                "close.gripper_force_n",
                format!(
                    "close.gripper_force_n = {} exceeds the Franka Hand's 70 N",
                    self.close.gripper_force_n
                ),
            ));
        }
        if let GgCnnCrop::Metric { px_per_m, views } = self.approach.ggcnn_crop {
            if !(1..=8).contains(&views) {
                return Err(ConfigError::refused(
                    "approach.ggcnn_crop.metric.views",
                    format!("approach.ggcnn_crop metric views = {views} must be in 1..=8"),
                ));
            }
            if !(px_per_m.is_finite() && (100.0..=5000.0).contains(&px_per_m)) {
                return Err(ConfigError::refused(
                    "approach.ggcnn_crop.metric.px_per_m",
                    format!(
                        "approach.ggcnn_crop metric px_per_m = {px_per_m} must be in [100, 5000] map \
                         pixels per metre (GG-CNN was deployed at 670–1280)"
                    ),
                ));
            }
        }
        if let IbvsDepth::Fixed { depth_m } = self.servo.ibvs_depth {
            if !(depth_m.is_finite() && depth_m > 0.0) {
                return Err(ConfigError::refused(
                    "servo.ibvs_depth.fixed.depth_m",
                    format!("servo.ibvs_depth fixed depth_m = {depth_m} must be positive"),
                ));
            }
        }
        if self.shaper.workspace.floor_z_m < self.table_height_m {
            return Err(ConfigError::refused(
                "shaper.workspace.floor_z_m",
                format!(
                    "shaper.workspace.floor_z_m ({}) is below the table ({}): the fingers would \
                     hit it",
                    self.shaper.workspace.floor_z_m, self.table_height_m
                ),
            ));
        }
        self.shaper.validate().map_err(|e| e.within("shaper"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip_through_toml() {
        let cfg = ControllerConfig::default();
        cfg.validate().unwrap();
        let text = toml::to_string(&cfg).unwrap();
        assert_eq!(ControllerConfig::from_toml(&text).unwrap(), cfg);
    }

    #[test]
    fn ggcnn_window_and_close_rule_read_as_documented() {
        let c = ControllerConfig::from_toml(
            "[approach]\nggcnn_crop = { metric = { px_per_m = 800.0, views = 1 } }\n\
             [close]\nclose_rule = \"predicted-width\"",
        )
        .unwrap();
        assert_eq!(
            c.approach.ggcnn_crop,
            GgCnnCrop::Metric {
                px_per_m: 800.0,
                views: 1
            }
        );
        assert_eq!(c.close.close_rule, CloseRule::PredictedWidth);
        let c = ControllerConfig::from_toml("approach.ggcnn_crop = \"fixed\"").unwrap();
        assert_eq!(c.approach.ggcnn_crop, GgCnnCrop::Fixed);
        // `views` may be left out: two.
        let c = ControllerConfig::from_toml(
            "[approach]\nggcnn_crop = { metric = { px_per_m = 700.0 } }",
        )
        .unwrap();
        assert_eq!(c.approach.ggcnn_crop.rotations_rad().len(), 2);
    }

    /// The refused field, by its TOML path.
    fn refused(text: &str) -> String {
        match ControllerConfig::from_toml(text) {
            Err(e) => e
                .field()
                .map(str::to_string)
                .unwrap_or_else(|| panic!("{e}")),
            Ok(_) => panic!("accepted: {text}"),
        }
    }

    #[test]
    fn bad_values_are_refused_by_field() {
        assert_eq!(
            refused("[handover]\nmin_valid_range_m = -0.25"),
            "handover.min_valid_range_m"
        );
        assert_eq!(refused("[servo]\nmin_features = 2"), "servo.min_features");
        assert_eq!(
            refused("[shaper]\nlinear_vel_max_m_s = 3.0"),
            "shaper.linear_vel_max_m_s"
        );
        assert_eq!(
            refused("[approach]\nggcnn_crop = { metric = { px_per_m = 800.0, views = 0 } }"),
            "approach.ggcnn_crop.metric.views"
        );
        assert_eq!(
            refused("[approach]\nggcnn_crop = { metric = { px_per_m = 5.0 } }"),
            "approach.ggcnn_crop.metric.px_per_m"
        );
        assert_eq!(
            refused("[approach.hand_fit]\ncell_m = 0.0"),
            "approach.hand_fit.cell_m"
        );
        assert_eq!(
            refused("[approach.hand_fit]\nmin_seen_fraction = 1.5"),
            "approach.hand_fit.min_seen_fraction"
        );
        assert_eq!(
            refused("[approach]\ntoo_near_no_depth_fraction = 0.0"),
            "approach.too_near_no_depth_fraction"
        );
        assert_eq!(
            refused("[servo]\nretreat_error_px = 10.0"),
            "servo.retreat_error_px"
        );
        assert_eq!(
            refused("[servo]\nrobust_min_scale_px = 0.0"),
            "servo.robust_min_scale_px"
        );
        assert_eq!(
            refused("[servo]\ntilt_gain_per_s = -1.0"),
            "servo.tilt_gain_per_s"
        );
        assert_eq!(
            refused("[approach.hand_fit]\ndescent_dip_m = -0.001"),
            "approach.hand_fit.descent_dip_m"
        );
        assert_eq!(
            refused("[approach.hand_fit]\nmax_raise_m = -0.001"),
            "approach.hand_fit.max_raise_m"
        );
        assert_eq!(
            refused("[approach.hand_fit]\ntight_clearance_m = 0.005"),
            "approach.hand_fit.tight_clearance_m"
        );
        assert_eq!(
            refused("[approach.hand_fit]\ntight_clearance_m = -0.001"),
            "approach.hand_fit.tight_clearance_m"
        );
        assert_eq!(
            refused("[approach.hand_fit]\npreferred_face_slope = 0.4"),
            "approach.hand_fit.preferred_face_slope"
        );
        assert_eq!(
            refused("[approach.hand_fit]\npreferred_face_slope = 0.0"),
            "approach.hand_fit.preferred_face_slope"
        );
        assert_eq!(
            refused("[approach.hand_fit]\nunfitted_side_shift_m = 0.005"),
            "approach.hand_fit.unfitted_side_shift_m"
        );
        assert_eq!(
            refused("[approach.hand_fit]\nunfitted_side_shift_m = nan"),
            "approach.hand_fit.unfitted_side_shift_m"
        );
        assert_eq!(
            refused("[approach.hand_fit]\ncandidates = 0"),
            "approach.hand_fit.candidates"
        );
        assert_eq!(
            refused("[approach.hand_fit]\nmap_reach_m = -0.4"),
            "approach.hand_fit.map_reach_m"
        );
        assert_eq!(
            refused("[close]\ngripper_force_n = 90.0"),
            "close.gripper_force_n"
        );
        assert_eq!(
            refused("[object_motion]\naccel_sigma_m_s2 = -1.0"),
            "object_motion.accel_sigma_m_s2"
        );
        assert_eq!(
            refused("[object_motion]\naccel_decay_s = 0.0"),
            "object_motion.accel_decay_s"
        );
        assert_eq!(
            refused("[object_motion]\nmax_yaw_feed_forward_rad_s = inf"),
            "object_motion.max_yaw_feed_forward_rad_s"
        );
        // Not a model: serde's error names the field and the models there are.
        let e = ControllerConfig::from_toml("[object_motion]\nmodel = \"constant_jerk\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("constant_acceleration"), "{e}");
        assert_eq!(
            refused("[reacquire]\nclear_range_m = 0.2"),
            "reacquire.clear_range_m"
        );
        assert_eq!(
            refused("[reacquire]\nlost_features_s = 1.5"),
            "reacquire.lost_features_s"
        );
        assert_eq!(
            refused("[reacquire]\nback_off_speed_m_s = nan"),
            "reacquire.back_off_speed_m_s"
        );
        let e = ControllerConfig::from_toml("[shaper]\nlinear_vel_max_m_s = 3.0").unwrap_err();
        assert!(
            e.to_string().starts_with("shaper: linear_vel_max_m_s = 3"),
            "{e}"
        );
    }

    #[test]
    fn unknown_keys_types_and_versions_are_refused() {
        let e = ControllerConfig::from_toml("[servo]\nmin_feature = 4").unwrap_err();
        assert!(
            matches!(&e, ConfigError::Syntax(m) if m.contains("min_feature")),
            "{e}"
        );
        let e = ControllerConfig::from_toml("controller = \"fast\"").unwrap_err();
        assert!(matches!(e, ConfigError::Syntax(_)), "{e}");
        let e = ControllerConfig::from_toml("format_version = 3").unwrap_err();
        assert!(
            matches!(
                e,
                ConfigError::Version {
                    found: 3,
                    supported: 2
                }
            ),
            "{e}"
        );
    }

    /// A version-1 (flat) file is refused at its first moved key, naming where it lives now;
    /// every moved key names a field that exists there.
    #[test]
    fn version_1_keys_are_refused_with_their_new_place() {
        let e = ControllerConfig::from_toml("controller = \"switching\"\nclose_error_px = 12.0")
            .unwrap_err();
        match &e {
            ConfigError::MovedKey { old, new } => {
                assert_eq!(
                    (old.as_str(), new.as_str()),
                    ("close_error_px", "servo.close_error_px")
                )
            }
            other => panic!("{other}"),
        }
        assert!(e.to_string().contains("servo.close_error_px"), "{e}");
        let defaults = toml::Table::try_from(ControllerConfig::default()).unwrap();
        for (old, new) in MOVED_KEYS {
            let (table, key) = new.split_once('.').unwrap();
            assert_eq!(key, old);
            assert!(
                defaults[table].as_table().unwrap().contains_key(key),
                "{new} is no field"
            );
        }
    }
}
