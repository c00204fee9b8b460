//! The automatic pose plan: camera poses on a half-sphere above the board, each looking at its
//! centre from 0.30–0.45 m, tilted towards the board from varied directions and rolled about
//! the optical axis, so the relative rotations turn about all three axes by large angles (as
//! the hand-eye literature advises). Every pose is checked before the arm moves: inverse
//! kinematics from the previous pose, joint-limit margin, clearance above the board's plane
//! along the way, and the whole board in view. A pose that fails is replaced by a milder
//! variant, or skipped, and the plan says which and why.

use crate::motion::JointMove;
use crate::target::ChessboardTarget;
use crate::CalibrationError;
use hal::arm::DOF;
use hal::{panda, Intrinsics};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Settings of the pose plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanConfig {
    /// Poses to plan (10–20).
    pub num_poses: usize,
    /// Fewest reachable poses accepted; fewer is an error.
    pub min_poses: usize,
    /// Camera distance from the board centre: nearest and farthest (m).
    pub distance_m: [f64; 2],
    /// Largest angle between the line of sight and the board normal (deg).
    pub max_tilt_deg: f64,
    /// Largest roll about the optical axis away from the start orientation (deg).
    pub max_roll_deg: f64,
    /// Every joint stays this far inside its limits (rad).
    pub joint_margin_rad: f64,
    /// Flange, TCP and camera stay this high above the board's plane on the way (m).
    pub min_clearance_m: f64,
    /// The board's corners and orientation squares stay this far inside the image (px).
    pub image_margin_px: f64,
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self {
            num_poses: 15,
            min_poses: 8,
            distance_m: [0.30, 0.45],
            max_tilt_deg: 35.0,
            max_roll_deg: 60.0,
            joint_margin_rad: 0.15,
            min_clearance_m: 0.08,
            image_margin_px: 12.0,
        }
    }
}

impl PlanConfig {
    pub fn validate(&self) -> Result<(), CalibrationError> {
        let bad = |m: String| Err(CalibrationError::InvalidConfig(m));
        if !(10..=20).contains(&self.num_poses) {
            return bad(format!("num_poses = {} must be 10–20", self.num_poses));
        }
        if self.min_poses < 3 || self.min_poses > self.num_poses {
            return bad(format!(
                "min_poses = {} must be at least 3 and at most num_poses = {}",
                self.min_poses, self.num_poses
            ));
        }
        let [near, far] = self.distance_m;
        if !(near.is_finite() && far.is_finite() && 0.15 < near && near <= far && far < 1.5) {
            return bad(format!(
                "distance_m = [{near}, {far}] must be increasing distances in metres within \
                 0.15–1.5 (e.g. [0.30, 0.45])"
            ));
        }
        if !(0.0..80.0).contains(&self.max_tilt_deg) || !(0.0..=180.0).contains(&self.max_roll_deg)
        {
            return bad(format!(
                "max_tilt_deg = {} must be in [0, 80) and max_roll_deg = {} in [0, 180] (degrees)",
                self.max_tilt_deg, self.max_roll_deg
            ));
        }
        if !(0.0..0.5).contains(&self.joint_margin_rad)
            || !(0.0..0.5).contains(&self.min_clearance_m)
        {
            return bad(format!(
                "joint_margin_rad = {} and min_clearance_m = {} must be in [0, 0.5)",
                self.joint_margin_rad, self.min_clearance_m
            ));
        }
        Ok(())
    }
}

/// Where a view is taken from, relative to the board: line-of-sight tilt from the board normal,
/// its azimuth about the normal (from the board's x axis), roll about the optical axis, and
/// distance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Viewpoint {
    pub tilt_deg: f64,
    pub azimuth_deg: f64,
    pub roll_deg: f64,
    pub distance_m: f64,
}

/// A checked pose of the plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedPose {
    pub viewpoint: Viewpoint,
    pub q_rad: [f64; DOF],
    pub base_T_ee: Isometry3<f64>,
    /// The camera pose, with the nominal mount.
    pub base_T_cam: Isometry3<f64>,
}

/// The plan and what was replaced or skipped on the way.
#[derive(Debug, Clone, PartialEq)]
pub struct PosePlan {
    pub poses: Vec<PlannedPose>,
    pub replaced: usize,
    pub skipped: usize,
    pub notes: Vec<String>,
}

/// Golden angle (deg): successive azimuths never line up, so any prefix of the plan spreads
/// around the board.
const GOLDEN_ANGLE_DEG: f64 = 137.507_764;

