//! Controller configuration, read from TOML. Every field has a default; a file names only what
//! it changes, and unknown or out-of-range fields are refused with a message saying which.

use crate::command::ShaperConfig;
use crate::control::pbvs::PbvsGains;
use perception::features::ExtractionConfig;
use perception::grasp::{GgCnnCrop, TrackerConfig as GraspTrackerConfig};
use perception::tracker::TrackerConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which controller runs the trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// The paper's controller: PBVS while depth is valid, IBVS on predicted goal features after.
    Switching,
    /// The depth-only closed-loop baseline: PBVS while depth is valid, then the last grasp pose
    /// frozen and reached open-loop.
    PbvsOpenLoop,
    /// Switching plus feed-forward of the object's estimated planar velocity.
    SwitchingFf,
}

impl ControllerKind {
    /// Every controller, in the order the CLI lists them.
    pub const ALL: [ControllerKind; 3] = [
        ControllerKind::Switching,
        ControllerKind::PbvsOpenLoop,
        ControllerKind::SwitchingFf,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            ControllerKind::Switching => "switching",
            ControllerKind::PbvsOpenLoop => "pbvs-open-loop",
            ControllerKind::SwitchingFf => "switching-ff",
        }
    }

    /// One line on what the controller does (the CLI's help).
    pub fn description(&self) -> &'static str {
        match self {
            ControllerKind::Switching => {
                "The paper's controller: PBVS while depth is valid, IBVS on predicted goal features after"
            }
            ControllerKind::PbvsOpenLoop => {
                "The depth-only closed-loop baseline: PBVS while depth is valid, then the last grasp pose frozen and reached open-loop"
            }
            ControllerKind::SwitchingFf => {
                "Switching plus feed-forward of the object's estimated planar velocity"
            }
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
    /// Each feature's 3-D point from Handover, expressed in the current camera frame by the
    /// arm's odometry (exact for a static object).
    Odometry,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    pub controller: ControllerKind,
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
    /// Speeds the IBVS command may not exceed (scaled as a whole).
    pub ibvs_max_linear_m_s: f64,
    pub ibvs_max_angular_rad_s: f64,
    /// Grasps of lower quality than this are no grasp at all.
    pub min_grasp_quality: f64,
    /// Paper §III-C: range data invalid once the object is within this distance (m).
    pub min_valid_range_m: f64,
    /// …or when more than this share of the grasp neighbourhood has no depth.
    pub max_invalid_depth_fraction: f64,
    /// Radius of that neighbourhood (px).
    pub depth_window_px: u32,
    /// Start extracting Θ with depth once the object is nearer than this (m): only the last
    /// valid frame's Θ is used, so earlier frames need no SIFT.
    pub feature_range_m: f64,
    /// The TCP goes this far below the grasp surface point (m).
    pub grasp_depth_below_surface_m: f64,
    /// Height of the table top in the base frame (m): the mask of the object's features and the
    /// floor the TCP may not cross (plus the workspace margin).
    pub table_height_m: f64,
    /// The approach's first frame with a table in view must see it within this of
    /// `table_height_m` (m), else it aborts before moving.
    pub table_height_tolerance_m: f64,
    /// IBVS gain λ_i (1/s).
    pub ibvs_gain_per_s: f64,
    /// Depth Z in the interaction matrix. Default: odometry. With the paper's fixed 5 cm the
    /// translational gain is λ·0.05/Z, a fifth of λ at Handover, and a moving object outruns
    /// the servo (measured: 4/16 moving trials grasped at λ = 4 with fixed Z, 14/16 with
    /// odometry Z and λ = 6, `vsgrasp sweep --speeds 0.05 --controllers switching`).
    pub ibvs_depth: IbvsDepth,
    /// Fewest matched features for an IBVS step (≥ 3).
    pub min_features: usize,
    /// Largest condition number of the stacked Jacobian accepted.
    pub max_condition: f64,
    /// Rate μ of the exponential blend from the last PBVS command into IBVS (1/s).
    pub blend_rate_per_s: f64,
    /// IBVS first to the pose this far above the grasp along the approach axis (m), then down;
    /// 0 servos straight to the grasp.
    pub pregrasp_height_m: f64,
    /// From there the goal comes down the approach axis at this speed (m/s) …
    pub descent_speed_m_s: f64,
    /// … slowing as the mean feature error nears this (px), waiting above it.
    pub descent_gate_px: f64,
    /// Close when the mean feature error stays below this (px) …
    pub close_error_px: f64,
    /// … for this many consecutive frames.
    pub close_frames: u32,
    /// Open-loop baseline: close when the pose error is below these.
    pub open_loop_close_m: f64,
    pub open_loop_close_rad: f64,
    /// Give up after this long without enough features (s); the arm decelerates meanwhile.
    pub lost_features_timeout_s: f64,
    /// Give up after this long without a grasp in Approach (s).
    pub no_grasp_timeout_s: f64,
    /// Whole-trial bound (s).
    pub trial_timeout_s: f64,
    pub gripper_force_n: f64,
    pub gripper_speed_m_s: f64,
    pub close_rule: CloseRule,
    /// With `predicted-width`: accepted deviation of the final finger width from the commanded
    /// one (m).
    pub gripper_epsilon_m: f64,
    /// Verify: lift by this much (m) at this speed (m/s), then check the grasp again.
    pub lift_m: f64,
    pub lift_speed_m_s: f64,
    /// Smallest finger width that counts as holding something (m).
    pub min_held_width_m: f64,
    /// Feed-forward (switching-ff): smoothing of the object velocity estimate per frame.
    pub ff_smoothing: f64,
    /// Grasp tracking across frames (GG-CNN authors' rule).
    pub grasp_tracker: GraspTrackerConfig,
    /// GG-CNN's window: the metric scale it was trained at (default) or the authors' fixed crop.
    pub ggcnn_crop: GgCnnCrop,
    pub extraction: ExtractionConfig,
    pub tracker: TrackerConfig,
    pub shaper: ShaperConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            controller: ControllerKind::Switching,
            pbvs_gains: PbvsGains::default(),
            synthesizer_depth_along_normal: true,
            synthesizer_window_fixed_on_table: true,
            jaw_smoothing: 0.3,
            max_jaw_rate_rad_s: 0.4,
            grasp_smoothing: 0.5,
            max_grasp_jump_m: 0.02,
            ibvs_max_linear_m_s: 0.2,
            ibvs_max_angular_rad_s: 0.6,
            min_grasp_quality: 0.02,
            min_valid_range_m: 0.25,
            max_invalid_depth_fraction: 0.5,
            depth_window_px: 20,
            feature_range_m: 0.32,
            grasp_depth_below_surface_m: 0.018,
            table_height_m: 0.0,
            table_height_tolerance_m: 0.02,
            ibvs_gain_per_s: 8.0,
            ibvs_depth: IbvsDepth::Odometry,
            min_features: 4,
            max_condition: 1e4,
            blend_rate_per_s: 6.0,
            pregrasp_height_m: 0.04,
            descent_speed_m_s: 0.1,
            descent_gate_px: 40.0,
            close_error_px: 12.0,
            close_frames: 3,
            open_loop_close_m: 0.004,
            open_loop_close_rad: 0.05,
            lost_features_timeout_s: 1.0,
            no_grasp_timeout_s: 2.0,
            trial_timeout_s: 20.0,
            gripper_force_n: 20.0,
            gripper_speed_m_s: 0.1,
            close_rule: CloseRule::UntilContact,
            gripper_epsilon_m: 0.03,
            lift_m: 0.05,
            lift_speed_m_s: 0.05,
            min_held_width_m: 0.003,
            ff_smoothing: 0.3,
            grasp_tracker: GraspTrackerConfig::default(),
            ggcnn_crop: GgCnnCrop::default(),
            extraction: ExtractionConfig::default(),
            tracker: TrackerConfig::default(),
            shaper: ShaperConfig::default(),
        }
    }
}

