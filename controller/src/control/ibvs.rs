//! Image-based visual servoing on point features (paper §III-B.1) and the conversion of the
//! camera twist to the end-effector's.

use crate::geometry::camera::interaction_matrix;
use hal::{Intrinsics, Twist};
use nalgebra::{DMatrix, DVector, Isometry3, Point2, UnitQuaternion, Vector3, Vector6};
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum IbvsError {
    #[error("only {got} matched features, IBVS needs at least {need}")]
    TooFewFeatures { got: usize, need: usize },
    #[error("stacked image Jacobian is ill-conditioned (condition number {condition:.3e}): features nearly collinear or coincident")]
    IllConditioned { condition: f64 },
    #[error("non-finite feature or depth: {0}")]
    NonFinite(String),
}

/// One feature pair for the control law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeaturePair {
    pub current_px: Point2<f64>,
    pub goal_px: Point2<f64>,
    /// Depth used in the interaction matrix (the paper fixes it at 5 cm).
    pub depth_m: f64,
}

/// Result of one IBVS step.
#[derive(Debug, Clone, PartialEq)]
pub struct IbvsStep {
    /// Camera velocity in the camera frame.
    pub cam_twist: Twist,
    /// Mean feature error |f − f*| (px).
    pub mean_error_px: f64,
    /// Condition number of the stacked Jacobian.
    pub condition: f64,
}

/// Feature error, paper eq. (4): `e = f − f*`, stacked `(u₁, v₁, u₂, v₂, …)`, pixels.
pub fn feature_error(pairs: &[FeaturePair]) -> Result<DVector<f64>, IbvsError> {
    let mut e = DVector::zeros(2 * pairs.len());
    for (i, p) in pairs.iter().enumerate() {
        let d = p.current_px - p.goal_px;
        if !(d.x.is_finite() && d.y.is_finite()) {
            return Err(IbvsError::NonFinite(format!("feature {i}")));
        }
        e[2 * i] = d.x;
        e[2 * i + 1] = d.y;
    }
    Ok(e)
}

/// Paper eqs. (5)–(6) stacked over the features: `J ∈ R^{2n×6}`.
pub fn stacked_interaction_matrix(
    intr: &Intrinsics,
    pairs: &[FeaturePair],
) -> Result<DMatrix<f64>, IbvsError> {
    let mut j = DMatrix::zeros(2 * pairs.len(), 6);
    for (i, p) in pairs.iter().enumerate() {
        let ji = interaction_matrix(intr, &p.current_px, p.depth_m)
            .map_err(|e| IbvsError::NonFinite(e.to_string()))?;
        j.fixed_view_mut::<2, 6>(2 * i, 0).copy_from(&ji);
    }
    Ok(j)
}

/// Far more than a 2n×6 SVD of finite entries ever needs.
const SVD_MAX_ITERATIONS: usize = 10_000;

/// Paper eq. (7), §III-B.1: `ν_c = −λ_i J⁺ e` with `e = f − f*` (eq. (4)) and `J⁺` the Moore–Penrose
/// pseudo-inverse of the stacked Jacobian. Refuses fewer than `min_features` pairs (≥ 3: six
/// unknowns need six equations) and a Jacobian whose condition number exceeds `max_condition`,
/// instead of dividing by a near-singular matrix.
pub fn ibvs_velocity(
    intr: &Intrinsics,
    pairs: &[FeaturePair],
    gain_per_s: f64,
    min_features: usize,
    max_condition: f64,
) -> Result<IbvsStep, IbvsError> {
    let ones = vec![1.0; pairs.len()];
    weighted_ibvs_velocity(intr, pairs, &ones, gain_per_s, min_features, max_condition)
}