/// The nominal viewpoint of slot `k`: azimuth by the golden angle, tilt, roll and distance
/// cycling through levels with co-prime periods (3, 5, 5 shifted) so they do not repeat
/// together.
pub fn slot_viewpoint(k: usize, cfg: &PlanConfig) -> Viewpoint {
    const TILT: [f64; 3] = [1.0, 0.55, 0.8];
    const ROLL: [f64; 5] = [1.0, -0.5, 0.5, -1.0, 0.0];
    const DIST: [f64; 5] = [0.5, 0.0, 1.0, 0.25, 0.75];
    let [near, far] = cfg.distance_m;
    Viewpoint {
        tilt_deg: cfg.max_tilt_deg * TILT[k % 3],
        azimuth_deg: (k as f64 * GOLDEN_ANGLE_DEG) % 360.0,
        roll_deg: cfg.max_roll_deg * ROLL[k % 5],
        distance_m: near + (far - near) * DIST[(2 * k + 1) % 5],
    }
}

/// Milder variants of a viewpoint, tried in order when it fails: mirrored roll, less tilt, less
/// roll, a shifted azimuth, nearer the middle of the distance range.
fn variants(vp: &Viewpoint, cfg: &PlanConfig) -> Vec<Viewpoint> {
    let mid = 0.5 * (cfg.distance_m[0] + cfg.distance_m[1]);
    let with = |tilt: f64, roll: f64, dazi: f64, dist: f64| Viewpoint {
        tilt_deg: vp.tilt_deg * tilt,
        roll_deg: vp.roll_deg * roll,
        azimuth_deg: (vp.azimuth_deg + dazi).rem_euclid(360.0),
        distance_m: dist,
    };
    vec![
        *vp,
        with(1.0, -1.0, 0.0, vp.distance_m),
        with(0.6, 1.0, 0.0, vp.distance_m),
        with(1.0, 0.5, 0.0, vp.distance_m),
        with(0.6, 0.5, 0.0, mid),
        with(1.0, 1.0, 45.0, mid),
        with(1.0, 0.5, -45.0, mid),
        with(0.5, 0.0, 0.0, mid),
    ]
}

/// The camera pose of a viewpoint: on the sphere of `distance_m` about the board centre, its
/// optical axis through the centre, oriented like `base_R_cam_ref` turned by the smallest
/// rotation that aims it, then rolled about the optical axis. Staying close to the reference
/// orientation keeps the arm near the posture it starts in.
pub fn camera_pose(
    vp: &Viewpoint,
    base_T_target: &Isometry3<f64>,
    base_R_cam_ref: &UnitQuaternion<f64>,
) -> Isometry3<f64> {
    let (tilt, azi) = (vp.tilt_deg.to_radians(), vp.azimuth_deg.to_radians());
    let target_dir = Vector3::new(tilt.sin() * azi.cos(), tilt.sin() * azi.sin(), tilt.cos());
    let centre = base_T_target.translation.vector;
    let eye = centre + base_T_target.rotation * target_dir * vp.distance_m;
    let z_cam = (centre - eye).normalize();
    let z_ref = base_R_cam_ref * Vector3::z();
    let align = UnitQuaternion::rotation_between(&z_ref, &z_cam).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&(base_R_cam_ref * Vector3::x_axis()), std::f64::consts::PI)
    });
    let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), vp.roll_deg.to_radians());
    Isometry3::from_parts(Translation3::from(eye), align * base_R_cam_ref * roll)
}

/// Why a pose cannot be used, or its joint positions.
pub fn check_pose(
    base_T_cam: &Isometry3<f64>,
    q_from: &[f64; DOF],
    base_T_target: &Isometry3<f64>,
    nominal_ee_T_cam: &Isometry3<f64>,
    intrinsics: &Intrinsics,
    target: &ChessboardTarget,
    cfg: &PlanConfig,
) -> Result<[f64; DOF], String> {
    let base_T_ee = base_T_cam * nominal_ee_T_cam.inverse();
    // Newton IK from the previous pose keeps moves short; from the ready pose as a fallback
    // when the previous one sits on the wrong side of a singularity.
    let q = panda::inverse_kinematics(&base_T_ee, q_from)
        .or_else(|| panda::inverse_kinematics(&base_T_ee, &panda::Q_READY_RAD))
        .ok_or_else(|| "out of reach (inverse kinematics did not converge)".to_string())?;
    // The move there is a straight joint-space segment and the limits are a box, so a goal
    // inside the margin (like the pose it starts from) keeps the whole path inside.
    if !panda::within_joint_limits(&q, cfg.joint_margin_rad) {
        let worst = (0..DOF)
            .min_by(|&a, &b| limit_distance(&q, a).total_cmp(&limit_distance(&q, b)))
            .unwrap_or(0);
        return Err(format!(
            "joint {} within {:.2} rad of its limit (margin {:.2} rad)",
            worst + 1,
            limit_distance(&q, worst),
            cfg.joint_margin_rad
        ));
    }
    let mv = JointMove {
        q_start: *q_from,
        q_goal: q,
        duration_s: 1.0,
    };
    let normal = base_T_target.rotation * Vector3::z();
    let plane = base_T_target.translation.vector;
    for s in 0..=20 {
        let qs = mv.position(s as f64 / 20.0);
        let flange = panda::base_T_flange(&qs);
        let ee = panda::base_T_ee(&qs);
        let cam = ee * nominal_ee_T_cam;
        for (what, p) in [
            ("flange", flange.translation.vector),
            ("TCP", ee.translation.vector),
            ("camera", cam.translation.vector),
        ] {
            let h = normal.dot(&(p - plane));
            if h < cfg.min_clearance_m {
                return Err(format!(
                    "the {what} would pass {:.3} m above the board's plane on the way (needs {:.3} m)",
                    h, cfg.min_clearance_m
                ));
            }
        }
    }
    let cam_T_target = base_T_cam.inverse() * base_T_target;
    let (w, h) = (intrinsics.width_px as f64, intrinsics.height_px as f64);
    let m = cfg.image_margin_px;
    let squares = target.orientation_squares_m();
    for p in target.corners_m().iter().chain(squares.iter()) {
        let inside = intrinsics
            .project(&(cam_T_target * p))
            .is_some_and(|uv| uv.x >= m && uv.y >= m && uv.x <= w - 1.0 - m && uv.y <= h - 1.0 - m);
        if !inside {
            return Err("the board would not be wholly in view".into());
        }
    }
    Ok(q)
}