impl ControllerConfig {
    /// Read a TOML file; unknown fields, wrong types and out-of-range values are errors.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read config {}: {e}", path.display()))?;
        Self::from_toml(&text).map_err(|e| format!("config {}: {e}", path.display()))
    }

    pub fn from_toml(text: &str) -> Result<Self, String> {
        let cfg: Self = toml::from_str(text).map_err(|e| e.to_string())?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("min_valid_range_m", self.min_valid_range_m),
            ("feature_range_m", self.feature_range_m),
            ("ibvs_gain_per_s", self.ibvs_gain_per_s),
            ("max_condition", self.max_condition),
            ("blend_rate_per_s", self.blend_rate_per_s),
            ("close_error_px", self.close_error_px),
            ("open_loop_close_m", self.open_loop_close_m),
            ("open_loop_close_rad", self.open_loop_close_rad),
            ("lost_features_timeout_s", self.lost_features_timeout_s),
            ("no_grasp_timeout_s", self.no_grasp_timeout_s),
            ("trial_timeout_s", self.trial_timeout_s),
            ("gripper_force_n", self.gripper_force_n),
            ("gripper_speed_m_s", self.gripper_speed_m_s),
            ("gripper_epsilon_m", self.gripper_epsilon_m),
            ("lift_m", self.lift_m),
            ("lift_speed_m_s", self.lift_speed_m_s),
            ("ibvs_max_linear_m_s", self.ibvs_max_linear_m_s),
            ("ibvs_max_angular_rad_s", self.ibvs_max_angular_rad_s),
            ("max_jaw_rate_rad_s", self.max_jaw_rate_rad_s),
            ("descent_speed_m_s", self.descent_speed_m_s),
            ("descent_gate_px", self.descent_gate_px),
            ("table_height_tolerance_m", self.table_height_tolerance_m),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} = {v} must be a positive number"));
            }
        }
        for (name, v) in [
            (
                "grasp_depth_below_surface_m",
                self.grasp_depth_below_surface_m,
            ),
            ("min_held_width_m", self.min_held_width_m),
            ("pregrasp_height_m", self.pregrasp_height_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} = {v} must be ≥ 0"));
            }
        }
        if !self.table_height_m.is_finite() {
            return Err("table_height_m must be a finite number of metres".into());
        }
        if !(0.0..=1.0).contains(&self.max_invalid_depth_fraction) {
            return Err("max_invalid_depth_fraction must be in [0, 1]".into());
        }
        for (name, v) in [
            ("jaw_smoothing", self.jaw_smoothing),
            ("grasp_smoothing", self.grasp_smoothing),
        ] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(format!("{name} = {v} must be in (0, 1]"));
            }
        }
        if !(self.max_grasp_jump_m.is_finite() && self.max_grasp_jump_m > 0.0) {
            return Err("max_grasp_jump_m must be a positive number of metres".into());
        }
        if !(0.0..=1.0).contains(&self.ff_smoothing) {
            return Err("ff_smoothing must be in [0, 1]".into());
        }
        if self.feature_range_m < self.min_valid_range_m {
            return Err(format!(
                "feature_range_m ({}) must be at least min_valid_range_m ({}): Θ must be \
                 extracted before depth becomes invalid",
                self.feature_range_m, self.min_valid_range_m
            ));
        }
        if self.min_features < 3 {
            return Err(format!(
                "min_features = {} must be ≥ 3 (six unknowns)",
                self.min_features
            ));
        }
        if self.gripper_force_n > 70.0 {
            return Err(format!(
                "gripper_force_n = {} exceeds the Franka Hand's 70 N",
                self.gripper_force_n
            ));
        }
        if let GgCnnCrop::Metric { px_per_m, views } = self.ggcnn_crop {
            if !(1..=8).contains(&views) {
                return Err(format!(
                    "ggcnn_crop metric views = {views} must be in 1..=8"
                ));
            }
            if !(px_per_m.is_finite() && (100.0..=5000.0).contains(&px_per_m)) {
                return Err(format!(
                    "ggcnn_crop metric px_per_m = {px_per_m} must be in [100, 5000] map pixels \
                     per metre (GG-CNN was deployed at 670–1280)"
                ));
            }
        }
        if let IbvsDepth::Fixed { depth_m } = self.ibvs_depth {
            if !(depth_m.is_finite() && depth_m > 0.0) {
                return Err(format!(
                    "ibvs_depth fixed depth_m = {depth_m} must be positive"
                ));
            }
        }
        if self.shaper.workspace.floor_z_m < self.table_height_m {
            return Err(format!(
                "shaper.workspace.floor_z_m ({}) is below the table ({}): the fingers would hit it",
                self.shaper.workspace.floor_z_m, self.table_height_m
            ));
        }
        self.shaper.validate().map_err(|e| format!("shaper: {e}"))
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
            "ggcnn_crop = { metric = { px_per_m = 800.0, views = 1 } }\nclose_rule = \"predicted-width\"",
        )
        .unwrap();
        assert_eq!(
            c.ggcnn_crop,
            GgCnnCrop::Metric {
                px_per_m: 800.0,
                views: 1
            }
        );
        assert_eq!(c.close_rule, CloseRule::PredictedWidth);
        let c = ControllerConfig::from_toml("ggcnn_crop = \"fixed\"").unwrap();
        assert_eq!(c.ggcnn_crop, GgCnnCrop::Fixed);
        // `views` may be left out: two.
        let c =
            ControllerConfig::from_toml("ggcnn_crop = { metric = { px_per_m = 700.0 } }").unwrap();
        assert_eq!(c.ggcnn_crop.rotations_rad().len(), 2);
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let e = ControllerConfig::from_toml("min_valid_range_m = -0.25").unwrap_err();
        assert!(e.contains("min_valid_range_m"), "{e}");
        let e = ControllerConfig::from_toml("min_valid_rnge_m = 0.25").unwrap_err();
        assert!(e.contains("unknown field"), "{e}");
        let e = ControllerConfig::from_toml("min_features = 2").unwrap_err();
        assert!(e.contains("min_features"), "{e}");
        let e = ControllerConfig::from_toml("[shaper]\nlinear_vel_max_m_s = 3.0").unwrap_err();
        assert!(e.contains("linear_vel_max_m_s"), "{e}");
        let e = ControllerConfig::from_toml(
            "ggcnn_crop = { metric = { px_per_m = 800.0, views = 0 } }",
        )
        .unwrap_err();
        assert!(e.contains("views"), "{e}");
        let e = ControllerConfig::from_toml("ggcnn_crop = { metric = { px_per_m = 5.0 } }")
            .unwrap_err();
        assert!(e.contains("px_per_m"), "{e}");
        let e = ControllerConfig::from_toml("controller = \"fast\"").unwrap_err();
        assert!(e.contains("controller") || e.contains("variant"), "{e}");
    }
}