/// Eq. (7) with a weight `w_i ∈ [0, 1]` on each feature (robust visual servoing, Comport,
/// Marchand & Chaumette 2006): `ν_c = −λ_i (D J)⁺ D e`, `D = diag(w_1, w_1, w_2, w_2, …)`; the
/// mean error is the weighted one, `Σ w_i |e_i| / Σ w_i`. All weights 1 is eq. (7); a weight 0
/// drops the feature, and only features with a positive weight count towards `min_features`.
pub fn weighted_ibvs_velocity(
    intr: &Intrinsics,
    pairs: &[FeaturePair],
    weights: &[f64],
    gain_per_s: f64,
    min_features: usize,
    max_condition: f64,
) -> Result<IbvsStep, IbvsError> {
    let (e, mean_error_px) = weighted_error(pairs, weights, min_features)?;
    let j = stacked_interaction_matrix(intr, pairs)?;
    let (x, condition) = weighted_solve(j, -e * gain_per_s, weights, max_condition)?;
    Ok(IbvsStep {
        cam_twist: Twist::from_vector(&Vector6::from_column_slice(x.as_slice())),
        mean_error_px,
        condition,
    })
}

/// Weighted eq. (7) on four of the camera's six degrees of freedom (a partitioned IBVS, after
/// Corke & Hutchinson 2001; not in the paper): the three translations and the turn about
/// `axis_cam`, the approach axis (unit, camera frame), are servoed on the features; the turn
/// about the other two axes is `tilt_cam_rad_s` (camera frame, normal to `axis_cam`), decided
/// from the arm's state, and its image motion is accounted for:
/// `(v, ω_a) = (D J_r)⁺ D (−λ_i e − J_ω ω_tilt)`, `J_r = [J_v, J_ω a]`,
/// `ν_c = (v, ω_a a + ω_tilt)`. With few features on a small patch, the image motion of a tilt
/// is nearly that of a shift, and the six-DOF law trades one for the other frame to frame.
#[allow(clippy::too_many_arguments)]
pub fn held_tilt_ibvs_velocity(
    intr: &Intrinsics,
    pairs: &[FeaturePair],
    weights: &[f64],
    axis_cam: &Vector3<f64>,
    tilt_cam_rad_s: &Vector3<f64>,
    gain_per_s: f64,
    min_features: usize,
    max_condition: f64,
) -> Result<IbvsStep, IbvsError> {
    let (e, mean_error_px) = weighted_error(pairs, weights, min_features)?;
    let axis = axis_cam
        .try_normalize(1e-9)
        .filter(|a| a.iter().all(|c| c.is_finite()))
        .ok_or_else(|| IbvsError::NonFinite("approach axis".into()))?;
    if !tilt_cam_rad_s.iter().all(|c| c.is_finite()) {
        return Err(IbvsError::NonFinite("tilt rate".into()));
    }
    let j = stacked_interaction_matrix(intr, pairs)?;
    let j_w = j.columns(3, 3);
    let mut j_r = DMatrix::zeros(j.nrows(), 4);
    j_r.columns_mut(0, 3).copy_from(&j.columns(0, 3));
    j_r.column_mut(3).copy_from(&(j_w * axis));
    let rhs = -e * gain_per_s - j_w * tilt_cam_rad_s;
    let (x, condition) = weighted_solve(j_r, rhs, weights, max_condition)?;
    Ok(IbvsStep {
        cam_twist: Twist::new(Vector3::new(x[0], x[1], x[2]), axis * x[3] + tilt_cam_rad_s),
        mean_error_px,
        condition,
    })
}

/// The turn (rad/s, base frame) that brings the hand's approach axis `base_R_ee · z` onto the
/// grasp's `base_R_grasp · z` at `gain_per_s` times the angle between them, about the axis
/// normal to both: the tilt [`held_tilt_ibvs_velocity`] holds. The object moves on the table,
/// so the grasp's tilt is the one fixed at Handover. Zero when they are aligned.
pub fn tilt_rate(
    base_R_ee: &UnitQuaternion<f64>,
    base_R_grasp: &UnitQuaternion<f64>,
    gain_per_s: f64,
) -> Vector3<f64> {
    let (now, goal) = (base_R_ee * Vector3::z(), base_R_grasp * Vector3::z());
    let cross = now.cross(&goal);
    let angle = cross.norm().atan2(now.dot(&goal));
    cross
        .try_normalize(1e-12)
        .map_or(Vector3::zeros(), |axis| axis * (angle * gain_per_s))
}