fn limit_distance(q: &[f64; DOF], i: usize) -> f64 {
    (q[i] - panda::Q_MIN_RAD[i]).min(panda::Q_MAX_RAD[i] - q[i])
}

/// Plan `cfg.num_poses` checked poses, each reached from the previous one (the first from
/// `q_now`). `base_T_target` is the board's estimated pose and `nominal_ee_T_cam` the mount as
/// designed (a few centimetres and degrees off is fine: the plan only needs the board in view).
pub fn plan_poses(
    q_now: &[f64; DOF],
    base_T_target: &Isometry3<f64>,
    nominal_ee_T_cam: &Isometry3<f64>,
    intrinsics: &Intrinsics,
    target: &ChessboardTarget,
    cfg: &PlanConfig,
) -> Result<PosePlan, CalibrationError> {
    cfg.validate()?;
    target.validate()?;
    let base_R_cam_ref = (panda::base_T_ee(q_now) * nominal_ee_T_cam).rotation;
    let mut plan = PosePlan {
        poses: Vec::new(),
        replaced: 0,
        skipped: 0,
        notes: Vec::new(),
    };
    let mut q_prev = *q_now;
    for k in 0..cfg.num_poses {
        let nominal = slot_viewpoint(k, cfg);
        let mut first_failure = None;
        let mut chosen = None;
        for (v, vp) in variants(&nominal, cfg).into_iter().enumerate() {
            let base_T_cam = camera_pose(&vp, base_T_target, &base_R_cam_ref);
            match check_pose(
                &base_T_cam,
                &q_prev,
                base_T_target,
                nominal_ee_T_cam,
                intrinsics,
                target,
                cfg,
            ) {
                Ok(q) => {
                    chosen = Some((v, vp, q, base_T_cam));
                    break;
                }
                Err(why) => {
                    first_failure.get_or_insert(why);
                }
            }
        }
        let describe = |vp: &Viewpoint| {
            format!(
                "tilt {:.0}°, azimuth {:.0}°, roll {:.0}°, {:.2} m",
                vp.tilt_deg, vp.azimuth_deg, vp.roll_deg, vp.distance_m
            )
        };
        match chosen {
            Some((v, vp, q, base_T_cam)) => {
                if v > 0 {
                    plan.replaced += 1;
                    plan.notes.push(format!(
                        "pose {} ({}): {}; replaced by {}",
                        k + 1,
                        describe(&nominal),
                        first_failure.unwrap_or_default(),
                        describe(&vp)
                    ));
                }
                plan.poses.push(PlannedPose {
                    viewpoint: vp,
                    q_rad: q,
                    base_T_ee: panda::base_T_ee(&q),
                    base_T_cam,
                });
                q_prev = q;
            }
            None => {
                plan.skipped += 1;
                plan.notes.push(format!(
                    "pose {} ({}) skipped: {}, and no milder variant works",
                    k + 1,
                    describe(&nominal),
                    first_failure.unwrap_or_default()
                ));
            }
        }
    }
    if plan.poses.len() < cfg.min_poses {
        return Err(CalibrationError::Plan(format!(
            "only {} of {} poses are reachable with the board in view (need {}): place the \
             board nearer the robot's front, about 0.45 m from its base, and rerun. {}",
            plan.poses.len(),
            cfg.num_poses,
            cfg.min_poses,
            plan.notes.join("; ")
        )));
    }
    Ok(plan)
}