/// The stacked error `e` (eq. (4)) and its weighted mean, after checking the weights and that
/// at least `min_features` (≥ 3) features have a positive one.
fn weighted_error(
    pairs: &[FeaturePair],
    weights: &[f64],
    min_features: usize,
) -> Result<(DVector<f64>, f64), IbvsError> {
    if weights.len() != pairs.len() || !weights.iter().all(|w| (0.0..=1.0).contains(w)) {
        return Err(IbvsError::NonFinite(format!(
            "{} weights in [0, 1] needed for {} features",
            pairs.len(),
            pairs.len()
        )));
    }
    let need = min_features.max(3);
    let got = weights.iter().filter(|w| **w > 0.0).count();
    if got < need {
        return Err(IbvsError::TooFewFeatures { got, need });
    }
    let e = feature_error(pairs)?;
    let (err_sum, w_sum) = (0..pairs.len()).fold((0.0, 0.0), |(s, ws), i| {
        (
            s + weights[i] * e[2 * i].hypot(e[2 * i + 1]),
            ws + weights[i],
        )
    });
    Ok((e, err_sum / w_sum))
}

/// `x = (D A)⁺ D b` with each feature's weight on its two rows, and the condition number of
/// `D A`; refused when that exceeds `max_condition`.
fn weighted_solve(
    mut a: DMatrix<f64>,
    mut b: DVector<f64>,
    weights: &[f64],
    max_condition: f64,
) -> Result<(DVector<f64>, f64), IbvsError> {
    for (i, w) in weights.iter().enumerate() {
        for r in [2 * i, 2 * i + 1] {
            b[r] *= w;
            a.row_mut(r).scale_mut(*w);
        }
    }
    // Absurd pixels (far outside any image) overflow the Jacobian; nalgebra's SVD would iterate
    // forever on inf/NaN, and is given an iteration bound for the same reason.
    if !a.iter().chain(b.iter()).all(|x| x.is_finite()) {
        return Err(IbvsError::NonFinite("image Jacobian overflows".into()));
    }
    let svd = a
        .try_svd(true, true, f64::EPSILON, SVD_MAX_ITERATIONS)
        .ok_or_else(|| IbvsError::NonFinite("image Jacobian SVD did not converge".into()))?;
    let s_max = svd.singular_values.max();
    let s_min = svd.singular_values.min();
    let condition = if s_min > 0.0 {
        s_max / s_min
    } else {
        f64::INFINITY
    };
    if !(condition.is_finite() && condition <= max_condition) {
        return Err(IbvsError::IllConditioned { condition });
    }
    let pinv = svd
        .pseudo_inverse(0.0)
        .map_err(|e| IbvsError::NonFinite(e.to_string()))?;
    Ok((pinv * b, condition))
}

/// The paper's `ᵉJ_c`: the end-effector twist (base frame, about the TCP) that moves the rigidly
/// attached camera with `cam_twist` (camera frame, about the camera origin).
pub fn cam_twist_to_base_ee_twist(
    cam_twist: &Twist,
    base_T_cam: &Isometry3<f64>,
    base_T_ee: &Isometry3<f64>,
) -> Twist {
    let w = base_T_cam.rotation * cam_twist.angular_rad_s;
    let v_cam = base_T_cam.rotation * cam_twist.linear_m_s;
    let r = base_T_ee.translation.vector - base_T_cam.translation.vector;
    Twist::new(v_cam + w.cross(&r), w)
}

/// Velocity continuity at the PBVS → IBVS switch (ViSP-style continuous sequencing): the IBVS
/// command plus the jump it would cause, decaying as `e^{−μ t}`:
/// `ν(t) = ν_ibvs(t) + (ν_pbvs(t₀) − ν_ibvs(t₀)) e^{−μ (t − t₀)}`. At `t₀` the output equals the
/// last PBVS command; it converges to pure IBVS with time constant 1/μ.
pub fn blend_at_switch(
    ibvs_now: &Twist,
    jump_at_switch: &Twist,
    since_switch_s: f64,
    mu_per_s: f64,
) -> Twist {
    let k = (-mu_per_s * since_switch_s.max(0.0)).exp();
    Twist::new(
        ibvs_now.linear_m_s + jump_at_switch.linear_m_s * k,
        ibvs_now.angular_rad_s + jump_at_switch.angular_rad_s * k,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};

    fn intr() -> Intrinsics {
        Intrinsics::d415_640x480()
    }

    /// A static square of points in front of the camera at `z`, projected from `world_T_cam`.
    fn project_all(pts: &[Point3<f64>], world_T_cam: &Isometry3<f64>) -> Vec<Point2<f64>> {
        pts.iter()
            .map(|p| intr().project(&(world_T_cam.inverse() * p)).unwrap())
            .collect()
    }

    #[test]
    fn ibvs_converges_along_straight_image_paths_with_exact_depth() {
        let pts: Vec<Point3<f64>> = [(-0.03, -0.02), (0.03, -0.025), (0.025, 0.03), (-0.02, 0.02)]
            .iter()
            .map(|(x, y)| Point3::new(*x, *y, 0.3))
            .collect();
        let goal_cam = Isometry3::translation(0.0, 0.0, 0.2);
        let goal = project_all(&pts, &goal_cam);
        let mut cam = Isometry3::from_parts(
            Translation3::new(0.02, -0.015, 0.12),
            UnitQuaternion::from_euler_angles(0.05, -0.04, 0.2),
        );
        let start = project_all(&pts, &cam);
        let dt = 0.002;
        let mut max_dev: f64 = 0.0;
        for _ in 0..6000 {
            let cur = project_all(&pts, &cam);
            // Straightness: distance of each feature from the start→goal segment.
            for ((c, s), g) in cur.iter().zip(&start).zip(&goal) {
                let d = g - s;
                let t = ((c - s).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                max_dev = max_dev.max((c - (s + d * t)).norm());
            }
            let pairs: Vec<FeaturePair> = cur
                .iter()
                .zip(&goal)
                .zip(&pts)
                .map(|((c, g), p)| FeaturePair {
                    current_px: *c,
                    goal_px: *g,
                    depth_m: (cam.inverse() * p).z,
                })
                .collect();
            let step = ibvs_velocity(&intr(), &pairs, 1.0, 3, 1e6).unwrap();
            // Integrate the camera twist expressed in the camera frame.
            let tw = step.cam_twist;
            cam *= Isometry3::from_parts(
                Translation3::from(tw.linear_m_s * dt),
                UnitQuaternion::from_scaled_axis(tw.angular_rad_s * dt),
            );
        }
        let err: f64 = project_all(&pts, &cam)
            .iter()
            .zip(&goal)
            .map(|(a, b)| (a - b).norm())
            .sum::<f64>()
            / 4.0;
        assert!(err < 0.05, "final error {err} px");
        assert!((cam.translation.vector - goal_cam.translation.vector).norm() < 1e-3);
        // With exact depth, the exponential decay of e makes the paths straight (up to Euler
        // integration of the rotation).
        assert!(
            max_dev < 1.0,
            "paths deviate {max_dev} px from straight lines"
        );
    }

    /// Integrating `ν_c` at the camera rate (33 ms steps) moves the camera so that four points
    /// seen from the start reach their image positions at the goal, and the camera ends there.
    /// Each point seen from `world_T_cam`, paired with its goal pixel, at its true depth.
    fn seen_from(
        world_T_cam: &Isometry3<f64>,
        world_pts: &[Point3<f64>],
        goal: &[Point2<f64>],
    ) -> Vec<FeaturePair> {
        world_pts
            .iter()
            .zip(goal)
            .map(|(p, g)| {
                let c = world_T_cam.inverse() * p;
                FeaturePair {
                    current_px: intr().project(&c).unwrap(),
                    goal_px: *g,
                    depth_m: c.z,
                }
            })
            .collect()
    }

    #[test]
    fn ibvs_at_camera_rate_drives_the_camera_to_the_goal_pose() {
        let k = intr();
        let world_pts = [
            Point3::new(-0.03, -0.03, 0.0),
            Point3::new(0.03, -0.03, 0.0),
            Point3::new(0.03, 0.03, 0.0),
            Point3::new(-0.04, 0.02, 0.0),
        ];
        let world_T_goal = Isometry3::translation(0.0, 0.0, -0.10);
        let mut world_T_cam = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, -0.16),
            UnitQuaternion::from_euler_angles(0.05, -0.04, 0.3),
        );
        let goal = project_all(&world_pts, &world_T_goal);
        for _ in 0..400 {
            let pairs = seen_from(&world_T_cam, &world_pts, &goal);
            let tw = ibvs_velocity(&k, &pairs, 1.0, 3, 1e6).unwrap().cam_twist;
            world_T_cam *= Isometry3::new(tw.linear_m_s * 0.033, tw.angular_rad_s * 0.033);
        }
        let dp = (world_T_cam.translation.vector - world_T_goal.translation.vector).norm();
        assert!(dp < 1e-5, "camera ends {dp} m from the goal");
    }

    /// The four-DOF law with the tilt held, integrated at the camera rate from a camera
    /// tilted, shifted and turned off its goal: the tilt decays at its own gain (the image never
    /// decides it), and the camera still ends on the goal pose.
    #[test]
    fn held_tilt_ibvs_reaches_the_goal_with_the_tilt_decided_by_the_arm() {
        let k = intr();
        let world_pts = [
            Point3::new(-0.03, -0.03, 0.0),
            Point3::new(0.03, -0.03, 0.0),
            Point3::new(0.03, 0.03, 0.0),
            Point3::new(-0.04, 0.02, 0.0),
            Point3::new(0.0, 0.01, 0.01),
        ];
        let world_T_goal = Isometry3::translation(0.0, 0.0, -0.10);
        let mut world_T_cam = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, -0.16),
            UnitQuaternion::from_euler_angles(0.05, -0.04, 0.3),
        );
        let goal = project_all(&world_pts, &world_T_goal);
        let tilt0 = tilt_rate(&world_T_cam.rotation, &world_T_goal.rotation, 1.0).norm();
        let (dt, gain, tilt_gain) = (0.033, 1.0, 2.0);
        let mut tilts = Vec::new();
        for _ in 0..400 {
            let pairs = seen_from(&world_T_cam, &world_pts, &goal);
            // The camera's z is the approach axis here.
            let tilt_world = tilt_rate(&world_T_cam.rotation, &world_T_goal.rotation, tilt_gain);
            let tilt_cam = world_T_cam.rotation.inverse() * tilt_world;
            tilts.push(tilt_world.norm() / tilt_gain);
            let w = vec![1.0; pairs.len()];
            let tw =
                held_tilt_ibvs_velocity(&k, &pairs, &w, &Vector3::z(), &tilt_cam, gain, 3, 1e6)
                    .unwrap()
                    .cam_twist;
            world_T_cam *= Isometry3::new(tw.linear_m_s * dt, tw.angular_rad_s * dt);
        }
        // Exponential decay of the tilt at the tilt gain: after 10 steps, e^{−2·0.33}.
        let expected = tilt0 * (-tilt_gain * 10.0 * dt).exp();
        assert!(
            (tilts[10] - expected).abs() < 0.05 * expected,
            "{} vs {expected}",
            tilts[10]
        );
        let dp = (world_T_cam.translation.vector - world_T_goal.translation.vector).norm();
        assert!(dp < 1e-5, "camera ends {dp} m from the goal");
        let dr = (world_T_cam.rotation.inverse() * world_T_goal.rotation).angle();
        assert!(dr < 1e-5, "camera ends {dr} rad off the goal's orientation");
    }

    #[test]
    fn the_tilt_rate_turns_the_axis_onto_the_grasps() {
        let goal = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.4);
        let now = goal * UnitQuaternion::from_euler_angles(0.1, 0.0, 0.0);
        let w = tilt_rate(&now, &goal, 3.0);
        assert!((w.norm() - 0.3).abs() < 1e-9, "{w}");
        // A small step along it brings the axes together.
        let step = UnitQuaternion::from_scaled_axis(w * 0.01) * now;
        let angle = |r: &UnitQuaternion<f64>| (r * Vector3::z()).angle(&(goal * Vector3::z()));
        assert!((angle(&step) - 0.1 * (1.0 - 0.03)).abs() < 1e-6);
        // A turn about the approach axis alone is no tilt.
        let turned = goal * UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7);
        assert_eq!(tilt_rate(&turned, &goal, 3.0), Vector3::zeros());
    }

    #[test]
    fn too_few_and_collinear_features_are_refused() {
        let p = |u, v| FeaturePair {
            current_px: Point2::new(u, v),
            goal_px: Point2::new(u + 1.0, v),
            depth_m: 0.05,
        };
        assert_eq!(
            ibvs_velocity(&intr(), &[p(100.0, 100.0), p(200.0, 100.0)], 1.0, 3, 1e4),
            Err(IbvsError::TooFewFeatures { got: 2, need: 3 })
        );
        let same = [
            p(100.0, 100.0),
            p(100.0, 100.0),
            p(100.0, 100.0),
            p(100.0, 100.0),
        ];
        assert!(matches!(
            ibvs_velocity(&intr(), &same, 1.0, 3, 1e4),
            Err(IbvsError::IllConditioned { .. })
        ));
        let mut nan = [p(100.0, 100.0), p(200.0, 100.0), p(150.0, 200.0)];
        nan[1].current_px.x = f64::NAN;
        assert!(matches!(
            ibvs_velocity(&intr(), &nan, 1.0, 3, 1e4),
            Err(IbvsError::NonFinite(_))
        ));
    }

    #[test]
    fn camera_twist_maps_to_the_same_rigid_motion_of_the_tcp() {
        let base_T_ee = Isometry3::from_parts(
            Translation3::new(0.4, 0.1, 0.3),
            UnitQuaternion::from_euler_angles(3.1, 0.1, -0.3),
        );
        let ee_T_cam = Isometry3::from_parts(
            Translation3::new(0.045, 0.0, -0.085),
            UnitQuaternion::from_euler_angles(0.0, -0.44, 0.0),
        );
        let base_T_cam = base_T_ee * ee_T_cam;
        let cam_twist = Twist::new(
            Vector3::new(0.01, -0.02, 0.03),
            Vector3::new(0.2, -0.1, 0.3),
        );
        let ee_tw = cam_twist_to_base_ee_twist(&cam_twist, &base_T_cam, &base_T_ee);
        // Move the camera by the twist for a small dt; the TCP must move as ee_tw says.
        let dt = 1e-6;
        let cam_next = base_T_cam
            * Isometry3::from_parts(
                Translation3::from(cam_twist.linear_m_s * dt),
                UnitQuaternion::from_scaled_axis(cam_twist.angular_rad_s * dt),
            );
        let ee_next = cam_next * ee_T_cam.inverse();
        let v = (ee_next.translation.vector - base_T_ee.translation.vector) / dt;
        let w = (ee_next.rotation * base_T_ee.rotation.inverse()).scaled_axis() / dt;
        assert!(
            (v - ee_tw.linear_m_s).norm() < 1e-6,
            "{v} vs {}",
            ee_tw.linear_m_s
        );
        assert!((w - ee_tw.angular_rad_s).norm() < 1e-6);
    }

    #[test]
    fn blend_starts_at_the_last_pbvs_command_and_decays_to_ibvs() {
        let pbvs = Twist::new(Vector3::new(0.1, 0.0, -0.05), Vector3::zeros());
        let ibvs0 = Twist::new(Vector3::new(0.0, 0.02, -0.01), Vector3::new(0.0, 0.0, 0.1));
        let jump = Twist::new(
            pbvs.linear_m_s - ibvs0.linear_m_s,
            pbvs.angular_rad_s - ibvs0.angular_rad_s,
        );
        let at0 = blend_at_switch(&ibvs0, &jump, 0.0, 5.0);
        assert!((at0.linear_m_s - pbvs.linear_m_s).norm() < 1e-15);
        let late = blend_at_switch(&ibvs0, &jump, 2.0, 5.0);
        assert!((late.linear_m_s - ibvs0.linear_m_s).norm() < 1e-5);
    }
}
